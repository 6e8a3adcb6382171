import time

import numpy as np
import pytest

from ctxnav.context.grid import GridConfig, GridStack, build_depth_grid, build_grid, nearness, target_similarity
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.policies import DEPTH, GRID, MODELS
from ctxnav.world.boxes import INSTANCE
from ctxnav.world.classes import CLASS_NAMES
from ctxnav.world.task import EpisodeSampler, TaskConfig


def boxes(*rows):
    """Rows of (class_id, x1, y1, x2, y2) -> box arrays with instance and pixel columns."""
    return np.array([[i, c, x1, y1, x2, y2, 1] for i, (c, x1, y1, x2, y2) in enumerate(rows)], dtype=np.int32)


COS = np.array([[1.0, 0.5, -0.3], [0.5, 1.0, 0.2], [-0.3, 0.2, 1.0]], dtype=np.float32)


def test_cells_follow_floor_of_16_times_centre():
    sim = target_similarity(COS, 0)
    # centre (10, 10) -> (0, 0); centre (399, 299) -> last cell (the public code never reached it)
    g = build_grid(boxes((0, 0, 0, 20, 20), (1, 398, 298, 400, 300)), sim, 400, 300)
    assert g[0, 0] == 1.0 and g[15, 15] == 0.5
    assert np.count_nonzero(g) == 2
    # centre x = 25 -> floor(16 * 25 / 400) = 1; y = 20 -> floor(16 * 20 / 300) = 1
    g = build_grid(boxes((0, 20, 15, 30, 25)), sim, 400, 300)
    assert g[1, 1] == 1.0
    # y = 18.5 -> floor(0.987) = 0: the row changes exactly at 300 / 16 = 18.75
    g = build_grid(boxes((0, 20, 15, 30, 22)), sim, 400, 300)
    assert g[0, 1] == 1.0


def test_max_over_a_cell_and_no_negative_similarity():
    sim = target_similarity(COS, 0)
    g = build_grid(boxes((1, 0, 0, 10, 10), (0, 2, 2, 8, 8), (2, 100, 100, 110, 110)), sim, 400, 300)
    assert g[0, 0] == 1.0  # the target beats the 0.5 of class 1 in the same cell
    assert g.min() == 0.0 and np.count_nonzero(g) == 1  # class 2 is -0.3 to the target: dropped


def test_without_context_only_the_target_shows():
    sim = target_similarity(COS, 1, with_context=False)
    assert sim.tolist() == [0.0, 1.0, 0.0]
    g = build_grid(boxes((0, 0, 0, 10, 10), (1, 200, 150, 210, 160)), sim, 400, 300)
    assert np.count_nonzero(g) == 1 and g[8, 8] == 1.0


def test_empty_view_and_other_sizes():
    sim = target_similarity(COS, 0)
    assert not build_grid(boxes()[:0].reshape(0, 7), sim, 400, 300).any()
    g = build_grid(boxes((0, 390, 290, 400, 300)), sim, 400, 300, size=8)
    assert g.shape == (8, 8) and g[7, 7] == 1.0


def test_stack_keeps_the_last_frames_and_restarts_per_episode():
    stack = GridStack(2, history=4, size=16)
    a, b, c = (np.full((16, 16), v, np.float32) for v in (0.1, 0.2, 0.3))
    stack.reset(0, a)
    assert np.allclose(stack.grids[0], 0.1)
    stack.push(0, b)
    stack.push(0, c)
    assert [float(stack.grids[0, k, 0, 0]) for k in range(4)] == pytest.approx([0.1, 0.1, 0.2, 0.3])
    stack.reset(0, c)  # a new episode never shows the old one's grids
    assert np.allclose(stack.grids[0], 0.3) and not stack.grids[1].any()


def test_bad_grid_config_names_the_field():
    with pytest.raises(ValueError, match="grid.size"):
        GridConfig(size=1)
    with pytest.raises(ValueError, match="grid.history"):
        GridConfig(history=0)


def test_grid_build_speed_is_measured_not_asserted():
    # The speed target (under 20 us per 30-box frame) lives in `ctxnav bench`; here only a sanity
    # bound that catches an accidental Python loop over pixels.
    rng = np.random.default_rng(0)
    b = boxes(*[(int(rng.integers(3)), x, y, x + 20, y + 20) for x, y in rng.integers(0, 280, (30, 2))])
    sim = target_similarity(COS, 0)
    t0 = time.perf_counter()
    for _ in range(200):
        build_grid(b, sim, 400, 300)
    assert (time.perf_counter() - t0) / 200 < 2e-3


def test_the_depth_channel_keeps_the_nearest_object_of_each_cell():
    b = boxes((0, 0, 0, 40, 30), (1, 0, 0, 40, 30), (2, 380, 280, 400, 300))  # two share cell (0, 0)
    depth = build_depth_grid(b, np.array([3.0, 1.0, 0.0]), 400, 300)
    assert depth[0, 0] == pytest.approx(0.5) and depth[15, 15] == pytest.approx(1.0)  # 1 m -> 0.5, touching -> 1
    assert np.count_nonzero(depth) == 2 and nearness(np.array([4.0]))[0] == pytest.approx(0.2)
    assert not build_depth_grid(boxes(), np.zeros(0), 400, 300).any()


def test_slots_see_the_depth_of_their_state(bathroom):
    """A depth model's observation: per cell, the nearness of the objects the boxes show, from the
    agent's position, stacked like the grids."""
    spec = MODELS["ours_grid_depth"]
    sampler = EpisodeSampler([bathroom], "known", TaskConfig())
    vec = VecSearch(sampler.sample, 4, spec, GridConfig(), cosine=np.eye(len(CLASS_NAMES), dtype=np.float32))
    vec.step(np.zeros(4, dtype=np.int64))  # MoveAhead: the stacks' last frame is the new state
    obs = vec.observe()
    assert obs[DEPTH].shape == obs[GRID].shape == (4, 4, 16, 16)
    rc = bathroom.config.render
    for i, ep in enumerate(vec.episodes):
        b = bathroom.boxes(ep.state)
        position = bathroom.graph.decompose(ep.state)[0]
        expected = build_depth_grid(b, bathroom.distances[position, b[:, INSTANCE]], rc.width, rc.height)
        np.testing.assert_array_equal(obs[DEPTH][i, -1], expected)
        assert (obs[DEPTH][i, -1] > 0).sum() == (
            build_grid(b, np.ones(len(CLASS_NAMES)), rc.width, rc.height) > 0
        ).sum()
