"""Learner checkpoints: written atomically, the newest valid one resumed, corrupt ones skipped.

A checkpoint holds the model and optimiser state, the weights version, frame and update counts,
torch's RNG state and the run config as plain data. Files are named by version so their order is
their age; saving writes a temporary file and renames it, so a killed learner leaves either the
old set or the old set plus one complete new file. Loading uses `torch.load(weights_only=True)`:
tensors and plain containers only, nothing executable.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path

import torch

log = logging.getLogger(__name__)

PATTERN = "checkpoint-*.pt"
REQUIRED = ("model", "optimizer", "version", "frames", "updates", "torch_rng", "config")


def checkpoint_path(directory: Path, version: int) -> Path:
    return Path(directory) / f"checkpoint-{version:010d}.pt"


def save_atomically(state: dict, path: Path) -> Path:
    """torch.save to a temporary file beside `path`, fsync, rename: a reader (or a restart after a
    kill) sees the old file or the complete new one, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_checkpoint(directory: str | Path, state: dict, keep: int = 3) -> Path:
    """Write `state` (with at least the REQUIRED keys) atomically; keep the newest `keep` files."""
    directory = Path(directory)
    path = save_atomically(state, checkpoint_path(directory, int(state["version"])))
    for old in sorted(directory.glob(PATTERN))[:-keep]:
        old.unlink(missing_ok=True)
    return path


def load_latest(directory: str | Path) -> tuple[dict, Path] | None:
    """The newest checkpoint that loads and has every required key; corrupt ones are reported."""
    for path in sorted(Path(directory).glob(PATTERN), reverse=True):
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            missing = [k for k in REQUIRED if k not in state]
            if missing:
                raise ValueError(f"missing {', '.join(missing)}")
            return state, path
        except Exception as e:  # any unreadable file is skipped, whatever the reason
            log.error("skipping corrupt checkpoint %s: %s: %s", path, type(e).__name__, e)
    return None
