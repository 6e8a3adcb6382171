"""Ground-truth bounding boxes of the instances seen in one view, read off the segmentation.

A box array has one row per detected instance, int32 columns `BOX_COLUMNS`. Coordinates are
pixels with x1 <= x < x2 and y1 <= y < y2 (exclusive ends), so (x2 - x1) * (y2 - y1) is the box
area; `pixels` is how many pixels of the instance are actually visible. Rows are sorted by
pixel count, largest first.
"""

from __future__ import annotations

import numpy as np

BOX_COLUMNS = ("instance", "class_id", "x1", "y1", "x2", "y2", "pixels")
INSTANCE, CLASS_ID, X1, Y1, X2, Y2, PIXELS = range(len(BOX_COLUMNS))


def empty_boxes() -> np.ndarray:
    return np.zeros((0, len(BOX_COLUMNS)), dtype=np.int32)


def boxes_from_segmentation(instance: np.ndarray, class_of_instance: np.ndarray) -> np.ndarray:
    """Ground-truth boxes from a per-pixel instance map (-1: nothing), sorted by pixel count."""
    h, w = instance.shape
    flat = instance.ravel()
    idx = np.flatnonzero(flat >= 0)
    if len(idx) == 0:
        return empty_boxes()
    ids = flat[idx]
    order = np.argsort(ids, kind="stable")
    ids, idx = ids[order], idx[order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    ys, xs = np.divmod(idx, w)
    counts = np.diff(np.r_[starts, len(ids)])
    out = np.empty((len(starts), len(BOX_COLUMNS)), dtype=np.int32)
    out[:, INSTANCE] = ids[starts]
    out[:, CLASS_ID] = class_of_instance[ids[starts]]
    out[:, X1] = np.minimum.reduceat(xs, starts)
    out[:, Y1] = np.minimum.reduceat(ys, starts)
    out[:, X2] = np.maximum.reduceat(xs, starts) + 1
    out[:, Y2] = np.maximum.reduceat(ys, starts) + 1
    out[:, PIXELS] = counts
    return out[np.argsort(-counts, kind="stable")]
