"""Detectors: what the agent *detects* in a view, as opposed to what the world knows is there.

The context grid and the policies only ever see a detector's boxes (columns as in
`ctxnav.world.boxes.BOX_COLUMNS`). Ground truth is the paper's "Ours (GT)"; a learned detector
(the paper's YOLOv3) implements the same protocol from RGB and plugs in without the task, the
policy or the services changing. Success is always judged on ground truth by the task.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ctxnav.world.scene import Scene


class Detector(Protocol):
    def detect(self, scene: Scene, state: int) -> np.ndarray:
        """Boxes (N, 7) int32 for `state` of `scene` (ground truth: largest first; learned: best score first)."""
        ...

    def add_scene(self, scene: Scene) -> None:
        """Get ready to detect in `scene` (a learned detector labels all its states now, not mid-episode)."""
        ...

    def drop_scene(self, scene: Scene) -> None:
        """Forget what is held for `scene` (a rotating pool evicted it)."""
        ...


class GroundTruthDetector:
    """The renderer's own instance boxes (memoised per state by the scene)."""

    def detect(self, scene: Scene, state: int) -> np.ndarray:
        return scene.boxes(state)

    def add_scene(self, scene: Scene) -> None:
        """Nothing to prepare: the scene's boxes are observed with the scene."""

    def drop_scene(self, scene: Scene) -> None:
        """Nothing to forget: the scene memoises its own boxes."""
