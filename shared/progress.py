"""A periodic status line with count, rate and ETA, for long work (precompute, evaluation, training)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Prints `label: done/total (pct) rate/s ETA` at most every `interval` seconds, and at the end.

    On a terminal the line is redrawn in place; in a log file each update is its own line.
    """

    def __init__(
        self, total: int, label: str, unit: str = "it", interval: float = 1.0, stream: TextIO | None = None
    ) -> None:
        self.total = max(int(total), 0)
        self.label = label
        self.unit = unit
        self.interval = interval
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.start = time.monotonic()
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.start, 1e-9)
        rate = self.done / elapsed
        pct = 100.0 * self.done / self.total if self.total else 100.0
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = f"{left:.0f}s" if left != float("inf") else "?"
        return f"{self.label}: {self.done}/{self.total} {self.unit} ({pct:.0f}%) {rate:.1f} {self.unit}/s ETA {eta}"

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last >= self.interval or self.done >= self.total:
            self._last = now
            end = "\r" if self._tty and self.done < self.total else "\n"
            self.stream.write(self.line() + end)
            self.stream.flush()

    def close(self) -> None:
        if self.done < self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
