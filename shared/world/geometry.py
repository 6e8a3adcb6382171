"""Small geometric helpers on axis-aligned rectangles and boxes, vectorised with numpy."""

from __future__ import annotations

import numpy as np

OVERLAP_TOLERANCE = 1e-3  # metres; boxes that merely touch (a cup on a table) do not overlap


def point_rect_distance(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Horizontal distance from each point (P, 2) to each rectangle (R, 4: x0, y0, x1, y1) -> (P, R)."""
    px = points[:, 0:1]
    py = points[:, 1:2]
    dx = np.maximum(np.maximum(rects[None, :, 0] - px, 0.0), px - rects[None, :, 2])
    dy = np.maximum(np.maximum(rects[None, :, 1] - py, 0.0), py - rects[None, :, 3])
    return np.hypot(dx, dy)


def rect_rect_distance(a: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """Gap between rectangle `a` (4,) and each of `rects` (R, 4); 0 where they touch or overlap."""
    dx = np.maximum(np.maximum(rects[:, 0] - a[2], a[0] - rects[:, 2]), 0.0)
    dy = np.maximum(np.maximum(rects[:, 1] - a[3], a[1] - rects[:, 3]), 0.0)
    return np.hypot(dx, dy)


def boxes_overlap(a: np.ndarray, boxes: np.ndarray, tolerance: float = OVERLAP_TOLERANCE) -> np.ndarray:
    """Whether box `a` (6: x0, y0, z0, x1, y1, z1) interpenetrates each of `boxes` (N, 6)."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=bool)
    lo = np.maximum(a[:3], boxes[:, :3])
    hi = np.minimum(a[3:], boxes[:, 3:])
    return np.all(hi - lo > tolerance, axis=1)
