"""Training curves of float32 and bfloat16 learner products side by side, on frames, as one PNG:
`.venv/bin/python docs/evidence/issue10/products/compare_curves.py OUT.png LABEL=RUN_DIR...`
(each RUN_DIR a `ctxnav train` run folder with its curve.jsonl). Each run's success and SPL (over the
training episodes of the last log interval) are interpolated onto a common grid of frames."""

import json
import sys
from pathlib import Path

import numpy as np

from ctxnav.learning.plots import Line, curve_image
from ctxnav.storage import write_image

COLOURS = [(60, 160, 60), (200, 90, 40), (40, 40, 200), (150, 60, 150)]


def main() -> None:
    out, runs = sys.argv[1], [arg.split("=", 1) for arg in sys.argv[2:]]
    curves = {label: [json.loads(s) for s in (Path(d) / "curve.jsonl").read_text().splitlines()] for label, d in runs}
    end = min(c[-1]["frames"] for c in curves.values())
    frames = np.linspace(0, end, 60)
    points = [{"frames": float(f)} for f in frames]
    lines = []
    for k, (label, curve) in enumerate(curves.items()):
        x = [p["frames"] for p in curve]
        for key, name, dashed in (("success", "success", False), ("spl", "SPL", True)):
            values = np.interp(frames, x, [p[key] for p in curve])
            for point, v in zip(points, values):
                point[f"{label}_{key}"] = float(v)
            lines.append(Line(f"{label}_{key}", f"{name} {label}", COLOURS[k % len(COLOURS)], dashed=dashed))
    title = "training episodes: " + ", ".join(curves)
    write_image(out, curve_image(points, title, tuple(lines), x_key="frames", x_unit=(1e3, "thousand frames")))


if __name__ == "__main__":
    main()
