"""The GCN branch: Scene Priors (Yang et al., ICLR 2019), the model the paper compares with.

As in SAVN's `gcn.py` and the paper authors' port of it: a fixed normalised adjacency A over the
object classes; each node's input joins its class's word vector, FC(E -> 512), with what the frame
shows of it; three graph convolutions (Kipf & Welling, A X W + b) of widths `width`, `width`, 1,
the first two with ReLU; the C node outputs, flattened, FC(C -> 512). `ActorCritic` joins that with the
visual and target branches, as the authors' port does (512 + 300 + 512 -> 512 -> 512 -> heads).

What differs from SAVN, and why (docs/gcn.md):
- A node reads its own class's score, where SAVN gives every node the same FC(1000 -> 512) of
  ImageNet scores: SAVN's 1000 ImageNet classes are not its 83 nodes, ours are the nodes' own
  classes, so "a mug is in view" starts at the Mug node and the convolutions carry it to its
  neighbours (the scene prior).
- A is a buffer, not a parameter: SAVN's `nn.Parameter` makes its optimiser train the prior away
  from the relations it was built from; ours stays the graph of docs/gcn.md.
- No ReLU after the last convolution (SAVN has one): with one output per node, a ReLU switches a
  node off for every frame where its bias wins, and at initialisation that can be nearly all of
  them (one seed left 2 of 108 nodes alive, so the branch learned nothing). The readout is linear.
- `width` is the run's `model.graph_width`, 512 by default where SAVN has 1024 (3.5x the cost).
- The graph comes from the train scenes' layouts (`ctxnav.context.relations`), not Visual Genome.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ctxnav.context.relations import NUM_CLASSES, normalized_adjacency


@dataclass(frozen=True)
class GraphInputs:
    """The fixed parts of the graph: saved with the weights (buffers), so a checkpoint carries them."""

    adjacency: np.ndarray  # (C, C) normalised adjacency, D^-1/2 (A + I) D^-1/2
    words: np.ndarray  # (C, E) each class's word vector (the run's embedding)


def example_graph(embedding_dim: int, num_classes: int = NUM_CLASSES) -> GraphInputs:
    """A ring of classes and random word vectors, the right shapes: for tests and benchmarks."""
    ring = np.roll(np.eye(num_classes, dtype=bool), 1, axis=1)
    words = np.random.default_rng(0).standard_normal((num_classes, embedding_dim)).astype(np.float32)
    return GraphInputs(normalized_adjacency(ring | ring.T), words)


class GraphConvolution(nn.Module):
    """One Kipf & Welling layer, A X W + b, over a batch of node feature matrices (N, C, in)."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)  # W and b, initialised as any FC layer

    def forward(self, x: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        return self.propagate(x @ self.linear.weight.T, adjacency)

    def propagate(self, product: torch.Tensor, adjacency: torch.Tensor) -> torch.Tensor:
        """A P + b for a product P = X W computed by the caller (GraphBranch's shortcut)."""
        return adjacency @ product + self.linear.bias


class GraphBranch(nn.Module):
    """Per-class scores of the current frame (N, C) -> a 512-d scene-prior embedding (N, 512).

    The first convolution of the node inputs [FC(word_i), score_i] is linear, so it is computed in
    two parts: the words' share, A FC(words) W, the same for every frame (once per call), plus the
    scores' share, (A s) times one learned row. That is SAVN's FC(-> 512) then W0 for a scalar input
    (a linear map of one number is one vector), without a (C, 1024) x (1024, width) product per frame.
    """

    out_dim = 512

    def __init__(self, graph: GraphInputs, width: int, node_dim: int = 512) -> None:
        super().__init__()
        num_classes, embedding_dim = graph.words.shape
        if graph.adjacency.shape != (num_classes, num_classes):
            raise ValueError(f"graph: adjacency {graph.adjacency.shape} does not match {num_classes} word vectors")
        self.register_buffer("adjacency", torch.tensor(graph.adjacency, dtype=torch.float32))
        self.register_buffer("words", torch.tensor(graph.words, dtype=torch.float32))
        self.word = nn.Linear(embedding_dim, node_dim)
        self.first = GraphConvolution(node_dim, width)  # the words' rows of the first convolution
        # its score row (SAVN: FC(1 -> 512) then W0), initialised as nn.Linear(1, width) would its weight
        self.score = nn.Parameter(torch.empty(width).uniform_(-1, 1))
        self.hidden = GraphConvolution(width, width)
        self.out = GraphConvolution(width, 1)
        self.readout = nn.Linear(num_classes, self.out_dim)

    def forward(self, scores: torch.Tensor) -> torch.Tensor:
        words = self.first(self.word(self.words), self.adjacency)  # (C, width)
        heard = scores @ self.adjacency.T  # (N, C): (A s)_i, what node i hears of the frame
        x = torch.relu(self.hidden.propagate(self._first_layer_times_hidden(words, heard), self.adjacency))
        return self.readout(self.out(x, self.adjacency).squeeze(-1))  # no ReLU: see the module's docstring

    def _first_layer_times_hidden(self, words: torch.Tensor, heard: torch.Tensor) -> torch.Tensor:
        """(N, C, width): relu(words + heard * score) @ W_hidden^T, the second convolution's product.

        That product (C x width x width a frame) is the model's cost. A node that hears nothing
        ((A s)_i = 0: no class of its neighbourhood in view, about 60% of the nodes of real frames)
        has the same row in every frame, relu(words_i) W; it is computed once, and only the heard
        rows per frame: the same function as the dense product (tested), the update about 1.3x
        faster (docs/gcn.md).
        """
        weight = self.hidden.linear.weight
        quiet = torch.relu(words) @ weight.T  # (C, width)
        frame, node = heard.nonzero(as_tuple=True)
        rows = torch.relu(words[node] + heard[frame, node].unsqueeze(-1) * self.score) @ weight.T
        return quiet.expand(heard.shape[0], -1, -1).index_put((frame, node), rows)
