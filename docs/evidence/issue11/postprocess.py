"""Levers on a trained detector that need no training: per-class NMS of the decoded peaks, and a larger
network input (the network is fully convolutional; it trained on zooms of 0.8-1.25).

For each input scale: the detections of the train scenes' evaluation frames (to choose the thresholds
on, as `detector train` does) and of the unseen test scenes' frames, once; for each NMS IoU (0: none,
the detector as it stands), thresholds chosen on the train frames and mAP / F1 on the test frames,
with recall and precision by box size; and the inference time a frame at that scale (one thread,
batch 8, median of repeats). Run on a quiet machine, e.g.

    .venv/bin/python docs/evidence/issue11/postprocess.py --weights runs/detector-20k/detector.pt \
        --json docs/evidence/issue11/scratch-20k/postprocess.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

from ctxnav.perception.centernet import nms
from ctxnav.perception.dataset import load_frames
from ctxnav.perception.learned import BATCH, LearnedDetector
from ctxnav.perception.metrics import (
    best_f1_class_thresholds,
    best_f1_threshold,
    by_size,
    detection_metrics,
    f1_score,
)
from ctxnav.service import setup_compute
from ctxnav.services.detector import EVAL_SEED, _scene_ids, frame_detections, frame_truth
from ctxnav.world.classes import CLASS_NAMES, ROOM_TYPES
from ctxnav.world.scene import WorldConfig


def frame_ms(detector: LearnedDetector, image: np.ndarray, repeats: int) -> float:
    """Median ms a frame of network and decoding at the detector's input size, batch `BATCH`, this
    process's threads."""
    batch = np.repeat(image[None], BATCH, axis=0)
    times = []
    for _ in range(repeats + 1):  # the first is a warm-up
        start = time.perf_counter()
        detector.detections(batch)
        times.append((time.perf_counter() - start) * 1000 / BATCH)
    return float(np.median(times[1:]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True)
    parser.add_argument("--frames-per-scene", type=int, default=64)
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.1])
    parser.add_argument("--nms", type=float, nargs="+", default=[0.0, 0.7, 0.5, 0.3])
    parser.add_argument("--rooms", nargs="+", default=None, help="room types (default: all four)")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    setup_compute()  # one torch thread, as the detector's 15 ms goal is for one core
    world = WorldConfig()
    detector = LearnedDetector(args.weights)
    detector.nms_iou = 0.0  # the file's own NMS off: each variant applies its own
    rooms = tuple(args.rooms) if args.rooms else ROOM_TYPES
    train = load_frames(_scene_ids("train", rooms), world, args.frames_per_scene, EVAL_SEED)
    test = load_frames(_scene_ids("test", rooms), world, args.frames_per_scene, EVAL_SEED)
    train_truth, test_truth = frame_truth(train), frame_truth(test)
    rows = []
    trained = detector.config
    for scale in args.scales:
        # only preprocessing and decoding read the input size: the convolutions take any
        detector.config = config = replace(trained, input_scale=trained.input_scale * scale)
        ms = frame_ms(detector, test[0].image(0), args.repeats)
        print(f"scale {scale}: input {config.input_size}, {ms:.1f} ms a frame", file=sys.stderr)
        train_found = frame_detections(detector, train, "train frames")
        test_found = frame_detections(detector, test, "test frames")
        for iou in args.nms:
            train_kept = [nms(d, iou) for d in train_found]
            test_kept = [nms(d, iou) for d in test_found]
            single = best_f1_threshold(train_truth, train_kept)
            per_class = best_f1_class_thresholds(train_truth, train_kept, len(CLASS_NAMES), single)
            m = detection_metrics(test_truth, test_kept, per_class)
            one = f1_score(test_truth, test_kept, single)
            row = {
                "scale": scale,
                "input_size": list(config.input_size),
                "ms_a_frame": ms,
                "nms_iou": iou,
                "test_map50": m.map50,
                "test_f1": m.f1,
                "test_precision": m.precision,
                "test_recall": m.recall,
                "test_f1_one_threshold": one.f1,
                "train_f1": f1_score(train_truth, train_kept, per_class).f1,
                "by_size": by_size(test_truth, test_kept, per_class, len(CLASS_NAMES)),
            }
            rows.append(row)
            print(f"  nms {iou}: test mAP {100 * m.map50:.1f}  F1 {m.f1:.3f} (P {m.precision:.3f} R {m.recall:.3f});"
                  f" one threshold {one.f1:.3f}; train F1 {row['train_f1']:.3f}")  # fmt: skip
    result = {"weights": args.weights, "frames_per_scene": args.frames_per_scene, "rows": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
