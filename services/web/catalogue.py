"""What the viewer may open: recordings, checkpoints and runs found by scanning one folder.

A request names things by id, the path relative to the runs folder as listed by the last scan; an id
is looked up in that listing and never joined onto a path, so a request cannot reach a file the scan
did not find (`../..`, absolute paths and links out of the folder are unknown ids: 404).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from ctxnav.learning.checkpoint import PATTERN
from ctxnav.replay import RECORDING_FILE

SCAN_SECONDS = 2.0  # a listing is reused this long (a page polls it)
CHECKPOINT_NAMES = (PATTERN, "best.pt")  # the learner's checkpoints and the evaluator's best weights


class UnknownId(KeyError):
    """An id that the runs folder's listing does not hold."""


@dataclass
class Listing:
    recordings: dict[str, Path] = field(default_factory=dict)  # id -> folder with recording.json
    checkpoints: dict[str, Path] = field(default_factory=dict)  # id -> checkpoint file
    runs: dict[str, Path] = field(default_factory=dict)  # id -> folder of checkpoint-*.pt (followed live)


class Catalogue:
    """The runs folder's recordings, checkpoints and checkpoint folders, by id. `extra` recordings
    (the play folder, when it lies outside) are listed under their given ids."""

    def __init__(self, root: str | Path, extra: dict[str, Path] | None = None) -> None:
        self.root = Path(root).resolve()
        self.extra = {k: Path(v).resolve() for k, v in (extra or {}).items()}
        self._listing = Listing()
        self._scanned = -SCAN_SECONDS

    def listing(self) -> Listing:
        if time.monotonic() - self._scanned >= SCAN_SECONDS:
            self._listing = self._scan()
            self._scanned = time.monotonic()
        return self._listing

    def refresh(self) -> Listing:
        self._scanned = -SCAN_SECONDS
        return self.listing()

    def _inside(self, path: Path) -> bool:
        try:
            return path.resolve().is_relative_to(self.root)
        except OSError:
            return False

    def id_of(self, path: Path) -> str:
        """The id of a path inside the runs folder."""
        return path.relative_to(self.root).as_posix() or "."

    def _scan(self) -> Listing:
        listing = Listing()
        if self.root.is_dir():
            for path in sorted(self.root.rglob(RECORDING_FILE)):
                if self._inside(path):
                    listing.recordings[self.id_of(path.parent)] = path.parent
            for name in CHECKPOINT_NAMES:
                for path in sorted(self.root.rglob(name)):
                    if path.is_file() and self._inside(path):
                        listing.checkpoints[self.id_of(path)] = path
                        if name == PATTERN:
                            listing.runs[self.id_of(path.parent)] = path.parent
        for key, folder in self.extra.items():
            if (folder / RECORDING_FILE).exists():
                listing.recordings[key] = folder
        return listing

    def _get(self, table: dict[str, Path], key: str, what: str) -> Path:
        if key not in table:
            table = getattr(self.refresh(), what)  # made since the last scan?
        if key not in table:
            raise UnknownId(f"no {what[:-1]} {key!r} under the runs folder")
        return table[key]

    def recording(self, key: str) -> Path:
        return self._get(self.listing().recordings, key, "recordings")

    def checkpoint(self, key: str) -> Path:
        return self._get(self.listing().checkpoints, key, "checkpoints")

    def run(self, key: str) -> Path:
        return self._get(self.listing().runs, key, "runs")


def newest_checkpoint(run: Path) -> Path | None:
    """A run folder's newest checkpoint file (names sort by version)."""
    found = sorted(run.glob(PATTERN))
    return found[-1] if found else None


def latest_evaluation(run: Path) -> dict | None:
    """The evaluator's newest line of results.jsonl beside a run's checkpoints (<run>/../eval), if any:
    its version, frames and headline measures, shown beside the live episode."""
    path = run.parent / "eval" / "results.jsonl"
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
        record = json.loads(lines[-1])
    except (OSError, ValueError, IndexError):
        return None
    return {k: record.get(k) for k in ("version", "frames", "method", "results")}
