"""Row results: what a cell of the reproduction (or any other command that adds a row, such as a
human-play report or a learned detector's evaluation) writes for the report to read.

A result is a folder holding `result.json` (the row's label, seed, evaluation summaries, budget,
command, machine, wall times) and `episodes.npz` (every evaluated episode's room type, success, SPL
term, outcome, scene and target, per split and mode), so the report can put bootstrap intervals on any
figure and a reader can break a row down by scene or target. The report
takes every `result.json` under the run folder, whoever wrote it.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ctxnav.evaluation import VALIDATION
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.storage import CacheError, read_npz, write_json, write_npz
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS

RESULT_FILE, EPISODES_FILE = "result.json", "episodes.npz"
OFFERED_FILE = "final-offered.json"  # in a trained cell: its final weights scored on the validation scenes as the
# evaluator scores them (the training often ends while the evaluator is mid-way), then offered to its best.pt
RESULT_FORMAT = 1  # bump when the layout of result.json or episodes.npz changes
OUTCOMES = (SUCCESS, DONE_FAILURE, LOST_FAILURE)
Played = dict[str, dict[str, list[EpisodeStats]]]  # split -> mode -> episodes
REQUIRED, DETAILS = ("rooms", "success", "spl", "outcome"), ("scenes", "targets")  # episodes.npz's arrays


@dataclass(frozen=True)
class Episodes:
    """One split and mode's evaluated episodes as arrays, for intervals."""

    rooms: np.ndarray  # (n,) str: room type of each episode
    success: np.ndarray  # (n,) bool
    spl: np.ndarray  # (n,) float: the episode's SPL term
    outcome: np.ndarray  # (n,) int: index into OUTCOMES
    scenes: np.ndarray | None = None  # (n,) str: scene name of each episode (None: written before they were kept)
    targets: np.ndarray | None = None  # (n,) str: target class of each episode (None: as `scenes`)

    @classmethod
    def of(cls, stats: Iterable[EpisodeStats]) -> Episodes:
        stats = list(stats)
        return cls(
            np.array([e.room_type for e in stats], dtype=str),
            np.array([e.outcome == SUCCESS for e in stats], dtype=bool),
            np.array([e.spl for e in stats], dtype=np.float64),
            np.array([OUTCOMES.index(e.outcome) for e in stats], dtype=np.int8),
            np.array([e.scene for e in stats], dtype=str),
            np.array([e.target for e in stats], dtype=str),
        )


def machine() -> str:
    """This machine in words, for the report's table of cells."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{os.cpu_count()} CPUs ({model}), {platform.system()} {platform.machine()}"


def _key(split: str, mode: str, name: str) -> str:
    return f"{split}__{mode}__{name}"


def write_result(folder: str | Path, record: dict, played: Played) -> Path:
    """`result.json` (the `record`, which must hold "label" and "results") and `episodes.npz` in `folder`;
    the episodes first, so a result.json always has its episodes beside it."""
    folder = Path(folder)
    for needed in ("label", "results"):
        if needed not in record:
            raise ValueError(f"a row result needs {needed!r}")
    arrays = {}
    for split, modes in played.items():
        for mode, stats in modes.items():
            ep = Episodes.of(stats)
            for name in (*REQUIRED, *DETAILS):
                arrays[_key(split, mode, name)] = getattr(ep, name)
    write_npz(folder / EPISODES_FILE, {"format": RESULT_FORMAT}, arrays, compress=True)  # evidence kept in git
    return write_json(folder / RESULT_FILE, {"format": RESULT_FORMAT, **record})


def read_episodes(folder: str | Path, split: str, mode: str) -> Episodes | None:
    """The episodes of one split and mode of a result folder (None if it has none); older files hold no
    scenes and targets (those fields are None)."""
    path = Path(folder) / EPISODES_FILE
    for fields in ((*REQUIRED, *DETAILS), REQUIRED):
        names = tuple(_key(split, mode, n) for n in fields)
        try:
            data = read_npz(path, {"format": RESULT_FORMAT}, names)
        except CacheError:  # missing, corrupt, another format, no such split and mode (or no details)
            continue
        return Episodes(*(data[n] for n in names))
    return None


def validation_points(folder: str | Path) -> list[tuple[int, dict]]:
    """A trained cell's validation curve: (frames, the overall figures with Done) of each periodic
    evaluation in eval/results.jsonl, then of its final weights where they were scored past those."""
    folder, points = Path(folder), []
    log = folder / "eval" / "results.jsonl"
    for text in log.read_text().splitlines() if log.exists() else []:
        evaluation = json.loads(text) if text.strip() else {}
        overall = evaluation.get("results", {}).get(VALIDATION, {}).get("done", {}).get("overall", {})
        if "success" in overall:
            points.append((int(evaluation["frames"]), overall))
    offered = json.loads((folder / OFFERED_FILE).read_text()) if (folder / OFFERED_FILE).exists() else {}
    if "validation" in offered and offered["frames"] > max((f for f, _ in points), default=-1):
        points.append((int(offered["frames"]), offered["validation"]))  # older cells' files hold the SPL only
    return points


def find_results(run_dir: str | Path) -> list[tuple[Path, dict]]:
    """Every readable row result under `run_dir` (its folder and record), in path order; unreadable
    ones or another format are skipped (the report says a cell is missing rather than failing)."""
    found = []
    for path in sorted(Path(run_dir).rglob(RESULT_FILE)):
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and record.get("format") == RESULT_FORMAT and "label" in record:
            found.append((path.parent, record))
    return found


def bootstrap_average(
    rooms: np.ndarray, values: np.ndarray, resamples: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """A percentile bootstrap interval for the paper's Average (the mean over room types of each room
    type's mean), resampling episodes within each room type (the paper's number of episodes per room
    is fixed by its protocol, so each resample keeps it)."""
    rng = np.random.default_rng(seed)
    per_room = []
    for room in np.unique(rooms):
        v = values[rooms == room].astype(np.float64)
        picks = rng.integers(0, len(v), size=(resamples, len(v)))
        per_room.append(v[picks].mean(axis=1))
    averages = np.mean(per_room, axis=0)
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(averages, [tail, 100 - tail])
    return float(lo), float(hi)
