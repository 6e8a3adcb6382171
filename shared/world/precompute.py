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
    work: Callable[[Any, Any], object],
    jobs: list[tuple[int, Any]],
    label: str,
    workers: int,
    show_progress: bool = True,
    interval: float = 10.0,
) -> int:
    """`work(job, progress)` for each (states, job) of `jobs`, one scene per worker process (spawned), the
    largest first so that the last worker finishes soonest. For per-scene work derived from renders (CNN
    features, detections) that the actors and the evaluator would otherwise each do at their start.
    `work` is a module-level function that reports its states as it goes (`progress.update(n)`), so the
    progress line, in states, moves every `interval` seconds (a line each in a log), not only when a
    scene ends (a living room's features take minutes, a scene at 0.1 m half an hour). Returns how many
    jobs ran."""
    progress = None
    if show_progress and jobs:
        progress = Progress(sum(n for n, _ in jobs), label, unit="states", interval=interval)
        print(f"{label}: {len(jobs)} scenes, {progress.total} states, on {workers} processes",
              file=progress.stream, flush=True)  # fmt: skip
    ordered = sorted(jobs, key=lambda t: -t[0])
    if workers <= 1 or len(ordered) <= 1:
        for n, job in ordered:
            count = StateCount(progress.update if progress is not None else lambda _: None, n)
            work(job, count)
            count.finish()
        return len(ordered)
    context = mp.get_context("spawn")
    shared = context.Value("q", 0)
    with context.Pool(min(workers, len(ordered)), initializer=_share_count, initargs=(shared,)) as pool:
        result = pool.map_async(_counted_job, [(work, job, n) for n, job in ordered], chunksize=1)
        while not result.ready():
            result.wait(min(interval, 1.0))
            if progress is not None and shared.value > progress.done:
                progress.update(shared.value - progress.done)
        result.get()  # a worker's exception, raised here
    return len(ordered)


class StateCount:
    """The progress a work function is given: passes the states it reports to `add`, at most the scene's
    `states`, and `finish` adds what it did not report (a scene resumed from a partial file counts whole)."""

    def __init__(self, add: Callable[[int], object], states: int) -> None:
        self.add = add
        self.states = states
        self.reported = 0

    def update(self, n: int = 1) -> None:
        n = min(n, self.states - self.reported)
        if n > 0:
            self.reported += n
            self.add(n)

    def finish(self) -> None:
        self.update(self.states - self.reported)


_worker_count: Any = None  # a worker's view of the parent's shared count of states done


def _share_count(count: Any) -> None:
    global _worker_count
    _worker_count = count


def _add_to_shared_count(n: int) -> None:
    with _worker_count.get_lock():
        _worker_count.value += n


def _counted_job(item: tuple[Callable[[Any, Any], object], Any, int]) -> None:
    work, job, states = item
    count = StateCount(_add_to_shared_count, states)
    work(job, count)
    count.finish()
