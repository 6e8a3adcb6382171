"""Detector data: rendered RGB frames of scenes with their exact ground-truth boxes (issue 11).

The learned detector must never see a scene that agents are evaluated on. `DetectorDataConfig`
names train-pool indices only: a validation or test index is refused (`Splits.check_train`), the
rule the agents' own training follows. Evaluation sets of the test scenes are made by the same
`scene_frames`, asked for by split (`split_scene_ids`), never mixed into training.

Each frame is rendered directly at the world's resolution (the paper's 400x300) and its boxes
come from that frame's own instance map, so they are exact whatever box pass the agents use.
States are sampled per scene with a fixed seed, and a scene's frames are stored PNG-encoded in
one cache file (flat-shaded renders compress about 10x), keyed by the scene and render settings.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ctxnav.progress import Progress
from ctxnav.storage import CacheError, key_hash, read_npz, write_npz
from ctxnav.world.boxes import boxes_from_segmentation
from ctxnav.world.classes import ROOM_TYPES, check_room_type
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import Scene, WorldConfig

DATA_FORMAT = 1  # bump when what a frames file holds, or how it is made, changes


@dataclass(frozen=True)
class DetectorDataConfig:
    """Which train scenes' frames the detector learns from."""

    rooms: tuple[str, ...] = ROOM_TYPES  # one detector for every room type, as the paper's one YOLOv3
    scenes: tuple[int, int] = (0, 20)  # [start, stop) train-pool indices per room type: the paper's first
    # twenty train scenes (the agents train on the first ten); validation and test indices are refused
    frames_per_scene: int = 256  # states sampled per scene (scenes have about 600 to 3,300)
    seed: int = 0  # which states are sampled

    def __post_init__(self) -> None:
        for room in self.rooms:
            check_room_type(room)
        lo, hi = self.scenes
        if not 0 <= lo < hi:
            raise ValueError(f"detector_data.scenes must be a range [start, stop) with 0 <= start < stop, got {lo, hi}")
        Splits().check_train(tuple(range(lo, hi)), "detector_data.scenes")
        if self.frames_per_scene < 1:
            raise ValueError(f"detector_data.frames_per_scene must be >= 1, got {self.frames_per_scene}")

    def scene_ids(self) -> list[tuple[str, int]]:
        return [(room, i) for room in self.rooms for i in range(*self.scenes)]


def split_scene_ids(
    split: str, rooms: tuple[str, ...] = ROOM_TYPES, splits: Splits = Splits()
) -> list[tuple[str, int]]:
    """(room, index) of a split's scenes: "test" gives the unseen scenes the detector is scored on."""
    return [(check_room_type(room), i) for room in rooms for i in splits.indices(split)]


@dataclass
class SceneFrames:
    """Sampled frames of one scene, PNG-encoded, with each frame's ground-truth boxes."""

    scene: str
    states: np.ndarray  # (N,) int64: which state each frame shows
    png: np.ndarray  # (bytes,) uint8: the frames' PNG files one after another
    png_offsets: np.ndarray  # (N + 1,) int64: frame i is png[png_offsets[i]:png_offsets[i + 1]]
    boxes: np.ndarray  # (M, 7) int32: every frame's boxes (`ctxnav.world.boxes.BOX_COLUMNS`), in frame order
    box_offsets: np.ndarray  # (N + 1,) int64: frame i's boxes are boxes[box_offsets[i]:box_offsets[i + 1]]

    def __len__(self) -> int:
        return len(self.states)

    def image(self, i: int) -> np.ndarray:
        """Frame i as (H, W, 3) uint8 RGB."""
        encoded = self.png[self.png_offsets[i] : self.png_offsets[i + 1]]
        return cv2.cvtColor(cv2.imdecode(encoded, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)

    def frame_boxes(self, i: int) -> np.ndarray:
        return self.boxes[self.box_offsets[i] : self.box_offsets[i + 1]]


ARRAYS = ("states", "png", "png_offsets", "boxes", "box_offsets")


def _meta(scene: Scene, count: int, seed: int) -> dict:
    return {"scene": scene.cache_meta(), "frames": count, "seed": seed, "format": DATA_FORMAT}


def _sample_states(scene: Scene, count: int, seed: int) -> np.ndarray:
    room_code = ROOM_TYPES.index(scene.layout.room_type)
    rng = np.random.default_rng([seed, room_code, scene.layout.index])
    return np.sort(rng.choice(scene.num_states, min(count, scene.num_states), replace=False))


def render_frames(scene: Scene, count: int, seed: int) -> SceneFrames:
    """Render `count` sampled states of `scene` (fewer if it has fewer) with their exact boxes."""
    states = _sample_states(scene, count, seed)
    encoded, boxes = [], []
    for s in states:
        view = scene.view(int(s))
        ok, png = cv2.imencode(".png", cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError(f"could not PNG-encode state {s} of {scene.name}")
        encoded.append(png.ravel())
        boxes.append(boxes_from_segmentation(view.instance, scene.class_of_instance))
    return SceneFrames(
        scene.name,
        states.astype(np.int64),
        np.concatenate(encoded),
        np.cumsum([0, *map(len, encoded)]).astype(np.int64),
        np.concatenate(boxes),
        np.cumsum([0, *map(len, boxes)]).astype(np.int64),
    )


def scene_frames(scene: Scene, count: int, seed: int = 0) -> SceneFrames:
    """`render_frames`, cached in the scene's cache folder when the world has one (corrupt or
    foreign files are rebuilt)."""
    cache_dir = scene.config.cache_dir
    if cache_dir is None:
        return render_frames(scene, count, seed)
    meta = _meta(scene, count, seed)
    path = Path(cache_dir) / f"{scene.name}-frames-{key_hash(meta)[:16]}.npz"
    if path.exists():
        try:
            return SceneFrames(scene.name, **read_npz(path, meta, ARRAYS))
        except CacheError:
            path.unlink(missing_ok=True)
    frames = render_frames(scene, count, seed)
    write_npz(path, meta, {name: getattr(frames, name) for name in ARRAYS})
    return frames


def _frames_job(job: tuple[str, int, WorldConfig, int, int]) -> SceneFrames:
    room, index, world, count, seed = job
    return scene_frames(Scene(room, index, world), count, seed)


def load_frames(
    scene_ids: list[tuple[str, int]], world: WorldConfig, count: int, seed: int = 0, workers: int = 1
) -> list[SceneFrames]:
    """Every scene's frames (in `scene_ids` order), rendered in parallel where not cached, with progress."""
    jobs = [(room, index, world, count, seed) for room, index in scene_ids]
    progress = Progress(len(jobs), "detector frames", unit="scenes")
    out = []
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            out.append(_frames_job(job))
            progress.update()
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for frames in pool.imap(_frames_job, jobs):
                out.append(frames)
                progress.update()
    return out
