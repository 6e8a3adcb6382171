"""The frozen pretrained feature extractor and its per-scene disk cache.

Scene tests use a 64-pixel network input and 160x120 renders of a 288-state bathroom, so a
whole scene's features take about a second.
"""

from __future__ import annotations

import logging
import re
import shutil

import numpy as np
import pytest
import torch

from ctxnav.models import features as features_module
from ctxnav.models.efficientnet_lite import EfficientNetLite0
from ctxnav.models.features import (
    FeatureConfig,
    FeatureExtractor,
    _features_job,
    features_path,
    partial_path,
    precompute_features,
    scene_features,
)
from ctxnav.world.precompute import StateCount, run_per_scene
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig

ROOM, INDEX = "bathroom", 4  # 288 states
# ImageNet classes the synthetic images below must be taken for.
MAZE, COIL, ZEBRA = 646, 506, 340


@pytest.fixture(scope="module")
def extractor() -> FeatureExtractor:
    return FeatureExtractor(FeatureConfig(threads=1))


@pytest.fixture(scope="module")
def small() -> FeatureExtractor:
    return FeatureExtractor(FeatureConfig(input_size=64, threads=1))


@pytest.fixture(scope="module")
def memo_scene(small_world: WorldConfig) -> Scene:
    """A scene whose views are memoised, so repeated feature computations render nothing new."""
    return Scene(ROOM, INDEX, WorldConfig(render=small_world.render, memoise_views=True))


@pytest.fixture(scope="module")
def reference(memo_scene: Scene, small: FeatureExtractor) -> np.ndarray:
    return scene_features(memo_scene, small, None)


@pytest.fixture()
def network_frames(monkeypatch) -> list[int]:
    """Counts the frames every extractor's network sees during a test."""
    seen: list[int] = []
    original = EfficientNetLite0.features

    def counting(self, x):
        seen.append(len(x))
        return original(self, x)

    monkeypatch.setattr(EfficientNetLite0, "features", counting)
    return seen


class Updates:
    """A stand-in for ctxnav.progress.Progress that records each update."""

    def __init__(self) -> None:
        self.sizes: list[int] = []

    def update(self, n: int = 1) -> None:
        self.sizes.append(n)


def _as_rgb(on: np.ndarray) -> np.ndarray:
    return np.repeat((on * 255).astype(np.uint8)[..., None], 3, axis=2)


def _rings() -> np.ndarray:
    """224x224 black and white concentric rings: an ImageNet model sees a maze or a coil."""
    yy, xx = np.mgrid[0:224, 0:224]
    return _as_rgb((np.hypot(yy - 112, xx - 112) // 12) % 2 == 1)


def _stripes() -> np.ndarray:
    """224x224 wavy black and white stripes: an ImageNet model sees a zebra."""
    yy, xx = np.mgrid[0:224, 0:224]
    return _as_rgb(np.sin(xx / 6 + 3 * np.sin(yy / 40)) > 0)


def _probabilities(network: torch.nn.Module, extractor: FeatureExtractor, frames: np.ndarray) -> torch.Tensor:
    with torch.inference_mode():
        return network(extractor.preprocess(frames)).softmax(dim=1)


# -- the network and its weights -------------------------------------------------------------------
def test_weights_load_strictly_and_are_the_shipped_file(extractor):
    state = torch.load(extractor.weights_path, map_location="cpu", weights_only=True)
    network = EfficientNetLite0()
    assert set(network.state_dict()) == set(state)  # strict: no key missing or left over
    network.load_state_dict(state, strict=True)
    assert extractor.key()["weights_sha256"] == "579344248a93e230"
    bad = dict(state)
    bad.pop("_fc.bias")
    with pytest.raises(RuntimeError, match="Missing key"):
        EfficientNetLite0().load_state_dict(bad, strict=True)


def test_weights_are_imagenet_pretrained(extractor):
    frames = np.stack([_rings(), _stripes()])
    p = _probabilities(extractor.network, extractor, frames)
    assert int(p[0].argmax()) in (MAZE, COIL) and float(p[0, MAZE] + p[0, COIL]) > 0.8
    assert int(p[1].argmax()) == ZEBRA
    with torch.random.fork_rng():  # leave other tests' random state alone
        torch.manual_seed(0)
        random = EfficientNetLite0().eval()
    assert float(_probabilities(random, extractor, frames).max()) < 0.01  # an untrained copy knows nothing


def test_folding_batchnorm_keeps_the_function(extractor):
    unfolded = EfficientNetLite0().eval()
    unfolded.load_state_dict(torch.load(extractor.weights_path, map_location="cpu", weights_only=True))
    frames = np.stack([_rings(), _stripes()])
    with torch.inference_mode():
        x = extractor.preprocess(frames)
        assert torch.allclose(unfolded(x), extractor.network(x), atol=1e-4)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in extractor.network.modules())


# -- extraction ------------------------------------------------------------------------------------
def test_features_shape_dtype_and_range(extractor):
    frames = np.random.default_rng(0).integers(0, 256, (3, 120, 160, 3), dtype=np.uint8)
    f = extractor(frames)
    assert extractor.dim == 1280 and f.shape == (3, 1280) and f.dtype == np.float32
    assert np.isfinite(f).all() and f.min() >= 0.0 and f.max() <= 6.0  # means of ReLU6 activations
    assert extractor(frames[:0]).shape == (0, 1280)


def test_features_are_deterministic_and_tell_frames_apart(extractor):
    a, b = _rings(), _stripes()
    f = extractor(np.stack([a, a, b]))
    assert np.array_equal(f[0], f[1])
    assert np.array_equal(f, extractor(np.stack([a, a, b])))
    assert np.abs(f[0] - f[2]).max() > 0.5 and np.corrcoef(f[0], f[2])[0, 1] < 0.9


def test_batches_give_the_features_of_one_call(network_frames):
    frames = np.random.default_rng(1).integers(0, 256, (5, 60, 80, 3), dtype=np.uint8)
    batched = FeatureExtractor(FeatureConfig(batch_size=2, threads=1))
    one_call = FeatureExtractor(FeatureConfig(batch_size=5, threads=1))
    np.testing.assert_allclose(batched(frames), one_call(frames), atol=1e-5)
    assert network_frames == [2, 2, 1, 5]


def test_threads_apply_only_while_extracting(small, monkeypatch):
    seen = []
    original = EfficientNetLite0.features

    def recording(self, x):
        seen.append(torch.get_num_threads())
        return original(self, x)

    monkeypatch.setattr(EfficientNetLite0, "features", recording)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        small(np.zeros((1, 32, 32, 3), np.uint8))
        assert seen == [small.config.threads] == [1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize(
    "frames", [np.zeros((2, 8, 8, 3), np.float32), np.zeros((8, 8, 3), np.uint8), np.zeros((1, 8, 8, 4), np.uint8)]
)
def test_bad_frames_are_refused(extractor, frames):
    with pytest.raises(ValueError, match="frames must be"):
        extractor(frames)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("backbone", "resnet50", "features.backbone 'resnet50' is unknown: allowed efficientnet_lite0"),
        ("input_size", 16, "features.input_size must be an integer >= 32"),
        ("input_size", True, "features.input_size must be an integer >= 32"),
        ("batch_size", 0, "features.batch_size must be an integer >= 1"),
        ("batch_size", 2.5, "features.batch_size must be an integer >= 1"),
        ("threads", -1, "features.threads must be an integer >= 0"),
    ],
)
def test_config_errors_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        FeatureConfig(**{field: value})


# -- scene features and their cache ----------------------------------------------------------------
def test_scene_features_compute_each_state_once_then_come_from_the_cache(tmp_path, small_world, small, network_frames):
    scene = Scene(ROOM, INDEX, small_world)
    updates = Updates()
    first = scene_features(scene, small, tmp_path, updates)
    n = scene.num_states
    assert first.shape == (n, small.dim) and first.dtype == np.float16
    assert sum(network_frames) == n and scene.renders == n and sum(updates.sizes) == n
    assert max(network_frames) == max(updates.sizes) == small.config.batch_size
    assert features_path(tmp_path, scene, small).exists()
    for s in (0, n // 2, n - 1):
        np.testing.assert_allclose(first[s], small(scene.rgb(s)[None])[0], rtol=2e-3, atol=1e-3)
    network_frames.clear()
    again = Scene(ROOM, INDEX, small_world)
    second = scene_features(again, small, tmp_path)
    assert network_frames == [] and again.renders == 0 and np.array_equal(first, second)


def test_without_a_cache_dir_nothing_is_written(memo_scene, small, reference, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert np.array_equal(scene_features(memo_scene, small, None), reference)
    assert list(tmp_path.iterdir()) == []


def test_other_settings_never_reuse_a_cache(memo_scene, small, reference, tmp_path, network_frames, caplog):
    scene_features(memo_scene, small, tmp_path)
    other = FeatureExtractor(FeatureConfig(input_size=96, threads=1))
    path, other_path = features_path(tmp_path, memo_scene, small), features_path(tmp_path, memo_scene, other)
    other_render = Scene(ROOM, INDEX, WorldConfig(render=RenderConfig(width=96, height=72)))
    assert len({path, other_path, features_path(tmp_path, other_render, small)}) == 3
    shutil.copy(path, other_path)  # the right name with another key inside
    network_frames.clear()
    with caplog.at_level(logging.WARNING):
        rebuilt = scene_features(memo_scene, other, tmp_path)
    assert "written for other settings" in caplog.text
    assert sum(network_frames) == memo_scene.num_states and rebuilt.shape == reference.shape
    assert not np.array_equal(rebuilt, reference)


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage", "shape"])
def test_corrupt_cache_is_reported_and_rebuilt(memo_scene, small, reference, tmp_path, network_frames, caplog, damage):
    scene_features(memo_scene, small, tmp_path)
    path = features_path(tmp_path, memo_scene, small)
    data = path.read_bytes()
    if damage == "truncate":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        middle = len(data) // 2
        path.write_bytes(data[:middle] + bytes([data[middle] ^ 0xFF]) + data[middle + 1 :])
    elif damage == "garbage":
        path.write_bytes(b"not a cache at all")
    else:  # a whole file with the right key inside, but one state short
        np.savez(path, key=np.load(path)["key"], features=reference[:-1])
    network_frames.clear()
    with caplog.at_level(logging.WARNING):
        rebuilt = scene_features(memo_scene, small, tmp_path)
    assert "ignoring feature cache" in caplog.text
    assert sum(network_frames) == memo_scene.num_states and np.array_equal(rebuilt, reference)
    network_frames.clear()
    assert np.array_equal(scene_features(memo_scene, small, tmp_path), reference) and network_frames == []


def test_a_killed_scene_goes_on_from_its_partial_file(
    memo_scene, small, reference, tmp_path, network_frames, monkeypatch
):
    """Killed in its fourth batch, a scene keeps the three batches saved before; the next call computes
    only the rest, to the same features, and removes the partial file."""
    monkeypatch.setattr(features_module, "PARTIAL_SECONDS", 0.0)  # save after every batch
    original = FeatureExtractor.__call__
    batches = []

    def killed_in_the_fourth(self, rgb):
        batches.append(len(rgb))
        if len(batches) == 4:
            raise KeyboardInterrupt
        return original(self, rgb)

    monkeypatch.setattr(FeatureExtractor, "__call__", killed_in_the_fourth)
    with pytest.raises(KeyboardInterrupt):
        scene_features(memo_scene, small, tmp_path)
    path = features_path(tmp_path, memo_scene, small)
    partial = partial_path(path)
    assert not path.exists() and len(np.load(partial)["features"]) == 3 * small.config.batch_size
    monkeypatch.setattr(FeatureExtractor, "__call__", original)
    network_frames.clear()
    updates = Updates()
    resumed = scene_features(memo_scene, small, tmp_path, updates)
    assert sum(network_frames) == memo_scene.num_states - 3 * small.config.batch_size
    assert sum(updates.sizes) == memo_scene.num_states  # the progress line counts the saved states too
    assert np.array_equal(resumed, reference) and path.exists() and not partial.exists()


def test_an_unusable_partial_file_is_reported_and_the_scene_starts_over(
    memo_scene, small, reference, tmp_path, network_frames, caplog
):
    partial = partial_path(features_path(tmp_path, memo_scene, small))
    partial.write_bytes(b"not features")
    network_frames.clear()
    with caplog.at_level(logging.WARNING):
        rebuilt = scene_features(memo_scene, small, tmp_path)
    assert "ignoring partial features" in caplog.text
    assert sum(network_frames) == memo_scene.num_states and np.array_equal(rebuilt, reference)
    assert not partial.exists()


def test_the_precompute_progress_line_moves_within_a_scene_and_ends_on_the_total(tmp_path, small_world, small, capsys):
    world = WorldConfig(render=small_world.render, cache_dir=str(tmp_path))
    ids = [(ROOM, INDEX), ("bathroom", 2)]
    scenes = [Scene(room, index, world) for room, index in ids]
    jobs = [(scene.num_states, (*ids[k], world, small.config)) for k, scene in enumerate(scenes)]
    assert run_per_scene(_features_job, jobs, "features", workers=2, interval=0.05) == 2
    counts = [int(n) for n in re.findall(r"features: (\d+)/", capsys.readouterr().err)]
    sizes = [s.num_states for s in scenes]
    assert counts[-1] == sum(sizes) and counts == sorted(counts)
    # the workers report each batch: the line moved between scene ends, not only at them
    assert set(counts) - {0, *sizes, sum(sizes)}, counts


def test_a_state_count_reports_at_most_its_scene_and_tops_up_at_the_end():
    added: list[int] = []
    count = StateCount(added.append, 100)
    count.update(30)
    count.update(90)  # more than is left: only the rest
    count.finish()
    assert added == [30, 70]
    resumed = StateCount(added.append, 50)
    resumed.finish()  # work that reported nothing (a cached scene) still counts whole
    assert added[-1] == 50


def test_precompute_features_fills_the_cache_in_parallel_with_the_same_features(
    tmp_path, small_world, small, reference
):
    world = WorldConfig(render=small_world.render, cache_dir=str(tmp_path))
    scenes = [(ROOM, INDEX), ("bathroom", 2), (ROOM, INDEX)]  # a repeat is computed once
    assert precompute_features(scenes, world, small.config, workers=2, show_progress=False) == 2
    for room, index in scenes:
        assert features_path(tmp_path, Scene(room, index, world), small).exists()
    cached = scene_features(Scene(ROOM, INDEX, world), small, tmp_path)
    np.testing.assert_allclose(cached, reference, rtol=2e-3, atol=1e-3)  # a worker's one thread, same network
    assert precompute_features(scenes, world, small.config, workers=2, show_progress=False) == 0
