"""`ctxnav detector train|eval|show`: the learned detector's training, its metrics and its pictures.

train: render (or load from the cache) sampled frames of the train scenes, train the CenterNet in the
run folder (resumable: the same command continues a killed run), then choose the score thresholds
that maximise F1 on the train frames (one for all classes, and one per class) and store them in the
weights file, which is what `--detector learned:PATH` reads (the per-class ones). Run again on a
finished run it does nothing (on a file from before per-class thresholds, it chooses them).
eval: mAP@0.5 (per class and mean, pycocotools) and F1 at the detector's thresholds on a split's
frames (train, or the unseen test scenes), as a table and JSON, with F1 at its one threshold beside.
show: per room type, frames of a split with the ground truth beside the detections (the paper's Fig. 4).
fit-noise: a noise model of the detector from train frames (`--detector noisy:PATH` trains against it).
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from ctxnav.perception.dataset import DetectorDataConfig, SceneFrames, load_frames, split_scene_ids
from ctxnav.perception.learned import BATCH, LearnedDetector
from ctxnav.perception.metrics import (
    DetectionMetrics,
    F1Score,
    best_f1_class_thresholds,
    best_f1_threshold,
    by_size,
    detection_metrics,
    f1_score,
)
from ctxnav.perception.noise import NoiseModel, fit_noise_model
from ctxnav.perception.thresholds import describe
from ctxnav.perception.training import CHECKPOINT_FILE, DetectorTrainConfig, DetectorTrainer
from ctxnav.progress import Progress
from ctxnav.service import setup_compute
from ctxnav.storage import write_image, write_json
from ctxnav.world.boxes import CLASS_ID, PIXELS, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES
from ctxnav.world.scene import WorldConfig

CURVE_FLOOR = 0.01  # detections kept for the precision-recall curve (mAP); F1 uses the detector's threshold
EVAL_SEED = 1  # evaluation frames are sampled with another seed than the training frames


def frame_detections(detector: LearnedDetector, frames: list[SceneFrames], label: str) -> list[np.ndarray]:
    """Every frame's detections down to `CURVE_FLOOR`, in frame order, with a progress line."""
    total = sum(len(f) for f in frames)
    progress = Progress(total, label, unit="frames", interval=10.0)
    out: list[np.ndarray] = []
    for scene in frames:
        for a in range(0, len(scene), BATCH):
            images = np.stack([scene.image(i) for i in range(a, min(a + BATCH, len(scene)))])
            out.extend(detector.detections(images, CURVE_FLOOR))
            progress.update(len(images))
    return out


def frame_truth(frames: list[SceneFrames]) -> list[np.ndarray]:
    return [scene.frame_boxes(i) for scene in frames for i in range(len(scene))]


def train(
    config: DetectorTrainConfig,
    data: DetectorDataConfig,
    world: WorldConfig,
    run_dir: str | Path,
    workers: int,
    max_seconds: float | None,
    threads: int = 1,
) -> int:
    """Train (or resume) to the configured steps on `threads` torch threads; 0 when done, 130 when
    stopped by `max_seconds`."""
    if threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    setup_compute()
    torch.set_num_threads(threads)  # the detector's convolutions, unlike the policies, gain from a second core
    detector = replace(config.detector, frame_width=world.render.width, frame_height=world.render.height)
    config = replace(config, detector=detector)
    frames = load_frames(data.scene_ids(), world, data.frames_per_scene, data.seed, workers)
    print(f"detector data: {sum(len(f) for f in frames)} frames of {len(frames)} train scenes, "
          f"{sum(len(f.boxes) for f in frames)} boxes; {torch.get_num_threads()} torch threads",
          file=sys.stderr)  # fmt: skip
    trainer = DetectorTrainer(config, frames, run_dir)
    trainer.train(max_seconds)
    if trainer.step < config.steps:
        print(f"detector training stopped at step {trainer.step} of {config.steps}: run the same command to resume",
              file=sys.stderr)  # fmt: skip
        return 130
    weights = Path(run_dir) / CHECKPOINT_FILE
    # a file from before per-class thresholds, or before NMS, gets them chosen now
    if trainer.class_thresholds is not None and trainer.nms_iou is not None:
        print(f"{weights}: trained to step {trainer.step} and its thresholds chosen; nothing to do", file=sys.stderr)
        return 0
    chosen = LearnedDetector(weights)
    chosen.nms_iou = config.nms_iou  # the thresholds are chosen on the detections after NMS
    truth, found = frame_truth(frames), frame_detections(chosen, frames, "scoring train frames")
    trainer.score_threshold = best_f1_threshold(truth, found)
    trainer.class_thresholds = best_f1_class_thresholds(truth, found, len(CLASS_NAMES), trainer.score_threshold)
    trainer.nms_iou = config.nms_iou  # saved with the thresholds in one write: a kill before it chooses all again
    trainer.save()
    single = f1_score(truth, found, trainer.score_threshold)
    metrics = detection_metrics(truth, found, trainer.class_thresholds, class_names=CLASS_NAMES)
    write_json(Path(run_dir) / "train-metrics.json", {**metrics.to_dict(), "single_threshold": single.to_dict()})
    print(metrics_table(metrics, "train scenes (the frames trained on)"))
    print(f"  at the one threshold: {f1_line(single)}")
    print(f"weights, the F1-best threshold {trainer.score_threshold:.3f} and the per-class ones in {weights}")
    return 0


def evaluate(
    weights: str, split: str, rooms: tuple[str, ...], world: WorldConfig, count: int, min_area: int
) -> tuple[DetectionMetrics, F1Score, dict]:
    """Metrics of the detector on `count` sampled frames per scene of `split`: overall at its thresholds,
    overall at its one threshold, and both with the per-room-type figures as a JSON-ready dict."""
    setup_compute()
    detector = LearnedDetector(weights)
    frames = load_frames(_scene_ids(split, rooms), world, count, EVAL_SEED)
    truth, found = frame_truth(frames), frame_detections(detector, frames, f"detecting on {split}")
    overall = detection_metrics(truth, found, detector.threshold, min_area, CLASS_NAMES)
    single = f1_score(truth, found, detector.single_threshold, min_area)
    result = {
        "weights": str(weights),
        "split": split,
        "frames": len(truth),
        "score_threshold": detector.threshold,
        "overall": overall.to_dict(),
        "single_threshold": single.to_dict(),  # F1 at the file's one threshold, for comparison
        "by_size": by_size(truth, found, detector.threshold, len(CLASS_NAMES)),  # every box counted
        "rooms": {},
    }
    scene_of_frame = _frame_scenes(frames)
    for room in rooms:
        keep = [k for k, f in enumerate(scene_of_frame) if f.startswith(room)]
        room_truth, room_found = [truth[k] for k in keep], [found[k] for k in keep]
        result["rooms"][room] = detection_metrics(room_truth, room_found, detector.threshold, min_area).to_dict()
    return overall, single, result


def fit_noise(weights: str, rooms: tuple[str, ...], world: WorldConfig, count: int, out: str | Path) -> NoiseModel:
    """A noise model of the detector, fitted on sampled frames of its train scenes, written to `out`."""
    setup_compute()
    detector = LearnedDetector(weights)
    frames = load_frames(_scene_ids("train", rooms), world, count, EVAL_SEED)
    found = frame_detections(detector, frames, "detecting on train frames")
    model = fit_noise_model(frame_truth(frames), found, detector.threshold, (world.render.width, world.render.height))
    model.save(out)
    return model


def _scene_ids(split: str, rooms: tuple[str, ...]) -> list[tuple[str, int]]:
    """A split's scenes; "train" is the detector's own train scenes (the agents' and ten more)."""
    return DetectorDataConfig(rooms=rooms).scene_ids() if split == "train" else split_scene_ids(split, rooms)


def _frame_scenes(frames: list[SceneFrames]) -> list[str]:
    return [scene.scene for scene in frames for _ in range(len(scene))]


def metrics_table(metrics: DetectionMetrics, title: str) -> str:
    m = metrics
    return (
        f"{title}: {m.images} frames, {m.ground_truth} boxes ({m.ignored} ignored), {m.detections} detections\n"
        f"  mAP@0.5 {100 * m.map50:.2f}   {f1_line(m)}"
    )


def size_table(rows: list[dict]) -> str:
    """`by_size`'s rows as text: recall of the boxes and precision of the detections, per box size."""
    lines = ["  by box size (every box counted): size, boxes, recall | detections, precision"]
    for r in rows:
        found = f"{r['ground_truth']:7d} {r['recall']:6.3f}"
        lines.append(f"    {r['size']:>11} {found} | {r['detections']:7d} {r['precision']:6.3f}")
    return "\n".join(lines)


def f1_line(m: DetectionMetrics | F1Score) -> str:
    at = describe(m.score_threshold)
    return f"F1 {m.f1:.3f} (precision {m.precision:.3f}, recall {m.recall:.3f}) at score >= {at}"


def _draw(image: np.ndarray, boxes: np.ndarray, colour: tuple[int, int, int], scores: np.ndarray | None) -> np.ndarray:
    out = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    for k, b in enumerate(boxes):
        x1, y1, x2, y2 = (int(round(float(v))) for v in (b[X1], b[Y1], b[X2], b[Y2]))
        cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), colour, 1)
        text = CLASS_NAMES[int(b[CLASS_ID])] + (f" {scores[k]:.2f}" if scores is not None else "")
        cv2.putText(out, text, (x1 + 1, max(9, y1 + 9)), cv2.FONT_HERSHEY_PLAIN, 0.7, colour, 1, cv2.LINE_AA)
    return out


def show(
    weights: str, split: str, rooms: tuple[str, ...], world: WorldConfig, out_dir: str, per_room: int
) -> list[Path]:
    """One PNG per room type: `per_room` frames of the split's first scene, ground truth (left, green)
    beside the detections (right, red, with scores)."""
    setup_compute()
    detector = LearnedDetector(weights)
    min_pixels = DetectorTrainConfig().min_pixels  # the ground truth it was trained to find
    written = []
    for room in rooms:
        first = _scene_ids(split, (room,))[0]
        frames = load_frames([first], world, per_room, EVAL_SEED)[0]
        rows = []
        for i in range(len(frames)):
            image, truth = frames.image(i), frames.frame_boxes(i)
            truth = truth[truth[:, PIXELS] >= min_pixels]
            found = detector.detections(image[None])[0]
            boxes = np.zeros((len(found), 7))
            boxes[:, [CLASS_ID, X1, Y1, X2, Y2]] = found[:, :5]
            rows.append(
                np.hstack([_draw(image, truth, (60, 200, 60), None), _draw(image, boxes, (40, 40, 230), found[:, 5])])
            )
        path = write_image(Path(out_dir) / f"detector-{room}.png", np.vstack(rows))
        written.append(path)
    return written
