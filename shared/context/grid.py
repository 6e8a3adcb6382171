"""The context grid (paper section IV): where in the view things similar to the target are.

Each box centre (x, y) falls in cell (floor(S * y / H), floor(S * x / W)), clipped to the grid
(the public code's int(x * 15 / W) almost never used the last row and column). The cell takes
the largest max(0, cosine(detected class, target class)) of the boxes in it; the target's own
boxes give exactly 1. "Without context" keeps only the target's boxes. A history of the last
few grids is stacked so the policy sees motion (the public code used only the current grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctxnav.world.boxes import CLASS_ID, X1, X2, Y1, Y2


@dataclass(frozen=True)
class GridConfig:
    """Context grid settings. Defaults: paper section IV (16x16) and III-B (4 stacked frames).

    `history` also sets how many frames of CNN features are stacked; recurrent policies see one.
    Whether other classes' similarities are drawn ("w/o context") comes with the model's name.
    """

    size: int = 16  # cells per side
    history: int = 4  # grids stacked per observation (1 reproduces the public code)

    def __post_init__(self) -> None:
        if not 2 <= self.size <= 256:
            raise ValueError(f"grid.size must be in 2..256, got {self.size}")
        if not 1 <= self.history <= 64:
            raise ValueError(f"grid.history must be in 1..64, got {self.history}")


def target_similarity(cosine: np.ndarray, target: int, with_context: bool = True) -> np.ndarray:
    """Per-class cell values for one target: max(0, cosine) with the target itself at 1, or,
    without context, 1 for the target and 0 for everything else."""
    if with_context:
        values = np.clip(cosine[target], 0.0, 1.0).astype(np.float32)
    else:
        values = np.zeros(cosine.shape[0], dtype=np.float32)
    values[target] = 1.0
    return values


def _cells(boxes: np.ndarray, width: int, height: int, size: int) -> np.ndarray:
    """The flat cell index of each box centre."""
    rows = np.minimum((size * (boxes[:, Y1] + boxes[:, Y2])) // (2 * height), size - 1)
    cols = np.minimum((size * (boxes[:, X1] + boxes[:, X2])) // (2 * width), size - 1)
    return rows * size + cols


def build_grid(
    boxes: np.ndarray, similarity: np.ndarray, width: int, height: int, size: int = 16, out: np.ndarray | None = None
) -> np.ndarray:
    """The (size, size) float32 grid of one view's boxes, given per-class `similarity` values."""
    grid = np.zeros((size, size), np.float32) if out is None else out
    if out is not None:
        grid.fill(0.0)
    if len(boxes) == 0:
        return grid
    np.maximum.at(grid.reshape(-1), _cells(boxes, width, height, size), similarity[boxes[:, CLASS_ID]])
    return grid


def nearness(distance: np.ndarray) -> np.ndarray:
    """1 / (1 + metres): 1 at the agent, 0.5 at the paper's 1 m visibility range, towards 0 far away;
    finest where Done is decided (an empty cell is 0: nothing there)."""
    return (1.0 / (1.0 + np.maximum(distance, 0.0))).astype(np.float32)


def build_depth_grid(boxes: np.ndarray, distances: np.ndarray, width: int, height: int, size: int = 16) -> np.ndarray:
    """The depth channel (paper V-C's named future work for done failures): per cell, the `nearness`
    of the nearest object whose box centre falls there; `distances` (N,) metres to each box's object."""
    grid = np.zeros((size, size), np.float32)
    if len(boxes):
        np.maximum.at(grid.reshape(-1), _cells(boxes, width, height, size), nearness(distances))
    return grid


class GridStack:
    """The last `history` grids of each of `n` parallel episodes, oldest first, as one array
    (n, history, size, size). A new episode starts with its first grid repeated, so a stack
    never mixes two episodes' views."""

    def __init__(self, n: int, history: int, size: int) -> None:
        self.grids = np.zeros((n, history, size, size), np.float32)

    def reset(self, i: int, grid: np.ndarray) -> None:
        self.grids[i] = grid

    def push(self, i: int, grid: np.ndarray) -> None:
        self.grids[i, :-1] = self.grids[i, 1:]
        self.grids[i, -1] = grid
