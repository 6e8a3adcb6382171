"""One `ours_lstm` learner update of the services' size (2 rollouts: T = 5 steps of 32 slots, an episode
start inside), timed in one process on one thread:
`.venv/bin/python docs/evidence/issue10/lstm_ceiling/update_160.py`."""

import time

import numpy as np
import torch

from ctxnav.benchmarks.learning import example_rollout
from ctxnav.context.grid import GridConfig
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.models.policies import ModelConfig, build_model

torch.set_num_threads(1)
model = build_model(ModelConfig(name="ours_lstm"), GridConfig())
T, B = 5, 32
starts = np.zeros((T + 1, B), bool)
starts[2, :4] = True
rollout = example_rollout(model, T, B, starts)
learner = Learner(model, LearnerConfig())
for _ in range(5):
    learner.update(rollout)
n = 20
t0 = time.perf_counter()
for _ in range(n):
    learner.update(rollout)
update = (time.perf_counter() - t0) / n
print(f"ours_lstm update: {update * 1e3:.1f} ms for {T * B} samples = {update / (T * B) * 1e6:.0f} us a sample")
