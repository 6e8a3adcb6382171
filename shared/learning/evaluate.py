"""Evaluation: run a policy over a fixed list of episodes (`ctxnav.learning.measures` sums them up).

The policy samples its actions (the paper evaluates the stochastic policy) from a seeded
generator, so one checkpoint evaluated twice on the same episode list gives the same episodes.
"""

from __future__ import annotations

import threading

import torch
from torch import nn

from ctxnav.learning.rollout import EpisodeStats
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.policies import to_tensors
from ctxnav.progress import Progress
from ctxnav.world.task import SearchEpisode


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
