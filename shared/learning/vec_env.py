"""Many search episodes stepped together, producing batched model inputs (the actor's loop).

This is what an actor runs: K episode slots, each reset with a fresh episode when it ends. It
turns each state's detected boxes into a context grid for the slot's target (and, for the GCN,
per-class scores), keeps the grid and feature stacks, and reports finished episodes. No gymnasium
overhead: a step of K slots is K array look-ups plus K grid builds (about 10 us each).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ctxnav.context.grid import GridConfig, GridStack, build_depth_grid, build_grid, target_similarity
from ctxnav.context.relations import NUM_CLASSES, class_scores
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.models.policies import CLASS_SCORES, DEPTH, FEATURES, GRID, TARGET, TARGET_ID, ModelSpec
from ctxnav.perception.detector import Detector, GroundTruthDetector
from ctxnav.world.boxes import INSTANCE
from ctxnav.world.task import SearchEpisode


class VecSearch:
    """K episode slots fed by `source` (e.g. `EpisodeSampler.sample`). When `source` returns
    None the slot goes idle: its actions are ignored and `active[i]` is False (evaluation over
    a fixed episode list ends that way)."""

    def __init__(
        self,
        source: Callable[[], SearchEpisode | None],
        num_envs: int,
        spec: ModelSpec,
        grid: GridConfig,
        cosine: np.ndarray | None = None,
        target_vectors: np.ndarray | None = None,
        features: dict[str, np.ndarray] | None = None,
        detector: Detector | None = None,
    ) -> None:
        if spec.grid and cosine is None:
            raise ValueError("a grid policy needs the class cosine table (an embedding)")
        if spec.features and features is None:
            raise ValueError("a policy with a visual branch needs per-state CNN features")
        if spec.target_embedding and target_vectors is None:
            raise ValueError("the baseline needs target word vectors (an embedding)")
        self.source = source
        self.spec = spec
        self.grid_size = grid.size
        self.cosine = cosine
        self.target_vectors = target_vectors
        self.features = features
        self.detector = detector or GroundTruthDetector()
        history = spec.history(grid.history)
        self.grids = GridStack(num_envs, history, grid.size) if spec.grid else None
        self.depths = GridStack(num_envs, history, grid.size) if spec.depth else None
        first = next(iter(features.values())) if spec.features and features else np.zeros((0, 0), np.float16)
        # In the features' own dtype (float16 from the cache): the model widens them.
        self.feature_stack = np.zeros((num_envs, history, first.shape[1]), first.dtype) if spec.features else None
        self.scores = np.zeros((num_envs, NUM_CLASSES), np.float32) if spec.class_scores else None
        # Each slot keeps its scene's feature array, so a scene that leaves `features` (a rotating
        # pool evicted it) still serves the episode running there.
        self.slot_features: list[np.ndarray | None] = [None] * num_envs
        self.episodes: list[SearchEpisode | None] = [None] * num_envs
        self.similarity: list[np.ndarray | None] = [None] * num_envs
        self.target_ids = np.zeros(num_envs, dtype=np.int64)
        self.returns = np.zeros(num_envs, np.float64)
        self.starts = np.ones(num_envs, dtype=bool)
        self.active = np.ones(num_envs, dtype=bool)
        for i in range(num_envs):
            self._new_episode(i)

    @property
    def num_envs(self) -> int:
        return len(self.episodes)

    def _view(self, i: int, start: bool) -> None:
        """The slot's current detections, once, into its grid stack (restarted at an episode's start)
        and its class scores."""
        if self.grids is None and self.scores is None:
            return
        ep = self.episodes[i]
        rc = ep.scene.config.render
        boxes = self.detector.detect(ep.scene, ep.state)
        if self.grids is not None:
            grid = build_grid(boxes, self.similarity[i], rc.width, rc.height, self.grid_size)
            (self.grids.reset if start else self.grids.push)(i, grid)
        if self.depths is not None:
            # Metres from the agent's position to each detected object (the scene's geometry, as a depth
            # sensor would range it); a learned detector would read a depth image instead.
            position = ep.scene.graph.decompose(ep.state)[0]
            depth = build_depth_grid(
                boxes, ep.scene.distances[position, boxes[:, INSTANCE]], rc.width, rc.height, self.grid_size
            )
            (self.depths.reset if start else self.depths.push)(i, depth)
        if self.scores is not None:
            self.scores[i] = class_scores(boxes, rc.width, rc.height)

    def _new_episode(self, i: int) -> None:
        ep = self.source()
        self.episodes[i] = ep
        self.returns[i] = 0.0
        self.starts[i] = True
        if ep is None:
            self.active[i] = False
            return
        self.target_ids[i] = ep.target_map.class_id
        if self.grids is not None:
            self.similarity[i] = target_similarity(self.cosine, ep.target_map.class_id, self.spec.with_context)
        self._view(i, start=True)
        if self.feature_stack is not None:
            self.slot_features[i] = self.features[ep.scene.name]
            self.feature_stack[i] = self.slot_features[i][ep.state]

    def _advance(self, i: int) -> None:
        self._view(i, start=False)
        if self.feature_stack is not None:
            ep = self.episodes[i]
            self.feature_stack[i, :-1] = self.feature_stack[i, 1:]
            self.feature_stack[i, -1] = self.slot_features[i][ep.state]

    def observe(self) -> dict[str, np.ndarray]:
        """The current inputs of every slot, (K, ...) arrays (copies)."""
        ids = self.target_ids.copy()
        obs = {TARGET_ID: ids}
        if self.grids is not None:
            obs[GRID] = self.grids.grids.copy()
        if self.depths is not None:
            obs[DEPTH] = self.depths.grids.copy()
        if self.feature_stack is not None:
            obs[FEATURES] = self.feature_stack.copy()
        if self.spec.target_embedding:
            obs[TARGET] = self.target_vectors[ids].astype(np.float32)
        if self.scores is not None:
            obs[CLASS_SCORES] = self.scores.copy()
        return obs

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[EpisodeStats]]:
        """Apply one action per slot: rewards (K,), dones (K,), and the episodes that ended.

        A slot whose episode ended is reset at once, so the next `observe` shows the new
        episode's first state and `starts` marks it. Truncation (the step limit) counts as an
        end for learning too: no value is bootstrapped across it.
        """
        rewards = np.zeros(self.num_envs, np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        finished = []
        for i, action in enumerate(actions):
            ep = self.episodes[i]
            if ep is None:
                continue
            result = ep.step(int(action))
            rewards[i] = result.reward
            self.returns[i] += result.reward
            self.starts[i] = False
            if result.outcome is not None:
                dones[i] = True
                finished.append(
                    EpisodeStats(
                        ep.scene.name,
                        ep.scene.layout.room_type,
                        ep.target_map.target,
                        result.outcome,
                        ep.steps,
                        ep.shortest,
                        ep.spl,
                        float(self.returns[i]),
                    )
                )
                self._new_episode(i)
            else:
                self._advance(i)
        return rewards, dones, finished
