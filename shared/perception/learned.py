"""The learned detector in the loop: a trained CenterNet behind the `Detector` protocol.

A frozen detector's output for a state never changes, so (like the CNN features) each scene's
detections are computed once for every state and cached on disk, keyed by the scene's render
settings, the weights file's digest and the score threshold (the file's per-class thresholds where
it has them, else its one threshold); a different weights file can never reuse them. The rows have
`BOX_COLUMNS`' layout, so the context grid is built from them exactly as
from ground truth: `instance` is -1 (a detector knows no instances) and `pixels` is the box's area.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import torch

from ctxnav.perception.centernet import CenterNet, DetectorConfig, decode, preprocess
from ctxnav.perception.thresholds import Threshold, class_thresholds
from ctxnav.perception.training import read_checkpoint
from ctxnav.progress import Progress
from ctxnav.storage import CacheError, key_hash, read_npz, write_npz
from ctxnav.world.boxes import BOX_COLUMNS, CLASS_ID, INSTANCE, PIXELS, X1, X2, Y1, Y2
from ctxnav.world.precompute import StateCount, run_per_scene
from ctxnav.world.scene import Scene, WorldConfig

log = logging.getLogger(__name__)

DEFAULT_THRESHOLD = 0.3  # score threshold when the weights file does not carry one chosen by F1
BATCH = 8  # frames per forward pass when a scene's detections are computed: past 8 a stride-4 detector's
# activations outgrow the caches (12 ms a frame at 1-8, 17-18 at 16-32; the default is flat; docs/benchmarks.md)


def detections_to_boxes(detections: np.ndarray) -> np.ndarray:
    """(N, 6) detections (class, x1, y1, x2, y2, score) -> (N, 7) int32 box rows, best score first."""
    out = np.zeros((len(detections), len(BOX_COLUMNS)), np.int32)
    order = np.argsort(-detections[:, 5], kind="stable")
    d = detections[order]
    out[:, INSTANCE] = -1
    out[:, CLASS_ID] = d[:, 0]
    out[:, X1], out[:, Y1] = np.floor(d[:, 1]), np.floor(d[:, 2])
    out[:, X2], out[:, Y2] = np.maximum(np.ceil(d[:, 3]), out[:, X1] + 1), np.maximum(np.ceil(d[:, 4]), out[:, Y1] + 1)
    out[:, PIXELS] = (out[:, X2] - out[:, X1]) * (out[:, Y2] - out[:, Y1])
    return out


def load_detector(path: str | Path) -> tuple[CenterNet, dict]:
    """The trained network of a detector file (inference-ready) and the file's state; ValueError
    (naming what differs) for a file of another format, other classes, or corrupt."""
    state, config = read_checkpoint(path)
    model = CenterNet(config)
    try:
        model.load_state_dict(state["model"], strict=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: the weights do not fit the detector it describes: {e}") from e
    return model.fold_batchnorm().to(memory_format=torch.channels_last), state


class LearnedDetector:
    """Detections of a trained CenterNet, computed once per scene state and cached."""

    def __init__(
        self,
        path: str | Path,
        threshold: Threshold | None = None,
        cache_dir: str | Path | None = None,
        show_progress: bool = True,
    ) -> None:
        self.path = Path(path)
        self.model, state = load_detector(self.path)
        self.config: DetectorConfig = self.model.config
        chosen = state.get("score_threshold")  # None until training has finished and chosen it
        # the one threshold of best F1 on the train frames (also kept beside per-class ones: eval reports both)
        self.single_threshold = float(chosen if chosen is not None else DEFAULT_THRESHOLD)
        if threshold is None:  # the file's own: per class where training chose them (files since 2026-12-25)
            threshold = state.get("class_thresholds") or self.single_threshold
        self.threshold: float | tuple[float, ...] = (
            float(threshold)
            if np.isscalar(threshold)
            else tuple(map(float, class_thresholds(threshold, self.config.num_classes)))
        )
        self.nms_iou = float(state.get("nms_iou") or 0.0)  # files from before 2026-12-25's NMS decode without it
        self.digest = hashlib.sha256(self.path.read_bytes()).hexdigest()[:16]
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.show_progress = show_progress  # a line per scene labelled (off in `precompute_detections`' workers)
        self._scenes: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # scene name -> (boxes, offsets)

    def key(self) -> dict:
        """What decides a scene's detections besides the scene: the weights, the threshold and the NMS."""
        threshold = self.threshold if isinstance(self.threshold, float) else list(self.threshold)  # as JSON reads it
        key = {"detector": self.digest, "threshold": threshold}
        return {**key, "nms_iou": self.nms_iou} if self.nms_iou else key  # without NMS, the keys cached before it

    def detect(self, scene: Scene, state: int) -> np.ndarray:
        boxes, offsets = self._scene_detections(scene)
        return boxes[offsets[state] : offsets[state + 1]]

    def detections(self, rgb: np.ndarray, threshold: Threshold | None = None) -> list[np.ndarray]:
        """(N, H, W, 3) uint8 frames -> each frame's (K, 6) detections (`DETECTION_COLUMNS`) scoring at
        least `threshold` (default: the detector's own), best first."""
        h, w = rgb.shape[1:3]
        if (w, h) != (self.config.frame_width, self.config.frame_height):
            raise ValueError(
                f"{self.path} labels {self.config.frame_width}x{self.config.frame_height} frames, not {w}x{h}:"
                " render at its size or train a detector for this one"
            )
        with torch.inference_mode():
            outputs = self.model(preprocess(rgb, self.config))
        return decode(outputs, self.config, self.threshold if threshold is None else threshold, self.nms_iou)

    def frames(self, rgb: np.ndarray) -> list[np.ndarray]:
        """(N, H, W, 3) uint8 frames -> each frame's box rows, as `detect` gives them."""
        return [detections_to_boxes(d) for d in self.detections(rgb)]

    def _meta(self, scene: Scene) -> dict:
        return {"scene": scene.cache_meta(), **self.key()}

    def cache_path(self, scene: Scene) -> Path | None:
        """Where the scene's detections are cached (None: no cache folder)."""
        if self.cache_dir is None:
            return None
        return self.cache_dir / f"{scene.name}-detections-{key_hash(self._meta(scene))[:16]}.npz"

    def _scene_detections(
        self, scene: Scene, progress: Progress | StateCount | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if scene.name in self._scenes:
            return self._scenes[scene.name]
        meta = self._meta(scene)
        path = self.cache_path(scene)
        if path is not None and path.exists():
            try:
                found = read_npz(path, meta, ("boxes", "offsets"))
                self._scenes[scene.name] = found["boxes"], found["offsets"]
                return self._scenes[scene.name]
            except CacheError as e:
                log.warning("ignoring detection cache: %s; it will be rebuilt", e)
                path.unlink(missing_ok=True)
        per_state: list[np.ndarray] = []
        if progress is None and self.show_progress:
            progress = Progress(scene.num_states, f"detections {scene.name}", unit="states")
        for a in range(0, scene.num_states, BATCH):
            states = range(a, min(a + BATCH, scene.num_states))
            per_state.extend(self.frames(np.stack([scene.rgb(s) for s in states])))
            if progress is not None:
                progress.update(len(states))
        boxes = np.concatenate(per_state) if per_state else np.zeros((0, len(BOX_COLUMNS)), np.int32)
        offsets = np.cumsum([0, *map(len, per_state)]).astype(np.int64)
        if path is not None:
            write_npz(path, meta, {"boxes": boxes, "offsets": offsets})
        self._scenes[scene.name] = boxes, offsets
        return boxes, offsets

    def add_scene(self, scene: Scene, progress: Progress | StateCount | None = None) -> None:
        """Label every state of `scene` now (or load them): a pool adding a scene, not an episode, waits.
        `progress` is told of each batch labelled (default: a line of its own, if `show_progress`)."""
        self._scene_detections(scene, progress)

    def drop_scene(self, scene: Scene) -> None:
        """Forget a scene's detections (a rotating pool evicted it); the disk cache keeps them."""
        self._scenes.pop(scene.name, None)


_worker_detector: LearnedDetector | None = None


def _detections_job(job: tuple[str, int, WorldConfig, str, Threshold], progress: StateCount) -> None:
    """One scene's detections into the cache (a worker: one torch thread, its detector kept), its states
    reported to `progress` as they are done."""
    global _worker_detector
    room, index, world, path, threshold = job
    torch.set_num_threads(1)  # one process per core: a second thread each only contends
    if _worker_detector is None or (str(_worker_detector.path), _worker_detector.threshold) != (path, threshold):
        _worker_detector = LearnedDetector(path, threshold, world.cache_dir, show_progress=False)
    _worker_detector.add_scene(Scene(room, index, world), progress)


def precompute_detections(
    scene_ids: list[tuple[str, int]], world: WorldConfig, path: str | Path, workers: int = 1, show_progress: bool = True
) -> int:
    """Cache the learned detector's detections of every scene in `scene_ids` that lacks them, a scene per
    worker process (`run_per_scene`). Returns how many scenes were computed."""
    if world.cache_dir is None:
        raise ValueError("precompute_detections needs world.cache_dir")
    detector = LearnedDetector(path, cache_dir=world.cache_dir)
    jobs = []
    for room, index in dict.fromkeys(scene_ids):
        scene = Scene(room, index, world)
        if not detector.cache_path(scene).exists():
            jobs.append((scene.num_states, (room, index, world, str(detector.path), detector.threshold)))
    return run_per_scene(_detections_job, jobs, "detections", workers, show_progress)
