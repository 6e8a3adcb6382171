"""Rollouts: T steps of B parallel episodes, the unit that actors produce and the learner consumes.

Observations hold T + 1 steps (the last one bootstraps the value). `starts[t]` marks steps that
begin an episode (the LSTM resets there); `dones[t]` marks steps that ended one. Everything is
numpy so a rollout can cross a process boundary as plain arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctxnav.models.policies import NUM_ACTIONS


@dataclass
class Rollout:
    observations: dict[str, np.ndarray]  # name -> (T + 1, B, ...)
    actions: np.ndarray  # (T, B) int64
    rewards: np.ndarray  # (T, B) float32
    dones: np.ndarray  # (T, B) bool: the episode ended with this step
    behaviour_logp: np.ndarray  # (T, B) float32: log mu(a|x) of the acting policy
    starts: np.ndarray  # (T + 1, B) bool: this observation begins an episode
    policy_version: int  # weights version the actor acted with
    initial_state: tuple[np.ndarray, np.ndarray] | None = None  # LSTM (h, c) before step 0

    @property
    def length(self) -> int:
        return self.actions.shape[0]

    @property
    def batch(self) -> int:
        return self.actions.shape[1]

    @property
    def frames(self) -> int:
        return self.actions.size

    def validate(self) -> None:
        """Shape, dtype, range and finiteness checks; ValueError says what is wrong."""
        t, b = self.actions.shape if self.actions.ndim == 2 else (None, None)
        if t is None or t < 1 or b < 1:
            raise ValueError(f"rollout.actions must be (T, B) with T, B >= 1, got shape {self.actions.shape}")
        for name, arr, shape, kind in (
            ("rewards", self.rewards, (t, b), "f"),
            ("dones", self.dones, (t, b), "b"),
            ("behaviour_logp", self.behaviour_logp, (t, b), "f"),
            ("starts", self.starts, (t + 1, b), "b"),
        ):
            if arr.shape != shape or arr.dtype.kind != kind:
                raise ValueError(f"rollout.{name} must be {shape} of kind {kind!r}, got {arr.shape} {arr.dtype}")
        if self.actions.dtype.kind not in "iu" or self.actions.min() < 0 or self.actions.max() >= NUM_ACTIONS:
            raise ValueError(f"rollout.actions must be integers in 0..{NUM_ACTIONS - 1}")
        if not (np.isfinite(self.rewards).all() and np.isfinite(self.behaviour_logp).all()):
            raise ValueError("rollout has non-finite rewards or log-probabilities")
        if (self.behaviour_logp > 1e-6).any():
            raise ValueError("rollout.behaviour_logp must be <= 0 (log-probabilities)")
        for name, arr in self.observations.items():
            if arr.shape[:2] != (t + 1, b):
                raise ValueError(f"rollout.observations[{name!r}] must start with ({t + 1}, {b}), got {arr.shape}")
            if not all_finite(arr):
                raise ValueError(f"rollout.observations[{name!r}] has non-finite values")


def all_finite(arr: np.ndarray) -> bool:
    """No inf or NaN in a float array (any other array: True). float16 is checked on its exponent
    bits: numpy's isfinite on float16 takes 3-4x as long, for the features of every rollout."""
    if arr.dtype == np.float16:
        return bool(((arr.view(np.uint16) & 0x7C00) != 0x7C00).all())
    return arr.dtype.kind != "f" or bool(np.isfinite(arr).all())


@dataclass
class EpisodeStats:
    """One finished episode, as actors report it with their rollouts and evaluations summarise it."""

    scene: str
    room_type: str
    target: str
    outcome: str  # ctxnav.world.task.SUCCESS, DONE_FAILURE or LOST_FAILURE
    steps: int
    shortest: int  # shortest path from the start, in actions (counting the final Done)
    spl: float
    total_reward: float


def concatenate(rollouts: list[Rollout]) -> Rollout:
    """Several rollouts of the same length side by side (along B); the oldest version counts."""
    if len(rollouts) == 1:
        return rollouts[0]

    def cat(arrays: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(arrays, axis=1)

    states = [r.initial_state for r in rollouts]
    initial = None if states[0] is None else (cat([s[0] for s in states]), cat([s[1] for s in states]))
    return Rollout(
        observations={k: cat([r.observations[k] for r in rollouts]) for k in rollouts[0].observations},
        actions=cat([r.actions for r in rollouts]),
        rewards=cat([r.rewards for r in rollouts]),
        dones=cat([r.dones for r in rollouts]),
        behaviour_logp=cat([r.behaviour_logp for r in rollouts]),
        starts=cat([r.starts for r in rollouts]),
        policy_version=min(r.policy_version for r in rollouts),
        initial_state=initial,
    )
