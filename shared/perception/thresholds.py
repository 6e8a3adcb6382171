"""A detector's score threshold: one for every class, or one per class.

Why per class: a small class (forks, pens) scores lower than a large one at the same chance of being
right, so one threshold trades the small classes' recall against the large classes' precision; one
threshold per class, chosen on the train frames (`metrics.best_f1_class_thresholds`), need not.
A threshold is a float in (0, 1] or a sequence of such floats indexed by class id.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Threshold = float | Sequence[float]  # one score threshold for every class, or one per class id


def class_thresholds(threshold: Threshold, num_classes: int) -> np.ndarray:
    """`threshold` as one float64 per class; ValueError unless every value is in (0, 1] and a
    per-class threshold has exactly `num_classes` values."""
    values = np.full(num_classes, threshold, np.float64) if np.isscalar(threshold) else np.asarray(threshold, float)
    if values.shape != (num_classes,):
        raise ValueError(f"a per-class threshold needs {num_classes} values (one per class), got shape {values.shape}")
    bad = np.flatnonzero(~((values > 0) & (values <= 1)))  # NaN fails both comparisons
    if len(bad):
        raise ValueError(f"a detection threshold must be in (0, 1], got {values[bad[0]]} (class {bad[0]})")
    return values


def describe(threshold: Threshold) -> str:
    """A short text for tables and logs: the one value, or the spread of the per-class ones."""
    if np.isscalar(threshold):
        return f"{float(threshold):.3f}"
    values = np.asarray(threshold, float)
    return f"per class ({values.min():.3f}-{values.max():.3f}, median {np.median(values):.3f})"
