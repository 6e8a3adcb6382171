"""The policies, one network for all scenes and targets (the paper's point), selected by name.

| name            | inputs (history: the last 4 frames by default) | paper                        |
| --------------- | ---------------------------------------------- | ---------------------------- |
| random          | none                                           | Random                       |
| baseline        | CNN features + target word embedding           | Baseline (III-B, Fig. 2)     |
| ours            | context grids + CNN features                   | Ours (IV, Fig. 3)            |
| ours_grid       | context grids                                  | Ours without the visual branch (fastest) |
| ours_no_context | as ours, grids hold only the target's boxes    | Ours (w/o context)           |
| ours_lstm       | one grid + one frame's features, 3 LSTM layers | Ours (LSTM_3layers)          |
| gcn             | CNN features + target embedding + class scores | GCN (Scene Priors, [2])      |
| ours_depth      | as ours, grids with a depth channel            | the paper's future work (V-C) |
| ours_grid_depth | as ours_grid, grids with a depth channel       | ours (cheapest depth test)   |

Layer sizes follow the public code: context branch Conv(->8, k3) ReLU MaxPool2 Conv(8->16, k5)
ReLU MaxPool2; visual branch FC(frames*D -> 512) ReLU; target branch FC(E -> 300) ReLU; joint
FC(-> 512) ReLU FC(512 -> 512) ReLU; policy FC(512 -> 9) and value FC(512 -> 1). The GCN's graph
branch (`ctxnav.models.gcn`, docs/gcn.md) turns the current frame's per-class scores into 512 more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import NUM_CLASSES
from ctxnav.models.gcn import GraphBranch, GraphInputs
from ctxnav.models.lstm import lstm_with_resets
from ctxnav.models.products import linear
from ctxnav.world.navigation import ACTIONS

NUM_ACTIONS = len(ACTIONS)
# Input names. Every batch carries TARGET_ID (the target's class id), which also gives its shape.
GRID, FEATURES, TARGET, TARGET_ID = "grid", "features", "target_embedding", "target_id"
CLASS_SCORES = "class_scores"  # (C,) per class, how strongly the current frame shows it
DEPTH = "depth_grid"  # stacked like GRID: per cell the nearness of the nearest object there
# Inputs holding the last frames oldest first, (history, ...) per step, that restart an episode with
# its first frame repeated (`ctxnav.context.grid.GridStack`, `VecSearch`): the wire sends them compactly.
STACKED = (GRID, DEPTH, FEATURES)


@dataclass(frozen=True)
class ModelSpec:
    """What a named model needs to be fed."""

    grid: bool  # stacked context grids
    features: bool  # stacked frozen CNN features of the RGB frames
    target_embedding: bool  # the target class's word embedding
    with_context: bool = True  # grids hold similarities of all classes (False: the target only)
    recurrent: bool = False  # one frame per step and an LSTM instead of a frame stack
    class_scores: bool = False  # the current frame's per-class scores, read by a graph over the classes
    depth: bool = False  # a second grid channel: how near the nearest object in each cell is (for Done)

    def history(self, frames: int) -> int:
        """Frames stacked per input: the configured history, or 1 for recurrent models."""
        return 1 if self.recurrent else frames


MODELS: dict[str, ModelSpec] = {
    "random": ModelSpec(False, False, False),
    "baseline": ModelSpec(False, True, True),
    "ours": ModelSpec(True, True, False),
    "ours_grid": ModelSpec(True, False, False),
    "ours_no_context": ModelSpec(True, True, False, with_context=False),
    "ours_lstm": ModelSpec(True, True, False, recurrent=True),
    "gcn": ModelSpec(False, True, True, class_scores=True),
    "ours_depth": ModelSpec(True, True, False, depth=True),
    "ours_grid_depth": ModelSpec(True, False, False, depth=True),
    "ours_grid_no_context": ModelSpec(True, False, False, with_context=False),  # grids of the target only
}


def model_spec(name: str) -> ModelSpec:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; allowed: {', '.join(MODELS)}")
    return MODELS[name]


@dataclass(frozen=True)
class ModelConfig:
    """A policy by name plus the sizes its inputs come in."""

    name: str = "ours_grid"  # the policy: random, baseline, ours, ours_grid, ours_no_context, ours_lstm, gcn,
    # ours_depth or ours_grid_depth
    feature_dim: int = 1280  # CNN feature size per frame (EfficientNet-Lite0; ResNet-50 would be 2048)
    embedding_dim: int = 300  # word-embedding size (Baseline and GCN)
    hidden: int = 512  # joint embedding width (public code)
    lstm_layers: int = 3  # ours_lstm only (paper: 3 stacked LSTM layers)
    # gcn only: width of its first two graph convolutions. SAVN's 1024 takes about 3.5x the CPU time
    # of 512 per update (docs/gcn.md), for nodes that each read one number of the frame.
    graph_width: int = 512

    def __post_init__(self) -> None:
        model_spec(self.name)
        for field_name in ("feature_dim", "embedding_dim", "hidden", "lstm_layers", "graph_width"):
            if getattr(self, field_name) < 1:
                raise ValueError(f"model.{field_name} must be >= 1, got {getattr(self, field_name)}")

    @property
    def spec(self) -> ModelSpec:
        return model_spec(self.name)


class ContextBranch(nn.Module):
    """Two convolutions with max pooling over the stacked grids (public code's layout)."""

    def __init__(self, channels: int, size: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(channels, 8, 3), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(8, 16, 5), nn.ReLU(), nn.MaxPool2d(2), nn.Flatten(),
        )  # fmt: skip
        with torch.no_grad():
            self.out_dim = int(self.net(torch.zeros(1, channels, size, size)).shape[1])

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return self.net(grid)


class ActorCritic(nn.Module):
    """Branches for whichever inputs the spec names, a joint embedding, optional LSTM, two heads."""

    def __init__(self, config: ModelConfig, grid: GridConfig, graph: GraphInputs | None = None) -> None:
        super().__init__()
        self.config = config
        spec = config.spec
        self.spec = spec
        frames = spec.history(grid.history)
        width = 0
        if spec.grid:
            self.context = ContextBranch(frames * (2 if spec.depth else 1), grid.size)
            width += self.context.out_dim
        if spec.features:
            self.visual = nn.Sequential(nn.Linear(frames * config.feature_dim, 512), nn.ReLU())
            width += 512
        if spec.target_embedding:
            self.semantic = nn.Sequential(nn.Linear(config.embedding_dim, 300), nn.ReLU())
            width += 300
        if spec.class_scores:
            if graph is None:
                raise ValueError(f"model {config.name!r} needs its class graph and word vectors (GraphInputs)")
            self.graph = GraphBranch(graph, config.graph_width)
            width += self.graph.out_dim
        h = config.hidden
        self.joint = nn.Sequential(nn.Linear(width, h), nn.ReLU())
        if spec.recurrent:
            self.lstm = nn.LSTM(h, h, num_layers=config.lstm_layers)
        else:
            self.fc = nn.Sequential(nn.Linear(h, h), nn.ReLU())
        self.policy = nn.Linear(h, NUM_ACTIONS)
        self.value = nn.Linear(h, 1)

    def embed(self, inputs: dict[str, torch.Tensor], products: torch.dtype | None = None) -> torch.Tensor:
        parts = []
        if self.spec.grid:
            grids = torch.cat([inputs[GRID], inputs[DEPTH]], dim=1) if self.spec.depth else inputs[GRID]
            parts.append(self.context(grids))
        if self.spec.features:
            # float16 as the feature cache holds them (half the bytes to stack, send and batch), widened here
            # the model's largest layer but the LSTM's: its products on `products` operands if asked
            fc, relu = self.visual
            parts.append(relu(linear(fc, inputs[FEATURES].flatten(1).float(), products)))
        if self.spec.target_embedding:
            parts.append(self.semantic(inputs[TARGET]))
        if self.spec.class_scores:
            parts.append(self.graph(inputs[CLASS_SCORES]))
        return self.joint(torch.cat(parts, dim=1))

    def initial_state(self, batch: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        if not self.spec.recurrent:
            return None
        zeros = torch.zeros(self.config.lstm_layers, batch, self.config.hidden)
        return zeros, zeros.clone()

    def forward(
        self,
        inputs: dict[str, torch.Tensor],
        state=None,
        starts: torch.Tensor | None = None,
        products: torch.dtype | None = None,
    ):
        """Inputs shaped (T, B, ...) -> logits (T, B, 9), values (T, B), final recurrent state.

        `starts` (T, B) marks the first step of an episode, where the LSTM state is reset;
        `products` the operand dtype of the visual branch's and the LSTM's matrix products
        (`ctxnav.models.products`; None: float32, as the weights).
        """
        t, b = inputs[TARGET_ID].shape
        x = self.embed({k: v.flatten(0, 1) for k, v in inputs.items() if k != TARGET_ID}, products)
        if self.spec.recurrent:
            # the whole rollout in one pass per layer, the state reset at starts (ctxnav.models.lstm)
            state = state if state is not None else self.initial_state(b)
            y, state = lstm_with_resets(self.lstm, x.view(t, b, -1), state, starts, products)
            x = y.flatten(0, 1)
        else:
            x = self.fc(x)
        return self.policy(x).view(t, b, -1), self.value(x).view(t, b), state


class RandomPolicy(nn.Module):
    """Uniform over the 9 actions; no parameters, so nothing to train (paper: about 5% success)."""

    spec = MODELS["random"]

    def __init__(self, config: ModelConfig, grid: GridConfig) -> None:
        super().__init__()
        self.config = config

    def initial_state(self, batch: int) -> None:
        return None

    def forward(self, inputs: dict[str, torch.Tensor], state=None, starts=None, products=None):
        t, b = inputs[TARGET_ID].shape
        return torch.zeros(t, b, NUM_ACTIONS), torch.zeros(t, b), None


def to_tensors(obs: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Observation arrays (a rollout's, a VecSearch's) as the model's input tensors, sharing memory."""
    return {k: torch.from_numpy(v) for k, v in obs.items()}


def example_inputs(
    spec: ModelSpec,
    t: int,
    b: int,
    history: int = 4,
    feature_dim: int = 1280,
    embedding_dim: int = 300,
    num_classes: int = NUM_CLASSES,
) -> dict[str, torch.Tensor]:
    """Random inputs of the right shapes for a model (T steps of B episodes): for tests and benchmarks."""
    h = spec.history(history)
    x = {TARGET_ID: torch.zeros(t, b, dtype=torch.int64)}
    if spec.grid:
        x[GRID] = torch.rand(t, b, h, 16, 16)
    if spec.depth:
        x[DEPTH] = torch.rand(t, b, h, 16, 16)
    if spec.features:
        x[FEATURES] = torch.rand(t, b, h, feature_dim).half()  # as the feature cache holds them
    if spec.target_embedding:
        x[TARGET] = torch.rand(t, b, embedding_dim)
    if spec.class_scores:
        # about 9 classes in view, as in real frames (8.5-9.0 on average over three scenes of each room
        # type): how many nodes hear the frame sets the GCN's cost (GraphBranch)
        x[CLASS_SCORES] = torch.rand(t, b, num_classes) * (torch.rand(t, b, num_classes) < 9 / num_classes)
    return x


def build_model(config: ModelConfig, grid: GridConfig = GridConfig(), graph: GraphInputs | None = None) -> nn.Module:
    """The named policy; `graph` (the class graph and word vectors) is needed by the GCN only."""
    return RandomPolicy(config, grid) if config.name == "random" else ActorCritic(config, grid, graph)
