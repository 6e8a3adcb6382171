"""Builds a layout in PyBullet and renders first-person views with TinyRenderer.

One PyBullet client per process (`p.DIRECT`): the GIL is held while rendering, so threads do
not scale, processes do. A renderer rebuilds its client with resetSimulation when it switches
scenes, because removing bodies does not free the visual shapes they were made from.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass

import numpy as np
import pybullet as p

from ctxnav.world.layout import SceneLayout

WALL_THICKNESS = 0.05  # metres, outside the room's interior


@dataclass(frozen=True)
class RenderConfig:
    """Camera and image settings. Defaults follow the paper (400x300 frames) and AI2-THOR's agent."""

    width: int = 400  # render width in pixels
    height: int = 300  # render height in pixels
    vertical_fov: float = 90.0  # degrees; AI2-THOR's default field of view (vertical, as Unity measures it)
    camera_height: float = 1.5  # metres above the floor
    near: float = 0.05  # metres, clipping plane
    far: float = 20.0  # metres, clipping plane
    light_direction: tuple[float, float, float] = (0.4, 0.3, 1.0)
    ambient: float = 0.6  # TinyRenderer's ambient coefficient: rooms are evenly lit indoors
    diffuse: float = 0.45
    specular: float = 0.05

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ValueError(f"render.width/height must be in 16..4096 pixels, got {self.width}x{self.height}")
        if not 10.0 <= self.vertical_fov <= 150.0:
            raise ValueError(f"render.vertical_fov must be in [10, 150] degrees, got {self.vertical_fov}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"render.near must be in (0, render.far), got {self.near} / {self.far}")

    def key(self) -> dict:
        return asdict(self)


@dataclass
class View:
    """One rendered state: RGB (H, W, 3) uint8, depth in metres (H, W) float32 and the
    per-pixel instance index (H, W) int32, -1 where no object (walls, floor, ceiling) shows."""

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


class Renderer:
    """Owns one PyBullet client and renders views of the scene currently built in it."""

    def __init__(self, config: RenderConfig = RenderConfig()) -> None:
        self.config = config
        self.client = p.connect(p.DIRECT)
        self._uid_to_instance = np.zeros(1, dtype=np.int32)
        self._projection = p.computeProjectionMatrixFOV(
            config.vertical_fov, config.width / config.height, config.near, config.far, physicsClientId=self.client
        )
        self.layout: SceneLayout | None = None

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __del__(self) -> None:  # interpreter shutdown may have torn pybullet down already
        with contextlib.suppress(Exception):
            self.close()

    def _body(self, kind: str, center, half, rgb) -> int:
        c = self.client
        rgba = [*rgb, 1.0]
        if kind == "box":
            shape = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=rgba, physicsClientId=c)
        elif kind == "cylinder":
            shape = p.createVisualShape(
                p.GEOM_CYLINDER, radius=half[0], length=2 * half[2], rgbaColor=rgba, physicsClientId=c
            )
        else:
            shape = p.createVisualShape(p.GEOM_SPHERE, radius=half[0], rgbaColor=rgba, physicsClientId=c)
        return p.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, basePosition=list(center), physicsClientId=c)

    def build(self, layout: SceneLayout) -> None:
        """Replace whatever the client holds with `layout`'s room and objects."""
        p.resetSimulation(physicsClientId=self.client)
        w, d, h, t = layout.width, layout.depth, layout.height, WALL_THICKNESS
        self._body("box", (w / 2, d / 2, -t / 2), (w / 2 + t, d / 2 + t, t / 2), layout.floor_rgb)
        self._body("box", (w / 2, d / 2, h + t / 2), (w / 2 + t, d / 2 + t, t / 2), (0.95, 0.95, 0.95))
        for center, half in (
            ((w / 2, -t / 2, h / 2), (w / 2 + t, t / 2, h / 2)),
            ((w / 2, d + t / 2, h / 2), (w / 2 + t, t / 2, h / 2)),
            ((-t / 2, d / 2, h / 2), (t / 2, d / 2, h / 2)),
            ((w + t / 2, d / 2, h / 2), (t / 2, d / 2, h / 2)),
        ):
            self._body("box", center, half, layout.wall_rgb)
        owners = [-1] * 6
        for inst in layout.instances:
            for part in inst.parts:
                uid = self._body(part.kind, part.center, part.half, part.rgb)
                owners.extend([-1] * (uid + 1 - len(owners)))
                owners[uid] = inst.index
        # Index 0 of the lookup is background (-1 in PyBullet's mask), body uid u sits at u + 1.
        self._uid_to_instance = np.array([-1, *owners], dtype=np.int32)
        self.layout = layout

    def render(self, x: float, y: float, yaw_deg: float, pitch_deg: float) -> View:
        """The view from (x, y) at camera height, looking along yaw (from +x, counter-clockwise)
        tilted by pitch (positive up)."""
        cfg = self.config
        yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
        eye = [x, y, cfg.camera_height]
        target = [
            x + math.cos(pitch) * math.cos(yaw),
            y + math.cos(pitch) * math.sin(yaw),
            cfg.camera_height + math.sin(pitch),
        ]
        view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=self.client)
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            cfg.width,
            cfg.height,
            view,
            self._projection,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=list(cfg.light_direction),
            lightAmbientCoeff=cfg.ambient,
            lightDiffuseCoeff=cfg.diffuse,
            lightSpecularCoeff=cfg.specular,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cfg.height, cfg.width, 4)[:, :, :3].copy()
        zbuf = np.asarray(depth_buffer, dtype=np.float32).reshape(cfg.height, cfg.width)
        depth = (cfg.far * cfg.near / (cfg.far - (cfg.far - cfg.near) * zbuf)).astype(np.float32)
        uid = np.asarray(seg, dtype=np.int64).reshape(cfg.height, cfg.width)
        instance = self._uid_to_instance[np.clip(uid + 1, 0, len(self._uid_to_instance) - 1)]
        return View(rgb, depth, instance)
