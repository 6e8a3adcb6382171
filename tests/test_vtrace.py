import numpy as np
import torch

from ctxnav.learning.vtrace import vtrace


def reference(log_rhos, discounts, rewards, values, bootstrap, rho_bar=1.0, c_bar=1.0):
    """V-trace written out as in the IMPALA paper's definition (Eq. 1), with explicit sums."""
    t_len = len(rewards)
    rhos = np.exp(log_rhos)
    vals = np.append(values, bootstrap)
    vs = np.zeros(t_len)
    for s in range(t_len):
        total = 0.0
        for t in range(s, t_len):
            c_prod = np.prod([min(c_bar, rhos[i]) for i in range(s, t)]) if t > s else 1.0
            disc = np.prod(discounts[s:t]) if t > s else 1.0
            delta = min(rho_bar, rhos[t]) * (rewards[t] + discounts[t] * vals[t + 1] - vals[t])
            total += disc * c_prod * delta
        vs[s] = values[s] + total
    next_vs = np.append(vs[1:], bootstrap)
    adv = np.minimum(rho_bar, rhos) * (rewards + discounts * next_vs - values)
    return vs, adv


def test_matches_the_definition_off_policy():
    rng = np.random.default_rng(0)
    t_len = 6
    log_rhos = rng.normal(0, 0.8, t_len)
    discounts = 0.9 * (rng.random(t_len) > 0.2)
    rewards, values, bootstrap = rng.normal(size=t_len), rng.normal(size=t_len), rng.normal()
    out = vtrace(
        *(torch.tensor(a[:, None], dtype=torch.float64) for a in (log_rhos, discounts, rewards, values)),
        torch.tensor([bootstrap], dtype=torch.float64),
    )
    vs, adv = reference(log_rhos, discounts, rewards, values, bootstrap)
    assert np.allclose(out.vs[:, 0].numpy(), vs) and np.allclose(out.advantages[:, 0].numpy(), adv)


def test_on_policy_is_the_n_step_return():
    t_len, gamma = 5, 0.99
    rewards = torch.tensor([[-0.01], [-0.01], [0.2], [-0.01], [5.0]])
    values = torch.tensor([[0.1], [0.3], [0.2], [0.5], [1.0]])
    discounts = torch.full((t_len, 1), gamma)
    discounts[-1] = 0.0  # the episode ends with the last step
    out = vtrace(torch.zeros(t_len, 1), discounts, rewards, values, torch.tensor([7.0]))
    ret, expected = 0.0, []
    for t in reversed(range(t_len)):
        ret = rewards[t, 0].item() + float(discounts[t, 0]) * ret
        expected.append(ret)
    assert torch.allclose(out.vs[:, 0], torch.tensor(expected[::-1]), atol=1e-6)  # bootstrap cut by the end
