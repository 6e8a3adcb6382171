"""The generalisation figure from the runs of scaling.sh: success and SPL on the unseen test scenes
(known and unseen targets, with the Done signal; the paper's average over room types) against the
number of train scenes per room type. Writes scaling.json and scaling.png beside this file.

Usage: .venv/bin/python docs/evidence/issue9/scaling_report.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ctxnav.learning.plots import Line, curve_image
from ctxnav.storage import write_image, write_json

HERE = Path(__file__).parent
RUNS = Path("runs")
SPLITS = {"known": "unseen_scenes_known_targets", "unseen": "unseen_scenes_unseen_targets"}


def row(run: Path) -> dict:
    record = json.loads((run / "final" / "results.jsonl").read_text().splitlines()[-1])
    wall = json.loads((run / "final" / "wall.json").read_text())
    out = {"train_scenes": wall["train_scenes"], "weights_frames": record["frames"], **wall}
    for name, split in SPLITS.items():
        rooms = record["results"][split]["done"]["rooms"]
        for measure in ("success", "spl"):
            out[f"{name}_{measure}"] = float(np.mean([r[measure] for r in rooms.values()]))
            out[f"{name}_{measure}_rooms"] = {room: r[measure] for room, r in rooms.items()}
    return out


def main() -> None:
    rows = sorted((row(run) for run in RUNS.glob("scaling-*") if (run / "final" / "wall.json").exists()),
                  key=lambda r: r["train_scenes"])  # fmt: skip
    write_json(HERE / "scaling.json", rows)
    lines = (
        Line("known_success", "success, known targets", (60, 160, 60), 3),
        Line("known_spl", "SPL, known targets", (60, 160, 60), 1),
        Line("unseen_success", "success, unseen targets", (40, 40, 200), 3),
        Line("unseen_spl", "SPL, unseen targets", (40, 40, 200), 1),
    )
    points = [{**r, "log2_n": float(np.log2(r["train_scenes"]))} for r in rows]
    title = "ours_grid on unseen test scenes vs log2(train scenes per room type)"
    write_image(HERE / "scaling.png", curve_image(points, title, lines, x_key="log2_n", x_unit=(1.0, "log2 N")))
    for r in rows:
        print(
            f"N={r['train_scenes']:>4}: known {100 * r['known_success']:.1f}% / {100 * r['known_spl']:.1f},"
            f" unseen {100 * r['unseen_success']:.1f}% / {100 * r['unseen_spl']:.1f};"
            f" train {r['train_s']} s, eval {r['eval_s']} s"
        )


if __name__ == "__main__":
    main()
