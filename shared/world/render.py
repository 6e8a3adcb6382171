"""Builds a layout in PyBullet and renders first-person views with TinyRenderer.

Two ways to see a state. `Renderer.render` draws one view (RGB, depth, instance map) at the
frame size: the paper's 400x300 reference. `Renderer.render_position` makes the instance maps
(hence the boxes) of every heading and pitch at one position from a *cube pass*: all of a position's
views share one eye point and differ only by a rotation, so six square faces rendered once (at
`box_resolution` of the frame's angular resolution) are resampled into each view through a fixed
look-up table. That is exact up to the sampling at object edges and about ten times cheaper a
state than rendering each view; docs/benchmarks.md measures how well its boxes agree.

One PyBullet client per process (`p.DIRECT`): the GIL is held while rendering, so threads do
not scale, processes do. A renderer rebuilds its client with resetSimulation when it switches
scenes, because removing bodies does not free the visual shapes they were made from.
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import asdict, dataclass

import numpy as np
import pybullet as p

from ctxnav.world.layout import SceneLayout

WALL_THICKNESS = 0.05  # metres, outside the room's interior
BOX_PASSES = ("cube", "direct")
# The six cube faces as (viewing axis, up): four around the horizon, then up and down.
CUBE_FACES = (
    ((1, 0, 0), (0, 0, 1)),
    ((0, 1, 0), (0, 0, 1)),
    ((-1, 0, 0), (0, 0, 1)),
    ((0, -1, 0), (0, 0, 1)),
    ((0, 0, 1), (-1, 0, 0)),
    ((0, 0, -1), (1, 0, 0)),
)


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
    box_pass: str = "cube"  # how the boxes (their instance maps) are made: "cube" (six faces a position,
    # resampled into each view, about 10x cheaper) or "direct" (each view rendered: the reference);
    # RGB frames are always rendered directly
    box_resolution: float = 0.5  # the cube pass's angular resolution relative to the frame's: 0.5 samples
    # like a 200x150 view at 400x300 (faces of 150 pixels), 1.0 like the frame itself

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ValueError(f"render.width/height must be in 16..4096 pixels, got {self.width}x{self.height}")
        if not 10.0 <= self.vertical_fov <= 150.0:
            raise ValueError(f"render.vertical_fov must be in [10, 150] degrees, got {self.vertical_fov}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"render.near must be in (0, render.far), got {self.near} / {self.far}")
        if self.box_pass not in BOX_PASSES:
            raise ValueError(f"render.box_pass must be one of {', '.join(BOX_PASSES)}, got {self.box_pass!r}")
        if not 0.1 <= self.box_resolution <= 2.0:
            raise ValueError(f"render.box_resolution must be in [0.1, 2.0], got {self.box_resolution}")

    @property
    def cube_face(self) -> int:
        """Pixels a side of a cube face: a 90-degree face sampled at `box_resolution` of the frame's
        vertical focal length (height / 2 / tan(fov / 2) pixels per unit of image plane)."""
        focal = self.height / 2 / math.tan(math.radians(self.vertical_fov) / 2)
        return max(8, round(2 * focal * self.box_resolution))

    def key(self) -> dict:
        return asdict(self)


@dataclass
class View:
    """One rendered state: RGB (H, W, 3) uint8, depth in metres (H, W) float32 and the
    per-pixel instance index (H, W) int32, -1 where no object (walls, floor, ceiling) shows."""

    rgb: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


class Reprojection:
    """For every (yaw, pitch) view at a position: which cube-face pixel each frame pixel sees."""

    def __init__(self, config: RenderConfig, yaws: tuple[float, ...], pitches: tuple[float, ...]) -> None:
        w, h, face = config.width, config.height, config.cube_face
        t = math.tan(math.radians(config.vertical_fov) / 2)
        # Pixel centres on the image plane at unit distance, as OpenGL's projection places them.
        u = (2 * (np.arange(w) + 0.5) / w - 1) * t * w / h
        v = (1 - 2 * (np.arange(h) + 0.5) / h) * t
        uu, vv = np.meshgrid(u, v)
        axes = np.array([a for a, _ in CUBE_FACES], dtype=np.float64)
        ups = np.array([up for _, up in CUBE_FACES], dtype=np.float64)
        rights = np.cross(axes, ups)
        axis_dims, axis_signs = np.argmax(np.abs(axes), axis=1), axes.sum(axis=1)
        views = [(y, p) for y in yaws for p in pitches]
        self.index = np.zeros((len(views), h * w), dtype=np.int32)
        for k, (yaw, pitch) in enumerate(views):
            forward, right, up = _camera_basis(yaw, pitch)
            rays = (forward + uu[..., None] * right + vv[..., None] * up).reshape(-1, 3)
            # (pixels, 6): the ray's component on each face axis. Axes are unit vectors along x, y or z,
            # so this is exact (no BLAS, whose kernels differ by CPU): the same table on every host.
            along = rays[:, axis_dims] * axis_signs
            f = np.argmax(along, axis=1)
            a = along[np.arange(len(rays)), f]  # > 0: the face the ray leaves the cube through
            col = np.clip(((np.einsum("ij,ij->i", rays, rights[f]) / a + 1) / 2 * face).astype(np.int64), 0, face - 1)
            row = np.clip(((1 - np.einsum("ij,ij->i", rays, ups[f]) / a) / 2 * face).astype(np.int64), 0, face - 1)
            self.index[k] = (f * face + row) * face + col

    def views(self, faces: np.ndarray) -> np.ndarray:
        """(views, H*W) maps resampled from the faces' (6, F, F) maps."""
        return faces.ravel()[self.index]


@functools.lru_cache(maxsize=8)
def reprojection(config: RenderConfig, yaws: tuple[float, ...], pitches: tuple[float, ...]) -> Reprojection:
    """One table per setting and process (about 0.5 s to build; 0.5 MB a view at 400x300)."""
    return Reprojection(config, yaws, pitches)


def _camera_basis(yaw_deg: float, pitch_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors of a camera looking along yaw (from +x, counter-clockwise)
    tilted by pitch (positive up), with the world's z up."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    forward = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    return forward, right, np.cross(right, forward)


class Renderer:
    """Owns one PyBullet client and renders views of the scene currently built in it."""

    def __init__(self, config: RenderConfig = RenderConfig()) -> None:
        self.config = config
        self.client = p.connect(p.DIRECT)
        self._uid_to_instance = np.zeros(1, dtype=np.int32)
        self._projection = p.computeProjectionMatrixFOV(
            config.vertical_fov, config.width / config.height, config.near, config.far, physicsClientId=self.client
        )
        self._cube_projection = p.computeProjectionMatrixFOV(
            90.0, 1.0, config.near, config.far, physicsClientId=self.client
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
        forward = _camera_basis(yaw_deg, pitch_deg)[0]
        return self._camera((x, y, cfg.camera_height), forward, (0, 0, 1), cfg.width, cfg.height, self._projection)

    def render_position(self, x: float, y: float, yaws: tuple[float, ...], pitches: tuple[float, ...]) -> np.ndarray:
        """Instance maps (len(yaws) * len(pitches), H, W), pitch varying fastest, of every view at
        (x, y), from one cube pass. (Depth and RGB come from `render`: nothing here needs them.)"""
        cfg, face = self.config, self.config.cube_face
        eye = (x, y, cfg.camera_height)
        faces = np.stack(
            [
                self._camera(eye, np.array(axis, float), up, face, face, self._cube_projection).instance
                for axis, up in CUBE_FACES
            ]
        )
        views = reprojection(cfg, tuple(yaws), tuple(pitches)).views(faces)
        return views.reshape(len(yaws) * len(pitches), cfg.height, cfg.width)

    def _camera(self, eye, forward: np.ndarray, up, width: int, height: int, projection) -> View:
        cfg = self.config
        view = p.computeViewMatrix(list(eye), list(np.add(eye, forward)), list(up), physicsClientId=self.client)
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            width,
            height,
            view,
            projection,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=list(cfg.light_direction),
            lightAmbientCoeff=cfg.ambient,
            lightDiffuseCoeff=cfg.diffuse,
            lightSpecularCoeff=cfg.specular,
            physicsClientId=self.client,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()
        zbuf = np.asarray(depth_buffer, dtype=np.float32).reshape(height, width)
        depth = (cfg.far * cfg.near / (cfg.far - (cfg.far - cfg.near) * zbuf)).astype(np.float32)
        uid = np.asarray(seg, dtype=np.int64).reshape(height, width)
        instance = self._uid_to_instance[np.clip(uid + 1, 0, len(self._uid_to_instance) - 1)]
        return View(rgb, depth, instance)
