"""The GCN baseline's context: a class graph from the train scenes' relations, and per-frame class scores.

Scene Priors (Yang et al., ICLR 2019) and SAVN's port of it read a fixed adjacency over object
classes built from Visual Genome's relationships. Our analogue is read off the TRAIN scenes'
layouts, the same scenes the spatial embedding's captions come from: two classes are related where
one stands on the other ("on": an instance's carrier) or their 3-D boxes come within `near_radius`
("near"). Validation and test scenes are never read, nor is the class table the generator draws
from (`ObjectClass.near`, `.support`, `.rooms`): the graph holds only what the agent's training
world shows, so it cannot leak a held-out arrangement or the generator's own rules.

An edge is binary, as in SAVN's adjacency: a pair related in at least `min_scenes` train scenes.
Raw counts would weight a pair by how often the generator places the two classes (a counter is
in every kitchen) rather than by whether they go together, and the threshold drops chance
neighbours seen once.

Rows and columns follow `CLASS_NAMES`, so a class id indexes the graph, the word vectors and the
class scores alike.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from ctxnav.context.captions import box_gaps
from ctxnav.world.boxes import CLASS_ID, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES, ROOM_TYPES
from ctxnav.world.layout import SceneLayout, generate_layout
from ctxnav.world.rooms import Splits

NUM_CLASSES = len(CLASS_NAMES)


@dataclass(frozen=True)
class GraphConfig:
    """Which relations make an edge of the class graph (docs/gcn.md has the graph these defaults give)."""

    train_scenes: int = 10  # per room type, Splits(train_scenes=N).indices("train"): the paper's 10, as the embedding's
    # metres of 3-D box gap: on one counter, beside the bed. The captions' 1.5 m (where they name only
    # the 3 nearest classes) would make 1,173 edges of the 5,778 class pairs instead of 473.
    near_radius: float = 0.5
    # train scenes a pair must be related in to be an edge: a relation seen once can be a chance
    # neighbour; twice is at least 20% of a room type's 10 scenes. Counting scenes rather than
    # instance pairs keeps a class that comes in dozens (plates, books) from outweighing the rest.
    min_scenes: int = 2

    def __post_init__(self) -> None:
        pool = Splits().train_pool[1] - Splits().train_pool[0]
        if not 1 <= self.train_scenes <= pool:
            raise ValueError(f"graph.train_scenes must be in 1..{pool}, got {self.train_scenes}")
        if self.near_radius < 0:
            raise ValueError(f"graph.near_radius must be >= 0 metres, got {self.near_radius}")
        if self.min_scenes < 1:
            raise ValueError(f"graph.min_scenes must be >= 1, got {self.min_scenes}")


@dataclass(frozen=True)
class ClassGraph:
    """The class graph, rows in `CLASS_NAMES` order; arrays read-only."""

    counts: np.ndarray  # (C, C) int: train scenes in which the two classes are related (0 on the diagonal)
    edges: np.ndarray  # (C, C) bool: counts >= min_scenes, symmetric, no self loops
    adjacency: np.ndarray  # (C, C) float32: D^-1/2 (edges + I) D^-1/2 (Kipf & Welling), what the GCN multiplies by

    @property
    def num_edges(self) -> int:
        return int(self.edges.sum()) // 2


def scene_relations(layout: SceneLayout, near_radius: float) -> np.ndarray:
    """(C, C) bool: the class pairs related in one scene, symmetric, diagonal left False."""
    related = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=bool)
    if not layout.instances:
        return related
    ids = np.array([inst.class_id for inst in layout.instances])
    boxes = np.array([inst.aabb for inst in layout.instances], dtype=np.float64)
    for k, inst in enumerate(layout.instances):
        if inst.carrier is not None:
            related[ids[k], layout.instances[inst.carrier].class_id] = True
        related[ids[k], ids[box_gaps(boxes[k], boxes) <= near_radius]] = True
    related |= related.T
    np.fill_diagonal(related, False)
    return related


def normalized_adjacency(edges: np.ndarray) -> np.ndarray:
    """D^-1/2 (A + I) D^-1/2 of a symmetric bool (C, C) edge matrix without self loops, float32 (Kipf &
    Welling's renormalisation: eigenvalues in (-1, 1], so stacked convolutions neither blow up nor fade)."""
    loops = edges + np.eye(len(edges))
    scale = 1.0 / np.sqrt(loops.sum(axis=1))  # every degree is >= 1: the self loop
    return (scale[:, None] * loops * scale[None, :]).astype(np.float32)


def graph_from_layouts(layouts: list[SceneLayout], config: GraphConfig) -> ClassGraph:
    """The graph of relations counted over `layouts`, binarised at `min_scenes` and normalised."""
    counts = np.zeros((NUM_CLASSES, NUM_CLASSES), dtype=np.int64)
    for layout in layouts:
        counts += scene_relations(layout, config.near_radius)
    edges = counts >= config.min_scenes
    adjacency = normalized_adjacency(edges)
    for arr in (counts, edges, adjacency):
        arr.setflags(write=False)
    return ClassGraph(counts, edges, adjacency)


@lru_cache(maxsize=4)
def class_graph(config: GraphConfig = GraphConfig(), splits: Splits = Splits()) -> ClassGraph:
    """The graph of the first `config.train_scenes` train scenes of `splits` (the run's), every room
    type. Cached per process: the layouts take about 1 s."""
    indices = replace(splits, train_scenes=config.train_scenes).indices("train")
    return graph_from_layouts([generate_layout(room, i) for room in ROOM_TYPES for i in indices], config)


def class_scores(boxes: np.ndarray, width: int, height: int) -> np.ndarray:
    """(C,) float32: how strongly a frame shows each class, sqrt(its largest box's area / the image's).

    Scene Priors reads an ImageNet classifier's scores; with ground-truth boxes the analogue is a
    class's presence, and its size adds how close it is. The square root (the box's side relative to
    the image's) keeps a far mug (1e-3 of the image, score 0.03) from vanishing next to a bed (0.5).
    0 where the class is not seen."""
    scores = np.zeros(NUM_CLASSES, np.float32)
    area = (boxes[:, X2] - boxes[:, X1]) * (boxes[:, Y2] - boxes[:, Y1])
    np.maximum.at(scores, boxes[:, CLASS_ID], np.sqrt(area / (width * height)).astype(np.float32))
    return scores
