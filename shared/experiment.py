"""The composition root: the run configuration (what to train on and with what) and the one place
that builds its pieces from it: scenes, embeddings, CNN features, the model, the episode sampler,
the episode slots and, put together, the acting agent that the actor service, `ctxnav train` and
the throughput benchmark run. Everything below this module (world, context, models, learning)
knows nothing of the others' configs; everything above it (evaluation, training, the wire, the
services) starts from an `ExperimentConfig`."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn

from ctxnav.context.embeddings import EmbeddingConfig, load_embedding
from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import GraphConfig, class_graph
from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.evaluate import Stopped
from ctxnav.learning.learner import LearnerConfig
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.features import BACKBONES, FeatureConfig, FeatureExtractor, scene_features
from ctxnav.models.gcn import GraphInputs
from ctxnav.models.policies import ModelConfig, build_model
from ctxnav.perception.detector import Detector, GroundTruthDetector
from ctxnav.perception.learned import LearnedDetector
from ctxnav.perception.noise import NoiseModel, NoisyDetector
from ctxnav.progress import Progress
from ctxnav.world.cache import resolve_cache_dir
from ctxnav.world.classes import ROOM_TYPES, check_room_type, get_class
from ctxnav.world.pool import PoolConfig, ScenePool
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import EpisodeSampler, TaskConfig

LEARNED = "learned:"  # the prefix of a learned detector's `ExperimentConfig.detector`
NOISY = "noisy:"  # ... and of a noise model fitted to one (ground truth made to err as it errs)


@dataclass(frozen=True)
class ExperimentConfig:
    """What to train on and with what. Every part is a documented config of its own."""

    room_types: tuple[str, ...] = ROOM_TYPES  # room types trained on
    scene_indices: tuple[int, ...] | None = None  # None: the train split of `splits`
    targets: str | tuple[str, ...] = "known"  # "known"/"unseen" (paper lists) or explicit class names
    splits: Splits = field(default_factory=Splits)
    world: WorldConfig = field(default_factory=WorldConfig)
    pool: PoolConfig = field(default_factory=PoolConfig)  # how each actor rotates through the train scenes
    task: TaskConfig = field(default_factory=lambda: TaskConfig(max_steps=200))  # public code's training cap
    grid: GridConfig = field(default_factory=GridConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    embedding: EmbeddingConfig = field(default_factory=EmbeddingConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)  # the GCN's class graph (model gcn only)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    num_envs: int = 16  # episode slots stepped together per actor (batched inference)
    seed: int = 0  # seeds the model's initial weights, the episodes and the action sampling
    # Whose boxes the grid and class scores are built from: "gt", the renderer's (the paper's Ours (GT)),
    # "learned:PATH", a `ctxnav detector train` file (the paper's Ours), or "noisy:PATH", a noise model
    # (`ctxnav detector fit-noise`) of one. Success is judged on ground truth either way.
    detector: str = "gt"

    def __post_init__(self) -> None:
        for room in self.room_types:
            check_room_type(room)
        if not isinstance(self.targets, str):
            for name in self.targets:
                get_class(name)
        if self.num_envs < 1:
            raise ValueError(f"experiment.num_envs must be >= 1, got {self.num_envs}")
        if self.scene_indices is not None:
            self.splits.check_train(tuple(self.scene_indices), "experiment.scene_indices")
        kind, _, path = self.detector.partition(":")
        if self.detector != "gt" and not (kind + ":" in (LEARNED, NOISY) and path):
            raise ValueError(f"experiment.detector must be 'gt', 'learned:PATH' or 'noisy:PATH', got {self.detector!r}")
        if self.detector != "gt" and self.model.spec.depth:
            raise ValueError(
                f"experiment.detector: model {self.model.name!r} ranges each box's own object, which only the"
                " ground-truth boxes name; use detector 'gt'"
            )

    def scene_ids(self, split: str = "train", per_room: int | None = None) -> list[tuple[str, int]]:
        """(room, index) of every scene of `split` in the run's room types (the first `per_room` of
        each, if given); the train scenes are `scene_indices` when given (an explicit list
        overrides the split's)."""
        explicit = split == "train" and self.scene_indices is not None
        indices = self.scene_indices if explicit else tuple(self.splits.indices(split))
        return [(room, i) for room in self.room_types for i in tuple(indices)[:per_room]]

    def target_lists(self) -> str | dict[str, tuple[str, ...]]:
        """The sampler's target argument: a paper list name, or the same classes in every room."""
        if isinstance(self.targets, str):
            return self.targets
        return {room: tuple(self.targets) for room in self.room_types}


def with_local_cache(config: ExperimentConfig, cache_dir: str | None = None) -> ExperimentConfig:
    """The run config with this host's scene cache: a config from another host names that host's
    folder. None: `default_cache_dir()` here; "none": no disk cache."""
    return replace(config, world=replace(config.world, cache_dir=resolve_cache_dir(cache_dir)))


@dataclass
class AgentInputs:
    """Everything besides the scenes that turns states into model inputs."""

    cosine: np.ndarray | None  # (C, C) class similarities, for the context grid
    target_vectors: np.ndarray | None  # (C, E) word vectors: the target branch's (Baseline, GCN) and the GCN's nodes
    features: dict[str, np.ndarray] | None  # scene name -> (states, D) CNN features, of the scenes held
    feature_dim: int
    embedding_dim: int
    extractor: FeatureExtractor | None = None  # makes `features` for scenes as they are added
    cache_dir: str | None = None  # where the features are cached
    detector: Detector = field(default_factory=GroundTruthDetector)  # the boxes the grid is built from

    def add_scene(self, scene: Scene) -> None:
        """The scene's CNN features, if the model looks at them (cached per scene on disk), and its
        detections, if the detector computes them."""
        self.detector.add_scene(scene)
        if self.extractor is not None and self.features is not None:
            progress = Progress(scene.num_states, f"features {scene.name}", unit="states")
            self.features[scene.name] = scene_features(scene, self.extractor, self.cache_dir, progress)

    def drop_scene(self, scene: Scene) -> None:
        if self.features is not None:
            self.features.pop(scene.name, None)
        self.detector.drop_scene(scene)


def build_scenes(
    config: ExperimentConfig, scene_ids: list[tuple[str, int]] | None = None, stop: threading.Event | None = None
) -> list[Scene]:
    """The scenes, every state observed (from the disk cache when present), with progress. `stop` set
    meanwhile raises `Stopped` before the next scene (rendering one takes seconds; those done stay cached)."""
    scenes = [Scene(room, i, config.world) for room, i in (scene_ids or config.scene_ids())]
    for scene in scenes:
        if stop is not None and stop.is_set():
            raise Stopped("stopped while observing the scenes")
        # The progress line only prints if rendering is needed (a cached scene never updates it).
        scene.ensure_observed(Progress(scene.num_states, f"rendering {scene.name}", unit="states"))
    return scenes


def load_inputs(config: ExperimentConfig, scenes: list[Scene]) -> AgentInputs:
    """Embeddings and, for `scenes` (more can be added later), CNN features."""
    spec = config.model.spec
    cosine = vectors = extractor = None
    feature_dim, embedding_dim = config.model.feature_dim, config.model.embedding_dim
    if spec.grid or spec.target_embedding:
        embedding = load_embedding(config.embedding)
        cosine, vectors = embedding.cosine, embedding.vectors
        embedding_dim = vectors.shape[1]
    if spec.features:
        extractor = FeatureExtractor(config.features)
        feature_dim = extractor.dim
    inputs = AgentInputs(
        cosine,
        vectors,
        {} if spec.features else None,
        feature_dim,
        embedding_dim,
        extractor,
        config.world.cache_dir,
        make_detector(config),
    )
    for scene in scenes:
        inputs.add_scene(scene)
    return inputs


def make_detector(config: ExperimentConfig) -> Detector:
    """The run's detector; a learned one must label frames of the world's size. A model that reads no
    boxes (the Baseline) gets the ground truth's, which costs nothing (and it never looks)."""
    spec = config.model.spec
    if config.detector == "gt" or not (spec.grid or spec.class_scores):
        return GroundTruthDetector()
    if config.detector.startswith(NOISY):
        model = NoiseModel.load(config.detector[len(NOISY) :])
        render = config.world.render
        if model.frame_size != (render.width, render.height):
            raise ValueError(
                f"experiment.detector {config.detector} was fitted on other frames than {render.width}x{render.height}"
            )
        return NoisyDetector(model)
    detector = LearnedDetector(config.detector[len(LEARNED) :], cache_dir=config.world.cache_dir)
    render = config.world.render
    if (detector.config.frame_width, detector.config.frame_height) != (render.width, render.height):
        raise ValueError(
            f"experiment.detector {detector.path} labels {detector.config.frame_width}x{detector.config.frame_height}"
            f" frames, but the world renders {render.width}x{render.height}"
        )
    return detector


def model_config(config: ExperimentConfig, inputs: AgentInputs | None = None) -> ModelConfig:
    """The model's config with input sizes filled in: from loaded inputs, or from the configs
    alone (the learner needs the sizes but neither scenes nor features)."""
    if inputs is not None:
        return replace(config.model, feature_dim=inputs.feature_dim, embedding_dim=inputs.embedding_dim)
    spec = config.model.spec
    feature_dim = BACKBONES[config.features.backbone].dim if spec.features else config.model.feature_dim
    embedding_dim = load_embedding(config.embedding).dim if spec.target_embedding else config.model.embedding_dim
    return replace(config.model, feature_dim=feature_dim, embedding_dim=embedding_dim)


def graph_inputs(config: ExperimentConfig, inputs: AgentInputs | None = None) -> GraphInputs:
    """The GCN's class graph (from the train scenes) and the run's word vectors (loaded ones if given)."""
    words = inputs.target_vectors if inputs is not None else load_embedding(config.embedding).vectors
    return GraphInputs(class_graph(config.graph, config.splits).adjacency, words)


def make_model(config: ExperimentConfig, inputs: AgentInputs | None = None) -> nn.Module:
    torch.manual_seed(config.seed)
    graph = graph_inputs(config, inputs) if config.model.spec.class_scores else None
    return build_model(model_config(config, inputs), config.grid, graph)


def make_vec(config: ExperimentConfig, inputs: AgentInputs, source, num_envs: int) -> VecSearch:
    return VecSearch(
        source,
        num_envs,
        config.model.spec,
        config.grid,
        inputs.cosine,
        inputs.target_vectors,
        inputs.features,
        inputs.detector,
    )


def make_sampler(
    config: ExperimentConfig, scenes: list[Scene], task: TaskConfig | None = None, targets: str | dict | None = None
) -> EpisodeSampler:
    return EpisodeSampler(
        scenes, targets if targets is not None else config.target_lists(), task or config.task, seed=config.seed
    )


def make_pool(config: ExperimentConfig, inputs: AgentInputs) -> ScenePool:
    """The run's train scenes as a rotating working set, whose scenes' inputs follow it."""
    return ScenePool(
        config.scene_ids(),
        config.world,
        config.target_lists(),
        config.task,
        config.pool,
        seed=config.seed,
        on_load=inputs.add_scene,
        on_evict=inputs.drop_scene,
    )


@dataclass
class ActingAgent:
    """What acts in a run: model inputs, the model, episode slots fed by the rotating pool of train
    scenes, and the collector that cuts their steps into rollouts."""

    inputs: AgentInputs
    model: nn.Module
    pool: ScenePool
    vec: VecSearch
    collector: RolloutCollector


def build_agent(config: ExperimentConfig) -> ActingAgent:
    """The acting agent of `config` on its train scenes: `config.num_envs` slots, seeded by `config.seed`
    (an actor passes its own seed and slot count in the config). Scenes are observed as the pool
    first needs them, not up front."""
    inputs = load_inputs(config, [])
    model = make_model(config, inputs)
    pool = make_pool(config, inputs)
    vec = make_vec(config, inputs, pool.sample, config.num_envs)
    collector = RolloutCollector(vec, model, config.learner.rollout_length, seed=config.seed)
    return ActingAgent(inputs, model, pool, vec, collector)
