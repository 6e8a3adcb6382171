"""Detection metrics: mAP@0.5 from pycocotools cross-checked by hand, F1 at a threshold, the IoU convention."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ctxnav.perception.metrics import (
    _FP,
    _IGNORED,
    _TP,
    _checked,
    _coco_evaluation,
    _matching,
    above_threshold,
    best_f1_class_thresholds,
    best_f1_threshold,
    by_size,
    detection_metrics,
    detections_from_boxes,
    empty_detections,
    f1_score,
)
from ctxnav.perception.thresholds import class_thresholds
from ctxnav.world.boxes import boxes_from_segmentation, empty_boxes


def gt(*rows: tuple[int, int, int, int, int]) -> np.ndarray:
    """Ground-truth boxes from (class_id, x1, y1, x2, y2) rows (instance = row, pixels = box area)."""
    table = [(i, c, x1, y1, x2, y2, (x2 - x1) * (y2 - y1)) for i, (c, x1, y1, x2, y2) in enumerate(rows)]
    return np.array(table, dtype=np.int32).reshape(-1, 7)


def det(*rows: tuple[float, float, float, float, float, float]) -> np.ndarray:
    """Detections from (class_id, x1, y1, x2, y2, score) rows."""
    return np.array(rows, dtype=np.float32).reshape(-1, 6)


# One class, 3 boxes in 2 images; 4 detections in score order: a hit, a duplicate of it, a hit, and
# one whose IoU with its box is 7/15 (same-size 11 px boxes shifted by 4 px), just below 0.5.
HAND_GT = [gt((0, 0, 0, 10, 10), (0, 20, 0, 30, 10)), gt((0, 0, 0, 11, 10))]
HAND_DET = [
    det((0, 0, 0, 10, 10, 0.9), (0, 1, 0, 11, 10, 0.8), (0, 20, 0, 30, 10, 0.7)),
    det((0, 4, 0, 15, 10, 0.6)),
]


def test_ground_truth_against_itself_is_perfect():
    instance = np.full((40, 60), -1)
    instance[2:10, 3:20] = 0
    instance[12:30, 5:9] = 1
    instance[20:38, 30:58] = 2
    instance[25:27, 40:45] = 3  # inside instance 2's box, same class: a box nested in another
    boxes = boxes_from_segmentation(instance, np.array([4, 1, 7, 7]))
    images = [boxes, boxes[:2], empty_boxes()]  # the last image has nothing, and nothing is detected
    m = detection_metrics(images, [detections_from_boxes(b) for b in images], class_names=[f"c{i}" for i in range(8)])
    assert m.map50 == pytest.approx(1) and m.ap50 == pytest.approx({1: 1, 4: 1, 7: 1})
    assert (m.f1, m.precision, m.recall) == (1, 1, 1)
    assert (m.images, m.ground_truth, m.ignored, m.detections) == (3, 6, 0, 6)
    report = json.loads(json.dumps(m.to_dict()))
    assert report["ap50"] == pytest.approx({"c1": 1, "c4": 1, "c7": 1}) and report["true_positives"] == 6


def test_empty_predictions_score_zero():
    m = detection_metrics(HAND_GT, [empty_detections(), empty_detections()])
    assert (m.map50, m.f1, m.precision, m.recall) == (0, 0, 0, 0)
    assert m.ap50 == {0: 0} and m.false_negatives == 3


def test_ap50_by_hand_equals_pycocotools():
    # Detections by score, with (cumulative TP, FP) and recall = TP / 3, precision = TP / (TP + FP):
    #   0.9 hit box 1        -> (1, 0)  recall 1/3  precision 1
    #   0.8 duplicate box 1  -> (1, 1)  recall 1/3  precision 1/2
    #   0.7 hit box 2        -> (2, 1)  recall 2/3  precision 2/3
    #   0.6 IoU 7/15 < 0.5   -> (2, 2)  recall 2/3  precision 1/2
    # Interpolated precision (the max at this recall or beyond): 1, 2/3, 2/3, 1/2.
    # 101 recall points 0.00, 0.01, ..., 1.00, each taking the interpolated precision of the first
    # detection whose recall reaches it: 0.00..0.33 (34 points) -> 1; 0.34..0.66 (33 points) -> 2/3;
    # 0.67..1.00 (34 points) are never reached -> 0.  AP = (34 * 1 + 33 * 2/3) / 101 = 56 / 101.
    # (The area under the curve would be 5/9 = 0.5556 and VOC's 11 points 6/11 = 0.5455: not these.)
    m = detection_metrics(HAND_GT, HAND_DET, score_threshold=0)
    assert m.ap50[0] == pytest.approx(56 / 101, abs=1e-12) and m.map50 == m.ap50[0]


def test_f1_at_a_threshold_and_the_best_threshold_by_hand():
    # At 0.75: 0.9 hit, 0.8 duplicate -> TP 1, FP 1, FN 2: precision 1/2, recall 1/3, F1 = 2TP / (2TP + FP + FN) = 2/5
    m = detection_metrics(HAND_GT, HAND_DET, score_threshold=0.75)
    assert (m.true_positives, m.false_positives, m.false_negatives) == (1, 1, 2)
    assert (m.precision, m.recall, m.f1) == pytest.approx((1 / 2, 1 / 3, 2 / 5))
    # The thresholds at each score: 0.9 -> F1 2/4, 0.8 -> 2/5, 0.7 -> 4/6 (TP 2, FP 1, FN 1), 0.6 -> 4/7
    assert best_f1_threshold(HAND_GT, HAND_DET) == pytest.approx(0.7)
    m = detection_metrics(HAND_GT, HAND_DET, score_threshold=best_f1_threshold(HAND_GT, HAND_DET))
    assert (m.precision, m.recall, m.f1) == pytest.approx((2 / 3, 2 / 3, 2 / 3))
    # a threshold is inclusive: a detection scoring exactly 0.5 counts at the default threshold
    m = detection_metrics([gt((0, 0, 0, 10, 10))], [det((0, 0, 0, 10, 10, 0.5))])
    assert m.true_positives == 1


# Two classes where one threshold cannot serve both: class 0 scores high (0.9 a hit, 0.8 a false one),
# class 1 low (0.3 and 0.2 hits, 0.1 a false one). One threshold: best at 0.2, TP 3 of 3 boxes with 1
# false (0.8): F1 6/7. Per class (0.9, 0.2): TP 3, no false detection: F1 1.
SPLIT_GT = [gt((0, 0, 0, 10, 10)), gt((1, 0, 0, 10, 10), (1, 20, 0, 30, 10))]
SPLIT_DET = [
    det((0, 0, 0, 10, 10, 0.9), (0, 40, 40, 50, 50, 0.8)),
    det((1, 0, 0, 10, 10, 0.3), (1, 20, 0, 30, 10, 0.2), (1, 40, 40, 50, 50, 0.1)),
]


def test_per_class_thresholds_by_hand():
    assert best_f1_threshold(SPLIT_GT, SPLIT_DET) == pytest.approx(0.2)
    assert detection_metrics(SPLIT_GT, SPLIT_DET, 0.2).f1 == pytest.approx(6 / 7)
    # class 2 has no detection: it keeps the fallback
    thresholds = best_f1_class_thresholds(SPLIT_GT, SPLIT_DET, num_classes=3, fallback=0.2)
    assert thresholds == pytest.approx((0.9, 0.2, 0.2))
    m = detection_metrics(SPLIT_GT, SPLIT_DET, thresholds)
    assert (m.true_positives, m.false_positives, m.f1) == (3, 0, 1.0) and m.score_threshold == thresholds
    assert json.loads(json.dumps(m.to_dict()))["score_threshold"] == pytest.approx([0.9, 0.2, 0.2])
    assert len(above_threshold(SPLIT_DET[1], thresholds, 3)) == 2  # inclusive, as one threshold is
    # a class whose every detection is false is cut above its top score (float32, as scores are): none kept
    only_false = [gt((0, 0, 0, 10, 10)), gt()]
    found = [det((0, 0, 0, 10, 10, 0.5)), det((1, 0, 0, 10, 10, 0.7))]
    cut = best_f1_class_thresholds(only_false, found, num_classes=2, fallback=0.5)
    assert cut[1] > np.float32(0.7) and len(above_threshold(found[1], cut, 2)) == 0
    assert detection_metrics(only_false, found, cut).f1 == 1.0


def test_per_class_thresholds_reach_the_best_f1_of_every_combination():
    """Dinkelbach's rounds against brute force over all cuts of three classes on random frames."""
    import itertools

    rng = np.random.default_rng(3)
    for trial in range(5):
        truth, found = [], []
        for _ in range(6):
            boxes = [(int(rng.integers(3)), 20 * k, 0, 20 * k + 10, 10) for k in range(int(rng.integers(1, 5)))]
            truth.append(gt(*boxes))
            rows = [(c, x1 + int(rng.integers(0, 6)), 0, x2, 10, float(rng.random())) for c, x1, _, x2, _ in boxes]
            rows += [(int(rng.integers(3)), 200, 0, 210, 10, float(rng.random())) for _ in range(int(rng.integers(3)))]
            found.append(det(*rows))
        chosen = best_f1_class_thresholds(truth, found, num_classes=3, fallback=0.5)
        scores = [sorted({float(np.float32(r[5])) for f in found for r in f if r[0] == c}) for c in range(3)]
        options = [[*s, 1.0] for s in scores]  # each class: a cut at any of its scores, or none kept
        best = max(f1_score(truth, found, combo).f1 for combo in itertools.product(*options))
        assert detection_metrics(truth, found, chosen).f1 == pytest.approx(best), trial
        assert (
            detection_metrics(truth, found, chosen).f1
            >= detection_metrics(truth, found, best_f1_threshold(truth, found)).f1
        )


def test_f1_alone_counts_exactly_as_the_full_metrics():
    """`f1_score` (no COCOeval pass) against `detection_metrics`' threshold figures, one and per-class
    thresholds, with and without ignored small boxes."""
    fields = ("f1", "precision", "recall", "score_threshold", "true_positives", "false_positives", "false_negatives")
    cases = [
        (HAND_GT, HAND_DET, 0.75, 0),
        (HAND_GT, HAND_DET, 0.6, 0),
        (SPLIT_GT, SPLIT_DET, (0.85, 0.15, 0.5), 0),
        (SPLIT_GT, SPLIT_DET, 0.2, 0),
        ([gt((1, 0, 0, 20, 20), (1, 50, 50, 52, 52))], [det((1, 0, 0, 20, 20, 0.9), (1, 80, 80, 82, 82, 0.8))], 0.5, 5),
    ]
    for truth, found, threshold, min_area in cases:
        full = detection_metrics(truth, found, threshold, min_area)
        alone = f1_score(truth, found, threshold, min_area)
        assert alone.to_dict() == {k: getattr(full, k) for k in fields}, (threshold, min_area)
    assert f1_score(SPLIT_GT, SPLIT_DET, (0.85, 0.15, 0.5)).f1 == 1.0  # 0.9 in float32 is below 0.9
    with pytest.raises(ValueError, match="has no threshold"):
        f1_score(SPLIT_GT, SPLIT_DET, (0.5,))
    with pytest.raises(ValueError, match="NaN"):
        f1_score(SPLIT_GT, SPLIT_DET, float("nan"))


def test_recall_and_precision_by_box_size_by_hand():
    # ground truth: a 4x4 box (bin <8x8), a 20x20 (16x16-32x32) and a 100x100 of class 1 (>=64x64);
    # kept at 0.5: hits on the 20x20 and the 100x100, a false 3x3; the 4x4's hit scores 0.1 (cut)
    truth = [gt((0, 0, 0, 4, 4), (0, 20, 0, 40, 20), (1, 100, 100, 200, 200))]
    found = [det((0, 20, 0, 40, 20, 0.9), (1, 100, 100, 200, 200, 0.8), (0, 50, 50, 53, 53, 0.7), (0, 0, 0, 4, 4, 0.1))]
    rows = by_size(truth, found, 0.5, num_classes=2)
    assert [r["size"] for r in rows] == ["<8x8", "8x8-16x16", "16x16-32x32", "32x32-64x64", ">=64x64"]
    table = [(r["ground_truth"], r["found"], r["detections"], r["true_positives"]) for r in rows]
    assert table == [(1, 0, 1, 0), (0, 0, 0, 0), (1, 1, 1, 1), (0, 0, 0, 0), (1, 1, 1, 1)]
    assert [r["recall"] for r in rows] == [0, 0, 1, 0, 1] and [r["precision"] for r in rows] == [0, 0, 1, 0, 1]
    assert sum(r["found"] for r in rows) == f1_score(truth, found, 0.5).true_positives
    assert by_size(truth, found, (0.05, 0.5), num_classes=2)[0]["found"] == 1  # class 0 cut at 0.05 keeps it


def test_a_per_class_threshold_is_checked():
    with pytest.raises(ValueError, match=r"needs 2 values \(one per class\), got shape \(3,\)"):
        class_thresholds((0.5, 0.5, 0.5), 2)
    assert class_thresholds(0.25, 3).tolist() == [0.25] * 3
    with pytest.raises(ValueError, match="has no threshold"):
        detection_metrics(SPLIT_GT, SPLIT_DET, (0.5,))
    with pytest.raises(ValueError, match=r"must be in \(0, 1\], got nan \(class 1\)"):
        detection_metrics(SPLIT_GT, SPLIT_DET, (0.5, float("nan")))


def test_iou_uses_exclusive_ends_and_matches_at_exactly_one_half():
    # Same-size boxes w px wide, shifted by 4 px: IoU = (w - 4) / (w + 4). At w = 12 that is exactly 1/2
    # (matched: COCO's test is IoU >= 0.5); at w = 11 it is 7/15 (not matched), although with the
    # inclusive +1 convention it would be 8/16 = 1/2 and match.
    exact = detection_metrics([gt((2, 0, 0, 12, 10))], [det((2, 4, 0, 16, 10, 0.9))])
    assert (exact.map50, exact.f1) == (pytest.approx(1), 1)
    below = detection_metrics([gt((2, 0, 0, 11, 10))], [det((2, 4, 0, 15, 10, 0.9))])
    assert (below.map50, below.f1, below.false_positives) == (0, 0, 1)


def test_min_area_ignores_small_ground_truth_boxes():
    truth = [gt((1, 0, 0, 20, 20), (1, 50, 50, 52, 52))]  # the second box has area 4
    found_big = [det((1, 0, 0, 20, 20, 0.9))]
    # missing the small box costs nothing once it is ignored ...
    assert detection_metrics(truth, found_big).recall == 0.5
    m = detection_metrics(truth, found_big, min_area=5)
    assert (m.map50, m.f1, m.ignored, m.false_negatives) == (pytest.approx(1), 1, 1, 0)
    # ... and a detection on it, even one scored above the real hit, is no false positive
    m = detection_metrics(truth, [det((1, 50, 50, 52, 52, 0.95), (1, 0, 0, 20, 20, 0.9))], min_area=5)
    assert (m.map50, m.f1, m.true_positives, m.false_positives) == (pytest.approx(1), 1, 1, 0)
    # a small detection matching nothing is outside the evaluated sizes too; a big one is a false positive
    m = detection_metrics(truth, [det((1, 0, 0, 20, 20, 0.9), (1, 80, 80, 82, 82, 0.8))], min_area=5)
    assert (m.map50, m.false_positives) == (pytest.approx(1), 0)
    m = detection_metrics(truth, [det((1, 0, 0, 20, 20, 0.9), (1, 80, 80, 90, 90, 0.8))], min_area=5)
    assert (m.map50, m.false_positives) == (pytest.approx(1), 1)
    with pytest.raises(ValueError, match="no ground-truth box with area >= min_area=500"):
        detection_metrics(truth, found_big, min_area=500)


def test_a_class_only_detected_is_out_of_the_mean_but_costs_precision():
    m = detection_metrics([gt((3, 0, 0, 10, 10))], [det((3, 0, 0, 10, 10, 0.9), (5, 30, 30, 40, 40, 0.8))])
    assert m.ap50 == pytest.approx({3: 1}) and m.map50 == pytest.approx(1)
    assert (m.precision, m.recall) == (0.5, 1)


def test_the_f1_matching_is_cocoevals_matching():
    """Every detection's outcome (hit, miss, ignored) agrees with COCOeval's, on crowded random boxes."""
    rng = np.random.default_rng(0)
    truth, found = [], []
    for _ in range(30):  # up to 6 boxes of 3 classes in a 28 px square, detections jittered copies of them
        n = int(rng.integers(0, 7))
        x1y1 = rng.integers(0, 20, (n, 2))
        boxes = np.c_[rng.integers(0, 3, n), x1y1, x1y1 + rng.integers(1, 9, (n, 2))]
        truth.append(gt(*boxes.tolist()))
        copies = boxes[rng.integers(0, n, int(rng.integers(0, 8)))] if n else boxes
        jittered = copies[:, 1:] + rng.integers(-2, 3, copies[:, 1:].shape)
        jittered[:, 2:] = np.maximum(jittered[:, 2:], jittered[:, :2] + 1)
        scores = rng.choice([0.3, 0.5, 0.7, 0.9], len(copies))  # ties too
        found.append(det(*np.c_[copies[:, :1], jittered, scores].tolist()))
    # and two rules random boxes seldom meet: a detection takes a counted box (IoU 3/4) over an ignored
    # one (IoU 1); of two boxes of equal IoU (1/2) it takes the later, leaving the earlier to the next one
    truth += [gt((0, 0, 0, 4, 4), (0, 0, 0, 4, 3)), gt((1, 0, 0, 10, 5), (1, 0, 5, 10, 10))]
    found += [det((0, 0, 0, 4, 3, 0.9)), det((1, 0, 0, 10, 10, 0.9), (1, 0, 0, 10, 5, 0.8))]
    images = _checked(truth, found, 16, None)
    _, outcomes, _ = _matching(images, 16)
    coco = np.full(len(outcomes), 9)
    for e in _coco_evaluation(images, 16).evalImgs:
        for j, dt_id in enumerate([] if e is None else e["dtIds"]):
            coco[dt_id - 1] = _IGNORED if e["dtIgnore"][0, j] else _TP if e["dtMatches"][0, j] else _FP
    assert len(outcomes) > 50 and {-1, 0, 1} <= set(outcomes.tolist())
    np.testing.assert_array_equal(outcomes, coco)
    assert outcomes[-3:].tolist() == [_TP, _TP, _TP]


def test_pycocotools_prints_nothing(capsys):
    detection_metrics(HAND_GT, HAND_DET)
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize(
    ("truth", "found", "kwargs", "message"),
    [
        (HAND_GT, HAND_DET[:1], {}, "ground_truth has 2 images but detections has 1"),
        ([gt((0, 0, 0, 10, 10))[:, :6]], [empty_detections()], {}, r"ground_truth\[0\]: expected shape \(N, 7\)"),
        ([gt((0, 0, 0, 10, 10))], [np.zeros((1, 5), np.float32)], {}, r"detections\[0\]: expected shape \(N, 6\)"),
        ([gt((0, 0, 0, 10, 10))], [[[0, 0, 0, 10, 10, 1]]], {}, r"detections\[0\]: expected a numpy array"),
        ([gt((0, 5, 0, 5, 10))], [empty_detections()], {}, r"ground_truth\[0\] row 0: empty box"),
        (
            [gt((0, 0, 0, 10, 10))],
            [det((0, 0, 0, 10, 10, 1), (0, 0, 9, 10, 3, 1))],
            {},
            r"detections\[0\] row 1: empty",
        ),
        ([gt((0, 0, 0, 10, 10))], [det((0, 0, 0, 10, 10, np.nan))], {}, r"detections\[0\] row 0: score is nan"),
        ([gt((0, 0, 0, 10, 10)).astype(float)], [empty_detections()], {}, "expected integer boxes"),
        ([gt((0, 0, 0, 10, 10))], [det((0.5, 0, 0, 10, 10, 1))], {}, "class_id 0.5 is not a whole number"),
        ([gt((-1, 0, 0, 10, 10))], [empty_detections()], {}, "class_id -1 out of range"),
        ([gt((3, 0, 0, 10, 10))], [empty_detections()], {"class_names": ["a", "b"]}, r"class_names has 2"),
        ([gt((0, 0, 0, 10, 10))], [empty_detections()], {"min_area": -1}, "min_area must be >= 0"),
        ([gt((0, 0, 0, 10, 10))], [empty_detections()], {"score_threshold": float("nan")}, "score_threshold is NaN"),
        ([empty_boxes(), empty_boxes()], [empty_detections(), empty_detections()], {}, "no ground-truth box"),
    ],
)
def test_bad_input_says_what_is_wrong(truth, found, kwargs, message):
    with pytest.raises(ValueError, match=message):
        detection_metrics(truth, found, **kwargs)


def test_best_threshold_needs_a_detection_that_counts():
    with pytest.raises(ValueError, match="no detection counts"):
        best_f1_threshold(HAND_GT, [empty_detections(), empty_detections()])
