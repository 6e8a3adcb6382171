"""The uniform random policy's exact expectation: by hand on a tiny graph, and against the evaluation
loop playing it on a real scene."""

from __future__ import annotations

import numpy as np
import pytest

from ctxnav.context.grid import GridConfig
from ctxnav.learning.chance import expected_outcomes, random_policy_expectation
from ctxnav.learning.evaluate import run_episodes
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.policies import MODELS, ModelConfig, build_model
from ctxnav.world.navigation import DONE
from ctxnav.world.task import EpisodeSampler, TaskConfig


def two_states() -> tuple[np.ndarray, np.ndarray]:
    """State 0 (target not visible) moves to state 1 (visible) by every move; state 1 stays."""
    transitions = np.ones((2, 9), dtype=np.int64)
    transitions[:, DONE] = np.arange(2)
    return transitions, np.array([False, True])


def test_two_steps_by_hand():
    transitions, visible = two_states()
    starts, lengths = np.array([0]), np.array([2])  # one move, then Done
    success, spl = expected_outcomes(transitions, visible, starts, lengths, TaskConfig(max_steps=2))
    # Step 1 must move (8/9; a Done there fails), step 2 must be Done (1/9): success on step 2 = l.
    assert success[0] == pytest.approx(8 / 81) and spl[0] == pytest.approx(8 / 81)
    no_done = TaskConfig(max_steps=2, done_signal=False)
    success, spl = expected_outcomes(transitions, visible, starts, np.array([1]), no_done)
    # Without Done: a move on step 1 succeeds (8/9, SPL 1); else the no-op Done, then a move (8/81, SPL 1/2).
    assert success[0] == pytest.approx(8 / 9 + 8 / 81) and spl[0] == pytest.approx(8 / 9 + 4 / 81)


def test_the_evaluation_loop_plays_the_random_policy_as_expected(bathroom):
    """Thousands of sampled episodes agree with the exact numbers within sampling noise, with and
    without Done: the step limit, the Done rules and the SPL weights are counted alike."""
    spec, model = MODELS["random"], build_model(ModelConfig(name="random"))
    for done in (True, False):
        task = TaskConfig(max_steps=60, done_signal=done)
        episodes = EpisodeSampler([bathroom], "known", task).fixed_episodes(600, seed=3)
        exact = random_policy_expectation(episodes)
        stats = run_episodes(model, episodes, lambda src, n: VecSearch(src, n, spec, GridConfig()), num_envs=64)
        sampled = np.mean([s.outcome == "success" for s in stats])
        se = np.sqrt(exact["success"] * (1 - exact["success"]) / len(stats))
        assert 0.02 < exact["success"] < 0.98  # a check that could fail either way
        assert abs(sampled - exact["success"]) < 4 * se, (done, sampled, exact)
        assert abs(np.mean([s.spl for s in stats]) - exact["spl"]) < 4 * se
