"""The stacked LSTM of `ours_lstm` over a whole rollout in one call, its state reset where episodes start.

The same function as `torch.nn.LSTM` stepped one time step at a time with (h, c) zeroed for the
slots that start an episode (gates i, f, g, o; c' = f c + i g; h' = o tanh(c')), and the same
parameters: it runs an `nn.LSTM`'s weights, so checkpoints and weights messages are unchanged.
What differs is the cost of the backward pass on CPU: autograd over torch's LSTM computes each
step's weight gradients as a thin matrix product of B rows and adds it to the last, where here
each layer's two weight gradients are one product over all T * B rows, and resets need no
splitting of the rollout into stretches (docs/benchmarks.md).

`products` runs the matrix products (forward and backward) on narrower operands, e.g. bfloat16
(`ctxnav.models.products`; the learner's `products`): the gates, their element-wise steps, the state
and the gradients stay float32.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import FunctionCtx

from ctxnav.models.products import narrows, product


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
        products: torch.dtype | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        t_len, b = x.shape[:2]
        n = h.shape[1]
        wide = x.dtype
        narrow = narrows(products, wide)
        if narrow:  # the products' operands: float32 weights rounded once per call
            x, w_ih, w_hh = x.to(products), w_ih.to(products), w_hh.to(products)
            gates = product(x.flatten(0, 1), w_ih.t(), wide).add_(b_ih + b_hh)
        else:
            gates = torch.addmm(b_ih + b_hh, x.flatten(0, 1), w_ih.t())
        gates = gates.view(t_len, b, 4 * n)  # all steps' inputs at once
        h_in = h.new_empty(t_len, b, n)  # each step's (h, c) after the reset, before the step
        c_in = h.new_empty(t_len, b, n)
        tanh_c = h.new_empty(t_len, b, n)
        out = h.new_empty(t_len, b, n)
        for t in range(t_len):
            torch.mul(h, keep[t], out=h_in[t])
            torch.mul(c, keep[t], out=c_in[t])
            z = gates[t].add_(product(h_in[t], w_hh.t(), wide)) if narrow else gates[t].addmm_(h_in[t], w_hh.t())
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
        x, keep, w_ih, w_hh, gates, h_in, c_in, tanh_c = ctx.saved_tensors  # x, w_*: in the products' dtype
        t_len = len(gates)
        wide = gates.dtype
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
            d_h = product(d_gates[t], w_hh, wide).mul_(keep[t])
            d_c = (d_c * f).mul_(keep[t])
        flat = d_gates.flatten(0, 1)
        d_x = product(flat, w_ih, wide).view(x.shape)
        d_bias = flat.sum(0)
        d_w_ih = product(flat.t(), x.flatten(0, 1), wide)
        d_w_hh = product(flat.t(), h_in.flatten(0, 1).to(x.dtype), wide)
        return d_x, d_h, d_c, None, d_w_ih, d_w_hh, d_bias, d_bias, None


def lstm_with_resets(
    lstm: nn.LSTM,
    x: torch.Tensor,
    state: tuple[torch.Tensor, torch.Tensor],
    starts: torch.Tensor | None,
    products: torch.dtype | None = None,
) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """`lstm` (unidirectional, with biases) over (T, B, in) inputs from `state` ((layers, B, hidden)
    each), every layer's (h, c) zeroed before the steps that `starts` (T, B) marks: (T, B, hidden)
    outputs and the final state. `products`: the matrix products' operand dtype (None: the inputs')."""
    keep = (x.new_ones(x.shape[:2]) if starts is None else (~starts).to(x.dtype))[..., None]
    h0, c0 = state
    hs, cs = [], []
    for layer in range(lstm.num_layers):
        weights = [getattr(lstm, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")]
        x, h, c = _Layer.apply(x, h0[layer], c0[layer], keep, *weights, products)
        hs.append(h)
        cs.append(c)
    return x, (torch.stack(hs), torch.stack(cs))
