"""A learning-curve picture (success and SPL against training time), drawn with OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

_FONT = cv2.FONT_HERSHEY_SIMPLEX


def curve_image(points: list[dict], title: str, width: int = 720, height: int = 360) -> np.ndarray:
    """BGR image of `success` and `spl` (0..1) over `seconds` from `curve.jsonl` points."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 60, 20, 40, 50
    w, h = width - left - right, height - top - bottom
    t_max = max(p["seconds"] for p in points) or 1.0

    def xy(t: float, v: float) -> tuple[int, int]:
        return int(left + w * t / t_max), int(top + h * (1.0 - v))

    for v in np.linspace(0, 1, 6):
        cv2.line(img, xy(0, v), xy(t_max, v), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.1f}", (10, xy(0, v)[1] + 4), _FONT, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    for m in range(0, int(t_max // 60) + 1, max(1, int(t_max // 60) // 10)):
        x = xy(m * 60, 0)[0]
        cv2.putText(img, f"{m}", (x - 4, height - bottom + 18), _FONT, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.putText(img, "minutes", (width // 2 - 30, height - 12), _FONT, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + w, top + h), (120, 120, 120), 1)
    for key, colour in (("success", (60, 160, 60)), ("spl", (200, 90, 40))):
        line = np.array([xy(p["seconds"], p[key]) for p in points], np.int32)
        cv2.polylines(img, [line], False, colour, 2, cv2.LINE_AA)
        cv2.putText(
            img, key, (line[-1][0] - 60, line[-1][1] + (18 if key == "spl" else -8)), _FONT, 0.5, colour, 1, cv2.LINE_AA
        )
    cv2.putText(img, title, (left, 24), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img
