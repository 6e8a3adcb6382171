"""Matrix products on narrower operands than the weights, for the learner's largest layers.

Where a CPU multiplies bfloat16 natively (AVX512-BF16, AMX), a product of bfloat16 operands runs
several times faster than float32's (docs/benchmarks.md), but bfloat16 keeps 8 bits of mantissa
instead of 24. Here only the operands are rounded: every product's result is widened back to the
float32 it is added to, so activations, gradients and the weights themselves stay float32 (the
optimiser steps full-precision weights). Unlike autocast, nothing else changes dtype, and a layer
called with `products=None` is exactly the float32 layer (what the actors and evaluators run).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.autograd.function import FunctionCtx


def product(a: torch.Tensor, b: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """a @ b in b's dtype (a rounded to it where it differs), the result in `dtype`: no copies when
    all three are the same."""
    return (a.to(b.dtype) @ b).to(dtype)


def narrows(products: torch.dtype | None, dtype: torch.dtype) -> bool:
    """Whether `products` asks for operands other than `dtype`'s (None: the inputs' own)."""
    return products is not None and products != dtype


class _Linear(torch.autograd.Function):
    """x W^T + b with the products (forward, the input's and the weight's gradients) on `products`
    operands; the bias and every result in x's dtype."""

    @staticmethod
    def forward(
        ctx: FunctionCtx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, products: torch.dtype
    ) -> torch.Tensor:
        wide = x.dtype
        x_narrow, w_narrow = x.to(products), weight.to(products)
        ctx.save_for_backward(x_narrow, w_narrow)
        return product(x_narrow, w_narrow.t(), wide).add_(bias)

    @staticmethod
    def backward(ctx: FunctionCtx, d_y: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        wide = d_y.dtype
        d_x = product(d_y, weight, wide) if ctx.needs_input_grad[0] else None  # not for the frozen CNN features
        return d_x, product(d_y.t(), x, wide), d_y.sum(0), None


def linear(layer: nn.Linear, x: torch.Tensor, products: torch.dtype | None = None) -> torch.Tensor:
    """`layer(x)` for (N, in) inputs, its products on `products` operands where that differs from x's."""
    if not narrows(products, x.dtype):
        return layer(x)
    return _Linear.apply(x, layer.weight, layer.bias, products)
