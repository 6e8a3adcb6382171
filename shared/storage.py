"""Files that a crash must not corrupt, and keyed `.npz` files (the one way arrays are cached).

`atomic_write` is the project's one way to write such a file: a temporary file beside it, fsync,
rename, so a reader (or a restart after a kill) sees the old file or the complete new one, never
half of one. Checkpoints, configs, reports, pictures, Prometheus target files and caches all go
through it.

A keyed `.npz` file stores its arrays plus the text of the key it was written for; a reader passes
the key it expects and gets a `CacheError` for anything it cannot use (another key, a truncated or
corrupt file, a missing array), never silently stale data. They are read without pickle.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

_READ_ERRORS = (zipfile.BadZipFile, ValueError, KeyError, OSError, EOFError, UnicodeDecodeError)


class CacheError(Exception):
    """A cache file that exists but cannot be used (corrupt, truncated, or for other settings)."""


def key_text(meta: dict) -> str:
    """The canonical text of a key (sorted JSON), stored in the file and hashed into its name."""
    return json.dumps(meta, sort_keys=True, default=str)


def key_hash(meta: dict) -> str:
    return hashlib.sha256(key_text(meta).encode()).hexdigest()


def atomic_write(path: str | Path, write: Callable[[BinaryIO], object]) -> Path:
    """Create or replace `path` with what `write(file)` writes, atomically; readable by all (0644)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes files private; runs and caches are for every user of the machine
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text.encode()))


def write_json(path: str | Path, data: object) -> Path:
    return write_text(path, json.dumps(data, indent=1) + "\n")


def append_line(path: str | Path, line: str) -> Path:
    """`line` added to a text file of lines (JSON lines), atomically: the file is rewritten whole, so
    a crash leaves it with or without the new line, never with half of it. For small files."""
    path = Path(path)
    old = path.read_bytes() if path.exists() else b""
    return atomic_write(path, lambda f: f.write(old + line.rstrip("\n").encode() + b"\n"))


def write_image(path: str | Path, image: np.ndarray) -> Path:
    """A BGR image as PNG or JPEG, by the name's suffix; ValueError for a name opencv cannot encode."""
    try:
        ok, encoded = cv2.imencode(Path(path).suffix or ".", image)
    except cv2.error:
        ok = False
    if not ok:
        raise ValueError(f"cannot write image {str(path)!r}: use a .png or .jpg name")
    return atomic_write(path, lambda f: f.write(encoded.tobytes()))


def write_npz(path: Path, meta: dict, arrays: dict[str, np.ndarray], compress: bool = False) -> None:
    """Write `arrays` and the key `meta` to `path` atomically; `compress` for files kept in git (caches
    stay uncompressed: they load faster)."""
    save = np.savez_compressed if compress else np.savez
    atomic_write(path, lambda f: save(f, key=np.frombuffer(key_text(meta).encode(), dtype=np.uint8), **arrays))


def read_npz(path: Path, meta: dict, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The arrays `names` stored at `path` for key `meta`; CacheError if the file is not usable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if bytes(data["key"]).decode() != key_text(meta):
                raise CacheError(f"{path} was written for other settings or another version")
            return {name: data[name] for name in names}
    except CacheError:
        raise
    except _READ_ERRORS as e:
        raise CacheError(f"{path} is corrupt or truncated: {type(e).__name__}: {e}") from e
