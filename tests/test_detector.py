"""The learned detector: its data (train scenes only, exact boxes), targets, training, resume, loading
and the per-scene detection cache. Frames are 160x120 and the networks tiny, so this file is quick."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from ctxnav.context.grid import build_grid
from ctxnav.perception.centernet import (
    CenterNet,
    DetectorConfig,
    FocalHeatLoss,
    decode,
    detection_loss,
    make_targets,
    nms,
    preprocess,
)
from ctxnav.perception.dataset import DetectorDataConfig, render_frames, scene_frames, split_scene_ids
from ctxnav.perception.learned import BATCH, LearnedDetector, detections_to_boxes, load_detector
from ctxnav.perception.training import CHECKPOINT_FILE, AugmentConfig, DetectorTrainConfig, DetectorTrainer, augment
from ctxnav.world.boxes import CLASS_ID, PIXELS, X1, X2, Y1, Y2, boxes_from_segmentation
from ctxnav.world.classes import CLASS_NAMES
from ctxnav.world.scene import Scene

TINY = DetectorConfig(frame_width=160, frame_height=120, widths=(8, 16, 24, 32), head_width=16, output_stride=4)
NO_AUGMENT = AugmentConfig(brightness=0, saturation=0, hue=0, scale=(1.0, 1.0), flip=0)


@pytest.fixture(scope="module")
def frames(small_world):
    return render_frames(Scene("bathroom", 2, small_world), 12, seed=0)


def tiny_training(**changes) -> DetectorTrainConfig:
    return DetectorTrainConfig(**{"detector": TINY, "batch_size": 4, "warmup_steps": 2, "steps": 40, **changes})


def test_the_data_set_holds_no_validation_or_test_scene():
    assert all(i < 20 for _, i in DetectorDataConfig().scene_ids())
    for bad in ((15, 21), (20, 25), (25, 26)):
        with pytest.raises(ValueError, match="detector_data.scenes"):
            DetectorDataConfig(scenes=bad)
    assert {i for _, i in split_scene_ids("test")} == set(range(25, 30))


def test_frames_are_lossless_renders_with_their_exact_boxes(frames, small_world, tmp_path):
    scene = Scene("bathroom", 2, small_world)
    assert len(frames) == 12 and len(set(frames.states.tolist())) == 12
    for i in (0, 7):
        view = scene.view(int(frames.states[i]))
        assert np.array_equal(frames.image(i), view.rgb)
        assert np.array_equal(frames.frame_boxes(i), boxes_from_segmentation(view.instance, scene.class_of_instance))
    cached_world = replace(small_world, cache_dir=str(tmp_path))
    first = scene_frames(Scene("bathroom", 2, cached_world), 12)
    again = scene_frames(Scene("bathroom", 2, cached_world), 12)
    assert np.array_equal(first.png, frames.png) and np.array_equal(again.boxes, frames.boxes)
    assert len(list(tmp_path.glob("bathroom_002-frames-*.npz"))) == 1


def test_augmentation_moves_boxes_with_the_image(frames):
    image, boxes = frames.image(0), frames.frame_boxes(0)
    same, same_boxes = augment(image, boxes, NO_AUGMENT, np.random.default_rng(0))
    assert np.array_equal(same, image) and np.array_equal(same_boxes, boxes)
    mirrored, flipped = augment(image, boxes, replace(NO_AUGMENT, flip=1.0), np.random.default_rng(0))
    assert np.array_equal(mirrored, image[:, ::-1])
    assert np.array_equal(flipped[:, X1], 160 - boxes[:, X2]) and np.array_equal(flipped[:, X2], 160 - boxes[:, X1])
    zoomed, zoomed_boxes = augment(image, boxes, replace(NO_AUGMENT, scale=(1.2, 1.2)), np.random.default_rng(1))
    assert zoomed.shape == image.shape and len(zoomed_boxes) <= len(boxes)
    assert (
        (zoomed_boxes[:, X1] >= 0).all() and (zoomed_boxes[:, X2] <= 160).all() and (zoomed_boxes[:, Y2] <= 120).all()
    )


def test_targets_peak_at_each_box_centre_in_its_class_map():
    box = np.array([[0, 5, 40, 20, 80, 60, 1000]], np.int32)  # class 5, centre (60, 40) of a 160x120 frame
    targets = make_targets([box], TINY, (160, 120))
    in_w, in_h = TINY.input_size
    cell_x, cell_y = int(60 * (in_w // 4) / 160), int(40 * (in_h // 4) / 120)
    assert targets.heat[0, 5, cell_y, cell_x] == 1.0 and targets.heat[0, 5].sum() > 1  # a Gaussian around it
    assert targets.heat[0, :5].sum() == 0 and targets.mask.tolist() == [[1.0]]
    assert targets.index[0, 0] == cell_y * (in_w // 4) + cell_x


def autograd_focal_loss(logits: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss as its paper writes it (per object centre), left to
    autograd: the reference."""
    pred = torch.sigmoid(logits.float()).clamp(1e-4, 1 - 1e-4)
    positive = gt.eq(1).float()
    pos_loss = torch.log(pred) * (1 - pred) ** 2 * positive
    neg_loss = torch.log(1 - pred) * pred**2 * (1 - gt) ** 4 * (1 - positive)
    return -(pos_loss.sum() + neg_loss.sum()) / positive.sum().clamp(min=1.0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_the_fused_focal_loss_equals_autograds(dtype):
    gen = torch.Generator().manual_seed(3)
    shape = (2, 7, 40, 50)  # more cells than one chunk of the fused loss: the chunks must join up
    logits = (torch.randn(shape, generator=gen) * 4 - 3).to(dtype).contiguous(memory_format=torch.channels_last)
    logits[0, 0, 0] = 12.0  # a row of saturated cells, where the clamp stops the gradient
    gt = torch.rand(shape, generator=gen) ** 6
    gt[gt > 0.95] = 1.0
    ours, reference = logits.clone().requires_grad_(), logits.clone().requires_grad_()
    (FocalHeatLoss.apply(ours, gt) * 0.5).backward()
    loss = autograd_focal_loss(reference, gt)
    (loss * 0.5).backward()
    assert torch.allclose(FocalHeatLoss.apply(logits, gt), loss, rtol=1e-5)
    assert ours.grad.dtype == dtype and ours.grad.shape == shape
    assert torch.allclose(
        ours.grad.float(), reference.grad.float(), rtol=1e-2 if dtype == torch.bfloat16 else 1e-5, atol=1e-6
    )
    assert (ours.grad[0, 0, 0] == 0).all() and ours.grad.abs().sum() > 0


def test_a_tiny_detector_trained_on_one_scene_lowers_its_loss(frames, tmp_path):
    trainer = DetectorTrainer(tiny_training(augment=NO_AUGMENT, learning_rate=3e-3), [frames], tmp_path)
    images = preprocess(np.stack([frames.image(i) for i in range(len(frames))]), TINY)
    boxes = [b[b[:, PIXELS] >= 16] for b in (frames.frame_boxes(i) for i in range(len(frames)))]
    targets = make_targets(boxes, TINY, (160, 120))

    def loss() -> float:
        trainer.model.eval()
        with torch.no_grad():
            return detection_loss(trainer.model(images), targets).total.item()

    before = loss()
    trainer.train(progress_seconds=60)
    assert trainer.step == 40 and loss() < 0.7 * before
    assert (tmp_path / CHECKPOINT_FILE).exists() and len(trainer.losses) >= 1


def test_training_resumes_where_it_stopped_to_the_same_weights(frames, tmp_path):
    straight = DetectorTrainer(tiny_training(steps=6), [frames], tmp_path / "straight")
    straight.train()
    first = DetectorTrainer(tiny_training(steps=3), [frames], tmp_path / "resumed")
    first.train()
    resumed = DetectorTrainer(tiny_training(steps=6), [frames], tmp_path / "resumed")
    assert resumed.step == 3
    resumed.train()
    for a, b in zip(straight.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(a, b)
    # a run extended past the steps it was planned for says so: its cosine schedule restarted at step 3
    saved = torch.load(tmp_path / "resumed" / CHECKPOINT_FILE, weights_only=True)["train"]
    assert saved["schedule"] == [[0, 3], [3, 6]] and straight.schedule == [[0, 6]]
    again = DetectorTrainer(tiny_training(steps=6), [frames], tmp_path / "resumed")
    assert again.schedule == [[0, 3], [3, 6]]  # resuming with the same count adds nothing


def test_a_run_can_start_from_another_detectors_trunk(frames, tmp_path):
    coarse = tiny_training(steps=2, detector=replace(TINY, output_stride=8))
    DetectorTrainer(coarse, [frames], tmp_path / "stride8").train()
    source = tmp_path / "stride8" / CHECKPOINT_FILE
    fine = DetectorTrainer(tiny_training(steps=3, seed=5, init_from=str(source)), [frames], tmp_path / "stride4")
    theirs = torch.load(source, weights_only=True)["model"]
    ours = fine.model.state_dict()
    trunk = [k for k in ours if k.startswith(("stem.", "stages."))]
    assert trunk and all(torch.equal(ours[k], theirs[k]) for k in trunk)
    # the top-down path reads other stages at stride 4: those shapes differ and start afresh
    assert ours["laterals.0.weight"].shape != theirs["laterals.0.weight"].shape
    fine.train()
    init = torch.load(tmp_path / "stride4" / CHECKPOINT_FILE, weights_only=True)["train"]["init"]
    assert init["tensors"] == fine.init["tensors"] >= len(trunk) and len(init["sha256"]) == 64
    resumed = DetectorTrainer(tiny_training(steps=3, seed=5, init_from="/nonexistent"), [frames], tmp_path / "stride4")
    assert resumed.step == 3 and resumed.init == init  # a resumed run reads its own checkpoint, not the source
    other = tiny_training(detector=replace(TINY, widths=(4, 6, 10, 12), head_width=6), init_from=str(source))
    with pytest.raises(ValueError, match="shares no weights"):
        DetectorTrainer(other, [frames], tmp_path / "unrelated")


def test_detections_cache_and_reload_to_the_same_grid(frames, small_world, tmp_path):
    trainer = DetectorTrainer(tiny_training(steps=2), [frames], tmp_path / "run")
    trainer.train()
    weights = tmp_path / "run" / CHECKPOINT_FILE
    scene = Scene("bathroom", 4, small_world)
    detector = LearnedDetector(weights, threshold=0.05, cache_dir=tmp_path / "cache")
    first = [detector.detect(scene, s) for s in range(scene.num_states)]
    assert (tmp_path / "cache").is_dir() and len(list((tmp_path / "cache").glob("bathroom_004-detections-*"))) == 1
    again = LearnedDetector(weights, threshold=0.05, cache_dir=tmp_path / "cache")
    again.model = None  # the cache must answer: no network to run
    similarity = np.linspace(0, 1, 108).astype(np.float32)
    for s in (0, scene.num_states // 2):
        assert np.array_equal(again.detect(scene, s), first[s])
        np.testing.assert_array_equal(
            build_grid(first[s], similarity, 160, 120), build_grid(again.detect(scene, s), similarity, 160, 120)
        )
    # the network run on the labelling's first batch: the cached rows are its rows (a batch of another
    # size can round a near-tied score of this 2-step detector differently: oneDNN blocks by batch)
    direct = detector.frames(np.stack([scene.rgb(s) for s in range(min(BATCH, scene.num_states))]))[0]
    assert np.array_equal(direct, first[0])
    other = LearnedDetector(weights, threshold=0.5, cache_dir=tmp_path / "cache")
    other.detect(scene, 0)
    assert len(list((tmp_path / "cache").glob("bathroom_004-detections-*"))) == 2  # the threshold is in the key


def pooled_decode(outputs, config: DetectorConfig, threshold) -> list[np.ndarray]:
    """CenterNet's decoding as written in its paper (every cell max-pooled, then the top k), the
    reference that `decode`'s candidates-only peak test must equal."""
    heat_logits, size_map, offset_map = outputs
    heat = torch.sigmoid(heat_logits.float())
    n, c, h, w = heat.shape
    floor = torch.as_tensor(threshold, dtype=torch.float32).expand(c).view(c, 1, 1)  # one, or one per class
    # a peak below its class's floor is dropped before the top k, so the k kept are the best that pass
    peaks = heat * ((torch.nn.functional.max_pool2d(heat, 3, 1, 1) == heat) & (heat >= floor))
    scores, flat = peaks.flatten(1).topk(config.max_detections)
    cls, cells = flat // (h * w), flat % (h * w)
    cy, cx = cells // w, cells % w
    out = []
    for i in range(n):
        size, offset = size_map[i, :, cy[i], cx[i]], offset_map[i, :, cy[i], cx[i]]
        sx, sy = config.frame_width / w, config.frame_height / h
        x = ((cx[i] + offset[0]) * sx).clamp(0, config.frame_width)
        y = ((cy[i] + offset[1]) * sy).clamp(0, config.frame_height)
        hw, hh = (size[0] * sx / 2).clamp(min=0.5), (size[1] * sy / 2).clamp(min=0.5)
        corners = [(x - hw).clamp(min=0), (y - hh).clamp(min=0)]
        corners += [(x + hw).clamp(max=config.frame_width), (y + hh).clamp(max=config.frame_height)]
        rows = torch.stack([cls[i].float(), *corners, scores[i]], -1)
        out.append(rows[scores[i] >= floor.flatten()[cls[i]]].numpy())
    return out


@pytest.mark.parametrize("stride", [4, 8])
def test_decoding_keeps_exactly_the_max_pooled_peaks(stride):
    config = replace(DetectorConfig(), output_stride=stride, max_detections=40)
    w, h = (s // stride for s in config.input_size)
    gen = torch.Generator().manual_seed(stride)
    logits = torch.randn(3, config.num_classes, h, w, generator=gen) * 2 - 5
    logits[0, 5, 3:6, 3:6] = 4.0  # a plateau: every cell of it is a peak under max-pooling's rule
    logits[1, :3, 0, 0] = 6.0  # peaks in a corner, where the pooling pads
    logits[2, 7] = -30.0  # a class with no candidate at all
    sizes, offsets = torch.rand(3, 2, h, w, generator=gen) * 9, torch.rand(3, 2, h, w, generator=gen)
    outputs = (logits.contiguous(memory_format=torch.channels_last), sizes, offsets)
    per_class = tuple(np.linspace(0.01, 0.99, config.num_classes).tolist())  # class 5's plateau kept at 0.056
    for threshold in (0.01, 0.3, 0.9, 1.0, per_class):
        ours, reference = decode(outputs, config, threshold), pooled_decode(outputs, config, threshold)
        assert [len(f) for f in ours] == [len(f) for f in reference]
        for a, b in zip(ours, reference):  # the same rows, best first; equal scores may come in either order
            assert np.array_equal(np.sort(a[:, 5])[::-1], a[:, 5])
            assert np.array_equal(np.unique(a, axis=0), np.unique(b, axis=0))
    assert len(decode(outputs, config, 0.3)[0]) >= 9  # the plateau's cells
    with pytest.raises(ValueError, match=r"threshold must be in \(0, 1\]"):
        decode(outputs, config, 0.0)
    with pytest.raises(ValueError, match=f"needs {config.num_classes} values"):
        decode(outputs, config, per_class[:-1])


def test_nms_drops_a_class_s_overlapping_lower_peaks_only():
    d = np.array(
        [
            [1, 0, 0, 10, 10, 0.9],
            [1, 1, 0, 11, 10, 0.8],  # IoU 9/11 with the first, same class: dropped at 0.3
            [2, 1, 0, 11, 10, 0.7],  # the same box, another class: kept
            [1, 6, 0, 16, 10, 0.6],  # IoU 1/4 with the first; 1/3 with the second, which suppresses nothing
            [1, 20, 0, 30, 10, 0.5],  # no overlap: kept
        ],
        np.float32,
    )
    assert nms(d, 0.3)[:, 5].tolist() == pytest.approx([0.9, 0.7, 0.6, 0.5])
    assert nms(d, 0.2)[:, 5].tolist() == pytest.approx([0.9, 0.7, 0.5])
    assert nms(d, 0.0) is d and len(nms(d[:1], 0.3)) == 1
    assert nms(d[::-1], 0.2)[:, 5].tolist() == pytest.approx([0.9, 0.7, 0.5])  # best first, whatever the order


def test_the_bench_times_a_trained_file_as_labelling_runs_it(frames, tmp_path):
    from ctxnav.benchmarks.detector import bench_trained, run

    trainer = DetectorTrainer(tiny_training(steps=2), [frames], tmp_path / "run")
    trainer.train()
    trainer.score_threshold, trainer.nms_iou = 0.05, 0.3  # as `detector train` stores them after training
    weights = trainer.save()
    rgb = np.stack([frames.image(i) for i in range(8)])
    row = bench_trained(rgb, str(weights))
    detector = LearnedDetector(weights, show_progress=False)
    assert row["nms_iou"] == detector.nms_iou == 0.3 and detector.threshold == 0.05
    assert row["detections_a_frame"] == sum(len(d) for d in detector.detections(rgb)) / 8
    folded = CenterNet(TINY).fold_batchnorm()  # as the file loads for inference
    assert row["input"] == list(TINY.input_size) and row["parameters"] == sum(p.numel() for p in folded.parameters())
    assert min(row["ms_batch1"], row["ms_batch8"], row["ms_batch8_without_nms"]) > 0
    with pytest.raises(ValueError, match="drop --quick"):
        run(quick=True, weights=str(weights))


def test_the_pretrained_trunk_is_timed_to_the_strides_a_detector_reads(frames):
    from ctxnav.benchmarks.detector import PRETRAINED_STAGES, bench_pretrained_trunk
    from ctxnav.models.efficientnet_lite import EfficientNetLite0

    net = EfficientNetLite0().eval()
    x = torch.rand(1, 3, 288, 384)
    assert net.stages(x, PRETRAINED_STAGES["stride 16"]).shape == (1, 112, 18, 24)
    assert net.stages(x, PRETRAINED_STAGES["stride 32"]).shape == (1, 320, 9, 12)
    rgb = np.stack([frames.image(i) for i in range(8)])
    row = bench_pretrained_trunk(rgb, TINY, 1)
    assert row["input"] == list(TINY.input_size)
    assert all(row[k]["ms_batch1"] > 0 and row[k]["ms_batch8"] > 0 for k in PRETRAINED_STAGES)


def test_detections_become_box_rows_the_grid_reads():
    rows = detections_to_boxes(np.array([[3, 10.2, 5.0, 30.7, 25.5, 0.4], [7, 0, 0, 0.2, 0.2, 0.9]], np.float32))
    assert rows[:, CLASS_ID].tolist() == [7, 3]  # best score first
    assert rows[1, [X1, Y1, X2, Y2]].tolist() == [10, 5, 31, 26] and rows[0, [X2, Y2]].tolist() == [1, 1]
    assert rows[1, PIXELS] == 21 * 21 and (rows[:, 0] == -1).all()


def test_a_wrong_weights_file_is_refused(frames, small_world, tmp_path):
    trainer = DetectorTrainer(tiny_training(steps=1), [frames], tmp_path)
    trainer.train()
    path = tmp_path / CHECKPOINT_FILE
    state = torch.load(path, weights_only=True)
    state["classes"] = state["classes"][:-1]
    torch.save(state, tmp_path / "fewer.pt")
    with pytest.raises(ValueError, match="classes"):
        load_detector(tmp_path / "fewer.pt")
    (tmp_path / "corrupt.pt").write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="cannot be read"):
        load_detector(tmp_path / "corrupt.pt")
    torch.save({"model": state["model"]}, tmp_path / "bare.pt")
    with pytest.raises(ValueError, match="not a ctxnav detector"):
        load_detector(tmp_path / "bare.pt")
    state = torch.load(path, weights_only=True)
    state["detector"]["head_width"] = 8
    torch.save(state, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="do not fit"):
        load_detector(tmp_path / "other.pt")
    with pytest.raises(ValueError, match="160x120 frames, not 400x300"):
        LearnedDetector(path).frames(np.zeros((1, 300, 400, 3), np.uint8))
    with pytest.raises(ValueError, match="head_width"):
        DetectorTrainer(tiny_training(detector=replace(TINY, head_width=8)), [frames], tmp_path)


def test_the_default_detector_fits_the_paper_frames():
    config = DetectorConfig()
    assert config.input_size == (384, 288)
    heat, size, offset = CenterNet(config)(preprocess(np.zeros((1, 300, 400, 3), np.uint8), config))
    assert heat.shape == (1, 108, 36, 48) and size.shape == offset.shape == (1, 2, 36, 48)
    with pytest.raises(ValueError, match="detector.output_stride"):
        DetectorConfig(output_stride=3)


def test_the_detector_commands_train_resume_score_and_draw(tmp_path):
    import json
    import subprocess
    import sys

    import cv2

    def ctxnav(*args):
        command = [sys.executable, "-m", "ctxnav.services.cli", "detector", *args, "--rooms", "bathroom"]
        small = ["--width", "160", "--height", "120", "--cache-dir", str(tmp_path / "cache"), "--frames-per-scene", "3"]
        return subprocess.run([*command, *small], capture_output=True, text=True, timeout=300)

    tiny = ["--widths", "8", "16", "24", "32", "--head-width", "16", "--output-stride", "4", "--batch-size", "2"]
    run = ["--run-dir", str(tmp_path / "run"), "--workers", "2", *tiny]
    stopped = ctxnav("train", *run, "--steps", "400", "--minutes", "0.0001")
    assert stopped.returncode == 130 and "run the same command to resume" in stopped.stderr
    assert "detector frames: 20/20 scenes" in stopped.stderr  # the train pool, 0-19: no held-out scene
    assert "; 1 torch threads" in stopped.stderr
    done = ctxnav("train", *run, "--steps", "4", "--threads", "2")
    assert done.returncode == 0, done.stderr
    assert "; 2 torch threads" in done.stderr  # the flag reaches torch (after `setup_compute`'s one)
    assert "mAP@0.5" in done.stdout and "F1-best threshold" in done.stdout
    weights = tmp_path / "run" / CHECKPOINT_FILE
    state = torch.load(weights, weights_only=True)
    assert state["step"] == 4 and state["score_threshold"] is not None
    assert len(state["class_thresholds"]) == len(CLASS_NAMES) and 0 < min(state["class_thresholds"]) <= 1
    # the file's per-class thresholds are what the loop uses; a threshold given overrides them
    assert LearnedDetector(weights).threshold == tuple(state["class_thresholds"])
    assert LearnedDetector(weights, threshold=0.4).threshold == 0.4
    assert LearnedDetector(weights).single_threshold == state["score_threshold"]
    assert state["nms_iou"] == DetectorTrainConfig().nms_iou and LearnedDetector(weights).key()["nms_iou"] == 0.3
    again = ctxnav("train", *run, "--steps", "4")
    assert again.returncode == 0 and "nothing to do" in again.stderr and "mAP@0.5" not in again.stdout
    assert torch.load(weights, weights_only=True)["class_thresholds"] == state["class_thresholds"]
    scored = ctxnav("eval", "--weights", str(weights), "--json", str(tmp_path / "test.json"))
    assert scored.returncode == 0, scored.stderr
    result = json.loads((tmp_path / "test.json").read_text())
    assert result["split"] == "test" and result["frames"] == 15 and 0 <= result["overall"]["map50"] <= 1
    assert result["score_threshold"] == state["class_thresholds"] and "at the one threshold: F1" in scored.stdout
    assert result["single_threshold"]["score_threshold"] == state["score_threshold"]
    assert set(result["rooms"]) == {"bathroom"} and "bathroom: mAP@0.5" in scored.stdout
    sizes = result["by_size"]  # every box counted in one of the bins, as F1 counts them
    assert sum(r["ground_truth"] for r in sizes) == result["overall"]["ground_truth"]
    assert sum(r["found"] for r in sizes) == result["overall"]["true_positives"] and "by box size" in scored.stdout
    drawn = ctxnav("show", "--weights", str(weights), "--frames", "2", "--out-dir", str(tmp_path))
    assert drawn.returncode == 0, drawn.stderr
    assert cv2.imread(str(tmp_path / "detector-bathroom.png")).shape == (240, 320, 3)
    fitted = ctxnav("fit-noise", "--weights", str(weights), "--noise-out", str(tmp_path / "noise.json"))
    assert fitted.returncode == 0 and "false detections a frame" in fitted.stdout, fitted.stderr
    from ctxnav.perception.noise import NoiseModel

    assert NoiseModel.load(tmp_path / "noise.json").frame_size == (160, 120)
    refused = ctxnav("eval", "--weights", str(tmp_path / "test.json"))
    assert refused.returncode == 2 and "cannot be read as a detector file" in refused.stderr


def test_a_policy_trains_and_evaluates_on_learned_detections(frames, tmp_path):
    import subprocess
    import sys

    DetectorTrainer(tiny_training(steps=2), [frames], tmp_path / "detector").train()
    weights = tmp_path / "detector" / CHECKPOINT_FILE
    common = ["--width", "160", "--height", "120", "--cache-dir", str(tmp_path / "cache")]
    train = [sys.executable, "-m", "ctxnav.services.cli", "train", "--model", "ours_grid", "--rooms", "bathroom"]
    train += ["--indices", "1", "--targets", "Sink,LightSwitch", "--frames", "160", "--run-dir", str(tmp_path / "run")]
    out = subprocess.run([*train, *common, "--detector", f"learned:{weights}"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert len(list((tmp_path / "cache").glob("bathroom_001-detections-*.npz"))) == 1
    evaluate = [
        sys.executable,
        "-m",
        "ctxnav.services.cli",
        "eval",
        "--checkpoint",
        str(tmp_path / "run" / "checkpoints"),
    ]
    evaluate += ["--splits", "known_scenes_known_targets", "--episodes", "1", "--out-dir", str(tmp_path / "eval")]
    evaluate += ["--cache-dir", str(tmp_path / "cache")]  # the world (160x120) comes with the checkpoint
    for detector in (f"learned:{weights}", "gt"):
        out = subprocess.run([*evaluate, "--detector", detector], capture_output=True, text=True)
        assert out.returncode == 0 and "| Eval. set" in out.stdout, out.stderr
        assert "evaluating known_scenes_known_targets (done)" in out.stderr
    assert len(list((tmp_path / "cache").glob("bathroom_001-detections-*.npz"))) == 1  # reused, not recomputed
    bad = subprocess.run([*evaluate, "--detector", "yolo"], capture_output=True, text=True)
    assert bad.returncode == 2 and "experiment.detector must be 'gt', 'learned:PATH' or 'noisy:PATH'" in bad.stderr


def test_the_experiment_and_the_plan_name_their_detector(tmp_path):
    from ctxnav.experiment import ExperimentConfig
    from ctxnav.models.policies import ModelConfig
    from ctxnav.reproduce.plan import ReproduceConfig, plan_cells

    with pytest.raises(ValueError, match="experiment.detector"):
        ExperimentConfig(detector="learned:")
    with pytest.raises(ValueError, match="ground-truth boxes"):
        ExperimentConfig(detector="learned:x.pt", model=ModelConfig(name="ours_depth"))
    rows = {cell.row.name for cell in plan_cells(ReproduceConfig(main_seeds=1))}
    assert "ours_gt" in rows and not rows & {"ours", "ours_spatial", "ours_no_context"}  # no detector: left out
    with pytest.raises(ValueError, match="ours_no_context need a learned detector"):
        ReproduceConfig(only=("ours_no_context",))
    cells = plan_cells(ReproduceConfig(only=("ours", "ours_gt"), detector="learned:d.pt", main_seeds=1))
    assert {c.row.name: c.experiment.detector for c in cells} == {"ours": "learned:d.pt", "ours_gt": "gt"}


def test_detections_precompute_in_parallel_into_the_same_cache(frames, small_world, tmp_path):
    from ctxnav.perception.learned import precompute_detections

    DetectorTrainer(tiny_training(steps=1), [frames], tmp_path / "run").train()
    weights = tmp_path / "run" / CHECKPOINT_FILE
    world = replace(small_world, cache_dir=str(tmp_path / "cache"))
    scenes = [("bathroom", 4), ("bathroom", 2)]
    assert precompute_detections(scenes, world, weights, workers=2, show_progress=False) == 2
    assert precompute_detections(scenes, world, weights, workers=2, show_progress=False) == 0
    cached = LearnedDetector(weights, cache_dir=world.cache_dir)
    cached.model = None  # answers from the cache alone
    scene = Scene("bathroom", 4, world)
    direct = LearnedDetector(weights).frames(np.stack([scene.rgb(s) for s in (0, 5)]))
    assert all(np.array_equal(cached.detect(scene, s), d) for s, d in zip((0, 5), direct))
