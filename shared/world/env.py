"""A `gymnasium.Env` for object search, so the world plugs into any RL library.

Actions: Discrete(9) in the order of `navigation.ACTIONS`. Observations (a Dict):
- "boxes": (max_boxes, 6) int32 rows (class_id, x1, y1, x2, y2, pixels), largest first, zero-padded;
- "distances": (max_boxes,) float32 metres from the agent to each box's object;
- "num_boxes": how many rows are real; "target": the target's class id;
- "rgb" (H, W, 3) uint8 and "depth" (H, W) float32 metres, when enabled.
`info` carries the scene, target name, collision flag, shortest path length and, at the end,
the outcome (success / done_failure / lost_failure) and the episode's SPL.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import gymnasium as gym
import numpy as np

from ctxnav.world.boxes import CLASS_ID, INSTANCE, PIXELS
from ctxnav.world.classes import CLASS_NAMES, ROOM_TYPES, check_room_type
from ctxnav.world.navigation import ACTIONS
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import EpisodeSampler, SearchEpisode, TaskConfig

OBS_BOX_COLUMNS = slice(CLASS_ID, PIXELS + 1)  # class_id, x1, y1, x2, y2, pixels
MAX_DISTANCE = 100.0  # metres; bounds the "distances" space (rooms are far smaller)


@dataclass(frozen=True)
class EnvConfig:
    """Which scenes and targets an environment draws episodes from, and what it observes."""

    room_types: tuple[str, ...] = ROOM_TYPES
    split: str = "train"  # train / validation / test, by `splits`
    scene_indices: tuple[int, ...] | None = None  # explicit indices; overrides `split`
    targets: str = "known"  # the paper's "known" or "unseen" target lists
    splits: Splits = field(default_factory=Splits)
    world: WorldConfig = field(default_factory=WorldConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    max_boxes: int = 32  # boxes per observation; the smallest are dropped beyond this
    observe_rgb: bool = False
    observe_depth: bool = False

    def __post_init__(self) -> None:
        for room in self.room_types:
            check_room_type(room)
        if self.scene_indices is not None and any(i < 0 for i in self.scene_indices):
            raise ValueError(f"env.scene_indices must be >= 0, got {self.scene_indices}")
        if self.max_boxes < 1:
            raise ValueError(f"env.max_boxes must be >= 1, got {self.max_boxes}")

    def indices(self) -> tuple[int, ...]:
        return tuple(self.scene_indices) if self.scene_indices is not None else tuple(self.splits.indices(self.split))


class ObjectSearchEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self, config: EnvConfig = EnvConfig(), render_mode: str | None = None, scenes: list[Scene] | None = None
    ) -> None:
        self.config = config
        self.render_mode = render_mode
        # Image observations are memoised so each state is still rendered at most once per process.
        images = config.observe_rgb or config.observe_depth
        world = replace(config.world, memoise_views=True) if images else config.world
        self.scenes = (
            scenes
            if scenes is not None
            else [Scene(room, i, world) for room in config.room_types for i in config.indices()]
        )
        self.sampler = EpisodeSampler(self.scenes, config.targets, config.task)
        rc = config.world.render
        k = config.max_boxes
        high = np.array(
            [len(CLASS_NAMES) - 1, rc.width, rc.height, rc.width, rc.height, rc.width * rc.height], dtype=np.int32
        )
        spaces: dict[str, gym.Space] = {
            "boxes": gym.spaces.Box(0, np.broadcast_to(high, (k, 6)), shape=(k, 6), dtype=np.int32),
            "distances": gym.spaces.Box(0.0, MAX_DISTANCE, shape=(k,), dtype=np.float32),
            "num_boxes": gym.spaces.Discrete(k + 1),
            "target": gym.spaces.Discrete(len(CLASS_NAMES)),
        }
        if config.observe_rgb:
            spaces["rgb"] = gym.spaces.Box(0, 255, shape=(rc.height, rc.width, 3), dtype=np.uint8)
        if config.observe_depth:
            spaces["depth"] = gym.spaces.Box(0.0, rc.far, shape=(rc.height, rc.width), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self._padded: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.episode: SearchEpisode | None = None

    def _padded_boxes(self, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All states' observation arrays of a scene, built once: a step is then a look-up."""
        if scene.name not in self._padded:
            k = self.config.max_boxes
            boxes = np.zeros((scene.num_states, k, 6), dtype=np.int32)
            dists = np.zeros((scene.num_states, k), dtype=np.float32)
            counts = np.zeros(scene.num_states, dtype=np.int64)
            positions = scene.graph.decompose(np.arange(scene.num_states))[0]
            for s in range(scene.num_states):
                b = scene.boxes(s)[:k]
                boxes[s, : len(b)] = b[:, OBS_BOX_COLUMNS]
                dists[s, : len(b)] = scene.distances[positions[s], b[:, INSTANCE]]
                counts[s] = len(b)
            self._padded[scene.name] = (boxes, dists, counts)
        return self._padded[scene.name]

    def _observation(self) -> dict:
        ep = self.episode
        assert ep is not None
        boxes, dists, counts = self._padded_boxes(ep.scene)
        s = ep.state
        # Copies: callers keep what they are given, and the arrays behind it are shared by all steps.
        obs = {
            "boxes": boxes[s].copy(),
            "distances": dists[s].copy(),
            "num_boxes": int(counts[s]),
            "target": ep.target_map.class_id,
        }
        if self.config.observe_rgb:
            obs["rgb"] = ep.scene.rgb(s).copy()
        if self.config.observe_depth:
            obs["depth"] = ep.scene.view(s).depth.copy()
        return obs

    def _info(self, collided: bool = False) -> dict:
        ep = self.episode
        assert ep is not None
        info = {
            "scene": ep.scene.name,
            "target": ep.target_map.target,
            "collided": collided,
            "shortest_path": ep.shortest,
            "steps": ep.steps,
        }
        if ep.outcome is not None:
            info["outcome"] = ep.outcome
            info["spl"] = ep.spl
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.sampler.rng = np.random.default_rng(seed)
        self.episode = self.sampler.sample()
        return self._observation(), self._info()

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if not isinstance(action, (int, np.integer)) and not (
            isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer)
        ):
            raise ValueError(
                f"invalid action {action!r}; allowed: integers 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})"
            )
        result = self.episode.step(int(action))
        return self._observation(), result.reward, result.terminated, result.truncated, self._info(result.collided)

    def render(self):
        if self.render_mode == "rgb_array" and self.episode is not None:
            return self.episode.scene.rgb(self.episode.state)
        return None


ENV_ID = "ctxnav/ObjectSearch-v0"
if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=ObjectSearchEnv)
