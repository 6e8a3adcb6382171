"""Pictures of a scene: a labelled top-down map beside first-person views with their boxes."""

from __future__ import annotations

import cv2
import numpy as np

from ctxnav.world.boxes import CLASS_ID, X1, X2, Y1, Y2
from ctxnav.world.classes import CLASS_NAMES, get_class
from ctxnav.world.navigation import HEADINGS
from ctxnav.world.rooms import get_room
from ctxnav.world.scene import Scene

MAP_PIXELS_PER_METRE = 90
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _bgr(rgb) -> tuple[int, int, int]:
    return int(rgb[2] * 255), int(rgb[1] * 255), int(rgb[0] * 255)


def top_down_map(
    scene: Scene,
    visits: dict[int, int] | None = None,
    marks: dict[str, tuple[float, float]] | None = None,
    labels: bool = True,
    pixels_per_metre: float = MAP_PIXELS_PER_METRE,
) -> np.ndarray:
    """The room from above: walls, furniture and objects (drawn low to high, labelled), and the
    reachable positions as dots. `visits` (position -> count) shades cells by visit count and
    `marks` (name -> (x, y)) adds named points such as start and goal."""
    lay = scene.layout
    s = pixels_per_metre
    pad = 20
    w, h = int(lay.width * s) + 2 * pad, int(lay.depth * s) + 2 * pad

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round(pad + x * s)), int(round(h - pad - y * s))  # y up in the picture

    img = np.full((h, w, 3), 255, np.uint8)
    cv2.rectangle(img, px(0, 0), px(lay.width, lay.depth), _bgr(lay.floor_rgb), -1)
    cv2.rectangle(img, px(0, 0), px(lay.width, lay.depth), (40, 40, 40), 4)
    step = scene.graph.config.grid_step
    if visits:
        top = max(visits.values())
        for pos, n in visits.items():
            x, y = scene.graph.positions[pos]
            shade = int(220 - 180 * n / top)
            cv2.rectangle(img, px(x - step / 2, y - step / 2), px(x + step / 2, y + step / 2), (shade, shade, 255), -1)
    for inst in sorted(lay.instances, key=lambda i: i.aabb[5]):
        for part in inst.parts:
            x0, y0 = part.center[0] - part.half[0], part.center[1] - part.half[1]
            x1, y1 = part.center[0] + part.half[0], part.center[1] + part.half[1]
            cv2.rectangle(img, px(x0, y0), px(x1, y1), _bgr(part.rgb), -1)
        fx0, fy0, fx1, fy1 = inst.footprint
        cv2.rectangle(img, px(fx0, fy0), px(fx1, fy1), (60, 60, 60), 1)
    for x, y in scene.graph.positions:
        cv2.circle(img, px(x, y), 3, (40, 160, 40), -1)
    if labels:
        for inst in lay.instances:
            if get_class(inst.cls).structural and inst.cls != "Door":
                continue
            cx, cy = px(inst.x, inst.y)
            cv2.putText(img, inst.cls, (cx - 4 * len(inst.cls) // 2, cy), _FONT, 0.32, (0, 0, 0), 1, cv2.LINE_AA)
    for name, (x, y) in (marks or {}).items():
        colour = (60, 200, 60) if name == "start" else (200, 60, 160)
        cv2.circle(img, px(x, y), 7, colour, -1)
        cv2.putText(img, name, (px(x, y)[0] + 8, px(x, y)[1]), _FONT, 0.45, colour, 1, cv2.LINE_AA)
    return img


def draw_boxes(rgb: np.ndarray, boxes: np.ndarray, highlight: set[int] = frozenset()) -> np.ndarray:
    """A BGR copy of a view with each box outlined and named; `highlight` class ids in thick red."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    for b in boxes:
        hot = int(b[CLASS_ID]) in highlight
        colour = (0, 0, 255) if hot else (255, 200, 0)
        cv2.rectangle(img, (int(b[X1]), int(b[Y1])), (int(b[X2]) - 1, int(b[Y2]) - 1), colour, 3 if hot else 1)
        cv2.putText(
            img, CLASS_NAMES[b[CLASS_ID]], (int(b[X1]) + 2, int(b[Y1]) + 11), _FONT, 0.35, colour, 1, cv2.LINE_AA
        )
    return img


def preview_states(scene: Scene, count: int = 4) -> list[int]:
    """Level-camera states at the reachable position nearest the room's centre, looking around."""
    centre = np.array([scene.layout.width / 2, scene.layout.depth / 2])
    pos = int(np.argmin(np.linalg.norm(scene.graph.positions - centre, axis=1)))
    headings = [round(i * HEADINGS / count) % HEADINGS for i in range(count)]
    return [scene.graph.state(pos, h, scene.graph.level_pitch) for h in headings]


def scene_preview(scene: Scene, views: int = 4) -> np.ndarray:
    """The preview image (BGR): map on the left, a 2-column grid of views with boxes on the right."""
    room = get_room(scene.layout.room_type)
    targets = {CLASS_NAMES.index(t) for t in (*room.known_targets, *room.unseen_targets)}
    tiles = [draw_boxes(scene.rgb(s), scene.boxes(s), targets) for s in preview_states(scene, views)]
    rows = [
        np.hstack(tiles[i : i + 2] + [np.full_like(tiles[0], 255)] * (2 - len(tiles[i : i + 2])))
        for i in range(0, len(tiles), 2)
    ]
    grid = np.vstack(rows)
    top = top_down_map(scene, pixels_per_metre=(grid.shape[0] - 40) / scene.layout.depth)
    top = top[: grid.shape[0]]
    if top.shape[0] < grid.shape[0]:
        top = np.vstack([top, np.full((grid.shape[0] - top.shape[0], top.shape[1], 3), 255, np.uint8)])
    out = np.hstack([top, np.full((grid.shape[0], 10, 3), 255, np.uint8), grid])
    cv2.putText(
        out,
        f"{scene.name}  {scene.layout.width:.1f} x {scene.layout.depth:.1f} m",
        (10, 18),
        _FONT,
        0.55,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    return out
