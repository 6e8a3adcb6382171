from dataclasses import replace

import numpy as np
import pytest

from ctxnav.world.navigation import NavigationConfig
from ctxnav.world.precompute import precompute
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig


@pytest.fixture()
def world(tmp_path):
    return WorldConfig(render=RenderConfig(width=96, height=72), cache_dir=str(tmp_path))


def _all_boxes(scene):
    return [scene.boxes(s).copy() for s in range(scene.num_states)]


def test_cache_round_trip_renders_nothing_the_second_time(world):
    first = Scene("bathroom", 2, world)
    first.ensure_observed()
    assert first.renders == first.num_states and first.cache_file().exists()
    second = Scene("bathroom", 2, world)
    second.ensure_observed()
    assert second.renders == 0
    assert all(np.array_equal(a, b) for a, b in zip(_all_boxes(first), _all_boxes(second)))


def test_other_settings_never_reuse_a_cache(world):
    Scene("bathroom", 2, world).ensure_observed()
    for other in (
        replace(world, render=RenderConfig(width=96, height=72, vertical_fov=70.0)),
        replace(world, render=replace(world.render, box_pass="direct")),  # the box pass is part of the key
        replace(world, render=replace(world.render, box_resolution=1.0)),
        replace(world, navigation=NavigationConfig(grid_step=0.25)),
    ):
        scene = Scene("bathroom", 2, other)
        assert scene.cache_file() != Scene("bathroom", 2, world).cache_file()
        assert not scene.load_cache()


def test_a_cache_with_a_foreign_key_is_refused(world, caplog):
    scene = Scene("bathroom", 2, world)
    scene.ensure_observed()
    path = scene.cache_file()
    other = Scene("bathroom", 3, world)
    other.ensure_observed()
    other.cache_file().replace(path)  # right name, wrong contents
    again = Scene("bathroom", 2, world)
    assert not again.load_cache()
    assert "other settings" in caplog.text and not path.exists()


@pytest.mark.parametrize("damage", ["truncate", "flip", "garbage"])
def test_corrupt_cache_is_reported_and_rebuilt(world, damage, caplog):
    scene = Scene("bathroom", 2, world)
    scene.ensure_observed()
    expected = _all_boxes(scene)
    path = scene.cache_file()
    data = bytearray(path.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "flip":
        data[len(data) // 2] ^= 0xFF
    else:
        data = bytearray(b"not a cache at all")
    path.write_bytes(bytes(data))
    rebuilt = Scene("bathroom", 2, world)
    rebuilt.ensure_observed()
    assert "corrupt" in caplog.text or "inconsistent" in caplog.text
    assert rebuilt.renders == rebuilt.num_states  # rebuilt, not used
    assert all(np.array_equal(a, b) for a, b in zip(expected, _all_boxes(rebuilt)))
    assert Scene("bathroom", 2, world).load_cache()  # and written back whole


def test_parallel_precompute_matches_direct_rendering(world, tmp_path):
    reports = precompute([("bathroom", 2), ("bathroom", 4)], world, workers=2, show_progress=False)
    assert sorted(r.scene for r in reports) == ["bathroom_002", "bathroom_004"] and all(r.rendered for r in reports)
    direct = Scene("bathroom", 4, replace(world, cache_dir=None))
    cached = Scene("bathroom", 4, world)
    assert cached.load_cache()
    assert all(np.array_equal(a, b) for a, b in zip(_all_boxes(direct), _all_boxes(cached)))
    again = precompute([("bathroom", 2)], world, workers=2, show_progress=False)
    assert [r.rendered for r in again] == [False]


def test_rgb_cache_serves_frames_without_rendering(world):
    cfg = replace(world, cache_rgb=True)
    scene = Scene("bathroom", 2, cfg)
    scene.ensure_observed()
    frame = scene.view(11).rgb
    loaded = Scene("bathroom", 2, cfg)
    assert loaded.load_cache()
    assert np.array_equal(loaded.rgb(11), frame) and loaded.renders == 0
