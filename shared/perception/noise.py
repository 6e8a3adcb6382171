"""A noise model of the learned detector: ground-truth boxes made to fail as the detector fails.

Training with the real detector needs its detections of every train state (a render and a network
pass each); the noise model needs only the ground-truth boxes the world already has, so a policy can
train at ground-truth speed against the detector's kinds of error and be tested against the real
one (issue 11, item 6). It is fitted on train frames by matching the detector's boxes (at its score
threshold) to the ground truth, exactly as F1 counts them (`metrics.match_detections`):

- misses: per class and box-size bin, the share of ground-truth boxes no detection matched
  (smoothed towards the bin's share over all classes, so a rare class gets the common rate);
- jitter: how far a matched detection's centre lies from its box's, as a share of the box's width and
  height (one normal per axis; the grid reads only centres);
- false positives: per class, unmatched detections per frame, placed uniformly at the class's median
  false-detection size (a wrong-class detection is a miss plus a false positive, as F1 counts it).

`NoisyDetector` draws these per (scene, state) from a seed, so a state's noisy boxes never change,
as a frozen detector's do not. The model is stored as JSON with an explicit schema.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctxnav.perception.metrics import (
    D_CLASS_ID,
    D_X1,
    D_X2,
    D_Y1,
    D_Y2,
    SIZE_EDGES,
    above_threshold,
    match_detections,
    size_bin,
)
from ctxnav.perception.thresholds import Threshold
from ctxnav.storage import write_json
from ctxnav.world.boxes import BOX_COLUMNS, CLASS_ID, INSTANCE, PIXELS, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES
from ctxnav.world.scene import Scene

PRIOR_WEIGHT = 5.0  # boxes' worth of the bin-wide miss rate mixed into each class's own
FORMAT = "ctxnav-detector-noise"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class NoiseModel:
    """How a detector errs, per class (rows: `CLASS_NAMES`) and box-size bin (`SIZE_EDGES`)."""

    miss: np.ndarray  # (C, bins) probability that a ground-truth box is not detected
    jitter: np.ndarray  # (2,) standard deviation of the centre error, as a share of the box's width, height
    false_positives: np.ndarray  # (C,) mean false detections of the class per frame
    false_size: np.ndarray  # (C, 2) width and height in pixels of a false detection of the class
    frame_size: tuple[int, int]  # (width, height) of the frames it was fitted on

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "classes": list(CLASS_NAMES),
            "size_edges": list(SIZE_EDGES),
            "frame_size": list(self.frame_size),
            "miss": self.miss.round(6).tolist(),
            "jitter": self.jitter.round(6).tolist(),
            "false_positives": self.false_positives.round(6).tolist(),
            "false_size": self.false_size.round(3).tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "the noise model") -> NoiseModel:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{source} is not a ctxnav detector noise model")
        if data.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{source} has format {data.get('format_version')}, this ctxnav reads {FORMAT_VERSION}")
        if tuple(data.get("classes", ())) != CLASS_NAMES or tuple(data.get("size_edges", ())) != SIZE_EDGES:
            raise ValueError(f"{source} was fitted for other classes or size bins than this world's")
        c, bins = len(CLASS_NAMES), len(SIZE_EDGES) + 1
        shapes = {"miss": (c, bins), "jitter": (2,), "false_positives": (c,), "false_size": (c, 2)}
        arrays = {}
        for name, shape in shapes.items():
            value = np.asarray(data.get(name), dtype=np.float64)
            if value.shape != shape or not np.isfinite(value).all():
                raise ValueError(f"{source}: {name} must be a finite {shape} array, got shape {value.shape}")
            arrays[name] = value
        if (arrays["miss"] < 0).any() or (arrays["miss"] > 1).any():
            raise ValueError(f"{source}: miss holds probabilities outside [0, 1]")
        return cls(frame_size=tuple(int(v) for v in data["frame_size"]), **arrays)

    def save(self, path: str | Path) -> Path:
        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> NoiseModel:
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{path} cannot be read as a noise model: {e}") from e
        return cls.from_dict(data, str(path))


def fit_noise_model(
    truth: list[np.ndarray], detections: list[np.ndarray], threshold: Threshold, frame_size: tuple[int, int]
) -> NoiseModel:
    """The detector's errors on these frames: `truth` boxes and its `detections` (scores >= `threshold`,
    one or one per class, count), per frame."""
    c, bins = len(CLASS_NAMES), len(SIZE_EDGES) + 1
    kept = [above_threshold(d, threshold, c) for d in detections]
    matched = match_detections(truth, kept)
    boxes, found = np.zeros((c, bins)), np.zeros((c, bins))
    offsets, false = [], []
    for gt, det, took in zip(truth, kept, matched):
        bin_of = size_bin(gt)
        hit = np.zeros(len(gt), dtype=bool)
        hit[took[took >= 0]] = True
        np.add.at(boxes, (gt[:, CLASS_ID], bin_of), 1)
        np.add.at(found, (gt[:, CLASS_ID], bin_of), hit)
        for d, g in zip(det[took >= 0], gt[took[took >= 0]]):
            w, h = g[X2] - g[X1], g[Y2] - g[Y1]
            dx = (d[D_X1] + d[D_X2] - g[X1] - g[X2]) / 2 / w
            dy = (d[D_Y1] + d[D_Y2] - g[Y1] - g[Y2]) / 2 / h
            offsets.append((dx, dy))
        false.extend(det[took < 0])
    bin_rate = 1 - found.sum(0) / np.maximum(boxes.sum(0), 1)
    miss = (boxes - found + PRIOR_WEIGHT * bin_rate) / (boxes + PRIOR_WEIGHT)
    jitter = np.std(np.array(offsets), axis=0) if offsets else np.zeros(2)
    false = np.array(false).reshape(-1, 6)
    false_positives = np.bincount(false[:, D_CLASS_ID].astype(int), minlength=c) / max(len(truth), 1)
    false_size = np.zeros((c, 2))
    for k in range(c):
        mine = false[false[:, D_CLASS_ID] == k]
        if len(mine):
            false_size[k] = np.median(mine[:, D_X2] - mine[:, D_X1]), np.median(mine[:, D_Y2] - mine[:, D_Y1])
    return NoiseModel(miss, jitter, false_positives, false_size, tuple(frame_size))


class NoisyDetector:
    """Ground-truth boxes with a `NoiseModel`'s misses, jitter and false positives, fixed per state."""

    def __init__(self, model: NoiseModel, seed: int = 0) -> None:
        self.model = model
        self.seed = seed

    def _rng(self, scene: Scene, state: int) -> np.random.Generator:
        digest = hashlib.sha256(f"{self.seed}/{scene.name}/{state}".encode()).digest()
        return np.random.default_rng(int.from_bytes(digest[:8], "little"))

    def detect(self, scene: Scene, state: int) -> np.ndarray:
        rc = scene.config.render
        if (rc.width, rc.height) != self.model.frame_size:
            raise ValueError(
                f"the noise model was fitted on {'x'.join(map(str, self.model.frame_size))} frames,"
                f" not {rc.width}x{rc.height}"
            )
        rng = self._rng(scene, state)
        gt = scene.boxes(state)
        kept = gt[rng.random(len(gt)) >= self.model.miss[gt[:, CLASS_ID], size_bin(gt)]].copy()
        w, h = kept[:, X2] - kept[:, X1], kept[:, Y2] - kept[:, Y1]
        shift = rng.normal(0.0, 1.0, (len(kept), 2)) * self.model.jitter * np.stack([w, h], axis=1)
        shift = np.round(shift).astype(np.int32)
        kept[:, [X1, X2]] = np.clip(kept[:, [X1, X2]] + shift[:, :1], 0, rc.width)
        kept[:, [Y1, Y2]] = np.clip(kept[:, [Y1, Y2]] + shift[:, 1:], 0, rc.height)
        kept = kept[(kept[:, X2] > kept[:, X1]) & (kept[:, Y2] > kept[:, Y1])]
        counts = rng.poisson(self.model.false_positives)
        classes = np.repeat(np.arange(len(counts)), counts)
        false = np.zeros((len(classes), len(BOX_COLUMNS)), np.int32)
        if len(classes):
            size = np.maximum(self.model.false_size[classes], 1.0)
            cx, cy = rng.uniform(0, rc.width, len(classes)), rng.uniform(0, rc.height, len(classes))
            false[:, CLASS_ID] = classes
            false[:, X1] = np.clip(cx - size[:, 0] / 2, 0, rc.width - 1)
            false[:, Y1] = np.clip(cy - size[:, 1] / 2, 0, rc.height - 1)
            false[:, X2] = np.clip(np.maximum(cx + size[:, 0] / 2, false[:, X1] + 1), 1, rc.width)
            false[:, Y2] = np.clip(np.maximum(cy + size[:, 1] / 2, false[:, Y1] + 1), 1, rc.height)
        out = np.concatenate([kept, false])
        out[:, INSTANCE] = -1  # a detector knows no instances, as the learned one's rows say
        out[:, PIXELS] = (out[:, X2] - out[:, X1]) * (out[:, Y2] - out[:, Y1])
        return out

    def add_scene(self, scene: Scene) -> None:
        """Nothing to prepare: noise is drawn per state from the scene's ground truth."""

    def drop_scene(self, scene: Scene) -> None:
        """Nothing held per scene."""
