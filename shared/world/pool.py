"""Train episodes from a pool of scenes larger than memory: a bounded working set that rotates.

An actor never renders its train scenes up front. It holds at most `working_set` scenes; it
starts with one scene of each room type (the first rollouts already cover them all) and loads one
more every `rotate_every` episodes, replacing the oldest once the working set is full, as long as
loading takes at most `load_share` of its time (so an actor on a cold cache keeps acting, at
three quarters of its speed or better, while it renders). Loading a
scene observes all its states (the task needs every state's boxes to know where a target is
visible): from this host's disk cache when present, else rendered and then written there, so a
restarted actor, a second actor on the host or a second run reuses them. Each actor walks the
pool in its own seeded order, interleaving room types, so actors (and hosts) render different
scenes and together cover the pool sooner.
"""

from __future__ import annotations

import logging
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ctxnav.progress import Progress
from ctxnav.world.navigation import NavigationConfig
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import EpisodeSampler, SearchEpisode, TaskConfig

log = logging.getLogger(__name__)

#: Upper bound on what one scene of the working set holds in memory (boxes, state graph, distance
#: table, the target maps of its targets) at the default 0.5 m grid: the largest of 20 scenes
#: measured 1.2 MB, and an actor's resident memory grew by about 1 MB a scene (docs/benchmarks.md,
#: "Scene pools"); the bound leaves a wide margin. States grow with (0.5 m / grid step) squared.
SCENE_BYTES = 24 * 2**20
DEFAULT_GRID_STEP = NavigationConfig().grid_step  # metres: the grid SCENE_BYTES is for


@dataclass(frozen=True)
class PoolConfig:
    """How an actor walks its train pool."""

    working_set: int = 40  # scenes an actor holds at once (at most SCENE_BYTES each): the paper's 10 per
    # room type stay resident; larger pools rotate through
    rotate_every: int = 32  # episodes started (over all of an actor's slots) between two scene loads
    load_share: float = 0.25  # at most this share of the actor's time goes to loading scenes: a load
    # that would exceed it waits (with a cold cache a load renders for seconds; a cached one takes ~0.1 s)

    def __post_init__(self) -> None:
        if self.working_set < 1:
            raise ValueError(f"pool.working_set must be >= 1, got {self.working_set}")
        if self.rotate_every < 1:
            raise ValueError(f"pool.rotate_every must be >= 1, got {self.rotate_every}")
        if not 0.0 < self.load_share <= 1.0:
            raise ValueError(f"pool.load_share must be in (0, 1], got {self.load_share}")

    def check_memory(self, pool_size: int, grid_step: float = DEFAULT_GRID_STEP, memory: int | None = None) -> None:
        """An error naming the field if the working set of a `pool_size` pool may not fit in memory."""
        memory = memory if memory is not None else os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        per_scene = SCENE_BYTES * max(1.0, (DEFAULT_GRID_STEP / grid_step) ** 2)
        need = min(self.working_set, pool_size) * per_scene
        if need > memory:
            raise ValueError(
                f"pool.working_set={self.working_set} needs up to {need / 2**30:.1f} GiB"
                f" ({per_scene / 2**20:.0f} MiB a scene at a {grid_step} m grid), more than this machine's"
                f" {memory / 2**30:.1f} GiB: lower pool.working_set (the pool itself can be any size)"
            )


def pool_order(scene_ids: list[tuple[str, int]], seed: int) -> list[tuple[str, int]]:
    """`scene_ids` shuffled within each room type by `seed`, then interleaved across room types."""
    rooms = list(dict.fromkeys(room for room, _ in scene_ids))
    rng = np.random.default_rng(seed)
    per_room = [[ids for ids in scene_ids if ids[0] == room] for room in rooms]
    shuffled = [[ids[k] for k in rng.permutation(len(ids))] for ids in per_room]
    longest = max((len(ids) for ids in shuffled), default=0)
    return [ids[k] for k in range(longest) for ids in shuffled if k < len(ids)]


class ScenePool:
    """The episode source of an actor: `sample()` draws from the working set and rotates it.

    `on_load(scene)` / `on_evict(scene)` let the caller keep per-scene inputs (CNN features) for
    exactly the scenes held.
    """

    def __init__(
        self,
        scene_ids: list[tuple[str, int]],
        world: WorldConfig,
        targets: str | dict[str, tuple[str, ...]],
        task: TaskConfig,
        config: PoolConfig = PoolConfig(),
        seed: int = 0,
        on_load: Callable[[Scene], None] | None = None,
        on_evict: Callable[[Scene], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not scene_ids:
            raise ValueError("the train pool is empty")
        config.check_memory(len(scene_ids), world.navigation.grid_step)
        self.config = config
        self.world = world
        self.order = pool_order(scene_ids, seed)
        self.sampler = EpisodeSampler([], targets, task, seed=seed, require_tasks=False)
        self.held: deque[Scene] = deque()
        self.skipped: set[tuple[str, int]] = set()  # scenes with no valid episode for the run's targets
        self.loads = 0  # scenes loaded so far (the next one is order[loads % len(order)])
        self.drawn = 0  # episodes drawn so far
        self.due = False  # a load is due (rotate_every episodes passed) but waits for its time share
        self.load_seconds = 0.0  # spent loading scenes since the first episode
        self._clock = clock
        self._since: float | None = None  # when the first episode was drawn
        self._on_load, self._on_evict = on_load, on_evict
        for _ in range(min(config.working_set, len({room for room, _ in scene_ids}))):
            self._load_next()

    @property
    def scene_names(self) -> list[str]:
        return [scene.name for scene in self.held]

    def time_share(self) -> float:
        """The share of the time since the first episode that went to loading scenes."""
        elapsed = self._clock() - self._since if self._since is not None else 0.0
        return self.load_seconds / elapsed if elapsed > 0 else 0.0

    def _load_next(self) -> None:
        """Add the next scene of the pool order that has a valid episode, evicting the oldest if full."""
        for _ in range(len(self.order)):
            room, index = self.order[self.loads % len(self.order)]
            self.loads += 1
            if (room, index) in self.skipped:
                continue
            if any(s.layout.room_type == room and s.layout.index == index for s in self.held):
                return  # the whole pool is held already
            scene = Scene(room, index, self.world)
            scene.ensure_observed(Progress(len(scene.missing_states()), f"rendering {scene.name}", unit="states"))
            if self.sampler.add(scene) == 0:
                log.warning("scene %s has no valid episode for the run's targets: skipped", scene.name)
                self.sampler.remove(scene)
                self.skipped.add((room, index))
                continue
            if len(self.held) >= self.config.working_set:
                self._evict(self.held.popleft())
            self.held.append(scene)
            if self._on_load is not None:
                self._on_load(scene)
            return
        if not self.sampler.tasks:
            raise ValueError(
                "no scene of the train pool has a valid episode; dropped: "
                + "; ".join(f"{s}/{t}: {r}" for s, t, r in self.sampler.dropped)
            )

    def _evict(self, scene: Scene) -> None:
        self.sampler.remove(scene)
        if self._on_evict is not None:
            self._on_evict(scene)

    def sample(self) -> SearchEpisode:
        now = self._clock()
        if self._since is None:
            self._since = now
        self.drawn += 1
        self.due |= self.drawn % self.config.rotate_every == 0
        if self.due and self.load_seconds <= self.config.load_share * (now - self._since):
            self.due = False
            self._load_next()
            self.load_seconds += self._clock() - now
        return self.sampler.sample()
