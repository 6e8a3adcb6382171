"""Training the CenterNet detector on frames of train scenes: augmentation, the loop, checkpoints.

The loop is CleanRL-plain: draw a batch of frames from the train scenes' `SceneFrames`, augment each
(the world draws colours and sizes anew per scene, so the detector sees brightness, saturation, a
little hue, scale and mirror changes), build CenterNet targets, take an AdamW step. A progress line
shows the loss, frames/s and ETA; a checkpoint (weights, optimiser, step, RNG) is written atomically
every `checkpoint_seconds` and at the end, and a run started again in the same folder resumes from it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from ctxnav.perception.centernet import CenterNet, DetectorConfig, detection_loss, make_targets, preprocess
from ctxnav.perception.dataset import SceneFrames
from ctxnav.progress import Progress
from ctxnav.storage import atomic_write
from ctxnav.world.boxes import PIXELS, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES

log = logging.getLogger(__name__)

CHECKPOINT_FILE = "detector.pt"
FORMAT = "ctxnav-detector"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class AugmentConfig:
    """Per-frame random changes; the defaults keep every class recognisable by its colour family."""

    brightness: float = 0.25  # HSV value times U(1 - b, 1 + b)
    saturation: float = 0.3  # HSV saturation times U(1 - s, 1 + s)
    hue: float = 4.0  # hue shifted by U(-h, h) OpenCV units (of 180): small, as palettes tell classes apart
    scale: tuple[float, float] = (0.8, 1.25)  # zoom about a random point, then cropped or padded back
    flip: float = 0.5  # probability of a left-right mirror
    min_visible: float = 0.5  # a box cropped to less than this share of its area is dropped


@dataclass(frozen=True)
class DetectorTrainConfig:
    """How the detector is trained (defaults: measured on these CPUs, docs/detector.md)."""

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    steps: int = 20_000  # AdamW steps
    batch_size: int = 16  # frames per step
    learning_rate: float = 2e-3  # peak, after a linear warm-up, then a cosine decay to 0
    warmup_steps: int = 300
    weight_decay: float = 1e-4
    min_pixels: int = 16  # ground-truth boxes with fewer visible pixels are not targets (a few pixels of
    # an object behind another cannot be recognised, and the paper's grid cell is 25x19 pixels)
    checkpoint_seconds: float = 60.0  # a killed run loses at most this much training
    # Per-class NMS of the decoded peaks at this IoU (0: none), chosen with the score thresholds after
    # training and stored beside them: +0.019 test F1 on the 20,000-step file (docs/detector.md)
    nms_iou: float = 0.3
    # Convolutions in bfloat16 (weights, optimiser and loss stay float32): 1.7-2x faster per frame where
    # the CPU has AMX or AVX-512 BF16 (measured: docs/detector.md); "auto" uses it only there.
    precision: str = "auto"  # "auto", "bfloat16" or "float32"
    seed: int = 0
    # A detector file whose tensors of the same name and shape start a new run (its trunk, when only the
    # output stride or the head differ: a stride-4 detector from the stride-8 one); None: from scratch.
    # Read only when the run starts; the file records which weights (SHA-256) and how many tensors.
    init_from: str | None = None

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"detector_train.{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_rate <= 0 or self.warmup_steps < 0 or self.weight_decay < 0:
            raise ValueError("detector_train.learning_rate must be > 0, warmup_steps and weight_decay >= 0")
        if self.precision not in ("auto", "bfloat16", "float32"):
            raise ValueError(f"detector_train.precision must be auto, bfloat16 or float32, got {self.precision!r}")
        if not 0 <= self.nms_iou < 1:
            raise ValueError(f"detector_train.nms_iou must be in [0, 1) (0: no NMS), got {self.nms_iou}")

    @property
    def bfloat16(self) -> bool:
        return self.precision == "bfloat16" or (self.precision == "auto" and cpu_has_bfloat16())


def cpu_has_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (Intel AMX or AVX-512 BF16): then it is the faster type."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def augment(
    frame: np.ndarray, boxes: np.ndarray, config: AugmentConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A randomly changed copy of one (H, W, 3) RGB frame and its boxes (`BOX_COLUMNS` rows)."""
    h, w = frame.shape[:2]
    out = frame
    if config.hue > 0:
        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
        shift = rng.uniform(-config.hue, config.hue)
        hsv[..., 0] = np.round(hsv[..., 0].astype(np.float32) + shift).astype(np.int16) % 180
        out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    rgb = out.astype(np.float32)
    grey = rgb @ np.array([0.299, 0.587, 0.114], np.float32)
    rgb = grey[..., None] + (rgb - grey[..., None]) * rng.uniform(1 - config.saturation, 1 + config.saturation)
    rgb *= rng.uniform(1 - config.brightness, 1 + config.brightness)
    out = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    s = rng.uniform(*config.scale)
    cx, cy = rng.uniform(0, w), rng.uniform(0, h)
    matrix = np.array([[s, 0, cx * (1 - s)], [0, s, cy * (1 - s)]], np.float32)
    out = cv2.warpAffine(out, matrix, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    b = boxes.copy()
    if len(b):
        xs = b[:, [X1, X2]] * s + cx * (1 - s)
        ys = b[:, [Y1, Y2]] * s + cy * (1 - s)
        area = (xs[:, 1] - xs[:, 0]) * (ys[:, 1] - ys[:, 0])
        xs, ys = np.clip(xs, 0, w), np.clip(ys, 0, h)
        visible = (xs[:, 1] - xs[:, 0]) * (ys[:, 1] - ys[:, 0])
        b[:, [X1, X2]], b[:, [Y1, Y2]] = np.round(xs), np.round(ys)
        b[:, PIXELS] = np.round(b[:, PIXELS] * s * s)
        b = b[(visible >= config.min_visible * area) & (b[:, X2] > b[:, X1]) & (b[:, Y2] > b[:, Y1])]
    if rng.random() < config.flip:
        out = out[:, ::-1]
        b[:, [X1, X2]] = w - b[:, [X2, X1]]
    return np.ascontiguousarray(out), b


def _learning_rate(config: DetectorTrainConfig, step: int) -> float:
    if step < config.warmup_steps:
        return config.learning_rate * (step + 1) / config.warmup_steps
    progress = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
    return config.learning_rate * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


class DetectorTrainer:
    """Trains one CenterNet in `run_dir`, resuming from its checkpoint there."""

    def __init__(self, config: DetectorTrainConfig, frames: list[SceneFrames], run_dir: str | Path) -> None:
        if not frames or not any(len(f) for f in frames):
            raise ValueError("detector training needs frames of at least one scene")
        self.config = config
        self.frames = frames
        self.path = Path(run_dir) / CHECKPOINT_FILE
        torch.manual_seed(config.seed)
        self.model = CenterNet(config.detector).to(memory_format=torch.channels_last)
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
        )
        self.rng = np.random.default_rng(config.seed)
        self.step = 0
        self.score_threshold: float | None = None  # chosen after training (best F1 on the train frames)
        self.class_thresholds: tuple[float, ...] | None = None  # one per class, chosen so too (used when set)
        self.nms_iou: float | None = None  # the decoding's NMS, set with the thresholds (None: a file from before it)
        self.losses: list[dict] = []  # (step, loss parts) at each progress line: the learning curve
        # [from_step, steps] of each schedule the run followed: resuming with another `steps` recomputes the
        # cosine over the new count from the step reached (a warm restart), which the file must say
        self.schedule: list[list[int]] = [[0, config.steps]]
        self.init: dict | None = None  # what `config.init_from` gave: {"sha256", "tensors", "of"}
        if self.path.exists():
            self._resume()
        elif config.init_from is not None:
            self.init = self._initialise(Path(config.init_from))

    def _initialise(self, path: Path) -> dict:
        """Copy the tensors of `path` that this model has with the same name and shape."""
        state, _ = read_checkpoint(path)
        own = self.model.state_dict()
        taken = {k: v for k, v in state["model"].items() if k in own and own[k].shape == v.shape}
        if not any(k.endswith("weight") for k in taken):
            raise ValueError(f"{path} shares no weights with this detector: nothing to start from")
        self.model.load_state_dict(taken, strict=False)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        log.info("started from %d of %d tensors of %s (%s)", len(taken), len(own), path, digest[:16])
        return {"sha256": digest, "tensors": len(taken), "of": len(own)}

    def batch(self) -> tuple[torch.Tensor, list[np.ndarray]]:
        """`batch_size` augmented frames drawn uniformly over all frames, and their target boxes."""
        sizes = np.array([len(f) for f in self.frames])
        picks = self.rng.choice(sizes.sum(), self.config.batch_size)
        ends = np.cumsum(sizes)
        images, boxes = [], []
        for k in picks:
            scene = int(np.searchsorted(ends, k, side="right"))
            i = int(k - (ends[scene] - sizes[scene]))
            b = self.frames[scene].frame_boxes(i)
            image, b = augment(self.frames[scene].image(i), b, self.config.augment, self.rng)
            images.append(image)
            boxes.append(b[b[:, PIXELS] >= self.config.min_pixels])
        return preprocess(np.stack(images), self.config.detector), boxes

    def train_step(self) -> dict[str, float]:
        cfg = self.config
        x, boxes = self.batch()
        targets = make_targets(boxes, cfg.detector, (cfg.detector.frame_width, cfg.detector.frame_height))
        self.model.train()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=cfg.bfloat16):
            outputs = self.model(x)
        losses = detection_loss(outputs, targets)  # in float32: it widens the outputs
        lr = _learning_rate(cfg, self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.zero_grad(set_to_none=True)
        losses.total.backward()
        self.optimizer.step()
        self.step += 1
        return {"loss": losses.total.item(), "heat": losses.heat, "size": losses.size, "offset": losses.offset}

    def train(self, max_seconds: float | None = None, progress_seconds: float = 10.0) -> CenterNet:
        """Train to `config.steps` (or for `max_seconds`), checkpointing as configured; the model."""
        cfg = self.config
        start = last_save = report_at = time.monotonic()
        progress = Progress(cfg.steps - self.step, "detector training", unit="steps", interval=progress_seconds)
        recent: list[dict[str, float]] = []
        while self.step < cfg.steps:
            recent.append(self.train_step())
            now = time.monotonic()
            if now - report_at >= progress_seconds or self.step == cfg.steps:
                mean = {k: float(np.mean([r[k] for r in recent])) for k in recent[0]}
                self.losses.append({"step": self.step, **mean})
                rate = len(recent) * cfg.batch_size / max(now - report_at, 1e-9)
                progress.label = (
                    f"detector training (loss {mean['loss']:.3f}, heat {mean['heat']:.3f}, {rate:.1f} frames/s)"
                )
                recent, report_at = [], now
            progress.update()
            if now - last_save >= cfg.checkpoint_seconds:
                self.save()
                last_save = now
            if max_seconds is not None and now - start >= max_seconds:
                break
        self.save()
        return self.model

    def save(self) -> Path:
        state = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "detector": asdict(self.config.detector),
            "classes": list(CLASS_NAMES),  # what each heat map means: a file for another class table is refused
            "train": {
                "steps": self.config.steps,
                "seed": self.config.seed,
                "schedule": self.schedule,
                "init": self.init,
            },
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "step": self.step,
            "score_threshold": self.score_threshold,
            "class_thresholds": None if self.class_thresholds is None else list(self.class_thresholds),
            "nms_iou": self.nms_iou,
            "rng": json.dumps(self.rng.bit_generator.state),  # plain text: no pickled objects in the file
            "torch_rng": torch.get_rng_state(),
            "losses": self.losses,
        }
        return atomic_write(self.path, lambda f: torch.save(state, f))

    def _resume(self) -> None:
        state, _ = read_checkpoint(self.path, self.config.detector)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.score_threshold = state.get("score_threshold")
        chosen = state.get("class_thresholds")
        self.class_thresholds = None if chosen is None else tuple(chosen)
        self.nms_iou = state.get("nms_iou")
        self.losses = list(state["losses"])
        saved = state["train"]
        self.init = saved.get("init")
        self.schedule = [list(map(int, seg)) for seg in saved.get("schedule", [[0, saved["steps"]]])]
        if self.schedule[-1][1] != self.config.steps:
            before = _learning_rate(replace(self.config, steps=self.schedule[-1][1]), self.step)
            after = _learning_rate(self.config, self.step)
            log.warning(
                "%s was training for %d steps, now for %d: the cosine schedule restarts at step %d "
                "(learning rate %.2g -> %.2g), which the file records",
                self.path, self.schedule[-1][1], self.config.steps, self.step, before, after,
            )  # fmt: skip
            self.schedule.append([self.step, self.config.steps])
        self.rng.bit_generator.state = json.loads(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        log.info("resumed detector training from %s at step %d", self.path, self.step)


def read_checkpoint(path: str | Path, expected: DetectorConfig | None = None) -> tuple[dict, DetectorConfig]:
    """A detector file's state and config; ValueError (naming what differs) for a file of another
    format, other classes or settings than `expected`, or a corrupt one."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file: say so, never guess
        raise ValueError(f"{path} cannot be read as a detector file: {type(e).__name__}: {e}") from e
    config = check_checkpoint(state, path, expected)
    classes = tuple(state.get("classes", ()))
    if classes != CLASS_NAMES:
        mismatch = [i for i, (a, b) in enumerate(zip(classes, CLASS_NAMES)) if a != b]
        i = mismatch[0] if mismatch else None
        where = f": class {i} is {classes[i]!r}, not {CLASS_NAMES[i]!r}" if i is not None else ""
        raise ValueError(f"{path} was trained on {len(classes)} classes, not this world's {len(CLASS_NAMES)}{where}")
    return state, config


def check_checkpoint(state: object, path: Path, expected: DetectorConfig | None = None) -> DetectorConfig:
    """The detector config a loaded file holds; ValueError naming what is wrong with it."""
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise ValueError(f"{path} is not a ctxnav detector file")
    if state.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path} has detector format {state.get('format_version')}, this ctxnav reads {FORMAT_VERSION}"
        )
    saved = dict(state["detector"])
    saved["widths"] = tuple(saved["widths"])
    config = DetectorConfig(**saved)
    if expected is not None and config != expected:
        differs = [k for k in asdict(config) if getattr(config, k) != getattr(expected, k)]
        raise ValueError(f"{path} holds a detector with other settings: {', '.join(differs)} differ")
    return config
