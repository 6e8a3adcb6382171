"""The one checkpoint format: what the learner service and `ctxnav train` write, what the evaluator's
best weights are, and what `ctxnav eval`, the evaluator and the learner's resume read.

A checkpoint file is a `torch.save`d dict: `format` ("ctxnav-checkpoint") and `format_version`
(`FORMAT_VERSION`), the run config as plain data, the model's weights, the weights version and the
frames and updates learned. A *resumable* checkpoint (the learner's) also holds the optimiser and
torch's RNG state; a weights-only one (the evaluator's `best.pt`) holds neither, and may say what
chose it (`validation_spl`). `Learner.checkpoint()` and `Learner.restore()` turn a learner into
one and back. Files are written atomically (`ctxnav.storage.atomic_write`) and read with
`torch.load(weights_only=True)`: tensors and plain containers only, nothing executable. Anything
else (a bare state dict, another format version, a truncated file) is a `CheckpointError` that
says what the file is.

In a folder (`CheckpointDir`) files are named by version, so their order is their age; the
newest that reads is the one to resume from, and corrupt ones are reported and skipped. The folder
also holds the learner's version lease (`LEASE_FILE`): the highest weights version it may have
broadcast, reserved a block ahead, so that a learner resumed after a kill -9 numbers its weights
above every version the actors saw, though its checkpoint is older (versions never go back).
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ctxnav.storage import atomic_write, write_json

log = logging.getLogger(__name__)

FORMAT = "ctxnav-checkpoint"
FORMAT_VERSION = 1
PATTERN = "checkpoint-*.pt"
LEASE_FILE = "version-lease.json"


class CheckpointError(ValueError):
    """A file that is not a checkpoint this version of ctxnav can read (the message says why)."""


@dataclass
class Checkpoint:
    config: dict  # the run's ExperimentConfig as plain data (ctxnav.config.to_dict)
    model: dict[str, torch.Tensor]  # model.state_dict()
    version: int  # weights version: applied updates so far
    frames: int  # environment frames learned from
    updates: int = 0
    optimizer: dict | None = None  # the optimiser's state_dict ({} for a model without parameters)
    torch_rng: torch.Tensor | None = None  # torch.get_rng_state() when saved
    validation_spl: float | None = None  # best.pt: the validation SPL that chose these weights

    @property
    def resumable(self) -> bool:
        """Whether training can go on from it (a weights-only checkpoint can only be evaluated)."""
        return self.optimizer is not None and self.torch_rng is not None


def write_checkpoint(path: str | Path, checkpoint: Checkpoint) -> Path:
    """Write `checkpoint` to `path` atomically; OSError if the disk is full or read-only. It is
    serialised in memory first: torch.save straight into a file on a full disk raises a RuntimeError
    from its zip writer that hides the OSError."""
    state = {"format": FORMAT, "format_version": FORMAT_VERSION, **dataclasses.asdict(checkpoint)}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return atomic_write(path, lambda f: f.write(buffer.getbuffer()))


def read_checkpoint(path: str | Path) -> Checkpoint:
    """The checkpoint at `path`; CheckpointError if it is anything else or does not load."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated zip, not a torch file at all, a pickle with code in it...
        raise CheckpointError(f"{path} does not load as a checkpoint: {type(e).__name__}: {e}") from e
    return _from_state(path, state)


def _from_state(path: Path, state: Any) -> Checkpoint:
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        what = "a bare state dict" if isinstance(state, dict) and "format" not in state else f"a {type(state).__name__}"
        raise CheckpointError(f"{path} is not a ctxnav checkpoint (no format {FORMAT!r}: {what})")
    version = state.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} is a ctxnav checkpoint of format version {version!r}; this ctxnav reads version {FORMAT_VERSION}"
        )
    names = {f.name for f in dataclasses.fields(Checkpoint)}
    required = {f.name for f in dataclasses.fields(Checkpoint) if f.default is dataclasses.MISSING}
    missing = sorted(required - set(state))
    if missing:
        raise CheckpointError(f"{path} is an incomplete checkpoint: missing {', '.join(missing)}")
    checkpoint = Checkpoint(**{k: v for k, v in state.items() if k in names})
    for name, kind in (("config", dict), ("model", dict), ("version", int), ("frames", int), ("updates", int)):
        if not isinstance(getattr(checkpoint, name), kind):
            raise CheckpointError(f"{path}: {name} must be a {kind.__name__}, got {type(getattr(checkpoint, name))}")
    return checkpoint


class CheckpointDir:
    """A folder of checkpoints named by version, the newest `keep` kept."""

    def __init__(self, directory: str | Path, keep: int = 3) -> None:
        self.directory = Path(directory)
        self.keep = keep

    def path(self, version: int) -> Path:
        return self.directory / f"checkpoint-{version:010d}.pt"

    def save(self, checkpoint: Checkpoint) -> Path:
        path = write_checkpoint(self.path(checkpoint.version), checkpoint)
        for old in sorted(self.directory.glob(PATTERN))[: -self.keep]:
            old.unlink(missing_ok=True)
        return path

    def leased_version(self) -> int:
        """The highest version the lease allowed (0 without a lease; an unreadable one is reported)."""
        path = self.directory / LEASE_FILE
        if not path.exists():
            return 0
        try:
            return int(json.loads(path.read_text())["version"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            log.error("ignoring unreadable version lease %s: %s", path, e)
            return 0

    def lease_versions(self, version: int) -> None:
        """Allow broadcasting versions up to `version` (atomically; OSError if it cannot be written)."""
        write_json(self.directory / LEASE_FILE, {"version": version})

    def latest(self, resumable: bool = False) -> tuple[Checkpoint, Path] | None:
        """The newest checkpoint that reads (and, with `resumable`, can be resumed); the others are
        reported and skipped."""
        for path in sorted(self.directory.glob(PATTERN), reverse=True):
            try:
                checkpoint = read_checkpoint(path)
                if resumable and not checkpoint.resumable:
                    raise CheckpointError(f"{path} holds weights only (no optimiser state): it cannot be resumed")
                return checkpoint, path
            except CheckpointError as e:
                log.error("skipping corrupt checkpoint %s: %s", path, e)
        return None


def find_checkpoint(path: str | Path) -> Checkpoint:
    """A checkpoint file, or the newest in a folder of them (a run's checkpoints/); CheckpointError if none."""
    path = Path(path)
    if path.is_dir():
        found = CheckpointDir(path).latest()
        if found is None:
            raise CheckpointError(f"no readable checkpoint ({PATTERN}) in {path}")
        return found[0]
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}")
    return read_checkpoint(path)
