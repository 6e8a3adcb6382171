"""Object shapes built from PyBullet primitives, and the surfaces they offer to other objects.

Every shape is described in the object's local frame: the footprint is centred on the origin,
x runs along the object's width, y along its depth with y = -depth/2 being the *back* (the side
that goes against a wall), and z runs up from the floor or surface the object stands on. Parts
are axis-aligned in that frame (objects are only ever turned by multiples of 90 degrees), so a
part's axis-aligned box is exact for boxes and a tight bound for upright cylinders and spheres.
That is what the placement code and the overlap tests reason with.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

Size = tuple[float, float, float]
Rgb = tuple[float, float, float]


@dataclass(frozen=True)
class Part:
    """One primitive of an object, in the object's local frame (metres)."""

    kind: str  # "box", "cylinder" (upright) or "sphere"
    center: tuple[float, float, float]
    half: tuple[float, float, float]  # half extents; a cylinder has hx == hy == radius
    rgb: Rgb


@dataclass(frozen=True)
class Surface:
    """A horizontal plane of a shape that carries small objects.

    `z` is the plane's height as a fraction of the object's height; the rectangle is given as
    fractions of the footprint, x0..x1 across the width and y0..y1 from back (0) to front (1);
    `clearance` is the free height above the plane as a fraction of the object's height
    (None: open above).
    """

    z: float
    x0: float = 0.0
    y0: float = 0.0
    x1: float = 1.0
    y1: float = 1.0
    clearance: float | None = None


def _box(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float, rgb: Rgb) -> Part:
    """A box from two corners; convenient for furniture drawn in metres."""
    return Part(
        "box", ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), ((x1 - x0) / 2, (y1 - y0) / 2, (z1 - z0) / 2), rgb
    )


def _cylinder(x: float, y: float, z0: float, z1: float, radius: float, rgb: Rgb) -> Part:
    return Part("cylinder", (x, y, (z0 + z1) / 2), (radius, radius, (z1 - z0) / 2), rgb)


def _shade(rgb: Rgb, factor: float) -> Rgb:
    """A darker (factor < 1) or lighter (factor > 1) variant, for legs, tops and trims."""
    return tuple(min(1.0, max(0.0, c * factor)) for c in rgb)  # type: ignore[return-value]


def _legs(w: float, d: float, leg: float, top: float, rgb: Rgb) -> list[Part]:
    """Four square legs of side `leg`, each centred one side in from a corner of the footprint, floor to `top`."""
    return [
        _box(
            sx * (w / 2 - leg) - leg / 2,
            sy * (d / 2 - leg) - leg / 2,
            0,
            sx * (w / 2 - leg) + leg / 2,
            sy * (d / 2 - leg) + leg / 2,
            top,
            _shade(rgb, 0.7),
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]


def solid_box(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    return [_box(-w / 2, -d / 2, 0, w / 2, d / 2, h, rgb)]


def solid_cylinder(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    return [_cylinder(0, 0, 0, h, min(w, d) / 2, rgb)]


def sphere(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d, h) / 2
    return [Part("sphere", (0, 0, r), (r, r, r), rgb)]


def table(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    top = min(0.05, h * 0.1)
    leg = min(0.06, w * 0.1, d * 0.1)
    return [_box(-w / 2, -d / 2, h - top, w / 2, d / 2, h, rgb), *_legs(w, d, leg, h - top, rgb)]


def counter(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    top = 0.04
    return [
        _box(-w / 2, -d / 2, 0, w / 2, d / 2 - 0.02, h - top, rgb),
        _box(-w / 2, -d / 2, h - top, w / 2, d / 2, h, _shade(rgb, 0.55)),
    ]


SHELF_LEVELS = (0.03, 0.36, 0.68)  # board heights of a shelving unit, fractions of its height


def shelf(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    side = 0.03
    board = 0.025
    parts = [
        _box(-w / 2, -d / 2, 0, -w / 2 + side, d / 2, h, rgb),
        _box(w / 2 - side, -d / 2, 0, w / 2, d / 2, h, rgb),
        _box(-w / 2 + side, -d / 2, 0, w / 2 - side, -d / 2 + 0.015, h, _shade(rgb, 0.8)),
    ]
    for level in (*SHELF_LEVELS, 1.0):
        z1 = level * h
        parts.append(_box(-w / 2 + side, -d / 2 + 0.015, z1 - board, w / 2 - side, d / 2, z1, rgb))
    return parts


def cabinet(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    handle = _shade(rgb, 0.5)
    return [
        _box(-w / 2, -d / 2, 0, w / 2, d / 2 - 0.02, h, rgb),
        _box(-0.02, d / 2 - 0.02, h * 0.45, 0.02, d / 2, h * 0.75, handle),
    ]


def fridge(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    handle = _shade(rgb, 0.4)
    return [
        _box(-w / 2, -d / 2, 0, w / 2, d / 2 - 0.03, h, rgb),
        _box(w / 2 - 0.08, d / 2 - 0.03, h * 0.35, w / 2 - 0.05, d / 2, h * 0.9, handle),
    ]


def chair(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    seat = h * 0.5
    leg = 0.04
    return [
        _box(-w / 2, -d / 2, seat - 0.04, w / 2, d / 2, seat, rgb),
        _box(-w / 2, -d / 2, seat, w / 2, -d / 2 + 0.05, h, rgb),
        *_legs(w, d, leg, seat - 0.04, rgb),
    ]


def stool(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d) / 2
    return [
        _cylinder(0, 0, h - 0.05, h, r, rgb),
        _cylinder(0, 0, 0, h - 0.05, r * 0.15, _shade(rgb, 0.6)),
        _cylinder(0, 0, 0, 0.03, r * 0.8, _shade(rgb, 0.6)),
    ]


def sofa(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    seat = h * 0.5
    arm = min(0.2, w * 0.12)
    back = min(0.25, d * 0.28)
    darker = _shade(rgb, 0.8)
    return [
        _box(-w / 2 + arm, -d / 2 + back, 0, w / 2 - arm, d / 2, seat, rgb),
        _box(-w / 2, -d / 2, 0, w / 2, -d / 2 + back, h, darker),
        _box(-w / 2, -d / 2 + back, 0, -w / 2 + arm, d / 2, h * 0.72, darker),
        _box(w / 2 - arm, -d / 2 + back, 0, w / 2, d / 2, h * 0.72, darker),
    ]


def bed(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    mattress = h * 0.5
    head = min(0.08, d * 0.05)
    frame = _shade(rgb, 0.6)
    return [
        _box(-w / 2, -d / 2 + head, 0, w / 2, d / 2, mattress * 0.55, frame),
        _box(-w / 2, -d / 2 + head, mattress * 0.55, w / 2, d / 2, mattress, rgb),
        _box(-w / 2, -d / 2, 0, w / 2, -d / 2 + head, h, frame),
    ]


def lamp(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d) / 2
    metal = (0.25, 0.25, 0.25)
    return [
        _cylinder(0, 0, 0, 0.03, r * 0.6, metal),
        _cylinder(0, 0, 0.03, h * 0.65, 0.015, metal),
        _cylinder(0, 0, h * 0.65, h, r, rgb),
    ]


def plant(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d) / 2
    pot_h = h * 0.35
    leaf = min(r, (h - pot_h) / 2)
    pot = (0.55, 0.3, 0.18)
    return [_cylinder(0, 0, 0, pot_h, r * 0.7, pot), Part("sphere", (0, 0, h - leaf), (leaf, leaf, leaf), rgb)]


def mug(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w * 0.75, d) / 2
    return [_cylinder(-w / 2 + r, 0, 0, h, r, rgb), _box(-w / 2 + 2 * r, -0.008, h * 0.25, w / 2, 0.008, h * 0.75, rgb)]


def panel(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    """A flat thing hung on a wall (painting, window, mirror, switch), with a frame."""
    frame = _shade(rgb, 0.45)
    border = min(0.05, w * 0.08, h * 0.08)
    return [
        _box(-w / 2, -d / 2, 0, w / 2, d / 2 - 0.005, h, frame),
        _box(-w / 2 + border, d / 2 - 0.005, border, w / 2 - border, d / 2, h - border, rgb),
    ]


def television(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    foot = h * 0.12
    screen = (0.04, 0.04, 0.05)
    return [
        _box(-w * 0.15, -d / 2, 0, w * 0.15, d / 2, 0.02, rgb),
        _box(-0.03, -0.02, 0.02, 0.03, 0.02, foot, rgb),
        _box(-w / 2, -0.03, foot, w / 2, 0.03, h, rgb),
        _box(-w / 2 + 0.02, 0.03, foot + 0.02, w / 2 - 0.02, 0.035, h - 0.02, screen),
    ]


def laptop(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    return [
        _box(-w / 2, -d / 2 + 0.02, 0, w / 2, d / 2, 0.02, rgb),
        _box(-w / 2, -d / 2, 0, w / 2, -d / 2 + 0.02, h, _shade(rgb, 0.6)),
    ]


def toilet(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    tank = min(0.2, d * 0.3)
    return [
        _box(-w / 2, -d / 2, 0, w / 2, -d / 2 + tank, h, rgb),
        _box(-w * 0.3, -d / 2 + tank, 0, w * 0.3, d / 2 - 0.1, h * 0.45, rgb),
        _cylinder(0, d / 2 - min(w, d) * 0.3, h * 0.45 - 0.05, h * 0.55, min(w * 0.45, d * 0.3), _shade(rgb, 0.9)),
    ]


def tub(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    rim = 0.06
    inner = _shade(rgb, 0.85)
    return [
        _box(-w / 2, -d / 2, 0, w / 2, d / 2, h - 0.1, rgb),
        _box(-w / 2, -d / 2, h - 0.1, w / 2, -d / 2 + rim, h, rgb),
        _box(-w / 2, d / 2 - rim, h - 0.1, w / 2, d / 2, h, rgb),
        _box(-w / 2, -d / 2 + rim, h - 0.1, -w / 2 + rim, d / 2 - rim, h, rgb),
        _box(w / 2 - rim, -d / 2 + rim, h - 0.1, w / 2, d / 2 - rim, h, rgb),
        _box(-w / 2 + rim, -d / 2 + rim, h - 0.1, w / 2 - rim, d / 2 - rim, h - 0.09, inner),
    ]


def cooktop(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    burner = (0.08, 0.08, 0.08)
    r = min(w, d) * 0.17
    parts = [_box(-w / 2, -d / 2, 0, w / 2, d / 2, h * 0.6, rgb)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_cylinder(sx * w / 4, sy * d / 4, h * 0.6, h, r, burner))
    return parts


def bowl(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d) / 2
    return [_cylinder(0, 0, 0, h * 0.3, r * 0.55, rgb), _cylinder(0, 0, h * 0.3, h, r, rgb)]


def bottle(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    r = min(w, d) / 2
    return [_cylinder(0, 0, 0, h * 0.7, r, rgb), _cylinder(0, 0, h * 0.7, h, r * 0.4, _shade(rgb, 0.7))]


def faucet(w: float, d: float, h: float, rgb: Rgb) -> list[Part]:
    return [
        _cylinder(0, -d / 2 + w / 2, 0, h, w / 2 * 0.6, rgb),
        _box(-w * 0.2, -d / 2, h * 0.8, w * 0.2, d / 2, h, rgb),
    ]


BuildFn = Callable[[float, float, float, Rgb], list[Part]]

#: shape name -> (part builder, surfaces that carry objects)
SHAPES: dict[str, tuple[BuildFn, tuple[Surface, ...]]] = {
    "box": (solid_box, (Surface(1.0),)),
    "flat": (solid_box, ()),
    "cylinder": (solid_cylinder, ()),
    "sphere": (sphere, ()),
    "table": (table, (Surface(1.0),)),
    "counter": (counter, (Surface(1.0),)),
    "shelf": (
        shelf,
        tuple(
            Surface(z, 0.05, 0.1, 0.95, 1.0, clearance=nxt - z - 0.03)
            for z, nxt in zip(SHELF_LEVELS, (*SHELF_LEVELS[1:], 1.0))
        )
        + (Surface(1.0),),
    ),
    "cabinet": (cabinet, (Surface(1.0),)),
    "fridge": (fridge, ()),
    "chair": (chair, ()),
    "stool": (stool, ()),
    "sofa": (sofa, (Surface(0.5, 0.15, 0.32, 0.85, 0.95),)),
    "bed": (bed, (Surface(0.5, 0.04, 0.1, 0.96, 0.96),)),
    "lamp": (lamp, ()),
    "plant": (plant, ()),
    "mug": (mug, ()),
    "panel": (panel, ()),
    "television": (television, ()),
    "laptop": (laptop, ()),
    "toilet": (toilet, (Surface(1.0, 0.05, 0.0, 0.95, 0.25),)),
    "tub": (tub, ()),
    "cooktop": (cooktop, (Surface(1.0),)),
    "bowl": (bowl, ()),
    "bottle": (bottle, ()),
    "faucet": (faucet, ()),
}


def build_parts(shape: str, size: Size, rgb: Rgb) -> list[Part]:
    """The parts of one instance of `shape` with the given size and main colour."""
    build, _ = SHAPES[shape]
    return build(*size, rgb)


def surfaces(shape: str) -> tuple[Surface, ...]:
    return SHAPES[shape][1]
