"""The stacked LSTM of `ours_lstm` over a whole rollout in one call, its state reset where episodes start.

The same function as `torch.nn.LSTM` stepped one time step at a time with (h, c) zeroed for the
slots that start an episode (gates i, f, g, o; c' = f c + i g; h' = o tanh(c')), and the same
parameters: it runs an `nn.LSTM`'s weights, so checkpoints and weights messages are unchanged.
What differs is the cost of the backward pass on CPU: autograd over torch's LSTM computes each
step's weight gradients as a thin matrix product of B rows and adds it to the last, where here
each layer's two weight gradients are one product over all T * B rows, and resets need no
splitting of the rollout into stretches (docs/benchmarks.md).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import FunctionCtx


class _Layer(torch.autograd.Function):
    """One LSTM layer over (T, B, in) inputs: (T, B, hidden) outputs and the final (h, c)."""

    @staticmethod
    def forward(
        ctx: FunctionCtx,
        x: torch.Tensor,
        h: torch.Tensor,
        c: torch.Tensor,
        keep: torch.Tensor,
        w_ih: torch.Tensor,
        w_hh: torch.Tensor,
        b_ih: torch.Tensor,
        b_hh: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        t_len, b = x.shape[:2]
        n = h.shape[1]
        gates = torch.addmm(b_ih + b_hh, x.flatten(0, 1), w_ih.t()).view(t_len, b, 4 * n)  # all steps' inputs at once
        h_in = h.new_empty(t_len, b, n)  # each step's (h, c) after the reset, before the step
        c_in = h.new_empty(t_len, b, n)
        tanh_c = h.new_empty(t_len, b, n)
        out = h.new_empty(t_len, b, n)
        for t in range(t_len):
            torch.mul(h, keep[t], out=h_in[t])
            torch.mul(c, keep[t], out=c_in[t])
            z = gates[t].addmm_(h_in[t], w_hh.t())
            z[:, : 2 * n].sigmoid_()  # i, f
            z[:, 2 * n : 3 * n].tanh_()  # g
            z[:, 3 * n :].sigmoid_()  # o
            i, f, g, o = z.chunk(4, dim=1)
            c = torch.addcmul(f * c_in[t], i, g)
            torch.tanh(c, out=tanh_c[t])
            h = torch.mul(o, tanh_c[t], out=out[t])
        ctx.save_for_backward(x, keep, w_ih, w_hh, gates, h_in, c_in, tanh_c)
        return out, h.clone(), c

    @staticmethod
    def backward(
        ctx: FunctionCtx, d_out: torch.Tensor, d_h: torch.Tensor, d_c: torch.Tensor
    ) -> tuple[torch.Tensor | None, ...]:
        """Back through time; unused outputs come as zeros (autograd materialises them)."""
        x, keep, w_ih, w_hh, gates, h_in, c_in, tanh_c = ctx.saved_tensors
        t_len = len(gates)
        d_gates = torch.empty_like(gates)
        for t in reversed(range(t_len)):
            i, f, g, o = gates[t].chunk(4, dim=1)
            di, df, dg, do = d_gates[t].chunk(4, dim=1)
            d_h = d_h + d_out[t]
            torch.mul(d_h, tanh_c[t], out=do).mul_(o * (1 - o))
            d_c = d_c + d_h * o * (1 - tanh_c[t] * tanh_c[t])
            torch.mul(d_c, g, out=di).mul_(i * (1 - i))
            torch.mul(d_c, c_in[t], out=df).mul_(f * (1 - f))
            torch.mul(d_c, i, out=dg).mul_(1 - g * g)
            d_h = (d_gates[t] @ w_hh).mul_(keep[t])
            d_c = (d_c * f).mul_(keep[t])
        flat = d_gates.flatten(0, 1)
        d_x = (flat @ w_ih).view_as(x)
        d_bias = flat.sum(0)
        return d_x, d_h, d_c, None, flat.t() @ x.flatten(0, 1), flat.t() @ h_in.flatten(0, 1), d_bias, d_bias


def lstm_with_resets(
    lstm: nn.LSTM, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor], starts: torch.Tensor | None
) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """`lstm` (unidirectional, with biases) over (T, B, in) inputs from `state` ((layers, B, hidden)
    each), every layer's (h, c) zeroed before the steps that `starts` (T, B) marks: (T, B, hidden)
    outputs and the final state."""
    keep = (x.new_ones(x.shape[:2]) if starts is None else (~starts).to(x.dtype))[..., None]
    h0, c0 = state
    hs, cs = [], []
    for layer in range(lstm.num_layers):
        weights = [getattr(lstm, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
        x, h, c = _Layer.apply(x, h0[layer], c0[layer], keep, *weights)
        hs.append(h)
        cs.append(c)
    return x, (torch.stack(hs), torch.stack(cs))
