import numpy as np
import pytest
import torch

from ctxnav.context.grid import GridConfig
from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.evaluate import run_episodes
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.learning.measures import summarize
from ctxnav.learning.rollout import Rollout, concatenate
from ctxnav.learning.vec_env import VecSearch
from ctxnav.learning.vtrace import vtrace
from ctxnav.models.policies import GRID, TARGET_ID, ModelConfig, build_model, example_inputs, to_tensors
from ctxnav.world.navigation import DONE
from ctxnav.world.task import EpisodeSampler, TargetMap, TaskConfig

IDENTITY = np.eye(108, dtype=np.float32)  # grids show only the target: no embedding needed


def fake_rollout(t=5, b=3, version=0, seed=0):
    rng = np.random.default_rng(seed)
    return Rollout(
        observations={
            TARGET_ID: np.zeros((t + 1, b), np.int64),
            GRID: rng.random((t + 1, b, 4, 16, 16)).astype(np.float32),
        },
        actions=rng.integers(0, 9, (t, b)),
        rewards=np.full((t, b), -0.01, np.float32),
        dones=np.zeros((t, b), bool),
        behaviour_logp=np.full((t, b), np.log(1 / 9), np.float32),
        starts=np.zeros((t + 1, b), bool),
        policy_version=version,
    )


def grid_learner(**kw):
    model = build_model(ModelConfig(name="ours_grid"), GridConfig())
    return model, Learner(model, LearnerConfig(**kw))


def test_an_update_changes_the_weights_and_counts():
    model, learner = grid_learner()
    before = [p.detach().clone() for p in model.parameters()]
    stats = learner.update(fake_rollout())
    assert stats.applied and learner.version == 1 and learner.frames == 15
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))
    assert np.isfinite([stats.loss, stats.entropy, stats.grad_norm]).all()


def one_pass_loss(model, rollout: Rollout, cfg: LearnerConfig) -> float:
    """The update's loss with one forward pass over all T + 1 observations, bootstrap included."""
    t, b = rollout.length, rollout.batch
    with torch.no_grad():
        state = tuple(torch.from_numpy(s) for s in rollout.initial_state)
        logits, values, _ = model(to_tensors(rollout.observations), state, torch.from_numpy(rollout.starts))
    log_probs = torch.log_softmax(logits[:t], dim=-1)
    logp = log_probs.gather(-1, torch.from_numpy(rollout.actions)[..., None])[..., 0]
    discounts = cfg.gamma * (~torch.from_numpy(rollout.dones)).float()
    rewards = torch.from_numpy(rollout.rewards)
    targets = vtrace(logp - torch.from_numpy(rollout.behaviour_logp), discounts, rewards, values[:t], values[t])
    policy = -(logp * targets.advantages).sum() / b
    value = cfg.value_coef * 0.5 * ((targets.vs - values[:t]) ** 2).sum() / b
    entropy = -(log_probs.exp() * log_probs).sum() / b
    return float(policy + value - cfg.entropy_coef * entropy)


def test_the_bootstrap_value_without_autograd_gives_the_one_pass_loss():
    """The update runs the last observation (the bootstrap) apart, without autograd; here an episode
    starts inside the rollout and at that last observation, so the LSTM state is reset there too."""
    torch.manual_seed(0)
    config = ModelConfig(name="ours_lstm", feature_dim=32, hidden=16, lstm_layers=2)
    model = build_model(config, GridConfig())
    rollout = fake_rollout(t=5, b=3)
    rollout.observations = {k: v.numpy() for k, v in example_inputs(config.spec, 6, 3, feature_dim=32).items()}
    rollout.starts[[2, 5], 0] = True
    rollout.initial_state = tuple(torch.randn_like(s).numpy() for s in model.initial_state(3))
    learner = Learner(model, LearnerConfig())
    expected = one_pass_loss(model, rollout, learner.config)
    assert learner.update(rollout).loss == pytest.approx(expected, rel=1e-5)


def test_gradients_over_the_bound_are_clipped_to_it_and_others_left_alone():
    for bound, clipped in ((1e-3, True), (1e6, False)):
        model, learner = grid_learner(max_grad_norm=bound)
        stats = learner.update(fake_rollout())
        norm = float(torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in model.parameters()])))
        assert norm == pytest.approx(bound if clipped else stats.grad_norm, rel=1e-4)
        assert (stats.grad_norm > 10 * bound) == clipped


def test_learning_rate_decays_linearly_to_zero():
    _, learner = grid_learner(total_frames=30)
    lrs = []
    for _ in range(3):
        lrs.append(learner.learning_rate())
        learner.update(fake_rollout())
    assert lrs == pytest.approx([7e-4, 7e-4 / 2, 0.0]) and learner.learning_rate() == 0.0


def test_non_finite_loss_keeps_the_last_good_weights(caplog):
    model, learner = grid_learner()
    learner.update(fake_rollout())
    good = [p.detach().clone() for p in model.parameters()]
    bad = fake_rollout()
    bad.rewards[:] = 3e38  # finite input, but the squared value error overflows to inf
    stats = learner.update(bad)
    assert not stats.applied and learner.skipped_updates == 1 and learner.version == 1
    assert all(torch.equal(a, b) for a, b in zip(good, model.parameters()))
    assert "update skipped" in caplog.text
    assert learner.update(fake_rollout()).applied  # and it goes on learning afterwards


def test_stale_rollouts_are_dropped_and_lag_is_reported():
    _, learner = grid_learner(max_policy_lag=2)
    for _ in range(4):
        learner.update(fake_rollout(version=learner.version))
    assert learner.update(fake_rollout(version=1)) is None and learner.dropped_rollouts == 1
    assert learner.update(fake_rollout(version=2)).policy_lag == 2


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda r: setattr(r, "actions", r.actions + 9), "actions must be integers in 0..8"),
        (lambda r: r.rewards.__setitem__((0, 0), np.nan), "non-finite rewards"),
        (lambda r: setattr(r, "dones", r.dones[:2]), "rollout.dones must be"),
        (lambda r: r.behaviour_logp.__setitem__((0, 0), 0.5), "log-probabilities"),
        (lambda r: r.observations[GRID].__setitem__((0, 0, 0, 0, 0), np.inf), "non-finite values"),
    ],
)
def test_invalid_rollouts_are_refused_with_a_reason(damage, message):
    _, learner = grid_learner()
    r = fake_rollout()
    damage(r)
    with pytest.raises(ValueError, match=message):
        learner.update(r)
    assert learner.version == 0


def test_concatenate_stacks_slots_and_keeps_the_oldest_version():
    both = concatenate([fake_rollout(version=3), fake_rollout(b=2, version=1)])
    assert both.batch == 5 and both.policy_version == 1 and both.observations[GRID].shape[:2] == (6, 5)


def test_bad_learner_config_names_the_field():
    with pytest.raises(ValueError, match="learner.gamma"):
        LearnerConfig(gamma=1.5)
    with pytest.raises(ValueError, match="learner.reward_clip"):
        LearnerConfig(reward_clip=0.0)


def test_a_few_hundred_updates_beat_random(bathroom):
    """On one small scene and one target, a short training beats the random policy clearly."""
    torch.manual_seed(0)
    torch.set_num_threads(1)
    task = TaskConfig(max_steps=100)
    sampler = EpisodeSampler([bathroom], {"bathroom": ("LightSwitch",)}, task, seed=0)
    grid = GridConfig()
    spec = ModelConfig(name="ours_grid").spec

    def make_vec(source, n):
        return VecSearch(source, n, spec, grid, cosine=IDENTITY)

    def score(model):
        episodes = sampler.fixed_episodes(60, seed=1)
        return summarize(run_episodes(model, episodes, make_vec, num_envs=16, seed=0))["overall"]

    random_score = score(build_model(ModelConfig(name="random"), grid))
    model, learner = grid_learner(total_frames=10**6)
    collector = RolloutCollector(make_vec(sampler.sample, 16), model, 5, seed=0)
    for _ in range(600):
        learner.update(collector.collect(learner.version)[0])
    trained = score(model)
    assert trained["success"] > random_score["success"] + 0.25, (trained, random_score)
    assert trained["spl"] > random_score["spl"]


def random_policy_success(target_map: TargetMap, transitions: np.ndarray, starts: np.ndarray, max_steps: int) -> float:
    """The exact success rate of the uniform random policy over `starts`, within `max_steps`.

    p_k(s) = [s visible] / 9 + sum over the 8 moves of p_{k-1}(next(s, move)) / 9, with p_0 = 0:
    Done succeeds only where the target is visible and ends the episode elsewhere. This is the
    level a measured Random should sit near (the paper's AI2-THOR rooms gave it about 5%).
    """
    n_actions = transitions.shape[1]
    moves = transitions[:, [a for a in range(n_actions) if a != DONE]]
    p = np.zeros(len(transitions))
    visible = target_map.visible.astype(np.float64)
    for _ in range(max_steps):
        p = (visible + p[moves].sum(axis=1)) / n_actions
    return float(p[starts].mean())


def test_measured_random_matches_its_exact_success_rate(bathroom):
    """Random's measured success sits at the level the state graph predicts for it."""
    task = TaskConfig(max_steps=300)
    sampler = EpisodeSampler([bathroom], {"bathroom": ("LightSwitch",)}, task, seed=0)
    _, tmap, starts = sampler.tasks[0]
    expected = random_policy_success(tmap, bathroom.graph.transitions, starts, task.max_steps)
    episodes = sampler.fixed_episodes(800, seed=2)
    spec = ModelConfig(name="random").spec
    stats = run_episodes(
        build_model(ModelConfig(name="random")),
        episodes,
        lambda src, n: VecSearch(src, n, spec, GridConfig()),
        num_envs=32,
        seed=0,
    )
    measured = summarize(stats)["overall"]["success"]
    # starts are drawn with replacement from the valid ones, so the mean over starts is the target
    se = np.sqrt(expected * (1 - expected) / len(episodes))
    assert 0.0 < expected < 0.5 and abs(measured - expected) < 4 * se + 0.01, (measured, expected)
