"""How much of a GCN acting call is constant between weight updates (the words' share and the quiet rows),
the part a per-weights-version cache would save. One thread, the real class graph, batch 16."""

import time

import torch

from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import class_graph
from ctxnav.models.gcn import GraphBranch, GraphInputs, example_graph
from ctxnav.models.policies import ModelConfig, build_model, example_inputs

torch.set_num_threads(1)
graph = GraphInputs(class_graph().adjacency, example_graph(ModelConfig().embedding_dim).words)
model = build_model(ModelConfig(name="gcn"), GridConfig(), graph)
x = example_inputs(model.spec, 1, 16)
state = model.initial_state(16)
branch = next(m for m in model.modules() if isinstance(m, GraphBranch))


def mean_ms(f, n=200):
    """Mean milliseconds of f() over n calls, after ten warm-up calls."""
    for _ in range(10):
        f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e3


with torch.inference_mode():
    full = mean_ms(lambda: model(x, state))

    def constant_part():  # GraphBranch.forward's words and _first_layer_times_hidden's quiet rows
        words = branch.first(branch.word(branch.words), branch.adjacency)
        torch.relu(words) @ branch.hidden.linear.weight.T

    share = mean_ms(constant_part)
print(f"acting batch 16: {full:.2f} ms, words+quiet share {share:.2f} ms ({100 * share / full:.0f}%)")
