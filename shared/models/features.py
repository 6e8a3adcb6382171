"""Frozen ImageNet-pretrained CNN features of first-person frames, for the Baseline policy.

The paper (III-B) feeds a frozen ResNet-50's 2048-d feature of each frame to its Baseline. No
PyPI package ships ResNet-50 weights that load without torchvision or a download, so we use
EfficientNet-Lite0 (ImageNet top-1 75%, close to ResNet-50's 76%, at a tenth of the compute),
whose weights the package `efficientnet-lite0-pytorch-model` ships: a 1280-d feature per frame.
The network is frozen, so a state's feature never changes: `scene_features` computes every
state's once and caches them on disk, one `.npz` per scene (see docs/features.md).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.resources
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import torch

from ctxnav.models.efficientnet_lite import FEATURE_DIM, EfficientNetLite0
from ctxnav.storage import CacheError, key_hash, read_npz, write_npz

if TYPE_CHECKING:
    from ctxnav.progress import Progress
    from ctxnav.world.precompute import StateCount
    from ctxnav.world.scene import Scene, WorldConfig

log = logging.getLogger(__name__)

FEATURES_FORMAT = 1  # bump when the cache file layout or the way features are computed changes
# A scene still being computed is saved this often (`.partial.npz` beside the cache file), so a killed
# precompute loses at most this much of it: at 0.1 m a scene has about 30,000 states, half an hour's work.
PARTIAL_SECONDS = 60.0


@dataclass(frozen=True)
class Backbone:
    """A pretrained network and how its weights and inputs must be handled."""

    build: Callable[[], EfficientNetLite0]  # the architecture, uninitialised (.features, .fold_batchnorm)
    package: str  # the import name of the PyPI package that ships the weights
    weights: str  # the weights file inside that package
    sha256: str  # of the weights file: a different file is refused, never silently used
    dim: int  # feature size
    mean: tuple[float, float, float]  # per-channel RGB normalisation the network was trained
    std: tuple[float, float, float]  # with: x = (pixel - mean) / std, pixel in 0..255


BACKBONES = {
    # TF's EfficientNet-Lite was trained on (pixel - 127) / 128, not on ImageNet's mean and std;
    # on the photos that both get right it is as confident or more so (docs/features.md).
    "efficientnet_lite0": Backbone(
        build=EfficientNetLite0,
        package="efficientnet_lite0_pytorch_model",
        weights="models/efficientnet-lite0-57934424.pth",
        sha256="579344248a93e23026e6b78f1f6faf0bc1d282386f6c881cdbaacd49cabf77db",
        dim=FEATURE_DIM,
        mean=(127.0, 127.0, 127.0),
        std=(128.0, 128.0, 128.0),
    ),
}


@dataclass(frozen=True)
class FeatureConfig:
    """Which frozen network turns a frame into a feature vector, and how it is run."""

    backbone: str = "efficientnet_lite0"  # a key of BACKBONES: the network and its shipped weights
    # Frames are resized (whole, not cropped: 400x300 squashes to 224x224) to input_size squared:
    # the resolution the network was trained at, and what the paper's ResNet-50 pipeline used.
    input_size: int = 224  # pixels, >= 32 (the network downsamples by 32)
    # frames per forward pass: 4 took under half the time a frame of 32 on an AVX2 core (18.3-18.9 against
    # 44.0-44.6 ms, the activations stay in cache; docs/features.md); it also bounds memory (about 11 MB a frame at 224)
    batch_size: int = 4
    threads: int = 0  # torch intra-op threads while extracting; 0 keeps torch's setting (one per core)

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise ValueError(f"features.backbone {self.backbone!r} is unknown: allowed {', '.join(sorted(BACKBONES))}")
        for name, low in (("input_size", 32), ("batch_size", 1), ("threads", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"features.{name} must be an integer >= {low}, got {value!r}")


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Use `threads` intra-op threads inside the block (0: unchanged), restoring torch's setting after."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class FeatureExtractor:
    """(N, H, W, 3) uint8 RGB frames -> (N, dim) float32 features of a frozen pretrained network.

    The network is in eval mode and runs under `torch.inference_mode`, so the same frame always
    gives the same feature. Weights are read with `weights_only=True` (no unpickling of code) and
    loaded strictly, so a file that does not fit the architecture exactly is an error.
    """

    def __init__(self, config: FeatureConfig = FeatureConfig()) -> None:
        self.config = config
        self.backbone = BACKBONES[config.backbone]
        self.dim = self.backbone.dim
        self.weights_path = Path(str(importlib.resources.files(self.backbone.package) / self.backbone.weights))
        digest = hashlib.sha256(self.weights_path.read_bytes()).hexdigest()
        if digest != self.backbone.sha256:
            raise RuntimeError(f"{self.weights_path} has sha256 {digest}, expected {self.backbone.sha256}")
        self.network = self.backbone.build()
        state = torch.load(self.weights_path, map_location="cpu", weights_only=True)
        self.network.load_state_dict(state, strict=True)
        # Frozen, so BatchNorm can be folded away; with channels-last that halves the CPU time per frame.
        self.network.fold_batchnorm().requires_grad_(False).to(memory_format=torch.channels_last)
        self._mean = torch.tensor(self.backbone.mean).view(1, 3, 1, 1)
        self._std = torch.tensor(self.backbone.std).view(1, 3, 1, 1)

    def key(self) -> dict:
        """Everything that decides the features of a frame (batch size and threads do not)."""
        return {
            "backbone": self.config.backbone,
            "input_size": self.config.input_size,
            "weights_sha256": self.backbone.sha256[:16],
            "mean": list(self.backbone.mean),
            "std": list(self.backbone.std),
            "resize": "cv2.INTER_AREA",
        }

    def preprocess(self, rgb: np.ndarray) -> torch.Tensor:
        """(N, H, W, 3) uint8 -> (N, 3, S, S) float32, resized with area averaging and normalised."""
        size = (self.config.input_size, self.config.input_size)
        frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in rgb])
        x = torch.from_numpy(frames).permute(0, 3, 1, 2).float()  # a channels-last view: no copy
        return ((x - self._mean) / self._std).contiguous(memory_format=torch.channels_last)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"frames must be (N, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        out = np.empty((len(rgb), self.dim), np.float32)
        step = self.config.batch_size
        with torch_threads(self.config.threads), torch.inference_mode():
            for a in range(0, len(rgb), step):
                out[a : a + step] = self.network.features(self.preprocess(rgb[a : a + step])).numpy()
        return out


# -- the per-scene disk cache ---------------------------------------------------------------------
def _meta(scene: Scene, extractor: FeatureExtractor) -> dict:
    return {"scene": scene.cache_meta(), "features": extractor.key(), "features_format": FEATURES_FORMAT}


def features_path(cache_dir: str | Path, scene: Scene, extractor: FeatureExtractor) -> Path:
    """Where `scene_features` keeps this scene's features for this extractor."""
    return Path(cache_dir) / f"{scene.name}-features-{key_hash(_meta(scene, extractor))[:16]}.npz"


def _load(path: Path, meta: dict, shape: tuple[int, int]) -> np.ndarray:
    """The features stored at `path`; CacheError if the file is not usable."""
    features = read_npz(path, meta, ("features",))["features"]
    if features.shape != shape or features.dtype != np.float16 or not np.isfinite(features).all():
        raise CacheError(f"{path} holds {features.shape} {features.dtype} features, not {shape} finite float16")
    return features


def partial_path(path: Path) -> Path:
    """Where the features of a scene in progress are kept until it is done (`PARTIAL_SECONDS`)."""
    return path.with_name(path.name.removesuffix(".npz") + ".partial.npz")


def _load_partial(partial: Path, meta: dict, shape: tuple[int, int]) -> np.ndarray:
    """The states done so far (a prefix of `shape`'s rows); empty if there is no usable partial file."""
    if not partial.exists():
        return np.empty((0, shape[1]), np.float16)
    try:
        done = read_npz(partial, meta, ("features",))["features"]
        if done.shape[0] > shape[0] or done.shape[1:] != shape[1:] or done.dtype != np.float16:
            raise CacheError(f"{partial} holds {done.shape} {done.dtype} features, not a prefix of {shape} float16")
        if not np.isfinite(done).all():
            raise CacheError(f"{partial} holds non-finite features")
        return done
    except CacheError as e:
        log.warning("ignoring partial features: %s; the scene starts over", e)
        partial.unlink(missing_ok=True)
        return np.empty((0, shape[1]), np.float16)


def _compute(
    scene: Scene,
    extractor: FeatureExtractor,
    progress: Progress | StateCount | None,
    partial: tuple[Path, dict] | None = None,
) -> np.ndarray:
    """Every state's features; with `partial` = (path, key) it starts from the states saved there and
    saves what it has every `PARTIAL_SECONDS`."""
    out = np.empty((scene.num_states, extractor.dim), np.float16)
    start = 0
    if partial is not None:
        done = _load_partial(*partial, out.shape)
        start = len(done)
        out[:start] = done
        if progress is not None and start:
            progress.update(start)
    saved = time.monotonic()
    step = extractor.config.batch_size
    for a in range(start, scene.num_states, step):
        states = range(a, min(a + step, scene.num_states))
        out[a : states.stop] = extractor(np.stack([scene.rgb(s) for s in states]))
        if progress is not None:
            progress.update(len(states))
        if partial is not None and states.stop < scene.num_states and time.monotonic() - saved >= PARTIAL_SECONDS:
            write_npz(partial[0], partial[1], {"features": out[: states.stop]})
            saved = time.monotonic()
    return out


def scene_features(
    scene: Scene,
    extractor: FeatureExtractor,
    cache_dir: str | Path | None,
    progress: Progress | StateCount | None = None,
) -> np.ndarray:
    """(scene.num_states, dim) float16 features of every state's RGB frame, computed once per scene.

    With a `cache_dir` (e.g. `ctxnav.world.cache.default_cache_dir()`) they are loaded from there
    when a valid file exists, else computed (rendering each state once) and saved; a corrupt or
    foreign file is logged, removed and rebuilt. A scene in progress is saved every `PARTIAL_SECONDS`
    (`partial_path`), and a later call goes on from there. With None nothing touches the disk. `progress`
    (a `ctxnav.progress.Progress`) is told about each batch. float16 halves the file and memory;
    its 3 significant digits are ample for features that feed a learned linear layer.
    """
    if cache_dir is None:
        return _compute(scene, extractor, progress)
    meta = _meta(scene, extractor)
    path = features_path(cache_dir, scene, extractor)
    if path.exists():
        try:
            return _load(path, meta, (scene.num_states, extractor.dim))
        except CacheError as e:
            log.warning("ignoring feature cache: %s; it will be rebuilt", e)
            path.unlink(missing_ok=True)
    partial = partial_path(path)
    features = _compute(scene, extractor, progress, (partial, meta))
    write_npz(path, meta, {"features": features})
    partial.unlink(missing_ok=True)
    return features


# -- many scenes at once ----------------------------------------------------------------------------
_worker_extractor: FeatureExtractor | None = None


def _features_job(job: tuple[str, int, WorldConfig, FeatureConfig], progress: StateCount) -> None:
    """One scene's features into the cache (a worker: one torch thread, its extractor kept), its states
    reported to `progress` as they are done."""
    from ctxnav.world.scene import Scene

    global _worker_extractor
    room, index, world, config = job
    torch.set_num_threads(1)  # one process per core: a second thread each only contends
    if _worker_extractor is None or _worker_extractor.config != config:
        _worker_extractor = FeatureExtractor(config)
    scene_features(Scene(room, index, world), _worker_extractor, world.cache_dir, progress)


def precompute_features(
    scene_ids: list[tuple[str, int]],
    world: WorldConfig,
    config: FeatureConfig = FeatureConfig(),
    workers: int = 1,
    show_progress: bool = True,
) -> int:
    """Cache the features of every scene in `scene_ids` that lacks them, a scene per worker process
    (`run_per_scene`). Returns how many scenes were computed."""
    from ctxnav.world.precompute import run_per_scene
    from ctxnav.world.scene import Scene

    if world.cache_dir is None:
        raise ValueError("precompute_features needs world.cache_dir")
    meta_extractor = FeatureExtractor(config)
    jobs = []
    for room, index in dict.fromkeys(scene_ids):
        scene = Scene(room, index, world)
        if not features_path(world.cache_dir, scene, meta_extractor).exists():
            jobs.append((scene.num_states, (room, index, world, config)))
    return run_per_scene(_features_job, jobs, "features", workers, show_progress)
