"""The detector noise model: fitted counts, its JSON file, and the noisy detector it drives."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ctxnav.perception.metrics import SIZE_EDGES, size_bin
from ctxnav.perception.noise import PRIOR_WEIGHT, NoiseModel, NoisyDetector, fit_noise_model
from ctxnav.world.boxes import CLASS_ID, INSTANCE, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES
from ctxnav.world.scene import Scene

C, BINS = len(CLASS_NAMES), len(SIZE_EDGES) + 1


def box(cls, x1, y1, x2, y2):
    return [0, cls, x1, y1, x2, y2, (x2 - x1) * (y2 - y1)]


def silent(frame_size=(160, 120)) -> NoiseModel:
    return NoiseModel(np.zeros((C, BINS)), np.zeros(2), np.zeros(C), np.zeros((C, 2)), frame_size)


def test_fitting_counts_misses_jitter_and_false_detections():
    truth = [
        np.array([box(3, 0, 0, 20, 20), box(3, 50, 50, 70, 70), box(5, 0, 0, 4, 4)], np.int32),  # 400, 400, 16 px
        np.array([box(3, 10, 10, 30, 30)], np.int32),
    ]
    detections = [
        np.array([[3, 2, 0, 22, 20, 0.9], [7, 100, 100, 110, 120, 0.8], [3, 50, 50, 70, 70, 0.1]], np.float32),
        np.array([[3, 10, 8, 30, 28, 0.7]], np.float32),
    ]
    model = fit_noise_model(truth, detections, threshold=0.5, frame_size=(160, 120))
    b400, b16 = size_bin(np.array(truth[0]))[[0, 2]]
    # class 3 at 400 px: 3 boxes, 2 found (the 0.1 detection is below the threshold): the bin's rate is
    # also 1/3 (every box of that bin is class 3), so the smoothed rate stays 1/3
    assert model.miss[3, b400] == pytest.approx(1 / 3)
    # class 5 at 16 px: 1 box, not found; its bin's rate is 1, so (1 + 5 * 1) / (1 + 5) = 1
    assert model.miss[5, b16] == pytest.approx(1.0)
    assert model.miss[9, b400] == pytest.approx(PRIOR_WEIGHT * (1 / 3) / PRIOR_WEIGHT)  # an unseen class: the bin's
    # the matched centres are off by +2 px of 20 in x (frame 0) and -2 px of 20 in y (frame 1)
    assert model.jitter == pytest.approx([np.std([0.1, 0.0]), np.std([0.0, -0.1])])
    assert model.false_positives[7] == pytest.approx(0.5) and model.false_positives.sum() == pytest.approx(0.5)
    assert model.false_size[7].tolist() == [10, 20]


def test_the_model_file_round_trips_and_refuses_what_does_not_fit(tmp_path):
    model = replace(silent(), jitter=np.array([0.1, 0.2]))
    path = model.save(tmp_path / "noise.json")
    again = NoiseModel.load(path)
    assert again.frame_size == (160, 120) and again.jitter.tolist() == [0.1, 0.2]
    data = json.loads(path.read_text())
    for change, message in (
        ({"format": "other"}, "not a ctxnav detector noise model"),
        ({"classes": data["classes"][:-1]}, "other classes"),
        ({"miss": [[2.0] * BINS] * C}, "outside"),
        ({"jitter": [0.1]}, "jitter must be"),
    ):
        (tmp_path / "bad.json").write_text(json.dumps({**data, **change}))
        with pytest.raises(ValueError, match=message):
            NoiseModel.load(tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="cannot be read"):
        NoiseModel.load(tmp_path / "broken.json")


def test_the_noisy_detector_is_fixed_per_state_and_follows_its_model(small_world):
    scene = Scene("bathroom", 2, small_world)
    states = [s for s in range(scene.num_states) if len(scene.boxes(s)) >= 3][:40]
    exact = NoisyDetector(silent())
    for s in states[:5]:
        rows = exact.detect(scene, s)
        gt = scene.boxes(s)
        assert np.array_equal(rows[:, [CLASS_ID, X1, Y1, X2, Y2]], gt[:, [CLASS_ID, X1, Y1, X2, Y2]])
        assert (rows[:, INSTANCE] == -1).all()
    blind = NoisyDetector(replace(silent(), miss=np.ones((C, BINS))))
    assert all(len(blind.detect(scene, s)) == 0 for s in states)
    rate = np.zeros(C)
    rate[4] = 2.0
    seeing = NoisyDetector(replace(silent(), miss=np.ones((C, BINS)), false_positives=rate))
    counts = [len(seeing.detect(scene, s)) for s in states]
    assert 1.4 < np.mean(counts) < 2.6 and all((seeing.detect(scene, s)[:, CLASS_ID] == 4).all() for s in states)
    noisy = NoisyDetector(replace(silent(), miss=np.full((C, BINS), 0.5), jitter=np.array([0.2, 0.2])))
    assert all(np.array_equal(noisy.detect(scene, s), noisy.detect(scene, s)) for s in states)  # fixed per state
    assert any(not np.array_equal(noisy.detect(scene, s), exact.detect(scene, s)) for s in states)
    with pytest.raises(ValueError, match="fitted on 400x300 frames, not 160x120"):
        NoisyDetector(silent((400, 300))).detect(scene, states[0])


def test_an_experiment_trains_against_a_noise_model(tmp_path, small_world):
    from ctxnav.experiment import ExperimentConfig, make_detector

    path = silent().save(tmp_path / "noise.json")
    config = ExperimentConfig(world=small_world, detector=f"noisy:{path}")
    assert isinstance(make_detector(config), NoisyDetector)
    with pytest.raises(ValueError, match="other frames"):
        make_detector(ExperimentConfig(detector=f"noisy:{path}"))
