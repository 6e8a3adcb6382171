"""Narrow-operand products (ctxnav.models.products) and the learner's `products` option."""

import pytest
import torch

from ctxnav.benchmarks.learning import example_rollout
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.models.policies import ModelConfig, build_model
from ctxnav.models.products import linear


def test_linear_on_narrower_operands_is_the_layer_up_to_their_rounding():
    """float64 inputs with float32 operands: the layer's function and gradients to float32's precision;
    the input's gradient only where asked for (the frozen CNN features never ask)."""
    torch.manual_seed(0)
    layer = torch.nn.Linear(20, 7).double()
    x = torch.randn(9, 20, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(9, 7, dtype=torch.float64)

    def run(products):
        layer.zero_grad()
        x.grad = None
        y = linear(layer, x, products)
        (y * weights).sum().backward()
        return [y.detach(), x.grad, layer.weight.grad, layer.bias.grad]

    narrow, wide = run(torch.float32), run(None)
    for a, r in zip(narrow, wide):
        assert a.dtype == torch.float64
        assert torch.allclose(a, r, rtol=1e-5, atol=1e-5)
    assert not any(torch.equal(a, r) for a, r in zip(narrow[:3], wide[:3]))  # products of rounded operands
    assert torch.equal(narrow[3], wide[3])  # the bias's gradient involves no product
    frozen = torch.randn(9, 20, dtype=torch.float64)
    linear(layer, frozen, torch.float32).sum().backward()
    assert frozen.grad is None and layer.weight.grad is not None


def test_learner_rejects_an_unknown_products_dtype_naming_the_field():
    with pytest.raises(ValueError, match="learner.products"):
        LearnerConfig(products="float16")


@pytest.mark.parametrize("name", ["ours_lstm", "ours"])
def test_learner_update_with_bfloat16_products_stays_near_float32s(name):
    """The option reaches the model in both of the update's passes and learns: the same rollout, the
    same starting weights, nearly the same loss and gradient norm; the weights stay float32."""
    stats = []
    for products in ("float32", "bfloat16"):
        torch.manual_seed(0)
        model = build_model(ModelConfig(name=name))
        before = model.visual[0].weight.detach().clone()
        rollout = example_rollout(model, 5, 4)
        stats.append(Learner(model, LearnerConfig(products=products)).update(rollout))
        after = model.visual[0].weight
        assert stats[-1].applied and after.dtype == torch.float32 and not torch.equal(after, before)
    wide, narrow = stats
    assert wide.loss != narrow.loss
    assert abs(narrow.loss - wide.loss) < 0.01 * abs(wide.loss) + 1e-3
    assert abs(narrow.grad_norm - wide.grad_norm) < 0.02 * wide.grad_norm
