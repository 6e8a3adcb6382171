"""`ctxnav bench detector`: the learned detector's speed (issue 11's goal: at most 15 ms a 400x300
frame on one core), what labelling a whole scene costs, and a training step in each precision.

The network's weights do not change its speed, so untrained variants are timed; but how many peaks
pass the thresholds, and so what decoding and NMS cost, does depend on them, so `--weights` times a
trained file too, exactly as labelling runs it (its own per-class thresholds and NMS), with and without
its NMS. The frames are real renders of kitchen 0 (the busiest room type). Everything runs on one torch
thread, as the services do, but for a training step timed on two as well (a detector run with the
machine to itself takes both).
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from ctxnav.models.efficientnet_lite import EfficientNetLite0
from ctxnav.models.features import torch_threads
from ctxnav.perception.centernet import CenterNet, DetectorConfig, decode, detection_loss, make_targets, preprocess
from ctxnav.perception.dataset import render_frames
from ctxnav.perception.learned import BATCH, LearnedDetector
from ctxnav.perception.training import AugmentConfig, augment, cpu_has_bfloat16
from ctxnav.world.boxes import PIXELS
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig

VARIANTS = {  # name: what differs from the default DetectorConfig
    "default": {},
    "input 0.8": {"input_scale": 0.8},
    "narrow": {"widths": (16, 24, 48, 96, 160), "head_width": 48},
    "wide": {"widths": (24, 48, 96, 160, 256), "head_width": 96},
    # wider only at strides 16 and 32, where a channel costs least: more capacity for the same time
    "deep-wide": {"widths": (16, 32, 64, 192, 320)},
    # CenterNet's own stride, for the small classes (4x the heat-map cells: 96x72 at 384x288)
    "stride 4": {"output_stride": 4},
    "stride 4, head 32": {"output_stride": 4, "head_width": 32},
    "stride 4, narrow, head 32": {"output_stride": 4, "widths": (16, 24, 48, 96, 160), "head_width": 32},
}
TRAINED = ("default", "stride 4, head 32")  # variants whose training step is timed too: the default and
# the stride-4 candidate for the small classes (docs/detector.md)


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: first calls allocate
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def _in_batches(label, frames: np.ndarray, size: int) -> None:
    """`label` every frame, `size` frames a call (the last call may have fewer)."""
    for a in range(0, len(frames), size):
        label(frames[a : a + size])


def bench_inference(frames: np.ndarray, config: DetectorConfig, repeats: int) -> dict:
    """ms a frame, preprocessing and decoding included, at batch 1 (an actor's one view), 8 and 32 (a
    scene labelled in batches: which size is cheaper a frame)."""
    net = CenterNet(config).fold_batchnorm().to(memory_format=torch.channels_last)

    def run(batch: np.ndarray) -> None:
        with torch.inference_mode():
            decode(net(preprocess(batch, config)), config, 0.3)

    return {
        "parameters": sum(p.numel() for p in net.parameters()),
        "input": list(config.input_size),
        "ms_batch1": _median_ms(lambda: run(frames[:1]), repeats * 4),
        "ms_batch8": _median_ms(lambda: _in_batches(run, frames, 8), repeats) / 32,  # labelling's (`learned.BATCH`)
        "ms_batch32": _median_ms(lambda: _in_batches(run, frames, 32), repeats) / 32,
    }


PRETRAINED_STAGES = {"stride 16": 5, "stride 32": 7}  # EfficientNet-Lite0 stages a trunk would end after


def bench_pretrained_trunk(frames: np.ndarray, config: DetectorConfig, repeats: int) -> dict:
    """The ImageNet EfficientNet-Lite0 the project ships, as the detector's trunk (issue 11 allows it): its
    convolutions alone on the detector's input, to stride 16 and to its end, ms a frame at batch 1 and 8. A
    detector on it costs at least this, so it is ruled in or out against the 15 ms goal before training."""
    net = EfficientNetLite0().fold_batchnorm().to(memory_format=torch.channels_last)  # weights: speed only

    def timings(count: int) -> dict:
        def run(batch: np.ndarray) -> None:
            with torch.inference_mode():
                net.stages(preprocess(batch, config), count)

        return {
            "ms_batch1": _median_ms(lambda: run(frames[:1]), repeats * 4),
            "ms_batch8": _median_ms(lambda: _in_batches(run, frames, 8), repeats) / len(frames),
        }

    return {"input": list(config.input_size), **{name: timings(n) for name, n in PRETRAINED_STAGES.items()}}


def bench_trained(frames: np.ndarray, weights: str) -> dict:
    """A trained file's ms a frame as `LearnedDetector` labels (its thresholds, its NMS), at batch 1 and
    8 (labelling's), then at batch 8 without NMS: what the NMS adds; and its detections a frame."""
    detector = LearnedDetector(weights, show_progress=False)
    row = {"weights": str(weights), "nms_iou": detector.nms_iou, "input": list(detector.config.input_size)}
    row["parameters"] = sum(p.numel() for p in detector.model.parameters())
    row["detections_a_frame"] = sum(len(d) for d in detector.detections(frames)) / len(frames)
    row["ms_batch1"] = _median_ms(lambda: detector.detections(frames[:1]), 20)
    row["ms_batch8"] = _median_ms(lambda: _in_batches(detector.detections, frames, 8), 5) / len(frames)
    detector.nms_iou = 0.0
    row["ms_batch8_without_nms"] = _median_ms(lambda: _in_batches(detector.detections, frames, 8), 5) / len(frames)
    return row


def bench_training(frames, config: DetectorConfig, repeats: int) -> dict:
    """ms a frame of one training step (batch 16, forward, loss, backward, AdamW), each precision on one
    thread and the faster on two, and of preparing a frame (PNG decode, augmentation, targets)."""
    net = CenterNet(config).to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(net.parameters(), 1e-3)
    rng = np.random.default_rng(0)
    picks = [i % len(frames) for i in range(16)]

    def prepare() -> tuple[torch.Tensor, object]:
        images, boxes = [], []
        for i in picks:
            image, b = augment(frames.image(i), frames.frame_boxes(i), AugmentConfig(), rng)
            images.append(image)
            boxes.append(b[b[:, PIXELS] >= 16])
        size = (config.frame_width, config.frame_height)
        return preprocess(np.stack(images), config), make_targets(boxes, config, size)

    x, targets = prepare()

    def step(bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            outputs = net(x)
        loss = detection_loss(outputs, targets).total
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    bf16 = cpu_has_bfloat16()
    row = {"prepare_ms": _median_ms(prepare, repeats) / len(picks)}
    row["float32_ms"] = _median_ms(lambda: step(False), repeats) / len(picks)
    row["bfloat16_ms"] = _median_ms(lambda: step(True), repeats) / len(picks) if bf16 else None
    row["two_threads_ms"] = None  # the faster precision's step on two threads (`detector train --threads 2`)
    if (os.cpu_count() or 1) >= 2:
        with torch_threads(2):
            row["two_threads_ms"] = _median_ms(lambda: step(bf16), repeats) / len(picks)
    return row


def bench_scene(scene: Scene, config: DetectorConfig) -> dict:
    """Labelling every state of a scene as `LearnedDetector` does: rendering each frame, then the network."""
    net = CenterNet(config).fold_batchnorm().to(memory_format=torch.channels_last)
    render = network = 0.0
    for a in range(0, scene.num_states, BATCH):
        t0 = time.perf_counter()
        rgb = np.stack([scene.rgb(s) for s in range(a, min(a + BATCH, scene.num_states))])
        t1 = time.perf_counter()
        with torch.inference_mode():
            decode(net(preprocess(rgb, config)), config, 0.3)
        render, network = render + t1 - t0, network + time.perf_counter() - t1
    return {"scene": scene.name, "states": scene.num_states, "render_s": render, "network_s": network}


def run(quick: bool = False, weights: str | None = None) -> dict:
    if weights and quick:
        raise ValueError("--weights times a file on the 400x300 frames it labels: drop --quick")
    torch.set_num_threads(1)
    render = RenderConfig(width=200, height=150) if quick else RenderConfig()
    world = WorldConfig(render=render)
    base = DetectorConfig(frame_width=render.width, frame_height=render.height)
    kitchen = Scene("kitchen", 0, world)
    frames = render_frames(kitchen, 32, seed=0)
    rgb = np.stack([frames.image(i) for i in range(len(frames))])
    repeats = 2 if quick else 5
    inference = {name: bench_inference(rgb, replace(base, **changes), repeats) for name, changes in VARIANTS.items()}
    return {
        "trained": bench_trained(rgb, weights) if weights else None,
        "threads": 1,
        "frame": [render.width, render.height],
        "bfloat16_hardware": cpu_has_bfloat16(),
        "inference": inference,
        "pretrained_trunk": bench_pretrained_trunk(rgb, base, repeats),
        "training": {name: bench_training(frames, replace(base, **VARIANTS[name]), repeats) for name in TRAINED},
        "scene": bench_scene(Scene("bathroom", 0, world) if quick else kitchen, base),
    }


def table(result: dict) -> str:
    w, h = result["frame"]
    lines = [f"detector inference on one thread, {w}x{h} frames (goal: at most 15 ms a 400x300 frame)", ""]
    width = max(len(name) for name in result["inference"])
    head = f"{'variant':<{width}} {'params':>8} {'input':>9} {'ms (batch 1)':>13}"
    lines.append(head + f" {'ms/frame (batch 8)':>19} {'ms/frame (batch 32)':>20}")
    for name, r in result["inference"].items():
        size = f"{r['input'][0]}x{r['input'][1]}"
        row = f"{name:<{width}} {r['parameters']:>8} {size:>9} {r['ms_batch1']:>13.1f}"
        lines.append(row + f" {r['ms_batch8']:>19.1f} {r['ms_batch32']:>20.1f}")
    if t := result.get("trained"):
        lines.append(
            f"{t['weights']} ({t['parameters']} params, {t['detections_a_frame']:.1f} detections a frame):"
            f" {t['ms_batch1']:.1f} ms at batch 1, {t['ms_batch8']:.1f} a frame at batch 8 with its NMS"
            f" (IoU {t['nms_iou']}), {t['ms_batch8_without_nms']:.1f} without"
        )
    if p := result.get("pretrained_trunk"):
        lines.append(
            f"EfficientNet-Lite0 trunk alone (ImageNet; no head, no decoding), {p['input'][0]}x{p['input'][1]}: "
            + "; ".join(
                f"to {k} {p[k]['ms_batch1']:.1f} ms at batch 1, {p[k]['ms_batch8']:.1f} a frame at batch 8"
                for k in PRETRAINED_STAGES
            )
        )
    lines.append("")
    for name, t in result["training"].items():
        bf16 = f"{t['bfloat16_ms']:.1f}" if t["bfloat16_ms"] is not None else "n/a (no bfloat16 hardware)"
        two = f"{t['two_threads_ms']:.1f}" if t["two_threads_ms"] is not None else "n/a (one core)"
        lines.append(
            f"training ({name}, batch 16), ms a frame: prepare {t['prepare_ms']:.1f}, step float32"
            f" {t['float32_ms']:.1f}, bfloat16 {bf16}; the faster on two threads {two}"
        )
    s = result["scene"]
    lines.append(
        f"labelling {s['scene']} ({s['states']} states): render {s['render_s']:.1f} s, network {s['network_s']:.1f} s"
    )
    return "\n".join(lines)
