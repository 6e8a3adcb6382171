"""Success of two rows per target class (or scene) in one room type, from their cells' episodes.npz (cells written
since the files keep each episode's scene and target). Prints a markdown table; --json writes it.

    .venv/bin/python docs/evidence/issue10/grid_5m/breakdown.py --room bedroom --seed 1 \
        --json docs/evidence/issue10/grid_5m/bedroom-by-target-seed1.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ctxnav.reproduce.results import OUTCOMES, read_episodes
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE

HERE = Path(__file__).resolve().parent


def breakdown(folder: Path, split: str, room: str, by: str) -> dict[str, dict]:
    """Per target class (by="targets") or scene (by="scenes") of one room type: episodes, success %, SPL,
    done and lost failures %."""
    episodes = read_episodes(folder, split, "done")
    if episodes is None or getattr(episodes, by) is None:
        raise SystemExit(f"{folder}: no episodes with their {by} for {split} (a cell written before they were kept?)")
    rows = {}
    in_room, keys = episodes.rooms == room, getattr(episodes, by)
    for target in sorted(set(keys[in_room])):
        chosen = in_room & (keys == target)
        outcome = episodes.outcome[chosen]
        rows[str(target)] = {
            "episodes": int(chosen.sum()),
            "success": 100.0 * float(episodes.success[chosen].mean()),
            "spl": 100.0 * float(episodes.spl[chosen].mean()),
            "done_failures": 100.0 * float(np.mean(outcome == OUTCOMES.index(DONE_FAILURE))),
            "lost_failures": 100.0 * float(np.mean(outcome == OUTCOMES.index(LOST_FAILURE))),
        }
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--room", default="bedroom", help="room type to break down")
    parser.add_argument("--seed", type=int, default=1, help="seed of both cells")
    parser.add_argument("--by", choices=("targets", "scenes"), default="targets", help="what to break down by")
    parser.add_argument("--split", default="unseen_scenes_known_targets", help="evaluation split")
    parser.add_argument("--rows", nargs=2, default=["ours_grid", "ours_grid_no_context"], help="the two rows compared")
    parser.add_argument("--cells", type=Path, default=HERE / "cells", help="folder of the rows' cells")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    first, second = (
        breakdown(args.cells / row / f"seed{args.seed}", args.split, args.room, args.by) for row in args.rows
    )
    print(f"{args.room}, {args.split}, with Done, seed {args.seed}: success % (done / lost failures %)\n")
    print(f"| {args.by[:-1]} | episodes | {args.rows[0]} | {args.rows[1]} | difference |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for target in sorted(first, key=lambda t: first[t]["success"] - second[t]["success"]):
        a, b = first[target], second[target]
        cells = (f"{r['success']:.1f} ({r['done_failures']:.0f} / {r['lost_failures']:.0f})" for r in (a, b))
        print(f"| {target} | {a['episodes']} | {' | '.join(cells)} | {a['success'] - b['success']:+.1f} |")
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "room": args.room,
                    "split": args.split,
                    "seed": args.seed,
                    "by": args.by,
                    **dict(zip(args.rows, (first, second))),
                },
                indent=1,
            )
            + "\n"
        )


if __name__ == "__main__":
    main()
