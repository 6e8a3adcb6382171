import pytest
import torch

from ctxnav.context.grid import GridConfig
from ctxnav.models.gcn import example_graph
from ctxnav.models.policies import MODELS, TARGET_ID, ModelConfig, build_model, example_inputs


def inputs(spec, t=3, b=2):
    return example_inputs(spec, t, b, feature_dim=32, embedding_dim=24)


@pytest.mark.parametrize("name", list(MODELS))
def test_every_model_maps_its_inputs_to_logits_and_values(name):
    config = ModelConfig(name=name, feature_dim=32, embedding_dim=24)
    model = build_model(config, GridConfig(), example_graph(24))
    logits, values, _ = model(inputs(config.spec), model.initial_state(2))
    assert logits.shape == (3, 2, 9) and values.shape == (3, 2)
    assert torch.isfinite(logits).all()


def test_grid_policy_has_about_280k_parameters():
    model = build_model(ModelConfig(name="ours_grid"), GridConfig())
    n = sum(p.numel() for p in model.parameters())
    assert 270_000 < n < 290_000
    assert sum(p.numel() for p in build_model(ModelConfig(name="random")).parameters()) == 0


def test_context_branch_matches_the_public_code():
    model = build_model(ModelConfig(name="ours_grid"), GridConfig())
    convs = [m for m in model.context.net if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels, c.kernel_size) for c in convs] == [(4, 8, (3, 3)), (8, 16, (5, 5))]
    assert model.context.out_dim == 16


def test_lstm_resets_its_state_at_episode_starts():
    config = ModelConfig(name="ours_lstm", feature_dim=32)
    model = build_model(config, GridConfig())
    x = inputs(config.spec, t=4, b=1)
    h0 = tuple(torch.randn_like(s) for s in model.initial_state(1))
    starts = torch.tensor([[False], [False], [True], [False]])
    logits, _, _ = model(x, h0, starts)
    # the steps from the start on depend only on the inputs from there, not on what came before
    later, _, _ = model({k: v[2:] for k, v in x.items()}, model.initial_state(1), starts[2:])
    assert torch.allclose(logits[2:], later, atol=1e-6)
    fresh, _, _ = model(x, model.initial_state(1), torch.zeros(4, 1, dtype=torch.bool))
    assert not torch.allclose(logits[:2], fresh[:2])  # before the start, the given state mattered


def test_lstm_over_stretches_equals_stepping_one_step_at_a_time():
    """The forward pass runs the LSTM once per stretch between episode starts; the reference
    resets and steps it one time step at a time."""
    torch.manual_seed(0)
    config = ModelConfig(name="ours_lstm", feature_dim=32, hidden=16, lstm_layers=2)
    model = build_model(config, GridConfig())
    x = inputs(config.spec, t=7, b=3)
    starts = torch.rand(7, 3) < 0.25
    state = tuple(torch.randn_like(s) for s in model.initial_state(3))
    logits, values, (h, c) = model(x, state, starts)

    h_ref, c_ref = state
    embedded = model.embed({k: v.flatten(0, 1) for k, v in x.items() if k != TARGET_ID}).view(7, 3, -1)
    outs = []
    for i in range(7):
        keep = (~starts[i]).float().view(1, 3, 1)
        y, (h_ref, c_ref) = model.lstm(embedded[i : i + 1], (h_ref * keep, c_ref * keep))
        outs.append(y[0])
    reference = model.policy(torch.stack(outs).flatten(0, 1)).view(7, 3, -1)
    assert torch.allclose(logits, reference, atol=1e-6)
    assert torch.allclose(h, h_ref, atol=1e-6) and torch.allclose(c, c_ref, atol=1e-6)


def test_unknown_model_and_bad_sizes_are_named():
    with pytest.raises(ValueError, match="unknown model 'resnet'; allowed: random, baseline, ours"):
        ModelConfig(name="resnet")
    with pytest.raises(ValueError, match="model.hidden"):
        ModelConfig(hidden=0)
