"""Success of two rows per target class (or scene) of each room type, from their cells' episodes.npz (cells
written since the files keep each episode's scene and target), seed beside seed, to tell which targets carry
a room's ordering. Prints markdown tables; --json writes the figures.

    .venv/bin/python docs/evidence/issue10/grid_5m/breakdown.py --seeds 1 2 \
        --json docs/evidence/issue10/grid_5m/by-targets.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ctxnav.reproduce.results import OUTCOMES, read_episodes
from ctxnav.world.classes import ROOM_TYPES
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
    parser.add_argument("--rooms", nargs="+", default=list(ROOM_TYPES), help="room types to break down")
    parser.add_argument("--seeds", nargs="+", type=int, default=[1], help="seeds of both rows' cells")
    parser.add_argument("--by", choices=("targets", "scenes"), default="targets", help="what to break down by")
    parser.add_argument("--split", default="unseen_scenes_known_targets", help="evaluation split")
    parser.add_argument("--rows", nargs=2, default=["ours_grid", "ours_grid_no_context"], help="the two rows compared")
    parser.add_argument("--cells", type=Path, default=HERE / "cells", help="folder of the rows' cells")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    figures = {
        seed: {
            room: {row: breakdown(args.cells / row / f"seed{seed}", args.split, room, args.by) for row in args.rows}
            for room in args.rooms
        }
        for seed in args.seeds
    }
    first, second = args.rows
    print(f"{args.split}, with Done: success % of {first} and {second} (done / lost failures %), per seed\n")
    for room in args.rooms:
        print(
            f"{room}\n\n| {args.by[:-1]} | "
            + " | ".join(f"seed {s}: {first} | {second} | difference" for s in args.seeds)
            + " |"
        )
        print("| --- |" + " ---: | ---: | ---: |" * len(args.seeds))
        for key in figures[args.seeds[0]][room][first]:
            cells = []
            for seed in args.seeds:
                a, b = (figures[seed][room][row][key] for row in args.rows)
                cells += [f"{r['success']:.1f} ({r['done_failures']:.0f} / {r['lost_failures']:.0f})" for r in (a, b)]
                cells.append(f"{a['success'] - b['success']:+.1f}")
            print(f"| {key} | {' | '.join(cells)} |")
        print()
    if args.json:
        record = {"split": args.split, "by": args.by, "rows": args.rows, "seeds": figures}
        args.json.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
