"""The learner core: one actor-critic update per batch of rollouts, V-trace corrected.

Used unchanged by `ctxnav train` and by the distributed learner service, which both save and
resume it through `Learner.checkpoint()` / `Learner.restore()` (the one checkpoint format,
`ctxnav.learning.checkpoint`). Defaults are the public code's A3C settings unless marked as our
measured choice (docs/learning.md).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch
from torch import nn

from ctxnav.learning.checkpoint import Checkpoint, CheckpointError
from ctxnav.learning.rollout import Rollout
from ctxnav.learning.vtrace import vtrace
from ctxnav.models.policies import to_tensors

log = logging.getLogger(__name__)

PRODUCTS = ("float32", "bfloat16")  # LearnerConfig.products' choices


@dataclass(frozen=True)
class LearnerConfig:
    rollout_length: int = 5  # n of the n-step rollouts (public code)
    gamma: float = 0.99  # discount; the public code used 0.7, see docs/learning.md for the measurement
    entropy_coef: float = 0.01  # entropy bonus (public code)
    value_coef: float = 0.5  # times 0.5 * (R - V)^2, i.e. 0.25 (R - V)^2 as the public code
    max_grad_norm: float = 40.0  # gradient-norm clipping (public code)
    learning_rate: float = 7e-4  # RMSProp learning rate (paper V-B, public code)
    rmsprop_alpha: float = 0.99  # RMSProp smoothing constant (public code)
    rmsprop_eps: float = 1e-5  # measured choice (docs/learning.md); the public code's 0.1 barely learns here
    total_frames: int = 25_000_000  # frame budget over which the learning rate decays linearly to 0
    reward_clip: float | None = None  # clip rewards to [-c, c] before the update (public code: 1.0)
    rho_bar: float = 1.0  # V-trace truncation of importance weights (IMPALA)
    c_bar: float = 1.0  # V-trace truncation of the trace coefficients (IMPALA)
    max_policy_lag: int = 20  # rollouts more versions behind than this are dropped, not learned from
    products: str = "float32"  # operand dtype of the update's largest matrix products, the visual branch's
    # first layer's and the LSTM's: float32, or bfloat16 (8 bits of mantissa; weights, activations and
    # gradients stay float32), faster only where the CPU multiplies bfloat16 natively (docs/benchmarks.md);
    # actors and evaluators run float32 either way

    def __post_init__(self) -> None:
        checks = {
            "rollout_length": self.rollout_length >= 1,
            "gamma": 0.0 <= self.gamma <= 1.0,
            "entropy_coef": self.entropy_coef >= 0,
            "value_coef": self.value_coef >= 0,
            "max_grad_norm": self.max_grad_norm > 0,
            "learning_rate": self.learning_rate > 0,
            "rmsprop_alpha": 0 < self.rmsprop_alpha < 1,
            "rmsprop_eps": self.rmsprop_eps > 0,
            "total_frames": self.total_frames >= 1,
            "rho_bar": self.rho_bar > 0,
            "c_bar": self.c_bar > 0,
            "max_policy_lag": self.max_policy_lag >= 0,
            "reward_clip": self.reward_clip is None or self.reward_clip > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"learner.{name} has an invalid value: {getattr(self, name)!r}")
        if self.products not in PRODUCTS:
            raise ValueError(f"learner.products must be one of {', '.join(PRODUCTS)}, got {self.products!r}")


@dataclass
class UpdateStats:
    loss: float
    policy_loss: float
    value_loss: float
    entropy: float
    grad_norm: float
    learning_rate: float
    policy_lag: int
    frames: int
    applied: bool  # False when the update was skipped (non-finite loss or gradient)


class Learner:
    """Owns the model being trained, its optimiser and schedule, and the weights version."""

    def __init__(self, model: nn.Module, config: LearnerConfig = LearnerConfig()) -> None:
        self.model = model
        self.config = config
        params = list(model.parameters())
        self.optimizer = (
            torch.optim.RMSprop(params, lr=config.learning_rate, alpha=config.rmsprop_alpha, eps=config.rmsprop_eps)
            if params
            else None
        )
        self.version = 0  # increases by one per applied update
        self.frames = 0  # environment frames learned from
        self.updates = 0
        self.skipped_updates = 0
        self.dropped_rollouts = 0
        self._products = getattr(torch, config.products)

    def checkpoint(self, config: dict) -> Checkpoint:
        """Everything needed to go on training from here; `config` is the run's config as plain data."""
        return Checkpoint(
            config=config,
            model=self.model.state_dict(),
            version=self.version,
            frames=self.frames,
            updates=self.updates,
            optimizer=self.optimizer.state_dict() if self.optimizer is not None else {},
            torch_rng=torch.get_rng_state(),
        )

    def restore(self, checkpoint: Checkpoint) -> None:
        """Go on from `checkpoint`: weights, optimiser, counts and torch's RNG as they were saved."""
        if not checkpoint.resumable:
            raise CheckpointError("a weights-only checkpoint (no optimiser state) cannot be resumed")
        self.model.load_state_dict(checkpoint.model)
        if self.optimizer is not None:
            self.optimizer.load_state_dict(checkpoint.optimizer)
        self.version, self.frames, self.updates = checkpoint.version, checkpoint.frames, checkpoint.updates
        torch.set_rng_state(checkpoint.torch_rng)

    def learning_rate(self) -> float:
        return self.config.learning_rate * max(0.0, 1.0 - self.frames / self.config.total_frames)

    def policy_lag(self, rollout: Rollout) -> int:
        return self.version - rollout.policy_version

    def too_stale(self, rollout: Rollout) -> bool:
        return self.policy_lag(rollout) > self.config.max_policy_lag

    def update(self, rollout: Rollout) -> UpdateStats | None:
        """One gradient step on `rollout` (validated first). None if it was too stale to use."""
        rollout.validate()
        if self.too_stale(rollout):
            self.dropped_rollouts += 1
            return None
        cfg = self.config
        t_len = rollout.length
        lag = self.policy_lag(rollout)
        obs = to_tensors(rollout.observations)
        starts = torch.from_numpy(rollout.starts)
        state = None if rollout.initial_state is None else tuple(torch.from_numpy(s) for s in rollout.initial_state)
        self.model.train()
        products = self._products
        logits, values, final = self.model({k: v[:t_len] for k, v in obs.items()}, state, starts[:t_len], products)
        # The last observation only bootstraps the value: without autograd, so that the backward
        # pass (above all the visual branch's weight gradient) runs over T steps, not T + 1.
        with torch.no_grad():
            bootstrap = self.model({k: v[t_len:] for k, v in obs.items()}, final, starts[t_len:], products)[1][0]
        actions = torch.from_numpy(rollout.actions)
        log_probs = torch.log_softmax(logits, dim=-1)
        action_logp = log_probs.gather(-1, actions[..., None])[..., 0]
        rewards = torch.from_numpy(rollout.rewards)
        if cfg.reward_clip is not None:
            rewards = rewards.clamp(-cfg.reward_clip, cfg.reward_clip)
        discounts = cfg.gamma * (~torch.from_numpy(rollout.dones)).float()
        log_rhos = action_logp.detach() - torch.from_numpy(rollout.behaviour_logp)
        targets = vtrace(log_rhos, discounts, rewards, values.detach(), bootstrap, cfg.rho_bar, cfg.c_bar)
        # Sum over the rollout's steps and average over its episodes: each slot contributes what
        # one A3C worker's n-step update did, whatever the number of slots.
        batch = rollout.batch
        policy_loss = -(action_logp * targets.advantages).sum() / batch
        value_loss = cfg.value_coef * 0.5 * ((targets.vs - values) ** 2).sum() / batch
        entropy = -(log_probs.exp() * log_probs).sum(-1).sum() / batch
        loss = policy_loss + value_loss - cfg.entropy_coef * entropy
        lr = self.learning_rate()
        stats = UpdateStats(
            loss.item(),
            policy_loss.item(),
            value_loss.item(),
            entropy.item() / t_len,
            0.0,
            lr,
            lag,
            rollout.frames,
            False,
        )
        if self.optimizer is None:  # nothing to train (the random policy)
            self.frames += rollout.frames
            return stats
        self.optimizer.zero_grad(set_to_none=True)
        if not math.isfinite(stats.loss):
            return self._skip(stats, "loss")
        loss.backward()
        grad_norm = self._clip_gradients()
        stats.grad_norm = grad_norm
        if not math.isfinite(grad_norm):
            self.optimizer.zero_grad(set_to_none=True)
            return self._skip(stats, "gradient")
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.step()
        self.version += 1
        self.updates += 1
        self.frames += rollout.frames
        stats.applied = True
        return stats

    def _clip_gradients(self) -> float:
        """The gradients' total norm, scaled down to `max_grad_norm` if above, as `clip_grad_norm_`
        does; unlike it, gradients within the bound are left alone instead of multiplied by 1.0
        (a pass over every gradient on each update, docs/benchmarks.md)."""
        grads = [p.grad for p in self.model.parameters() if p.grad is not None]
        norm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
        scale = self.config.max_grad_norm / (norm + 1e-6)
        if math.isfinite(norm) and scale < 1.0:  # a non-finite norm: the caller skips the update
            for g in grads:
                g.mul_(scale)
        return norm

    def _skip(self, stats: UpdateStats, what: str) -> UpdateStats:
        """A non-finite loss or gradient: keep the last good weights, count it, say so."""
        self.skipped_updates += 1
        log.error("non-finite %s (loss %s); update skipped, weights kept at version %d", what, stats.loss, self.version)
        return stats
