"""Keyed `.npz` files: the one way the project caches arrays on disk.

A file stores its arrays plus the text of the key it was written for; a reader passes the key it
expects and gets a `CacheError` for anything it cannot use (another key, a truncated or corrupt
file, a missing array), never silently stale data. Files are written atomically (temporary file,
fsync, rename) and read without pickle.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

_READ_ERRORS = (zipfile.BadZipFile, ValueError, KeyError, OSError, EOFError, UnicodeDecodeError)


class CacheError(Exception):
    """A cache file that exists but cannot be used (corrupt, truncated, or for other settings)."""


def key_text(meta: dict) -> str:
    """The canonical text of a key (sorted JSON), stored in the file and hashed into its name."""
    return json.dumps(meta, sort_keys=True, default=str)


def key_hash(meta: dict) -> str:
    return hashlib.sha256(key_text(meta).encode()).hexdigest()


def write_npz(path: Path, meta: dict, arrays: dict[str, np.ndarray]) -> None:
    """Write `arrays` and the key `meta` to `path` atomically; readable by all (0644)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, key=np.frombuffer(key_text(meta).encode(), dtype=np.uint8), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes files private; caches are for every user of the machine
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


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
