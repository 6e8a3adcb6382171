"""The object-search task: visibility, rewards (paper Eq. 1), shortest paths and episodes.

Visible = at least `min_target_pixels` pixels of a target instance in view AND that instance
within `visible_distance` metres of the agent (nearest point of its footprint, horizontally).
Success = Done while visible; Done elsewhere = done failure; the step limit = lost failure. With
`done_signal=False` the episode ends as a success as soon as the target is visible (Table II).
"""

from __future__ import annotations

import logging
import zlib
from dataclasses import dataclass

import numpy as np

from ctxnav.world.boxes import CLASS_ID, INSTANCE, PIXELS, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_INDEX, get_class
from ctxnav.world.navigation import ACTIONS, DONE
from ctxnav.world.rooms import targets_for
from ctxnav.world.scene import Scene

log = logging.getLogger(__name__)

SUCCESS, DONE_FAILURE, LOST_FAILURE = "success", "done_failure", "lost_failure"


@dataclass(frozen=True)
class TaskConfig:
    """Episode rules. Defaults: paper sections III-A, III-C and V-B."""

    max_steps: int = 300  # evaluation step limit of the paper (its code trained with 200)
    done_signal: bool = True  # False: the episode succeeds as soon as the target is visible
    visible_distance: float = 1.0  # metres (paper, after RoboTHOR)
    min_target_pixels: int = 10  # pixels of the target that must show for it to count as in view
    success_reward: float = 5.0  # Eq. 1
    step_penalty: float = -0.01  # Eq. 1

    def __post_init__(self) -> None:
        if self.max_steps < 1:
            raise ValueError(f"task.max_steps must be >= 1, got {self.max_steps}")
        if self.visible_distance <= 0:
            raise ValueError(f"task.visible_distance must be > 0 metres, got {self.visible_distance}")
        if self.min_target_pixels < 1:
            raise ValueError(f"task.min_target_pixels must be >= 1, got {self.min_target_pixels}")


class TargetMap:
    """For one (scene, target class): per state, the target's box-area fraction, whether it is
    visible, and the shortest path in actions to success."""

    def __init__(self, scene: Scene, target: str, config: TaskConfig) -> None:
        self.target = get_class(target).name
        self.class_id = CLASS_INDEX[self.target]
        n = scene.num_states
        cfg = scene.config.render
        boxes, state = scene.all_boxes()
        mine = boxes[:, CLASS_ID] == self.class_id
        boxes, state = boxes[mine], state[mine]
        self.area = np.zeros(n, dtype=np.float32)
        area = (boxes[:, X2] - boxes[:, X1]) * (boxes[:, Y2] - boxes[:, Y1]) / (cfg.width * cfg.height)
        np.maximum.at(self.area, state, area.astype(np.float32))
        positions = scene.graph.decompose(state)[0]
        near = scene.distances[positions, boxes[:, INSTANCE]] <= config.visible_distance
        self.visible = np.zeros(n, dtype=bool)
        self.visible[state[near & (boxes[:, PIXELS] >= config.min_target_pixels)]] = True
        self.distance = bfs_to_goal(scene.graph.transitions, self.visible)
        # Path length l counted in actions: the moves plus the final Done when Done is required.
        extra = 1 if config.done_signal else 0
        self.path_length = np.where(self.distance >= 0, self.distance + extra, -1).astype(np.int32)

    def start_states(self, level_states: np.ndarray) -> np.ndarray:
        """Valid starts: level camera, target reachable, target not visible yet."""
        d = self.distance[level_states]
        return level_states[d > 0]


def bfs_to_goal(transitions: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Fewest movement actions from every state to any goal state (-1: unreachable).

    A multi-source breadth-first search backwards over the state graph, one frontier at a time.
    """
    n = len(transitions)
    moves = [a for a in range(transitions.shape[1]) if a != DONE]
    src = np.repeat(np.arange(n), len(moves))
    dst = transitions[:, moves].ravel()
    keep = src != dst
    src, dst = src[keep], dst[keep]
    dist = np.full(n, -1, dtype=np.int32)
    dist[goal] = 0
    frontier = goal.copy()
    level = 0
    while frontier.any():
        level += 1
        reached = np.zeros(n, dtype=bool)
        reached[src[frontier[dst]]] = True
        reached &= dist < 0
        dist[reached] = level
        frontier = reached
    return dist


@dataclass
class StepResult:
    state: int
    reward: float
    terminated: bool
    truncated: bool
    collided: bool
    outcome: str | None  # SUCCESS, DONE_FAILURE or LOST_FAILURE once the episode is over


class SearchEpisode:
    """One episode's state machine. No rendering happens here: the scene's boxes are memoised
    and the target map is precomputed, so a step is a few array look-ups."""

    def __init__(self, scene: Scene, target_map: TargetMap, start: int, config: TaskConfig) -> None:
        self.scene = scene
        self.target_map = target_map
        self.config = config
        self.state = int(start)
        self.start = int(start)
        self.shortest = int(target_map.path_length[start])
        self.steps = 0
        self.max_area = float(target_map.area[start])
        self.outcome: str | None = None
        self.trajectory = [self.state]
        self._transitions = scene.graph.transitions
        self._collided = scene.graph.collided
        self._area = target_map.area
        self._visible = target_map.visible

    def step(self, action: int) -> StepResult:
        if self.outcome is not None:
            raise RuntimeError("episode is over; reset before stepping again")
        if not 0 <= action < len(ACTIONS):
            raise ValueError(f"invalid action {action!r}; allowed: 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})")
        cfg = self.config
        self.steps += 1
        reward = cfg.step_penalty
        terminated = collided = False
        if action == DONE:
            if cfg.done_signal:
                terminated = True
                if self._visible[self.state]:
                    reward, self.outcome = cfg.success_reward, SUCCESS
                else:
                    self.outcome = DONE_FAILURE
        else:
            collided = bool(self._collided[self.state, action])
            self.state = int(self._transitions[self.state, action])
            self.trajectory.append(self.state)
            area = float(self._area[self.state])
            if area > self.max_area:
                reward, self.max_area = area, area
            if not cfg.done_signal and self._visible[self.state]:
                reward, terminated, self.outcome = cfg.success_reward, True, SUCCESS
        truncated = not terminated and self.steps >= cfg.max_steps
        if truncated:
            self.outcome = LOST_FAILURE
        return StepResult(self.state, reward, terminated, truncated, collided, self.outcome)

    @property
    def spl(self) -> float:
        """This episode's SPL term S * l / max(p, l) (Anderson et al. 2018)."""
        if self.outcome != SUCCESS:
            return 0.0
        return self.shortest / max(self.steps, self.shortest)


class EpisodeSampler:
    """Draws (scene, target, start) for a set of scenes and target classes.

    A target that has no instance in a scene, or is never visible from a reachable state, is
    dropped for that scene; `dropped` records which and why, and each drop is logged once. Scenes
    can be added and removed as a training pool rotates (`ScenePool`); an episode already drawn
    keeps its scene alive until it ends.
    """

    def __init__(
        self,
        scenes: list[Scene],
        targets: str | dict[str, tuple[str, ...]],
        config: TaskConfig,
        seed: int = 0,
        require_tasks: bool = True,
    ) -> None:
        self.config = config
        self.targets = targets
        self.rng = np.random.default_rng(seed)
        self.tasks: list[tuple[Scene, TargetMap, np.ndarray]] = []
        self.dropped: list[tuple[str, str, str]] = []  # (scene, target, reason), of the scenes held
        self._logged: set[tuple[str, str]] = set()
        for scene in scenes:
            self.add(scene)
        if require_tasks and not self.tasks:
            raise ValueError(
                "no (scene, target) pair has a valid episode; dropped: "
                + "; ".join(f"{s}/{t}: {r}" for s, t, r in self.dropped)
            )

    def add(self, scene: Scene) -> int:
        """Observe `scene` fully (cache or render) and add its valid (scene, target) tasks; how many."""
        scene.ensure_observed()
        names = (
            targets_for(scene.layout.room_type, self.targets)
            if isinstance(self.targets, str)
            else self.targets.get(scene.layout.room_type, ())
        )
        present = set(scene.layout.classes_present())
        added = 0
        for name in names:
            get_class(name)  # an unknown target is an error, not a silent drop
            if name not in present:
                self._drop(scene, name, "not in the scene")
                continue
            tmap = TargetMap(scene, name, self.config)
            starts = tmap.start_states(scene.graph.level_states())
            if not tmap.visible.any():
                self._drop(scene, name, "never visible from a reachable state")
            elif len(starts) == 0:
                self._drop(scene, name, "visible from every start")
            else:
                self.tasks.append((scene, tmap, starts))
                added += 1
        return added

    def remove(self, scene: Scene) -> None:
        """Stop drawing episodes in `scene` (episodes already drawn there run to their end)."""
        self.tasks = [task for task in self.tasks if task[0] is not scene]
        self.dropped = [drop for drop in self.dropped if drop[0] != scene.name]

    def _drop(self, scene: Scene, target: str, reason: str) -> None:
        self.dropped.append((scene.name, target, reason))
        if (scene.name, target) not in self._logged:  # a rotating pool adds a scene again and again
            self._logged.add((scene.name, target))
            log.warning("target %s dropped for scene %s: %s", target, scene.name, reason)

    def fixed_episodes(self, per_pair: int, seed: int = 0) -> list[SearchEpisode]:
        """`per_pair` episodes for every (scene, target), fixed by `seed` alone: each pair draws
        its starts from its own generator keyed by its names, so adding a scene or target does
        not change the others' episodes, and two evaluations of one checkpoint agree."""
        episodes = []
        for scene, tmap, starts in self.tasks:
            key = [seed, zlib.crc32(scene.name.encode()), zlib.crc32(tmap.target.encode())]
            rng = np.random.default_rng(np.random.SeedSequence(key))
            picks = rng.choice(starts, size=per_pair, replace=len(starts) < per_pair)
            episodes.extend(SearchEpisode(scene, tmap, int(s), self.config) for s in picks)
        return episodes

    def sample(self) -> SearchEpisode:
        scene, tmap, starts = self.tasks[int(self.rng.integers(len(self.tasks)))]
        return SearchEpisode(scene, tmap, int(starts[int(self.rng.integers(len(starts)))]), self.config)
