"""Does a target's neighbourhood in the spatial embedding predict what context does for it? For each target of
by-targets.json (breakdown.py's output): the context row's success minus the target-only row's, mean over the
seeds there, against three figures of the target's room type (the other classes there, weighted by their
expected count in the class table): the mean cosine to the target, the largest, and the expected number of
objects above 0.6. Prints one line a target and the Spearman correlations.

    .venv/bin/python docs/evidence/issue10/grid_5m/cosines.py
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from ctxnav.context.embeddings import EmbeddingConfig, class_row, cosine_table, load_embedding
from ctxnav.world.classes import CLASSES

HERE = Path(__file__).resolve().parent


def main() -> None:
    record = json.loads((HERE / "by-targets.json").read_text())
    context, target_only = record["rows"]
    cosine = cosine_table(load_embedding(replace(EmbeddingConfig(), name="spatial")).vectors)
    lines = []
    for room in next(iter(record["seeds"].values())):
        present = {c.name: c.rooms[room].probability * (c.rooms[room].low + c.rooms[room].high) / 2
                   for c in CLASSES if room in c.rooms}  # fmt: skip
        for target in next(iter(record["seeds"].values()))[room][context]:
            gain = np.mean([s[room][context][target]["success"] - s[room][target_only][target]["success"]
                            for s in record["seeds"].values()])  # fmt: skip
            others = [name for name in present if name != target]
            cos = np.array([cosine[class_row(target), class_row(name)] for name in others])
            count = np.array([present[name] for name in others])
            lines.append(
                (target, room, gain, (count * cos).sum() / count.sum(), cos.max(), (count * (cos > 0.6)).sum())
            )
    for line in sorted(lines, key=lambda x: x[2]):
        target, room, gain, mean, largest, above = line
        print(f"{target:14} {room:12} context {gain:+6.1f} points | mean cosine {mean:.2f}, largest {largest:.2f},"
              f" objects above 0.6 {above:.1f}")  # fmt: skip
    figures = np.array([line[2:] for line in lines])
    for k, name in enumerate(("mean cosine", "largest cosine", "objects above 0.6"), start=1):
        rho, p = spearmanr(figures[:, 0], figures[:, k])
        print(f"Spearman, gain against {name}: {rho:+.2f} (p {p:.2f}, {len(lines)} targets)")


if __name__ == "__main__":
    main()
