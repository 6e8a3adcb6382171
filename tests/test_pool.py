"""Train pools beyond twenty scenes, and the rotating working set an actor holds of them."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ctxnav.experiment import ExperimentConfig
from ctxnav.world.pool import SCENE_BYTES, PoolConfig, ScenePool, pool_order
from ctxnav.world.render import RenderConfig
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import TaskConfig

TINY = WorldConfig(render=RenderConfig(width=64, height=48))


@pytest.mark.parametrize("count", [1, 10, 20, 21, 160, 1000])
def test_train_pools_never_include_validation_or_test_scenes(count):
    splits = Splits(train_scenes=count)
    train = list(splits.indices("train"))
    assert len(train) == len(set(train)) == count
    assert train[: min(count, 20)] == list(range(min(count, 20)))  # the first twenty stay the paper's pool
    held_out = set(splits.indices("validation")) | set(splits.indices("test"))
    assert not held_out & set(train)
    assert train[20:] == list(range(30, 30 + count - 20))


def test_train_ranges_that_touch_validation_or_test_are_refused():
    with pytest.raises(ValueError, match=r"splits.train_pool \(0, 22\) overlaps the validation scenes"):
        Splits(train_pool=(0, 22))
    with pytest.raises(ValueError, match="splits.more_train_from must be >= 30"):
        Splits(more_train_from=28)
    with pytest.raises(ValueError, match=r"experiment.scene_indices \[27\] are test scenes"):
        ExperimentConfig(scene_indices=(3, 27))


def test_pool_order_interleaves_room_types_and_depends_on_the_seed():
    ids = [(room, i) for room in ("kitchen", "bathroom") for i in range(6)]
    order = pool_order(ids, seed=1)
    assert sorted(order) == sorted(ids)
    assert [room for room, _ in order] == ["kitchen", "bathroom"] * 6
    assert pool_order(ids, seed=1) == order and pool_order(ids, seed=2) != order


def test_a_working_set_that_cannot_fit_in_memory_is_refused():
    config = PoolConfig(working_set=100)
    config.check_memory(pool_size=4, memory=8 * SCENE_BYTES)  # only 4 scenes are ever held
    with pytest.raises(ValueError, match="pool.working_set=100 needs up to .* GiB"):
        config.check_memory(pool_size=1000, memory=8 * SCENE_BYTES)
    with pytest.raises(ValueError, match="at a 0.1 m grid"):  # 25 times the states of the 0.5 m grid
        config.check_memory(pool_size=4, grid_step=0.1, memory=8 * SCENE_BYTES)


def test_the_working_set_stays_within_its_bound_while_rotating(tmp_path):
    world = replace(TINY, cache_dir=str(tmp_path))
    ids = [("bathroom", i) for i in range(6)]
    config = PoolConfig(working_set=2, rotate_every=3, load_share=1.0)
    pool = ScenePool(ids, world, "known", TaskConfig(), config, seed=0)
    assert len(pool.held) == 1  # one scene per room type to start with
    seen, sizes = set(), []
    for _ in range(40):
        episode = pool.sample()
        assert episode.scene.name in pool.scene_names
        seen.add(episode.scene.name)
        sizes.append(len(pool.held))
        assert {task[0].name for task in pool.sampler.tasks} <= set(pool.scene_names)
    assert max(sizes) == 2  # grows to the bound, never past it
    assert len(seen) == 6  # and rotates through the whole pool
    assert len(list(tmp_path.glob("bathroom_*.npz"))) == 6  # each scene cached as it was first observed


def test_loading_takes_at_most_its_share_of_the_actors_time(tmp_path):
    """With loads that take 10 s (a cold cache) and episodes drawn a second apart, a load every episode
    is asked for but only a quarter of the time goes to loading."""
    now = [0.0]
    ids = [("bathroom", i) for i in range(6)]
    config = PoolConfig(working_set=3, rotate_every=1, load_share=0.25)
    pool = ScenePool(
        ids,
        replace(TINY, cache_dir=str(tmp_path)),
        "known",
        TaskConfig(),
        config,
        on_load=lambda scene: now.__setitem__(0, now[0] + 10.0),
        clock=lambda: now[0],
    )
    loads_at_start = pool.loads
    for _ in range(120):
        now[0] += 1.0
        pool.sample()
        assert pool.load_seconds <= config.load_share * now[0] + 10.0
    assert pool.load_seconds > 0.15 * now[0]  # and it does load, as often as its share allows
    assert pool.loads - loads_at_start >= 3


def test_lazily_observed_scenes_match_precomputed_ones(tmp_path):
    from ctxnav.world.precompute import precompute

    world = replace(TINY, cache_dir=str(tmp_path / "pre"))
    precompute([("bedroom", 1)], world, workers=1, show_progress=False)
    cached = Scene("bedroom", 1, world)
    assert cached.load_cache()
    lazy = Scene("bedroom", 1, replace(TINY, cache_dir=None))
    for s in np.random.default_rng(0).choice(lazy.num_states, 50, replace=False):
        assert np.array_equal(lazy.boxes(int(s)), cached.boxes(int(s)))  # one state at a time, any order
    assert all(np.array_equal(lazy.boxes(s), cached.boxes(s)) for s in range(lazy.num_states))


BOXES_HASH = """
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig
import hashlib
s = Scene("{room}", {index}, WorldConfig(render=RenderConfig(width=64, height=48)))
print(hashlib.sha256(b"".join(s.boxes(i).tobytes() for i in range(s.num_states))).hexdigest())
"""


def test_a_scene_beyond_the_first_thirty_is_byte_identical_in_two_processes():
    def boxes_hash() -> str:
        code = BOXES_HASH.format(room="kitchen", index=57)
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()

    first, second = boxes_hash(), boxes_hash()
    here = Scene("kitchen", 57, TINY)
    mine = hashlib.sha256(b"".join(here.boxes(i).tobytes() for i in range(here.num_states))).hexdigest()
    assert first == second == mine
