"""Evaluation: run a policy over a fixed list of episodes and report the paper's measures.

Success rate, SPL (Anderson et al. 2018: S * l / max(p, l)), lost- and done-failure rates and
mean episode length, overall and per room type. The policy samples its actions (the paper
evaluates the stochastic policy) from a seeded generator, so one checkpoint evaluated twice on
the same episode list gives the same numbers.
"""

from __future__ import annotations

import threading
from collections import defaultdict

import numpy as np
import torch
from torch import nn

from ctxnav.learning.collect import to_tensors
from ctxnav.learning.vec_env import EpisodeStats, VecSearch
from ctxnav.progress import Progress
from ctxnav.world.navigation import DONE
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS, SearchEpisode, TargetMap


class Stopped(Exception):
    """`stop` was set before every episode was played: a partial evaluation is not reported."""


@torch.inference_mode()
def run_episodes(
    model: nn.Module,
    episodes: list[SearchEpisode],
    make_vec,
    num_envs: int = 16,
    seed: int = 0,
    progress: Progress | None = None,
    stop: threading.Event | None = None,
) -> list[EpisodeStats]:
    """Play every episode once. `make_vec(source, n)` builds the VecSearch (it knows the inputs).
    Checks `stop` every step, so that a service asked to stop mid-evaluation stops at once."""
    queue = iter(episodes)
    vec: VecSearch = make_vec(lambda: next(queue, None), min(num_envs, len(episodes)))
    generator = torch.Generator().manual_seed(seed)
    state = model.initial_state(vec.num_envs)
    model.eval()
    results: list[EpisodeStats] = []
    while vec.active.any():
        if stop is not None and stop.is_set():
            raise Stopped(f"stopped after {len(results)} of {len(episodes)} episodes")
        inputs = {k: v[None] for k, v in to_tensors(vec.observe()).items()}
        logits, _, state = model(inputs, state, torch.from_numpy(vec.starts.copy())[None])
        actions = torch.multinomial(torch.softmax(logits[0], -1), 1, generator=generator)[:, 0].numpy()
        _, _, finished = vec.step(actions)
        results.extend(finished)
        if progress is not None and finished:
            progress.update(len(finished))
    return results


def summarize(stats: list[EpisodeStats]) -> dict:
    """Measures over `stats`: overall and per room type (rates in [0, 1], SPL in [0, 1])."""

    def measures(group: list[EpisodeStats]) -> dict:
        outcomes = [s.outcome for s in group]
        return {
            "episodes": len(group),
            "success": float(np.mean([o == SUCCESS for o in outcomes])),
            "spl": float(np.mean([s.spl for s in group])),
            "lost_failure": float(np.mean([o == LOST_FAILURE for o in outcomes])),
            "done_failure": float(np.mean([o == DONE_FAILURE for o in outcomes])),
            "mean_length": float(np.mean([s.steps for s in group])),
        }

    by_room: dict[str, list[EpisodeStats]] = defaultdict(list)
    for s in stats:
        by_room[s.room_type].append(s)
    return {
        "overall": measures(stats) if stats else {"episodes": 0},
        "rooms": {room: measures(group) for room, group in sorted(by_room.items())},
    }


def random_policy_success(target_map: TargetMap, transitions: np.ndarray, starts: np.ndarray, max_steps: int) -> float:
    """The exact success rate of the uniform random policy over `starts`, within `max_steps`.

    p_k(s) = [s visible] / 9 + sum over the 8 moves of p_{k-1}(next(s, move)) / 9, with p_0 = 0:
    Done succeeds only where the target is visible and ends the episode elsewhere. This is the
    level a measured Random should sit near (the paper's AI2-THOR rooms gave it about 5%).
    """
    n_actions = transitions.shape[1]
    moves = transitions[:, [a for a in range(n_actions) if a != DONE]]
    p = np.zeros(len(transitions))
    visible = target_map.visible.astype(np.float64)
    for _ in range(max_steps):
        p = (visible + p[moves].sum(axis=1)) / n_actions
    return float(p[starts].mean())
