"""A scene: its layout, state graph and observations, rendered at most once per state.

Boxes of every state are memoised in memory and can be filled from (and written to) the
on-disk cache; full views (RGB, depth, instance map) are memoised only when asked for, since a
scene's worth of them takes hundreds of megabytes. Boxes come from the render setting's box
pass alone (`RenderConfig.box_pass`), never from whichever RGB view happened to be drawn first,
so a state's boxes are the same whatever was asked of the scene before.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ctxnav.world import cache
from ctxnav.world.boxes import boxes_from_segmentation
from ctxnav.world.geometry import point_rect_distance
from ctxnav.world.layout import GENERATOR_VERSION, SceneLayout, generate_layout
from ctxnav.world.navigation import NavigationConfig, StateGraph
from ctxnav.world.render import RenderConfig, Renderer, View

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldConfig:
    """Everything that decides what a scene's states look like, plus where they are cached."""

    render: RenderConfig = field(default_factory=RenderConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    cache_dir: str | None = None  # None: no disk cache; see `cache.default_cache_dir()`
    cache_rgb: bool = False  # also cache RGB frames (about width*height*3 bytes per state)
    memoise_views: bool = False  # keep full views in memory (needed to serve RGB/depth repeatedly)


_RENDERERS: dict[RenderConfig, Renderer] = {}


def shared_renderer(config: RenderConfig) -> Renderer:
    """This process's renderer for `config` (one PyBullet client per setting, reused by scenes)."""
    if config not in _RENDERERS:
        _RENDERERS[config] = Renderer(config)
    return _RENDERERS[config]


class Scene:
    def __init__(self, room_type: str, index: int, config: WorldConfig = WorldConfig()) -> None:
        self.config = config
        self.layout: SceneLayout = generate_layout(room_type, index)
        self.graph = StateGraph(self.layout, config.navigation)
        self.class_of_instance = np.array([i.class_id for i in self.layout.instances], dtype=np.int32)
        footprints = np.array([i.footprint for i in self.layout.instances]).reshape(-1, 4)
        #: (positions, instances): horizontal distance from the agent to each object's nearest point
        self.distances = point_rect_distance(self.graph.positions, footprints).astype(np.float32)
        self._boxes: list[np.ndarray | None] = [None] * self.graph.num_states
        self._views: dict[int, View] = {}
        self._rgb: np.ndarray | None = None  # (states, H, W, 3) when loaded from an RGB cache
        self.renders = 0  # states whose boxes or view this scene rendered (each at most once per kind)

    @property
    def name(self) -> str:
        return self.layout.name

    @property
    def num_states(self) -> int:
        return self.graph.num_states

    def cache_meta(self) -> dict:
        return {
            "generator": GENERATOR_VERSION,
            "scene": self.name,
            "render": asdict(self.config.render),
            "navigation": asdict(self.config.navigation),
        }

    # -- rendering ---------------------------------------------------------------------------
    def _renderer(self) -> Renderer:
        renderer = shared_renderer(self.config.render)
        if renderer.layout is not self.layout:
            renderer.build(self.layout)
        return renderer

    def _render(self, state: int) -> View:
        view = self._renderer().render(*self.graph.pose(state))
        self.renders += 1
        if self._boxes[state] is None and self.config.render.box_pass == "direct":
            self._boxes[state] = boxes_from_segmentation(view.instance, self.class_of_instance)
        if self.config.memoise_views:
            self._views[state] = view
        return view

    def _observe_position(self, position: int) -> None:
        """Boxes of every heading and pitch at `position`, from one cube pass."""
        x, y = self.graph.positions[position]
        instance = self._renderer().render_position(float(x), float(y), self.graph.yaws, self.graph.config.pitches)
        first = self.graph.state(position, 0, 0)
        for k in range(len(instance)):
            self._boxes[first + k] = boxes_from_segmentation(instance[k], self.class_of_instance)
        self.renders += len(instance)

    def _check(self, state: int) -> None:
        if not 0 <= state < self.graph.num_states:
            raise ValueError(f"state {state} is out of range for {self.name}: allowed 0..{self.graph.num_states - 1}")

    def view(self, state: int) -> View:
        """The full rendered view of `state` (memoised if the config says so)."""
        self._check(state)
        return self._views.get(state) or self._render(state)

    def rgb(self, state: int) -> np.ndarray:
        """The RGB frame of `state`: from the RGB cache when loaded, else rendered."""
        if self._rgb is not None:
            return self._rgb[state]
        return self.view(state).rgb

    def boxes(self, state: int) -> np.ndarray:
        """Ground-truth boxes seen in `state` (see `ctxnav.world.boxes`), memoised."""
        self._check(state)
        b = self._boxes[state]
        if b is None:
            if self.config.render.box_pass == "cube":
                self._observe_position(int(self.graph.decompose(state)[0]))
            else:
                self._render(state)
            b = self._boxes[state]
        return b  # type: ignore[return-value]

    def all_boxes(self) -> tuple[np.ndarray, np.ndarray]:
        """Every state's boxes in one array (rendering any missing) and each row's state: for
        whole-scene work (a target's visibility in every state) without a Python loop per state."""
        per_state = [self.boxes(s) for s in range(self.num_states)]
        return np.concatenate(per_state), np.repeat(np.arange(self.num_states), [len(b) for b in per_state])

    def missing_states(self) -> list[int]:
        return [s for s, b in enumerate(self._boxes) if b is None]

    # -- all states, with the disk cache -----------------------------------------------------
    def cache_file(self) -> Path | None:
        if self.config.cache_dir is None:
            return None
        return cache.cache_path(Path(self.config.cache_dir), self.name, self.cache_meta(), self.config.cache_rgb)

    def load_cache(self) -> bool:
        """Fill the memo from the disk cache; False (and the bad file removed) if unusable."""
        path = self.cache_file()
        if path is None or not path.exists():
            return False
        try:
            boxes, rgb = cache.load(path, self.cache_meta(), self.num_states, self.config.cache_rgb)
        except cache.CacheError as e:
            log.warning("ignoring scene cache: %s; it will be rebuilt", e)
            path.unlink(missing_ok=True)
            return False
        self._boxes = list(boxes)
        self._rgb = rgb
        return True

    def save_cache(self, rgb: np.ndarray | None = None) -> None:
        path = self.cache_file()
        if path is not None:
            cache.save(path, self.cache_meta(), [self.boxes(s) for s in range(self.num_states)], rgb)

    def set_boxes(self, state: int, boxes: np.ndarray) -> None:
        """Record boxes rendered elsewhere (a precompute worker) for `state`."""
        self._boxes[state] = boxes

    def ensure_observed(self, progress=None) -> None:
        """Make every state's boxes available: from the disk cache, else by rendering (then cached)."""
        if not self.missing_states():
            return
        if self.load_cache():
            return
        rgb = (
            np.zeros((self.num_states, self.config.render.height, self.config.render.width, 3), np.uint8)
            if self.config.cache_rgb and self.config.cache_dir
            else None
        )
        for s in range(self.num_states):
            if rgb is not None:
                rgb[s] = self.view(s).rgb
            else:
                self.boxes(s)
            if progress is not None:
                progress.update(1)
        self.save_cache(rgb)
        self._rgb = rgb
