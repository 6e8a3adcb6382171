"""Acting: batched inference over K episode slots to fill one rollout (rollout and inference side
of Sample Factory's split; the learner only sees the resulting `Rollout`)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ctxnav.learning.rollout import EpisodeStats, Rollout
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.policies import to_tensors


class RolloutCollector:
    """Steps a VecSearch with a policy and cuts the stream into rollouts of `length` steps,
    carrying the LSTM state across rollouts."""

    def __init__(self, vec: VecSearch, model: nn.Module, length: int, seed: int = 0) -> None:
        self.vec = vec
        self.model = model
        self.length = length
        self.generator = torch.Generator().manual_seed(seed)
        self.state = model.initial_state(vec.num_envs)
        self._obs = vec.observe()

    @torch.inference_mode()
    def collect(self, policy_version: int) -> tuple[Rollout, list[EpisodeStats]]:
        t_len, k = self.length, self.vec.num_envs
        obs_steps = [self._obs]
        starts = [self.vec.starts.copy()]
        actions = np.zeros((t_len, k), np.int64)
        logps = np.zeros((t_len, k), np.float32)
        rewards = np.zeros((t_len, k), np.float32)
        dones = np.zeros((t_len, k), dtype=bool)
        initial = None if self.state is None else tuple(s.numpy().copy() for s in self.state)
        finished: list[EpisodeStats] = []
        for t in range(t_len):
            inputs = {name: v[None] for name, v in to_tensors(obs_steps[-1]).items()}
            start_mask = torch.from_numpy(starts[-1])[None]
            logits, _, self.state = self.model(inputs, self.state, start_mask)
            log_probs = torch.log_softmax(logits[0], dim=-1)
            action = torch.multinomial(log_probs.exp(), 1, generator=self.generator)
            actions[t] = action[:, 0].numpy()
            logps[t] = log_probs.gather(1, action)[:, 0].numpy()
            rewards[t], dones[t], ended = self.vec.step(actions[t])
            finished.extend(ended)
            obs_steps.append(self.vec.observe())
            starts.append(self.vec.starts.copy())
        self._obs = obs_steps[-1]
        observations = {name: np.stack([o[name] for o in obs_steps]) for name in obs_steps[0]}
        rollout = Rollout(observations, actions, rewards, dones, logps, np.stack(starts), policy_version, initial)
        return rollout, finished
