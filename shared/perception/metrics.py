"""Detection quality: mAP@0.5 and F1 of a detector's boxes against the ground truth, as the paper reports.

A detection array has one row per detected box, float32 columns `DETECTION_COLUMNS`, in the pixel
convention of `ctxnav.world.boxes` (x1 <= x < x2, y1 <= y < y2), so IoU is area of intersection over
area of union of the boxes as written. `ground_truth[i]` and `detections[i]` belong to the same image.

mAP@0.5 is pycocotools' COCOeval at the one IoU threshold 0.5 with its 101-point interpolated
precision, so the number is comparable with published ones; it is the mean of the per-class AP over
the classes that have at least one counted ground-truth box (COCO's rule: a class that is only ever
detected, never present, is left out of the mean but its detections are false positives in F1).
pycocotools measures a box as [x, y, w, h] and its IoU uses w and h as they are (no +1 anywhere), so
[x1, y1, x2 - x1, y2 - y1] gives exactly our IoU. maxDets is set to the largest number of detections
in any image, so no detection is ever dropped (darknet's and VOC's mAP, where YOLOv3's numbers come
from, use them all too).

F1, precision and recall count the detections with score >= a threshold (one for all classes, or one
per class: `ctxnav.perception.thresholds`). They are matched exactly as
COCOeval matches them (the same IoU code, the same order), so the two metrics never disagree about a
box: per image and class in descending score order, each detection takes the unmatched ground-truth
box of highest IoU >= 0.5, preferring counted boxes to ignored ones. Because that matching is greedy
by score, the matching at a threshold is the full matching cut at that score, which is how
`best_f1_threshold` scores every threshold at once (and `best_f1_class_thresholds` every class's).

`min_area` ignores ground-truth boxes whose box area is below it, through COCOeval's own area range:
such a box need not be found (no false negative), a detection matched to it is neither a true nor a
false positive, and, as in COCO's size-range evaluation, so is a detection smaller than `min_area`
that matches nothing (it is outside the sizes evaluated). Both metrics apply the same rule.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from ctxnav.perception.thresholds import Threshold, class_thresholds
from ctxnav.world.boxes import BOX_COLUMNS, CLASS_ID, X1, X2, Y1, Y2

DETECTION_COLUMNS = ("class_id", "x1", "y1", "x2", "y2", "score")
D_CLASS_ID, D_X1, D_Y1, D_X2, D_Y2, D_SCORE = range(len(DETECTION_COLUMNS))
IOU_THRESHOLD = 0.5

_TP, _FP, _IGNORED = 1, 0, -1  # a detection's outcome in the matching
SIZE_EDGES = (64, 256, 1024, 4096)  # box-area bin edges in pixels: <8x8, <16x16, <32x32, <64x64, larger


def empty_detections() -> np.ndarray:
    return np.zeros((0, len(DETECTION_COLUMNS)), dtype=np.float32)


def detections_from_boxes(boxes: np.ndarray, score: float = 1.0) -> np.ndarray:
    """Ground-truth boxes as detections of one score: the "Ours (GT)" detector, scored like a learned one."""
    out = np.empty((len(boxes), len(DETECTION_COLUMNS)), dtype=np.float32)
    out[:, D_CLASS_ID] = boxes[:, CLASS_ID]
    out[:, [D_X1, D_Y1, D_X2, D_Y2]] = boxes[:, [X1, Y1, X2, Y2]]
    out[:, D_SCORE] = score
    return out


def above_threshold(detections: np.ndarray, threshold: Threshold, num_classes: int) -> np.ndarray:
    """The rows of (K, 6) `detections` that score at least their class's threshold (inclusive)."""
    floor = class_thresholds(threshold, num_classes)
    return detections[detections[:, D_SCORE] >= floor[detections[:, D_CLASS_ID].astype(np.int64)]]


@dataclass(frozen=True)
class F1Score:
    """F1 / precision / recall at `score_threshold`, and the counts they come from: the figures of
    `DetectionMetrics` that depend on the threshold (mAP does not). Precision is 0 when none counts."""

    f1: float
    precision: float
    recall: float
    score_threshold: float | tuple[float, ...]  # one for all classes, or one per class id
    true_positives: int
    false_positives: int
    false_negatives: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class DetectionMetrics:
    """mAP@0.5 over the classes present, and F1 / precision / recall at `score_threshold`.

    Counts: `ground_truth` and `detections` are all the boxes given, `ignored` the ground-truth boxes
    below `min_area`; `true_positives`, `false_positives` and `false_negatives` are at the threshold.
    Precision is 0 when no detection counts.
    """

    map50: float
    ap50: dict[int, float]  # class id -> AP@0.5, for each class with a counted ground-truth box
    f1: float
    precision: float
    recall: float
    score_threshold: float | tuple[float, ...]  # one for all classes, or one per class id
    min_area: int
    images: int
    ground_truth: int
    ignored: int
    detections: int
    true_positives: int
    false_positives: int
    false_negatives: int
    class_names: tuple[str, ...] | None = None

    def to_dict(self) -> dict:
        """JSON-ready: per-class AP keyed by class name when the names are known, else by the id as text."""
        out = asdict(self)
        names = out.pop("class_names")
        out["ap50"] = {(str(c) if names is None else names[c]): ap for c, ap in self.ap50.items()}
        return out


@dataclass(frozen=True)
class _Image:
    """One image's boxes, checked, as float64 [x, y, w, h] (the one form both metrics measure IoU on)."""

    gt_class: np.ndarray
    gt_xywh: np.ndarray
    gt_ignored: np.ndarray
    det_class: np.ndarray
    det_xywh: np.ndarray
    det_score: np.ndarray


def detection_metrics(
    ground_truth: Sequence[np.ndarray],
    detections: Sequence[np.ndarray],
    score_threshold: Threshold = 0.5,
    min_area: int = 0,
    class_names: Sequence[str] | None = None,
) -> DetectionMetrics:
    """mAP@0.5 (pycocotools) and F1 at `score_threshold` (one, or one per class id) of `detections`
    against `ground_truth`, per image.

    `class_names` (indexed by class id, e.g. `ctxnav.world.classes.CLASS_NAMES`) names the classes in
    `to_dict` and bounds the class ids. Raises ValueError on malformed input, and when no ground-truth
    box is counted at all: then neither AP nor recall has a meaning.
    """
    _check_threshold(score_threshold)
    images = _checked(ground_truth, detections, min_area, class_names)
    counted = _counted(images, min_area)
    evaluation = _coco_evaluation(images, min_area)
    precision = evaluation.eval["precision"][0, :, :, 0, 0]  # (recall thresholds, classes); -1: class absent
    ap50 = {
        int(c): float(precision[:, k].mean()) for k, c in enumerate(evaluation.params.catIds) if precision[0, k] >= 0
    }
    f1 = _f1_score(images, counted, score_threshold, min_area)
    return DetectionMetrics(
        map50=float(np.mean(list(ap50.values()))),
        ap50=ap50,
        min_area=min_area,
        images=len(images),
        ground_truth=sum(len(im.gt_class) for im in images),
        ignored=sum(int(im.gt_ignored.sum()) for im in images),
        detections=sum(len(im.det_class) for im in images),
        class_names=None if class_names is None else tuple(class_names),
        **asdict(f1),
    )


def f1_score(
    ground_truth: Sequence[np.ndarray], detections: Sequence[np.ndarray], score_threshold: Threshold, min_area: int = 0
) -> F1Score:
    """F1 / precision / recall at `score_threshold` alone, exactly as `detection_metrics` counts them,
    without its COCOeval pass for the mAP (which does not depend on the threshold): to compare thresholds."""
    _check_threshold(score_threshold)
    images = _checked(ground_truth, detections, min_area, None)
    return _f1_score(images, _counted(images, min_area), score_threshold, min_area)


def _check_threshold(score_threshold: Threshold) -> None:
    if np.isscalar(score_threshold) and math.isnan(score_threshold):
        raise ValueError("score_threshold is NaN")


def _f1_score(images: list[_Image], counted: int, score_threshold: Threshold, min_area: int) -> F1Score:
    per_class = not np.isscalar(score_threshold)
    scores, outcomes, _ = _matching(images, min_area)
    if per_class:
        floors = class_thresholds(score_threshold, len(score_threshold))
        kept = outcomes[scores >= floors[_detection_classes(images, len(floors))]]
    else:
        kept = outcomes[scores >= score_threshold]
    tp, fp = int((kept == _TP).sum()), int((kept == _FP).sum())
    fn = counted - tp
    return F1Score(
        f1=2 * tp / (2 * tp + fp + fn),
        precision=tp / (tp + fp) if tp + fp else 0.0,
        recall=tp / counted,
        score_threshold=tuple(map(float, score_threshold)) if per_class else float(score_threshold),
        true_positives=tp,
        false_positives=fp,
        false_negatives=fn,
    )


def best_f1_threshold(ground_truth: Sequence[np.ndarray], detections: Sequence[np.ndarray], min_area: int = 0) -> float:
    """The score threshold of highest F1 (the highest such, on ties), to choose on train scenes for test ones.

    The candidates are the scores of the detections that count; the one returned is a detection's
    score, so any threshold between it and the next lower score gives the same F1 here.
    """
    images = _checked(ground_truth, detections, min_area, None)
    counted = _counted(images, min_area)
    scores, outcomes, _ = _matching(images, min_area)
    if not (outcomes != _IGNORED).any():
        raise ValueError("no detection counts (none given, or all ignored), so no threshold to choose")
    candidates, tp, n = _cuts(scores, outcomes)
    f1 = 2 * tp / (n + counted)  # 2TP / (2TP + FP + FN), with TP + FP = n and TP + FN = counted
    return float(candidates[np.argmax(f1)])


def best_f1_class_thresholds(
    ground_truth: Sequence[np.ndarray],
    detections: Sequence[np.ndarray],
    num_classes: int,
    fallback: float,
    min_area: int = 0,
) -> tuple[float, ...]:
    """One score threshold per class id that together give the highest F1 over all classes (the F1
    `detection_metrics` reports: one count of TP, FP and FN), to choose on train scenes for test ones.

    F1 = 2 TP / (D + G), with D the detections kept and G the counted ground truth. For a fixed value
    F the best cut of each class is independent: the one maximising 2 TP_c - F D_c. Dinkelbach's
    method for a ratio: recompute F at those cuts and cut again until F stops rising; each round
    raises F and the cuts are finite, so it ends at the highest F1 that per-class cuts reach. A class
    keeps the highest of its best cuts (fewest detections) on ties; a class none of whose detections
    count gets `fallback` (a class with no detection cannot be chosen for).
    """
    images = _checked(ground_truth, detections, min_area, None)
    counted = _counted(images, min_area)
    scores, outcomes, _ = _matching(images, min_area)
    classes = _detection_classes(images, num_classes)
    thresholds = np.full(num_classes, float(fallback))
    options = {}  # class -> (its thresholds, TP and detections kept at each): "keep none" first where it can be
    for c in np.unique(classes[outcomes != _IGNORED]):
        mine = classes == c
        candidates, tp, n = _cuts(scores[mine], outcomes[mine])
        if candidates[0] < 1.0:  # none kept: a threshold just above the class's top score (scores are float32)
            candidates = np.r_[np.nextafter(np.float32(candidates[0]), np.float32(np.inf)), candidates]
            tp, n = np.r_[0, tp], np.r_[0, n]
        options[int(c)] = candidates, tp, n
    f1, cut = -1.0, {}
    for _ in range(len(scores) + 1):  # each round raises F strictly, so this bound is never reached
        new_cut = {c: int(np.argmax(2 * tp - f1 * n)) for c, (_, tp, n) in options.items()}
        total_tp = sum(int(options[c][1][k]) for c, k in new_cut.items())
        total_n = sum(int(options[c][2][k]) for c, k in new_cut.items())
        new_f1 = 2 * total_tp / (total_n + counted)
        if new_f1 <= f1:
            break
        f1, cut = new_f1, new_cut
    for c, k in cut.items():
        thresholds[c] = options[c][0][k]
    return tuple(map(float, thresholds))


def _detection_classes(images: list[_Image], num_classes: int) -> np.ndarray:
    """Every detection's class id, in `_matching`'s order; ValueError for one beyond `num_classes`."""
    classes = np.concatenate([np.zeros(0, np.int64), *(im.det_class for im in images)])
    if len(classes) and classes.max() >= num_classes:
        raise ValueError(f"a detection of class {classes.max()} has no threshold: beyond the {num_classes} classes")
    return classes


def _cuts(scores: np.ndarray, outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cuts of these detections by score, highest first, over the ones that count (not ignored):
    each cut's threshold (a score: equal scores are cut together), and the TP and detections it keeps."""
    counts = outcomes != _IGNORED
    scores, outcomes = scores[counts], outcomes[counts]
    order = np.argsort(-scores, kind="mergesort")
    scores = scores[order]
    tp = np.cumsum(outcomes[order] == _TP)
    last_of_each_score = np.r_[scores[1:] != scores[:-1], True]
    return scores[last_of_each_score], tp[last_of_each_score], np.flatnonzero(last_of_each_score) + 1


def _checked(
    ground_truth: Sequence[np.ndarray],
    detections: Sequence[np.ndarray],
    min_area: int,
    class_names: Sequence[str] | None,
) -> list[_Image]:
    """The inputs as `_Image`s, or a ValueError that says which array (and row) is wrong and how."""
    if len(ground_truth) != len(detections):
        raise ValueError(
            f"ground_truth has {len(ground_truth)} images but detections has {len(detections)}; "
            "they must list the same images in the same order"
        )
    if min_area < 0:
        raise ValueError(f"min_area must be >= 0, got {min_area}")
    n_classes = None if class_names is None else len(class_names)
    images = []
    for i, (gt, det) in enumerate(zip(ground_truth, detections)):
        gt = _table(f"ground_truth[{i}]", gt, BOX_COLUMNS)
        det = _table(f"detections[{i}]", det, DETECTION_COLUMNS)
        if not np.issubdtype(gt.dtype, np.integer):
            raise ValueError(f"ground_truth[{i}]: expected integer boxes (int32 BOX_COLUMNS), got dtype {gt.dtype}")
        if not np.issubdtype(det.dtype, np.floating) and not np.issubdtype(det.dtype, np.integer):
            raise ValueError(f"detections[{i}]: expected a real-valued array (float32), got dtype {det.dtype}")
        det = det.astype(np.float64)
        bad = np.argwhere(~np.isfinite(det))
        if len(bad):
            row, column = bad[0]
            raise ValueError(f"detections[{i}] row {row}: {DETECTION_COLUMNS[column]} is {det[row, column]}")
        bad = np.flatnonzero(det[:, D_CLASS_ID] != np.round(det[:, D_CLASS_ID]))
        if len(bad):
            raise ValueError(f"detections[{i}] row {bad[0]}: class_id {det[bad[0], D_CLASS_ID]} is not a whole number")
        gt_xywh = _xywh(f"ground_truth[{i}]", gt[:, [X1, Y1, X2, Y2]].astype(np.float64))
        det_xywh = _xywh(f"detections[{i}]", det[:, [D_X1, D_Y1, D_X2, D_Y2]])
        gt_class, det_class = gt[:, CLASS_ID].astype(np.int64), det[:, D_CLASS_ID].astype(np.int64)
        _check_classes(f"ground_truth[{i}]", gt_class, n_classes)
        _check_classes(f"detections[{i}]", det_class, n_classes)
        ignored = gt_xywh[:, 2] * gt_xywh[:, 3] < min_area
        images.append(_Image(gt_class, gt_xywh, ignored, det_class, det_xywh, det[:, D_SCORE]))
    return images


def _counted(images: list[_Image], min_area: int) -> int:
    """How many ground-truth boxes count (are not ignored); raises when none does: AP and recall need one."""
    counted = sum(int((~im.gt_ignored).sum()) for im in images)
    if counted == 0:
        raise ValueError(f"no ground-truth box with area >= min_area={min_area} to evaluate against")
    return counted


def _table(name: str, array: np.ndarray, columns: tuple[str, ...]) -> np.ndarray:
    if not isinstance(array, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(array).__name__}")
    if array.ndim != 2 or array.shape[1] != len(columns):
        raise ValueError(f"{name}: expected shape (N, {len(columns)}) with columns {columns}, got {array.shape}")
    return array


def _xywh(name: str, x1y1x2y2: np.ndarray) -> np.ndarray:
    """[x1, y1, x2, y2] -> COCO's [x, y, w, h]; exclusive ends make w = x2 - x1 with no +1."""
    xywh = np.concatenate([x1y1x2y2[:, :2], x1y1x2y2[:, 2:] - x1y1x2y2[:, :2]], axis=1)
    empty = np.flatnonzero((xywh[:, 2] <= 0) | (xywh[:, 3] <= 0))
    if len(empty):
        x1, y1, x2, y2 = x1y1x2y2[empty[0]].tolist()
        raise ValueError(
            f"{name} row {empty[0]}: empty box (x1, y1, x2, y2) = ({x1}, {y1}, {x2}, {y2}); need x2 > x1, y2 > y1"
        )
    return xywh


def _check_classes(name: str, class_id: np.ndarray, n_classes: int | None) -> None:
    bad = np.flatnonzero((class_id < 0) | (n_classes is not None and class_id >= n_classes))
    if len(bad):
        known = "" if n_classes is None else f" (class_names has {n_classes})"
        raise ValueError(f"{name} row {bad[0]}: class_id {class_id[bad[0]]} out of range{known}")


def _coco_evaluation(images: list[_Image], min_area: int) -> COCOeval:
    """COCOeval at IoU 0.5 over in-memory COCO objects, ground truth below `min_area` out of its area range."""
    image_ids = [{"id": i} for i in range(len(images))]
    classes = sorted({int(c) for im in images for c in (*im.gt_class, *im.det_class)})
    categories = [{"id": c} for c in classes]
    gt_annotations, dt_annotations = [], []
    for i, im in enumerate(images):
        for c, box in zip(im.gt_class, im.gt_xywh.tolist()):
            gt_annotations.append(_annotation(len(gt_annotations) + 1, i, int(c), box))
        for c, box, score in zip(im.det_class, im.det_xywh.tolist(), im.det_score.tolist()):
            dt_annotations.append({**_annotation(len(dt_annotations) + 1, i, int(c), box), "score": score})
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools reports its progress on stdout
        evaluation = COCOeval(
            _coco(image_ids, categories, gt_annotations), _coco(image_ids, categories, dt_annotations), "bbox"
        )
        p = evaluation.params
        p.iouThrs = np.array([IOU_THRESHOLD])
        p.areaRng, p.areaRngLbl = [[float(min_area), math.inf]], ["all"]
        p.maxDets = [max([1, *(len(im.det_score) for im in images)])]
        evaluation.evaluate()
        evaluation.accumulate()
    return evaluation


def _annotation(annotation_id: int, image_id: int, category_id: int, xywh: list[float]) -> dict:
    # ids start at 1: COCOeval marks "unmatched" with id 0
    return {
        "id": annotation_id,
        "image_id": image_id,
        "category_id": category_id,
        "bbox": xywh,
        "area": xywh[2] * xywh[3],
        "iscrowd": 0,
    }


def _coco(images: list[dict], categories: list[dict], annotations: list[dict]) -> COCO:
    coco = COCO()
    coco.dataset = {"images": images, "categories": categories, "annotations": annotations}
    coco.createIndex()
    return coco


def _matching(images: list[_Image], min_area: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Every detection's score and outcome (_TP, _FP, _IGNORED) at IoU 0.5, as COCOeval.evaluateImg decides
    it, and per image the ground-truth row each detection took (-1: none)."""
    scores, outcomes, matched = [], [], []
    for im in images:
        outcome = np.full(len(im.det_score), _FP, dtype=np.int8)
        outcome[im.det_xywh[:, 2] * im.det_xywh[:, 3] < min_area] = _IGNORED  # stays so unless matched
        took = np.full(len(im.det_score), -1, dtype=np.int64)
        for c in np.unique(im.det_class):
            dets = np.flatnonzero(im.det_class == c)
            dets = dets[np.argsort(-im.det_score[dets], kind="mergesort")]
            gts = np.flatnonzero(im.gt_class == c)
            gts = gts[np.argsort(im.gt_ignored[gts], kind="mergesort")]  # counted boxes first
            if len(gts) == 0:
                continue
            ious = mask_utils.iou(im.det_xywh[dets], im.gt_xywh[gts], np.zeros(len(gts), dtype=np.uint8))
            ignored, taken = im.gt_ignored[gts], np.zeros(len(gts), dtype=bool)
            for d, iou in zip(dets, ious):
                free = ~taken & (iou >= IOU_THRESHOLD)
                for pool in (free & ~ignored, free & ignored):
                    if pool.any():
                        # the best IoU, the last box among equals, as COCOeval's loop picks it
                        best = np.flatnonzero(pool & (iou == iou[pool].max()))[-1]
                        taken[best] = True
                        outcome[d] = _IGNORED if ignored[best] else _TP
                        took[d] = gts[best]
                        break
        scores.append(im.det_score)
        outcomes.append(outcome)
        matched.append(took)
    return (
        np.concatenate([np.zeros(0), *scores]),
        np.concatenate([np.zeros(0, dtype=np.int8), *outcomes]),
        matched,
    )


def size_bin(boxes: np.ndarray, columns: tuple[int, int, int, int] = (X1, Y1, X2, Y2)) -> np.ndarray:
    """The `SIZE_EDGES` bin of each box row by its area; `columns` are where its x1, y1, x2, y2 are
    (ground-truth rows by default; `D_X1, D_Y1, D_X2, D_Y2` for detections)."""
    x1, y1, x2, y2 = columns
    return np.searchsorted(SIZE_EDGES, (boxes[:, x2] - boxes[:, x1]) * (boxes[:, y2] - boxes[:, y1]), side="right")


def size_bin_names() -> list[str]:
    sides = [f"{math.isqrt(a)}x{math.isqrt(a)}" for a in SIZE_EDGES]
    return [f"<{sides[0]}", *(f"{a}-{b}" for a, b in zip(sides, sides[1:])), f">={sides[-1]}"]


def by_size(
    ground_truth: Sequence[np.ndarray], detections: Sequence[np.ndarray], score_threshold: Threshold, num_classes: int
) -> list[dict]:
    """Recall per size bin of the ground-truth boxes and precision per size bin of the detections kept
    at `score_threshold`, matched as F1 counts them (every box counted): where a detector's F1 is lost."""
    kept = [above_threshold(d, score_threshold, num_classes) for d in detections]
    bins = len(SIZE_EDGES) + 1
    boxes, found, detected, hits = (np.zeros(bins, np.int64) for _ in range(4))
    for gt, det, took in zip(ground_truth, kept, match_detections(ground_truth, kept)):
        hit = np.zeros(len(gt), dtype=bool)
        hit[took[took >= 0]] = True
        gt_bin = size_bin(gt)
        boxes += np.bincount(gt_bin, minlength=bins)
        found += np.bincount(gt_bin[hit], minlength=bins)
        det_bin = size_bin(det, (D_X1, D_Y1, D_X2, D_Y2))
        detected += np.bincount(det_bin, minlength=bins)
        hits += np.bincount(det_bin[took >= 0], minlength=bins)
    return [
        {
            "size": name,
            "ground_truth": int(boxes[k]),
            "found": int(found[k]),
            "recall": float(found[k] / boxes[k]) if boxes[k] else 0.0,
            "detections": int(detected[k]),
            "true_positives": int(hits[k]),
            "precision": float(hits[k] / detected[k]) if detected[k] else 0.0,
        }
        for k, name in enumerate(size_bin_names())
    ]


def match_detections(ground_truth: Sequence[np.ndarray], detections: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Per image, the ground-truth row each detection matched at IoU >= 0.5 (-1: none), by the matching
    F1 counts with (greedy by score, so cutting at a threshold keeps the matches above it)."""
    return _matching(_checked(ground_truth, detections, 0, None), 0)[2]
