"""One `ours_lstm` learner update of the services' size (2 rollouts: T = 5 steps of 32 slots, an episode
start inside), timed in one process on one thread:
`.venv/bin/python docs/evidence/issue10/lstm_ceiling/update_160.py [float32|bfloat16]` (the learner's
`products`, default float32)."""

import sys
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
products = sys.argv[1] if len(sys.argv) > 1 else "float32"
learner = Learner(model, LearnerConfig(products=products))
n, times = 20, []
for _ in range(5 + n):
    rollout.policy_version = learner.version  # fresh: a rollout over 20 versions behind is dropped untimed
    t0 = time.perf_counter()
    learner.update(rollout)
    times.append(time.perf_counter() - t0)
update = sum(times[5:]) / n
per_sample = update / (T * B) * 1e6
print(f"ours_lstm update ({products} products): {update * 1e3:.1f} ms for {T * B} samples, {per_sample:.0f} us each")
