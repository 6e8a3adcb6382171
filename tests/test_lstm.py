"""The rollout LSTM (ctxnav.models.lstm): torch's LSTM function, its own backward pass."""

import torch

from ctxnav.models.lstm import _Layer, lstm_with_resets


def test_one_layer_passes_gradcheck_with_resets():
    torch.manual_seed(0)
    t, b, n_in, n = 4, 3, 5, 4
    keep = torch.ones(t, b, 1, dtype=torch.float64)
    keep[2, 0] = keep[0, 1] = 0.0  # episodes start there: (h, c) zeroed before the step
    x, h, c = torch.randn(t, b, n_in), torch.randn(b, n), torch.randn(b, n)
    weights = torch.randn(4 * n, n_in), torch.randn(4 * n, n), torch.randn(4 * n), torch.randn(4 * n)
    x, h, c, *weights = (a.double().requires_grad_() for a in (x, h, c, *weights))
    assert torch.autograd.gradcheck(_Layer.apply, (x, h, c, keep, *weights))


def test_outputs_and_gradients_equal_torch_lstm_stepped_with_resets():
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(6, 8, num_layers=3)
    t, b = 7, 4
    x = torch.randn(t, b, 6, requires_grad=True)
    state = tuple(torch.randn(3, b, 8, requires_grad=True) for _ in range(2))
    starts = torch.rand(t, b) < 0.3
    weights = torch.randn(t, b, 8)

    def gradients(y, final):
        lstm.zero_grad()
        x.grad = state[0].grad = state[1].grad = None
        ((y * weights).sum() + final[0].sum() + 0.5 * final[1].sum()).backward()
        return [x.grad, state[0].grad, state[1].grad, *(p.grad for p in lstm.parameters())]

    y, final = lstm_with_resets(lstm, x, state, starts)
    ours = [y.detach(), *(s.detach() for s in final), *gradients(y, final)]
    h, c = state
    outs = []
    for i in range(t):
        keep = (~starts[i]).float().view(1, b, 1)
        out, (h, c) = lstm(x[i : i + 1], (h * keep, c * keep))
        outs.append(out)
    y = torch.cat(outs)
    reference = [y.detach(), h.detach(), c.detach(), *gradients(y, (h, c))]
    assert len(ours) == len(reference) == 3 + 3 + 4 * 3
    for a, r in zip(ours, reference):
        assert torch.allclose(a, r, atol=1e-5), (a - r).abs().max()


def test_flop_count_holds_every_product_of_the_layers_forward_and_backward():
    """`ctxnav bench learning` bounds an update's speed by its FLOPs: the in-place recurrent products
    must be counted too. Per layer and sample step (input width = hidden h): 16 h^2 forward (input and
    recurrent products), 32 h^2 backward (the input and state gradients, both weight gradients)."""
    from ctxnav.benchmarks.learning import count_flops

    t, b, h, layers = 3, 2, 16, 2
    lstm = torch.nn.LSTM(h, h, num_layers=layers)
    x = torch.randn(t, b, h, requires_grad=True)
    state = (torch.zeros(layers, b, h), torch.zeros(layers, b, h))

    def forward_backward():
        y, _ = lstm_with_resets(lstm, x, state, None)
        y.sum().backward()

    assert count_flops(forward_backward) == layers * t * b * 48 * h * h


def _run(lstm, x, state, starts, products):
    """Outputs, final state and every gradient of one weighted loss over them."""
    lstm.zero_grad()
    x.grad = None
    y, (h, c) = lstm_with_resets(lstm, x, state, starts, products)
    (y * torch.linspace(-1, 1, y.shape[-1])).sum().add(h.sum() + c.sum()).backward()
    return [y.detach(), h.detach(), c.detach()], [x.grad.clone(), *(p.grad.clone() for p in lstm.parameters())]


def test_bfloat16_products_stay_near_float32_and_keep_float32_results():
    """The learner's `products="bfloat16"` in the LSTM: operands rounded to 8 bits of mantissa, so close to
    float32 but not equal; everything returned (outputs, state, gradients) stays float32."""
    torch.manual_seed(0)
    lstm = torch.nn.LSTM(64, 64, num_layers=3)
    t, b = 5, 8
    x = torch.randn(t, b, 64, requires_grad=True)
    state = (torch.randn(3, b, 64), torch.randn(3, b, 64))
    starts = torch.rand(t, b) < 0.3
    wide_out, wide_grads = _run(lstm, x, state, starts, None)
    narrow_out, narrow_grads = _run(lstm, x, state, starts, torch.bfloat16)
    for a, r in zip(narrow_out + narrow_grads, wide_out + wide_grads):
        assert a.dtype == torch.float32 and a.shape == r.shape
        assert not torch.equal(a, r)  # the products did run on rounded operands
        cosine = torch.nn.functional.cosine_similarity(a.flatten(), r.flatten(), dim=0)
        assert cosine > 0.995, cosine
    assert (narrow_out[0] - wide_out[0]).abs().max() < 0.05
