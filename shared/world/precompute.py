"""Render every state of many scenes into the disk cache, in parallel across processes.

Work is cut into chunks of states so that even one large scene keeps all workers busy; each
worker keeps its own PyBullet client and the scenes it has built. The parent gathers a scene's
chunks and writes its cache file atomically once they are all in.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ctxnav.progress import Progress
from ctxnav.world.navigation import HEADINGS
from ctxnav.world.scene import Scene, WorldConfig

CHUNK_STATES = 64  # about this many states per work item: small enough to balance, large enough to
# amortise IPC; rounded up to whole positions, which the cube pass renders together

_worker_scenes: dict[tuple[str, int], Scene] = {}


def _render_chunk(
    args: tuple[str, int, WorldConfig, int, int],
) -> tuple[str, int, int, list[np.ndarray], np.ndarray | None]:
    room, index, config, start, stop = args
    scene = _worker_scenes.get((room, index))
    if scene is None:
        _worker_scenes.clear()  # one scene at a time per worker keeps memory flat
        scene = _worker_scenes[(room, index)] = Scene(room, index, config)
    boxes, frames = [], []
    for s in range(start, stop):
        if config.cache_rgb:
            frames.append(scene.view(s).rgb)
        boxes.append(scene.boxes(s))
    return room, index, start, boxes, (np.stack(frames) if frames else None)


@dataclass
class PrecomputeReport:
    scene: str
    states: int
    rendered: bool  # False: a valid cache was already there


def precompute(
    scenes: list[tuple[str, int]], config: WorldConfig, workers: int = 1, show_progress: bool = True
) -> list[PrecomputeReport]:
    if config.cache_dir is None:
        raise ValueError("precompute needs world.cache_dir")
    todo: dict[tuple[str, int], Scene] = {}
    reports = []
    for room, index in scenes:
        scene = Scene(room, index, config)
        if scene.load_cache():
            reports.append(PrecomputeReport(scene.name, scene.num_states, False))
        else:
            todo[(room, index)] = scene
    per_position = HEADINGS * len(config.navigation.pitches)
    chunk = -(-CHUNK_STATES // per_position) * per_position
    jobs = [
        (room, index, config, a, min(a + chunk, sc.num_states))
        for (room, index), sc in todo.items()
        for a in range(0, sc.num_states, chunk)
    ]
    total = sum(sc.num_states for sc in todo.values())
    progress = Progress(total, "precompute", unit="states") if show_progress and total else None
    frames: dict[tuple[str, int], np.ndarray] = {}
    remaining = {key: sc.num_states for key, sc in todo.items()}

    def collect(result) -> None:
        room, index, start, boxes, rgb = result
        scene = todo[(room, index)]
        for i, b in enumerate(boxes):
            scene.set_boxes(start + i, b)
        if rgb is not None:
            if (room, index) not in frames:
                rc = config.render
                frames[(room, index)] = np.zeros((scene.num_states, rc.height, rc.width, 3), np.uint8)
            frames[(room, index)][start : start + len(rgb)] = rgb
        remaining[(room, index)] -= len(boxes)
        if remaining[(room, index)] == 0:
            scene.save_cache(frames.pop((room, index), None))
            reports.append(PrecomputeReport(scene.name, scene.num_states, True))
        if progress is not None:
            progress.update(len(boxes))

    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            collect(_render_chunk(job))
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap_unordered(_render_chunk, jobs):
                collect(result)
    return reports


def run_per_scene(
    work: Callable[[Any], object], jobs: list[tuple[int, Any]], label: str, workers: int, show_progress: bool = True
) -> int:
    """`work(job)` for each (states, job) of `jobs`, one scene per worker process (spawned), the largest
    first so that the last worker finishes soonest, with a progress line in states. For per-scene work
    derived from renders (CNN features, detections) that the actors and the evaluator would otherwise
    each do at their start. `work` is a module-level function; returns how many jobs ran."""
    progress = None
    if show_progress and jobs:
        progress = Progress(sum(n for n, _ in jobs), label, unit="states")
        print(f"{label}: {len(jobs)} scenes, {progress.total} states, on {workers} processes; the line"
              " below moves as each scene finishes", file=progress.stream, flush=True)  # fmt: skip
    ordered = sorted(jobs, key=lambda t: -t[0])
    states = [n for n, _ in ordered]
    if workers <= 1 or len(ordered) <= 1:
        for n, job in ordered:
            work(job)
            if progress is not None:
                progress.update(n)
    else:
        with mp.get_context("spawn").Pool(min(workers, len(ordered))) as pool:
            for k, _ in pool.imap_unordered(_indexed, [(work, k, job) for k, (_, job) in enumerate(ordered)]):
                if progress is not None:
                    progress.update(states[k])
    return len(ordered)


def _indexed(item: tuple[Callable[[Any], object], int, Any]) -> tuple[int, object]:
    work, k, job = item
    return k, work(job)
