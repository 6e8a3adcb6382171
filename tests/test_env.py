import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ctxnav.world.env import EnvConfig, ObjectSearchEnv


@pytest.fixture(scope="module")
def env(bathroom, small_world):
    cfg = EnvConfig(room_types=("bathroom",), scene_indices=(1,), world=small_world, observe_rgb=True)
    return ObjectSearchEnv(cfg, render_mode="rgb_array", scenes=[bathroom])


def test_passes_gymnasiums_own_checker(env):
    check_env(env, skip_render_check=False)


def test_registered_with_gymnasium(bathroom, small_world):
    import gymnasium as gym

    from ctxnav.world.env import ENV_ID

    cfg = EnvConfig(room_types=("bathroom",), scene_indices=(1,), world=small_world)
    env = gym.make(ENV_ID, config=cfg, scenes=[bathroom])
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


def test_reset_is_seeded_and_observations_match_the_scene(env, bathroom):
    a, info_a = env.reset(seed=7)
    b, info_b = env.reset(seed=7)
    assert info_a == info_b and all(np.array_equal(a[k], b[k]) for k in a)
    state = env.episode.state
    n = a["num_boxes"]
    boxes = bathroom.boxes(state)
    assert n == min(len(boxes), env.config.max_boxes)
    assert np.array_equal(a["boxes"][:n], boxes[:n, 1:])
    assert (a["boxes"][n:] == 0).all()
    assert a["rgb"].shape == (120, 160, 3) and np.array_equal(env.render(), a["rgb"])


def test_episode_ends_with_an_outcome(env):
    env.reset(seed=1)
    for _ in range(400):
        _, _, term, trunc, info = env.step(env.action_space.sample())
        if term or trunc:
            assert info["outcome"] in ("success", "done_failure", "lost_failure")
            assert 0.0 <= info["spl"] <= 1.0
            break
    else:
        pytest.fail("episode never ended")


def test_invalid_actions_are_clear_errors(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action 'left'; allowed: integers 0..8"):
        env.step("left")
    with pytest.raises(ValueError, match="invalid action -1"):
        env.step(-1)


def test_bad_env_config_names_the_field():
    with pytest.raises(ValueError, match="unknown room type 'hall'"):
        EnvConfig(room_types=("hall",))
    with pytest.raises(ValueError, match="env.scene_indices"):
        EnvConfig(scene_indices=(-2,))
