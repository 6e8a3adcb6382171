"""On-disk cache of a scene's per-state observations (boxes, optionally RGB).

One `.npz` file per scene, named by a hash of everything that changes what a render produces:
the generator version, the scene, the render and navigation settings and this file format. The
full key is stored inside the file too and checked on load, so a cache written by another
version or with other settings is never used. Files are written atomically (temporary file, then
rename) and read without pickle; a corrupt or truncated file fails the zip CRC or the shape
checks, is reported, and the caller rebuilds it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ctxnav.storage import CacheError, key_hash, read_npz, write_npz
from ctxnav.world.boxes import BOX_COLUMNS

CACHE_FORMAT = 1

__all__ = ["CACHE_FORMAT", "CacheError", "cache_path", "default_cache_dir", "load", "resolve_cache_dir", "save"]
NO_CACHE = "none"  # the value of a cache-dir flag or setting that turns the disk cache off


def default_cache_dir() -> Path:
    """`$CTXNAV_CACHE`, else `~/.cache/ctxnav`."""
    env = os.environ.get("CTXNAV_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "ctxnav"


def resolve_cache_dir(value: str | None) -> str | None:
    """A cache-dir setting as the world uses it: "none" (any case) turns the disk cache off (None);
    unset (None or "") means this host's `default_cache_dir()`; anything else is the folder."""
    if not value:
        return str(default_cache_dir())
    return None if value.lower() == NO_CACHE else value


def _key(meta: dict) -> dict:
    return {**meta, "format": CACHE_FORMAT}


def cache_path(cache_dir: Path, scene_name: str, meta: dict, rgb: bool) -> Path:
    return Path(cache_dir) / f"{scene_name}-{key_hash(_key(meta))[:16]}{'-rgb' if rgb else ''}.npz"


def save(path: Path, meta: dict, boxes: list[np.ndarray], rgb: np.ndarray | None = None) -> None:
    """Write one scene's state boxes (and RGB frames) to `path` atomically."""
    offsets = np.zeros(len(boxes) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(b) for b in boxes])
    arrays = {
        "boxes": np.concatenate(boxes).astype(np.int32) if boxes else np.zeros((0, len(BOX_COLUMNS)), np.int32),
        "offsets": offsets,
    }
    if rgb is not None:
        arrays["rgb"] = rgb
    write_npz(path, _key(meta), arrays)


def load(path: Path, meta: dict, num_states: int, want_rgb: bool) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The boxes per state (and RGB) stored at `path`; CacheError if the file is not usable."""
    data = read_npz(path, _key(meta), ("boxes", "offsets", "rgb") if want_rgb else ("boxes", "offsets"))
    boxes, offsets, rgb = data["boxes"], data["offsets"], data.get("rgb")
    if (
        offsets.shape != (num_states + 1,)
        or offsets[0] != 0
        or np.any(np.diff(offsets) < 0)
        or offsets[-1] != len(boxes)
        or boxes.ndim != 2
        or boxes.shape[1] != len(BOX_COLUMNS)
    ):
        raise CacheError(f"{path} has inconsistent shapes (offsets {offsets.shape}, boxes {boxes.shape})")
    if want_rgb and (rgb is None or rgb.shape[0] != num_states or rgb.dtype != np.uint8):
        raise CacheError(f"{path} lacks RGB frames for {num_states} states")
    return [boxes[offsets[i] : offsets[i + 1]] for i in range(num_states)], rgb
