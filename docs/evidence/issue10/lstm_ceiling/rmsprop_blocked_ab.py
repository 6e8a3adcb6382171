"""torch's RMSprop step against the same element-wise operations run over blocks of each tensor that fit
the cache (not kept: docs/benchmarks.md), alternating in one process on one thread:
`.venv/bin/python docs/evidence/issue10/lstm_ceiling/rmsprop_blocked_ab.py ours_lstm` (or `ours`)."""

import statistics
import sys
import time

import torch

from ctxnav.context.grid import GridConfig
from ctxnav.learning.learner import LearnerConfig
from ctxnav.models.policies import ModelConfig, build_model

torch.set_num_threads(1)
BLOCK = 131072  # elements: 512 kB of float32, half a core's L2 cache here
LEARNER = LearnerConfig()  # the learner's RMSProp settings
LR, ALPHA, EPS = LEARNER.learning_rate, LEARNER.rmsprop_alpha, LEARNER.rmsprop_eps
params = list(build_model(ModelConfig(name=sys.argv[1]), GridConfig()).parameters())
for p in params:
    p.grad = torch.randn_like(p)
optimizer = torch.optim.RMSprop(params, lr=LR, alpha=ALPHA, eps=EPS)
optimizer.step()  # creates the state both variants then update
buffer = torch.empty(BLOCK)


@torch.no_grad()
def blocked_step() -> None:
    for p in params:
        state = optimizer.state[p]
        state["step"] += 1
        flat, grad, square_avg = p.view(-1), p.grad.view(-1), state["square_avg"].view(-1)
        for a in range(0, flat.numel(), BLOCK):
            s, g = square_avg[a : a + BLOCK], grad[a : a + BLOCK]
            s.mul_(ALPHA).addcmul_(g, g, value=1 - ALPHA)
            avg = torch.sqrt(s, out=buffer[: len(s)]).add_(EPS)
            flat[a : a + BLOCK].addcdiv_(g, avg, value=-LR)


torch_times, blocked_times = [], []
for _ in range(30):
    t0 = time.perf_counter()
    optimizer.step()
    torch_times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    blocked_step()
    blocked_times.append(time.perf_counter() - t0)
print(
    f"{sys.argv[1]}: torch's step {statistics.median(torch_times) * 1e3:.1f} ms,"
    f" blocked {statistics.median(blocked_times) * 1e3:.1f} ms (medians of 30)"
)
