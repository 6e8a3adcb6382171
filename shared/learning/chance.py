"""What the uniform random policy scores, exactly: the paper's Random row without sampling noise.

A policy that draws each of the 9 actions with probability 1/9 makes an episode a Markov chain on
the state graph, so its expected success and SPL over a fixed episode list can be computed rather
than estimated: a backward recursion over the steps left, once per distinct shortest path length
(SPL weighs a success at step t by l / max(t, l)). The reproduction checks its sampled Random
evaluation against these numbers; a gap beyond sampling noise would mean the task, the step limit
or the evaluation loop counts something differently from the rules in `ctxnav.world.task`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ctxnav.world.navigation import ACTIONS, DONE
from ctxnav.world.task import SearchEpisode, TargetMap, TaskConfig

MOVES = tuple(a for a in range(len(ACTIONS)) if a != DONE)


def expected_outcomes(
    transitions: np.ndarray, visible: np.ndarray, starts: np.ndarray, path_lengths: np.ndarray, config: TaskConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Expected success and expected SPL term of the uniform random policy from each start.

    `transitions` (N, 9): the state graph; `visible` (N,): where the target counts as visible;
    `starts` (K,) with `path_lengths` (K,), the shortest path l of each start in actions (the Done
    included when it is required). Rules as `SearchEpisode.step`: with the Done signal, Done ends the
    episode (a success where visible); without it, Done does nothing and reaching a visible state
    succeeds; `max_steps` steps without an end is a lost failure.
    """
    p = 1.0 / len(ACTIONS)
    moved = transitions[:, list(MOVES)]
    hit = visible.astype(np.float64)
    success, spl = np.zeros(len(starts)), np.zeros(len(starts))
    for length in np.unique(path_lengths):
        # value[s] after the loop: the expected weight of success from state s with t steps taken,
        # where a success on step t (1-based) weighs w(t); w = 1 gives the success probability.
        for weights, out in ((np.ones(config.max_steps + 1), success), (_spl_weights(length, config), spl)):
            value = np.zeros(len(visible))
            for t in range(config.max_steps - 1, -1, -1):  # t steps taken, the next one is t + 1
                if config.done_signal:
                    value = p * hit * weights[t + 1] + p * value[moved].sum(axis=1)
                else:
                    reach = np.where(visible[moved], weights[t + 1], value[moved])
                    value = p * value + p * reach.sum(axis=1)
            mine = path_lengths == length
            out[mine] = value[starts[mine]]
    return success, spl


def _spl_weights(length: int, config: TaskConfig) -> np.ndarray:
    steps = np.arange(config.max_steps + 1, dtype=np.float64)
    return length / np.maximum(steps, length)


def random_policy_expectation(episodes: Sequence[SearchEpisode]) -> dict[str, float]:
    """Expected success and SPL of the uniform random policy over `episodes` (their mean, as an
    evaluation reports it), with the number of episodes."""
    groups: dict[int, tuple[TargetMap, SearchEpisode, list[int]]] = {}
    for k, ep in enumerate(episodes):
        groups.setdefault(id(ep.target_map), (ep.target_map, ep, []))[2].append(k)
    success, spl = np.zeros(len(episodes)), np.zeros(len(episodes))
    for tmap, ep, members in groups.values():
        starts = np.array([episodes[k].start for k in members])
        s, w = expected_outcomes(ep.scene.graph.transitions, tmap.visible, starts, tmap.path_length[starts], ep.config)
        success[members], spl[members] = s, w
    return {"episodes": len(episodes), "success": float(success.mean()), "spl": float(spl.mean())}
