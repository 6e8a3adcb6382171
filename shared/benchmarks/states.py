"""`ctxnav bench states`: what a state's observation costs, and how well the cheap box pass agrees.

Two settings of `RenderConfig`: the reference (`box_pass="direct"`, every view rendered at the
paper's 400x300) and the default (`box_pass="cube"`, six faces a position at half the angular
resolution, resampled into each view). On 5 scenes per room type it measures, on one core:
- states/s of each setting's box pass over whole scenes (the reference over a sample of states);
- the agreement of what the task and the policy consume: per state, the visible classes (at least
  `min_target_pixels` pixels) and their boxes (IoU of each instance's box); per (state, known
  target), the context grid; per (scene, target), the visible-state set and the shortest paths;
- the memory one scene takes in an actor's working set (boxes, graph, target maps).
The reference renders every state of every scene (about 20 min on one core, spread over all cores
after the timing); it is cached like any scene, so a second run only re-measures.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
import tracemalloc
from dataclasses import replace

import numpy as np

from ctxnav.context.embeddings import EmbeddingConfig, load_embedding
from ctxnav.context.grid import build_grid, target_similarity
from ctxnav.progress import Progress
from ctxnav.world.boxes import CLASS_ID, INSTANCE, PIXELS, X1, X2, Y1, Y2
from ctxnav.world.cache import default_cache_dir
from ctxnav.world.classes import CLASS_INDEX, ROOM_TYPES
from ctxnav.world.precompute import precompute
from ctxnav.world.render import RenderConfig
from ctxnav.world.rooms import targets_for
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import EpisodeSampler, TaskConfig

REFERENCE = RenderConfig(box_pass="direct")
TIMED_REFERENCE_STATES = 60  # states per scene whose reference render is timed


def _visible(boxes: np.ndarray, floor: int) -> dict[int, np.ndarray]:
    """instance -> box row, for the instances with at least `floor` pixels."""
    return {int(b[INSTANCE]): b for b in boxes if b[PIXELS] >= floor}


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0, min(a[X2], b[X2]) - max(a[X1], b[X1]))
    iy = max(0, min(a[Y2], b[Y2]) - max(a[Y1], b[Y1]))
    inter = ix * iy
    union = (a[X2] - a[X1]) * (a[Y2] - a[Y1]) + (b[X2] - b[X1]) * (b[Y2] - b[Y1]) - inter
    return inter / union if union else 1.0


def compare_scene(reference: Scene, cheap: Scene, cosine: np.ndarray, task: TaskConfig) -> dict:
    """Agreement of `cheap`'s observations with `reference`'s (the same scene), all states."""
    floor = task.min_target_pixels
    kept = seen = extra = 0
    ious = []
    for s in range(reference.num_states):
        ref, ours = _visible(reference.boxes(s), floor), _visible(cheap.boxes(s), floor)
        ref_classes = {int(b[CLASS_ID]) for b in ref.values()}
        our_classes = {int(b[CLASS_ID]) for b in ours.values()}
        seen += len(ref_classes)
        kept += len(ref_classes & our_classes)
        extra += len(our_classes - ref_classes)
        ious += [_iou(b, ours[i]) for i, b in ref.items() if i in ours]
    w, h = reference.config.render.width, reference.config.render.height
    targets = [t for t in targets_for(reference.layout.room_type, "known") if t in reference.layout.classes_present()]
    grids_equal, grid_l1, cells = 0, 0.0, 0
    for target in targets:
        similarity = target_similarity(cosine, CLASS_INDEX[target])
        for s in range(reference.num_states):
            a = build_grid(reference.boxes(s), similarity, w, h)
            b = build_grid(cheap.boxes(s), similarity, w, h)
            grids_equal += bool(np.array_equal(a, b))
            grid_l1 += float(np.abs(a - b).sum())
            cells += a.size
    jaccard, path_diff, same_tasks = [], [], 0
    ref_tasks = {t.target: t for _, t, _ in EpisodeSampler([reference], "known", task, require_tasks=False).tasks}
    our_tasks = {t.target: t for _, t, _ in EpisodeSampler([cheap], "known", task, require_tasks=False).tasks}
    same_tasks = len(set(ref_tasks) ^ set(our_tasks)) == 0
    for name, ref_map in ref_tasks.items():
        if name not in our_tasks:
            continue
        ours_map = our_tasks[name]
        union = (ref_map.visible | ours_map.visible).sum()
        jaccard.append(float((ref_map.visible & ours_map.visible).sum() / union) if union else 1.0)
        both = (ref_map.distance >= 0) & (ours_map.distance >= 0)
        path_diff.append(float(np.abs(ref_map.distance[both] - ours_map.distance[both]).mean()))
    pairs = len(targets) * reference.num_states
    return {
        "scene": reference.name,
        "states": reference.num_states,
        "visible_classes": seen,
        "class_recall": kept / seen if seen else 1.0,
        "extra_classes_per_state": extra / reference.num_states,
        "box_iou_mean": float(np.mean(ious)) if ious else 1.0,
        "grids_identical": grids_equal / pairs if pairs else 1.0,
        "grid_l1_per_cell": grid_l1 / cells if cells else 0.0,
        "same_targets_available": same_tasks,
        "visible_set_jaccard": float(np.mean(jaccard)) if jaccard else 1.0,
        "shortest_path_diff_mean": float(np.mean(path_diff)) if path_diff else 0.0,
    }


def time_box_pass(scene: Scene, states: list[int] | None = None) -> float:
    """Seconds per state of observing `states` (all, if None) of a fresh copy of `scene`."""
    room, index, world = scene.layout.room_type, scene.layout.index, replace(scene.config, cache_dir=None)
    Scene(room, index, world).boxes(0)  # the cube pass's look-up tables, built once per process
    fresh = Scene(room, index, world)  # timed from here: its PyBullet build is part of a scene's cost
    picks = range(fresh.num_states) if states is None else states
    t0 = time.perf_counter()
    for s in picks:
        fresh.boxes(int(s))
    return (time.perf_counter() - t0) / len(picks)


def scene_memory(scene_id: tuple[str, int], world: WorldConfig, task: TaskConfig) -> int:
    """Bytes a scene holds once in a working set (observed from the cache, with its target maps)."""
    tracemalloc.start()
    scene = Scene(*scene_id, world)
    sampler = EpisodeSampler([scene], "known", task, require_tasks=False)
    current, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    del sampler
    return current


def run(quick: bool = False) -> dict:
    scenes_per_room = 1 if quick else 5
    resolution = {"width": 100, "height": 75} if quick else {}
    reference = WorldConfig(render=replace(REFERENCE, **resolution), cache_dir=str(default_cache_dir()))
    cheap = WorldConfig(render=RenderConfig(**resolution), cache_dir=str(default_cache_dir()))
    ids = [(room, i) for room in ROOM_TYPES for i in range(scenes_per_room)]
    task = TaskConfig()
    cosine = load_embedding(EmbeddingConfig()).cosine
    timing = []
    for room in ROOM_TYPES:
        scene = Scene(room, 0, cheap)
        picks = np.linspace(0, scene.num_states - 1, TIMED_REFERENCE_STATES).astype(int).tolist()
        ref_s = time_box_pass(Scene(room, 0, reference), picks)
        cube_s = time_box_pass(scene)
        timing.append(
            {
                "scene": scene.name,
                "states": scene.num_states,
                "reference_ms": 1e3 * ref_s,
                "cube_ms": 1e3 * cube_s,
                "reference_states_per_s": 1 / ref_s,
                "cube_states_per_s": 1 / cube_s,
                "speedup": ref_s / cube_s,
                "reference_scene_s": ref_s * scene.num_states,
                "cube_scene_s": cube_s * scene.num_states,
            }
        )
    print(f"rendering the reference of {len(ids)} scenes (cached for later runs)", flush=True)
    workers = os.cpu_count() or 1  # after the timing: the reference renders on every core
    precompute(ids, reference, workers=workers)
    precompute(ids, cheap, workers=workers)
    progress = Progress(len(ids), "comparing", unit="scenes")
    agreement = []
    for scene_id in ids:
        ref, ours = Scene(*scene_id, reference), Scene(*scene_id, cheap)
        ref.ensure_observed()
        ours.ensure_observed()
        agreement.append(compare_scene(ref, ours, cosine, task))
        progress.update(1)
    memory = [scene_memory(scene_id, cheap, task) for scene_id in ids]
    return {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "settings": {"reference": "direct 400x300", "cube": "cube pass, box_resolution 0.5"} if not quick else {},
        "timing": timing,
        "agreement": agreement,
        "summary": {
            "speedup_median": statistics.median(t["speedup"] for t in timing),
            "class_recall": _weighted(agreement, "class_recall", "visible_classes"),
            "box_iou_mean": _weighted(agreement, "box_iou_mean", "visible_classes"),
            "grids_identical": _weighted(agreement, "grids_identical", "states"),
            "visible_set_jaccard": float(np.mean([a["visible_set_jaccard"] for a in agreement])),
            "same_targets_available": sum(a["same_targets_available"] for a in agreement) / len(agreement),
            "scene_memory_mb_max": max(memory) / 2**20,
            "scene_memory_mb_median": statistics.median(memory) / 2**20,
        },
    }


def _weighted(rows: list[dict], key: str, weight: str) -> float:
    total = sum(r[weight] for r in rows)
    return sum(r[key] * r[weight] for r in rows) / total if total else 1.0


def table(result: dict) -> str:
    lines = [
        "box pass per state, one core",
        f"{'scene':<16} {'states':>6} {'direct ms':>10} {'cube ms':>8} {'speedup':>8} {'direct s/scene':>15}"
        f" {'cube s/scene':>13}",
    ]
    for t in result["timing"]:
        lines.append(
            f"{t['scene']:<16} {t['states']:>6} {t['reference_ms']:>10.1f} {t['cube_ms']:>8.2f} {t['speedup']:>7.1f}x"
            f" {t['reference_scene_s']:>15.1f} {t['cube_scene_s']:>13.1f}"
        )
    lines += [
        "",
        "agreement with the direct reference",
        f"{'scene':<16} {'class recall':>12} {'extra/state':>11} {'box IoU':>8} {'grids same':>10}"
        f" {'grid L1/cell':>12} {'visible Jaccard':>15} {'path diff':>9}",
    ]
    for a in result["agreement"]:
        lines.append(
            f"{a['scene']:<16} {a['class_recall']:>12.4f} {a['extra_classes_per_state']:>11.3f}"
            f" {a['box_iou_mean']:>8.3f} {a['grids_identical']:>10.3f} {a['grid_l1_per_cell']:>12.5f}"
            f" {a['visible_set_jaccard']:>15.3f} {a['shortest_path_diff_mean']:>9.3f}"
        )
    s = result["summary"]
    lines += [
        "",
        f"median speedup {s['speedup_median']:.1f}x; visible classes kept {100 * s['class_recall']:.2f}%;"
        f" box IoU {s['box_iou_mean']:.3f}; grids identical {100 * s['grids_identical']:.1f}%;"
        f" visible-state Jaccard {s['visible_set_jaccard']:.3f}; same targets available in"
        f" {100 * s['same_targets_available']:.0f}% of scenes",
        f"a scene in an actor's working set: {s['scene_memory_mb_median']:.1f} MB median,"
        f" {s['scene_memory_mb_max']:.1f} MB max",
    ]
    return "\n".join(lines)
