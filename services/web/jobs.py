"""Recordings the viewer asks for, each made by a `ctxnav replay` process: a checkpoint's evaluation
episodes take from seconds to minutes to play, and in their own process they neither stall the
pages nor share the server's renderer. One runs at a time; its log sits beside its folder."""

from __future__ import annotations

import hashlib
import re
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from ctxnav.replay import RECORDING_FILE

LOG_TAIL = 2000  # characters of a failed job's log shown on the page


@dataclass(frozen=True)
class JobSpec:
    checkpoint: Path
    split: str
    mode: str  # "done" or "no_done"
    episodes_per_pair: int
    seed: int

    def folder_name(self) -> str:
        """The recording's folder name: which checkpoint (and which file, by its modification time),
        split and mode, so that asking again finds it."""
        stat = self.checkpoint.stat()
        digest = hashlib.sha256(f"{self.checkpoint}:{stat.st_mtime_ns}:{stat.st_size}".encode()).hexdigest()[:10]
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{self.checkpoint.parent.name}-{self.checkpoint.stem}")
        return f"{stem}-{digest}-{self.split}-{self.mode}-{self.episodes_per_pair}-{self.seed}"


class Jobs:
    """Recording processes writing into `folder` (inside the runs folder, so the viewer lists them)."""

    def __init__(self, folder: Path, cache_dir: str | None = None) -> None:
        self.folder = folder
        self.cache_dir = cache_dir
        self._running: tuple[Path, subprocess.Popen] | None = None
        self._failed: dict[Path, str] = {}
        self._lock = threading.Lock()

    def state(self, spec: JobSpec, start: bool = True) -> tuple[str, Path, str]:
        """("ready" | "running" | "busy" | "failed", the recording folder, a message); with `start`, a
        job for a recording that is neither there nor being made starts when none is running."""
        out = self.folder / spec.folder_name()
        with self._lock:
            self._reap()
            if (out / RECORDING_FILE).exists():
                return "ready", out, ""
            if self._running is not None and self._running[0] == out:
                return "running", out, "playing the evaluation episodes"
            if out in self._failed:
                return "failed", out, self._failed[out]
            if self._running is not None:
                return "busy", out, "another recording is being made; ask again when it is done"
            if start:
                self._start(spec, out)
                return "running", out, "playing the evaluation episodes"
            return "absent", out, ""

    def _reap(self) -> None:
        if self._running is None or self._running[1].poll() is None:
            return
        out, proc = self._running
        self._running = None
        if proc.returncode != 0:
            log = out.with_suffix(".log")
            text = log.read_text(errors="replace") if log.exists() else ""
            self._failed[out] = f"ctxnav replay exited with {proc.returncode}: {text[-LOG_TAIL:]}"

    def _start(self, spec: JobSpec, out: Path) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        command = [
            sys.executable, "-m", "ctxnav.services.cli", "replay", "--checkpoint", str(spec.checkpoint),
            "--out-dir", str(out), "--splits", spec.split, "--done-modes", spec.mode,
            "--episodes", str(spec.episodes_per_pair), "--seed", str(spec.seed),
            "--cache-dir", self.cache_dir or "none",
        ]  # fmt: skip
        with open(out.with_suffix(".log"), "wb") as log:
            proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self._running = (out, proc)

    def stop(self) -> None:
        """End a running job (the server is stopping)."""
        with self._lock:
            if self._running is not None and self._running[1].poll() is None:
                self._running[1].terminate()
                self._running[1].wait(timeout=30)
