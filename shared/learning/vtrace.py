"""V-trace off-policy targets (Espeholt et al. 2018, IMPALA), with rho_bar = c_bar = 1.

Distributed actors act with weights a few versions old; V-trace weights each step by the
truncated importance ratio pi(a|x) / mu(a|x) so the learner's targets stay those of its current
policy. With on-policy data (ratios 1) it reduces to ordinary n-step returns.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class VTraceTargets:
    vs: torch.Tensor  # (T, B) value targets
    advantages: torch.Tensor  # (T, B) policy-gradient advantages, already weighted by clipped rho


@torch.no_grad()
def vtrace(
    log_rhos: torch.Tensor,
    discounts: torch.Tensor,
    rewards: torch.Tensor,
    values: torch.Tensor,
    bootstrap: torch.Tensor,
    rho_bar: float = 1.0,
    c_bar: float = 1.0,
) -> VTraceTargets:
    """All inputs (T, B) except `bootstrap` (B,), the value after the last step.

    `discounts` is gamma where the episode goes on and 0 where it ended at that step.
    """
    rhos = torch.exp(log_rhos)
    clipped_rhos = torch.clamp(rhos, max=rho_bar)
    cs = torch.clamp(rhos, max=c_bar)
    next_values = torch.cat([values[1:], bootstrap[None]], dim=0)
    deltas = clipped_rhos * (rewards + discounts * next_values - values)
    acc = torch.zeros_like(bootstrap)
    corrections = []
    for t in reversed(range(values.shape[0])):
        acc = deltas[t] + discounts[t] * cs[t] * acc
        corrections.append(acc)
    vs = torch.stack(corrections[::-1]) + values
    next_vs = torch.cat([vs[1:], bootstrap[None]], dim=0)
    return VTraceTargets(vs, clipped_rhos * (rewards + discounts * next_vs - values))
