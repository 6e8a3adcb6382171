"""The GCN baseline: a class graph from the train scenes' layouts only, and the model that reads it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import ctxnav.context.relations as relations
from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import GraphConfig, class_graph, class_scores, graph_from_layouts
from ctxnav.learning.checkpoint import Checkpoint, read_checkpoint, write_checkpoint
from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.gcn import GraphInputs, example_graph
from ctxnav.models.policies import CLASS_SCORES, MODELS, ModelConfig, build_model, example_inputs
from ctxnav.world.boxes import BOX_COLUMNS, CLASS_ID, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_INDEX, CLASS_NAMES, ROOM_TYPES
from ctxnav.world.layout import generate_layout
from ctxnav.world.rooms import Splits
from ctxnav.world.task import EpisodeSampler, TaskConfig
from tests.helpers import record_layouts

C = len(CLASS_NAMES)
GCN = ModelConfig(name="gcn", feature_dim=16, embedding_dim=24, graph_width=32)


def test_the_graph_reads_only_the_train_scenes(monkeypatch):
    read = record_layouts(monkeypatch, relations)
    relations.class_graph.__wrapped__(GraphConfig(train_scenes=3))  # past the per-process cache
    assert sorted(read) == sorted((room, i) for room in ROOM_TYPES for i in (0, 1, 2))
    held_out = set(Splits().indices("validation")) | set(Splits().indices("test"))
    read.clear()
    relations.class_graph.__wrapped__(GraphConfig(), Splits(train_pool=(100, 120), more_train_from=130))
    assert read and not {i for _, i in read} & held_out and {i for _, i in read} == set(range(100, 110))


def test_the_graph_comes_from_the_layouts_alone_not_the_class_table():
    layout = generate_layout("kitchen", 0)
    # a room with nothing in it relates nothing: no edge comes from the class table's near/support lists
    empty = graph_from_layouts([dataclasses.replace(layout, instances=[])], GraphConfig(min_scenes=1))
    assert empty.num_edges == 0 and np.allclose(empty.adjacency, np.eye(C))
    # renaming every class moves its edges with it: the graph follows what the layout shows
    config = GraphConfig(min_scenes=1)
    perm = np.random.default_rng(0).permutation(C)
    renamed = [dataclasses.replace(inst, cls=CLASS_NAMES[perm[inst.class_id]]) for inst in layout.instances]
    before = graph_from_layouts([layout], config)
    after = graph_from_layouts([dataclasses.replace(layout, instances=renamed)], config)
    assert before.num_edges > 20
    assert np.array_equal(after.edges[np.ix_(perm, perm)], before.edges)


def test_the_graph_is_symmetric_normalised_and_deterministic():
    graph = class_graph()
    edges, a = graph.edges, graph.adjacency.astype(np.float64)
    assert np.array_equal(edges, edges.T) and not edges.diagonal().any()
    degree = edges.sum(axis=1) + 1
    assert np.allclose(a, (edges + np.eye(C)) / np.sqrt(np.outer(degree, degree)))  # D^-1/2 (A + I) D^-1/2
    eigenvalues = np.linalg.eigvalsh(a)
    assert eigenvalues.min() > -1 and eigenvalues.max() == pytest.approx(1.0)  # stacked layers neither blow up nor fade
    assert np.allclose(a @ np.sqrt(degree), np.sqrt(degree), atol=1e-6)  # sqrt(degree) is the eigenvector of 1
    # relations the rooms show, and none across room types (no room holds both)
    assert edges[CLASS_INDEX["Faucet"], CLASS_INDEX["Sink"]]
    assert edges[CLASS_INDEX["Toaster"], CLASS_INDEX["CounterTop"]]
    assert graph.counts[CLASS_INDEX["Toaster"], CLASS_INDEX["Bed"]] == 0
    again = relations.class_graph.__wrapped__(GraphConfig())
    assert np.array_equal(again.counts, graph.counts) and np.array_equal(again.adjacency, graph.adjacency)


def test_class_scores_are_the_largest_box_side_of_each_class():
    boxes = np.zeros((3, len(BOX_COLUMNS)), np.int32)
    boxes[:, CLASS_ID] = [5, 5, 9]
    boxes[:, [X1, Y1, X2, Y2]] = [[0, 0, 10, 10], [0, 0, 20, 5], [10, 10, 50, 40]]
    scores = class_scores(boxes, 100, 50)
    assert scores.dtype == np.float32 and scores.shape == (C,)
    assert scores[5] == pytest.approx(np.sqrt(100 / 5000)) and scores[9] == pytest.approx(np.sqrt(1200 / 5000))
    assert np.count_nonzero(scores) == 2


def test_the_gcn_maps_its_inputs_and_every_parameter_learns():
    torch.manual_seed(0)
    model = build_model(GCN, GridConfig(), example_graph(24))
    x = example_inputs(model.spec, 3, 2, feature_dim=16, embedding_dim=24)
    assert x[CLASS_SCORES].shape == (3, 2, C)
    logits, values, state = model(x, model.initial_state(2))
    assert logits.shape == (3, 2, 9) and values.shape == (3, 2) and state is None
    (logits.sum() + values.sum()).backward()
    dead = [name for name, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not dead
    assert {name for name, _ in model.named_buffers()} == {"graph.adjacency", "graph.words"}
    # the frame's class scores change the output: the graph branch is wired into the joint embedding
    x[CLASS_SCORES] = torch.zeros_like(x[CLASS_SCORES])
    assert not torch.allclose(model(x)[0], logits)
    with pytest.raises(ValueError, match="needs its class graph"):
        build_model(GCN, GridConfig())


def test_the_quiet_nodes_shortcut_is_the_dense_graph_convolution():
    """GraphBranch computes the second convolution's product only for nodes that hear the frame;
    values and every gradient must equal SAVN's dense A relu(X) W on frames where some do and some don't."""
    torch.manual_seed(0)
    branch = build_model(GCN, GridConfig(), example_graph(24)).graph
    scores = torch.zeros(6, C)
    scores[0, [3, 40]] = torch.tensor([0.2, 0.7])  # two classes in view: their ring neighbours hear it
    scores[1, 5] = 0.05
    scores[3] = torch.rand(C)  # everything in view: no node is quiet
    # frames 2, 4, 5 show nothing: every node quiet

    def dense(scores: torch.Tensor) -> torch.Tensor:
        b = branch
        words = b.first(b.word(b.words), b.adjacency)
        x = torch.relu(words + (scores @ b.adjacency.T).unsqueeze(-1) * b.score)
        x = torch.relu(b.hidden(x, b.adjacency))
        return b.readout(b.out(x, b.adjacency).squeeze(-1))

    outputs, gradients = [], []
    for forward in (branch, dense):
        branch.zero_grad()
        y = forward(scores)
        (y * torch.linspace(-1, 1, y.numel()).view_as(y)).sum().backward()
        outputs.append(y.detach())
        gradients.append({name: p.grad.clone() for name, p in branch.named_parameters()})
    torch.testing.assert_close(outputs[0], outputs[1], rtol=1e-5, atol=1e-6)
    assert not torch.allclose(outputs[0][0], outputs[0][2])  # the frame's scores matter
    for name, grad in gradients[1].items():
        assert grad.abs().sum() > 0, name
        torch.testing.assert_close(gradients[0][name], grad, rtol=1e-4, atol=1e-6, msg=name)


def test_the_graph_travels_with_the_weights(tmp_path):
    model = build_model(GCN, GridConfig(), example_graph(24))
    path = write_checkpoint(tmp_path / "gcn.pt", Checkpoint({}, model.state_dict(), 0, 0))
    other = GraphInputs(np.eye(C, dtype=np.float32), np.zeros((C, 24), np.float32))
    fresh = build_model(GCN, GridConfig(), other)
    fresh.load_state_dict(read_checkpoint(path).model)
    assert torch.equal(fresh.graph.adjacency, model.graph.adjacency)
    assert torch.equal(fresh.graph.words, model.graph.words)
    x = example_inputs(model.spec, 2, 3, feature_dim=16, embedding_dim=24)
    assert torch.equal(fresh(x)[0], model(x)[0])


@pytest.fixture
def gcn_vec(bathroom):
    task = TaskConfig(max_steps=30)
    sampler = EpisodeSampler([bathroom], {"bathroom": ("LightSwitch", "Toilet")}, task, seed=0)
    words = np.random.default_rng(0).standard_normal((C, 24)).astype(np.float32)
    features = {bathroom.name: np.zeros((bathroom.num_states, 16), np.float32)}
    return VecSearch(sampler.sample, 6, MODELS["gcn"], GridConfig(), target_vectors=words, features=features)


def test_vec_search_observes_the_class_scores_of_each_slots_state(gcn_vec):
    rng = np.random.default_rng(0)
    seen = 0
    for _ in range(40):
        obs = gcn_vec.observe()
        assert obs[CLASS_SCORES].shape == (6, C) and obs[CLASS_SCORES].dtype == np.float32
        for i, ep in enumerate(gcn_vec.episodes):
            rc = ep.scene.config.render
            assert np.array_equal(obs[CLASS_SCORES][i], class_scores(ep.scene.boxes(ep.state), rc.width, rc.height))
            seen += np.count_nonzero(obs[CLASS_SCORES][i])
        gcn_vec.step(rng.integers(0, 9, 6))
    assert seen > 0


def test_a_learner_update_on_gcn_rollouts_changes_the_weights(gcn_vec):
    torch.manual_seed(0)
    model = build_model(GCN, GridConfig(), example_graph(24))
    learner = Learner(model, LearnerConfig())
    rollout, _ = RolloutCollector(gcn_vec, model, 5, seed=0).collect(learner.version)
    assert rollout.observations[CLASS_SCORES].shape == (6, 6, C)
    before = model.graph.score.detach().clone()
    assert learner.update(rollout).applied and not torch.equal(before, model.graph.score)
