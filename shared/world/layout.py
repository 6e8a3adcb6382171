"""Procedural room layouts: which objects a scene holds, where, how big and in what colour.

A layout is a pure function of (room type, index): one numpy generator seeded from that pair
drives every draw, so the same pair gives the same layout on any machine. Generation follows
the class table in two phases. First the door and the room type's fixtures (`RoomType.fixtures`:
what makes a kitchen a kitchen), each retried with fresh draws and the whole phase drawn afresh
if one still finds no spot, so every scene has them. Then everything else: furniture (against
walls or free-standing), what hangs on the walls, then small objects on the surfaces of the
classes that carry them, each preferring a spot close to the classes it is usually near. Floor
furniture is only accepted if the free floor stays connected, so the agent can walk everywhere
that is left.
"""

from __future__ import annotations

import copy
import functools
import logging
from dataclasses import dataclass, field

import numpy as np

from ctxnav.world.classes import CLASS_INDEX, ObjectClass, Occurrence, classes_in, get_class, placement_level
from ctxnav.world.geometry import OVERLAP_TOLERANCE, point_rect_distance
from ctxnav.world.rooms import get_room
from ctxnav.world.shapes import Part, Rgb, build_parts

log = logging.getLogger(__name__)

#: Bumped whenever a change alters what any (room type, index) pair generates; part of the RNG seed
#: and of cache keys. 2: fixtures first and always, the seating group, vectorised candidate checks.
GENERATOR_VERSION = 2

AGENT_RADIUS = 0.2  # metres; the agent never stands closer than this to furniture or walls
AGENT_HEIGHT = 1.6  # metres; things mounted entirely above this do not block the agent
FLOOR_CLUTTER = 0.05  # metres; flat things lower than this (rugs, mats) do not block the agent
OPEN_FURNITURE_AISLE = 0.55  # metres kept free around free-standing furniture, except to its anchor
NEAR_PROBABILITY = 0.85  # chance that an instance honours its `near` preference (else: anywhere valid)
CANDIDATES = 40  # positions tried per instance
CONNECTED_TRIES = 6  # best valid positions checked for floor connectivity before an instance is skipped
PLACE_TRIES = 3  # placements of an instance (each with a fresh size and candidates) before it is skipped
FIXTURE_ATTEMPTS = 8  # fresh draws of room, door and fixtures before a fixture is reported missing
COLOUR_JITTER = 0.08  # relative jitter of each colour channel, so instances of one class differ
# metres; floor connectivity is checked on the state graph's default lattice (NavigationConfig's
# grid_step, centred the same way), so the default graph keeps the walkable floor generation kept
CONNECTIVITY_STEP = 0.5
CONNECTED_FRACTION = 0.95  # share of the free lattice that must stay in one walkable region
EPS = 1e-6  # metres; slack for floating-point contact (walls, floor, aisles)

_ROOM_SEED = {"kitchen": 11, "living_room": 23, "bedroom": 37, "bathroom": 41}


@dataclass(frozen=True)
class Instance:
    """One placed object. Position is the footprint centre on the floor or carrying surface."""

    index: int
    cls: str
    size: tuple[float, float, float]
    x: float
    y: float
    z: float
    quarter_turns: int  # 0: front faces +y, 1: -x, 2: -y, 3: +x
    rgb: Rgb
    carrier: int | None  # index of the instance it stands on or hangs from
    parts: tuple[Part, ...]  # in world coordinates

    @property
    def class_id(self) -> int:
        return CLASS_INDEX[self.cls]

    @property
    def aabb(self) -> np.ndarray:
        return _union_aabb(self.parts)

    @property
    def footprint(self) -> np.ndarray:
        box = self.aabb
        return np.array([box[0], box[1], box[3], box[4]])


@dataclass
class SceneLayout:
    room_type: str
    index: int
    width: float
    depth: float
    height: float
    floor_rgb: Rgb
    wall_rgb: Rgb
    instances: list[Instance] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # instances drawn but with no valid spot
    missing_fixtures: list[str] = field(default_factory=list)  # fixtures with no spot in any attempt

    @property
    def name(self) -> str:
        return f"{self.room_type}_{self.index:03d}"

    def classes_present(self) -> list[str]:
        return sorted({i.cls for i in self.instances})

    def obstacles(self) -> np.ndarray:
        """Footprints (N, 4) of everything the agent cannot walk through."""
        rects = [i.footprint for i in self.instances if i.aabb[2] < AGENT_HEIGHT and i.aabb[5] > FLOOR_CLUTTER]
        return np.array(rects, dtype=np.float64).reshape(-1, 4)


def hex_rgb(colour: str) -> Rgb:
    return tuple(int(colour[i : i + 2], 16) / 255.0 for i in (1, 3, 5))  # type: ignore[return-value]


def _union_aabb(parts: tuple[Part, ...] | list[Part]) -> np.ndarray:
    c = np.array([p.center for p in parts])
    h = np.array([p.half for p in parts])
    return np.concatenate([(c - h).min(axis=0), (c + h).max(axis=0)])


def _rotate(x: float, y: float, q: int) -> tuple[float, float]:
    """Rotate a local offset by q quarter turns counter-clockwise."""
    for _ in range(q % 4):
        x, y = -y, x
    return x, y


def _to_world(parts: list[Part], x: float, y: float, z: float, q: int) -> tuple[Part, ...]:
    out = []
    for p in parts:
        cx, cy = _rotate(p.center[0], p.center[1], q)
        hx, hy = (p.half[0], p.half[1]) if q % 2 == 0 else (p.half[1], p.half[0])
        out.append(Part(p.kind, (x + cx, y + cy, z + p.center[2]), (hx, hy, p.half[2]), p.rgb))
    return tuple(out)


def _turned_boxes(parts: list[Part]) -> np.ndarray:
    """(4, parts, 6) boxes of a shape's parts about its local origin, turned by 0..3 quarter turns:
    a candidate's boxes are then one addition, with no Part objects built until one is accepted."""
    centre = np.array([p.center for p in parts])
    half = np.array([p.half for p in parts])
    turns = []
    for q in range(4):
        cx, cy = centre[:, 0], centre[:, 1]
        for _ in range(q):
            cx, cy = -cy, cx
        hx, hy = (half[:, 0], half[:, 1]) if q % 2 == 0 else (half[:, 1], half[:, 0])
        c, h = np.stack([cx, cy, centre[:, 2]], axis=1), np.stack([hx, hy, half[:, 2]], axis=1)
        turns.append(np.concatenate([c - h, c + h], axis=1))
    return np.stack(turns)


def _overlap_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether each box of `a` (A, 6) interpenetrates each of `b` (B, 6) -> (A, B)."""
    lo = np.maximum(a[:, None, :3], b[None, :, :3])
    hi = np.minimum(a[:, None, 3:], b[None, :, 3:])
    return np.all(hi - lo > OVERLAP_TOLERANCE, axis=2)


def _colliding(candidates: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Which candidates (C, parts, 6) have a part inside any of `boxes` (N, 6). Their union boxes
    are tested first, so parts are compared only where something is close."""
    hit = np.zeros(len(candidates), dtype=bool)
    if not len(candidates) or not len(boxes):
        return hit
    c, n = np.nonzero(_overlap_matrix(_union_boxes(candidates), boxes))
    parts, other = candidates[c], boxes[n][:, None, :]
    lo = np.maximum(parts[..., :3], other[..., :3])
    hi = np.minimum(parts[..., 3:], other[..., 3:])
    hit[c[np.all(hi - lo > OVERLAP_TOLERANCE, axis=2).any(axis=1)]] = True
    return hit


def _union_boxes(candidates: np.ndarray) -> np.ndarray:
    """Each candidate's (C, parts, 6) bounding box -> (C, 6)."""
    return np.concatenate([candidates[:, :, :3].min(axis=1), candidates[:, :, 3:].max(axis=1)], axis=1)


def _gaps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Gap between each rectangle of `a` (A, 4) and each of `b` (B, 4) -> (A, B); 0 where they touch."""
    dx = np.maximum(np.maximum(b[None, :, 0] - a[:, None, 2], a[:, None, 0] - b[None, :, 2]), 0.0)
    dy = np.maximum(np.maximum(b[None, :, 1] - a[:, None, 3], a[:, None, 1] - b[None, :, 3]), 0.0)
    return np.hypot(dx, dy)


def _largest_region(free: np.ndarray) -> int:
    """Size of the largest 4-connected region of a boolean lattice: every free cell starts with its
    own label and takes its smallest neighbour's until nothing changes (a few dozen numpy passes
    where a Python flood fill visits every cell), with label jumping to shorten the chains."""
    labels = np.where(free, np.arange(free.size).reshape(free.shape), free.size)
    while True:
        low = labels.copy()
        np.minimum(low[1:], labels[:-1], out=low[1:])
        np.minimum(low[:-1], labels[1:], out=low[:-1])
        np.minimum(low[:, 1:], labels[:, :-1], out=low[:, 1:])
        np.minimum(low[:, :-1], labels[:, 1:], out=low[:, :-1])
        low = np.where(free, low, free.size)
        flat = np.append(low.ravel(), free.size)
        low = np.where(free, flat[low], free.size)  # jump: take one's label's own label
        if np.array_equal(low, labels):
            break
        labels = low
    counts = np.bincount(labels[free])
    return int(counts.max()) if len(counts) else 0


def _order(classes: list[ObjectClass]) -> list[ObjectClass]:
    """Placement order: a class after everything it stands on or is near; the door, then large first."""
    return sorted(classes, key=lambda c: (placement_level(c), not c.structural, -np.prod(c.size_max)))


def _centred_lattice(length: float) -> np.ndarray:
    """Lattice coordinates along one wall, CONNECTIVITY_STEP apart and centred (as StateGraph's)."""
    n = int(np.floor(length / CONNECTIVITY_STEP + 1e-9))
    return (length - (n - 1) * CONNECTIVITY_STEP) / 2 + CONNECTIVITY_STEP * np.arange(n)


@functools.cache
def _always_hanging(room_type: str) -> dict[str, list[ObjectClass]]:
    """Holder class -> the classes that always hang from it in this room type (towel on its rail)."""
    hanging: dict[str, list[ObjectClass]] = {}
    for c in classes_in(room_type):
        if c.on == "hang" and c.rooms[room_type].probability == 1:
            for holder in c.carriers:
                hanging.setdefault(holder, []).append(c)
    return hanging


Spot = tuple[float, float, float, int, int | None]  # x, y, z, quarter turns, carrier instance


class _Generator:
    """Places the instances of one scene; holds the scene-so-far and the random generator."""

    def __init__(self, room_type: str, index: int, attempt: int = 0) -> None:
        if index < 0:
            raise ValueError(f"scene index must be >= 0, got {index}")
        room = get_room(room_type)
        self.fixtures = room.fixtures
        self.hanging = _always_hanging(room_type)
        seed = np.random.SeedSequence([_ROOM_SEED[room_type], index, GENERATOR_VERSION, attempt])
        self.rng = np.random.default_rng(seed)
        u = self.rng.uniform
        self.layout = SceneLayout(
            room_type,
            index,
            round(u(*room.width), 2),
            round(u(*room.depth), 2),
            round(u(*room.height), 2),
            self._colour(room.floor_palette),
            self._colour(room.wall_palette),
        )
        lw, ld = self.layout.width, self.layout.depth
        walls = np.array([lw, ld, lw, ld])
        self.wall_cdf = np.cumsum(walls) / walls.sum()  # a wall is drawn with probability by length
        self.part_boxes = np.zeros((0, 6))
        self.floor_rects = np.zeros((0, 4))  # footprints of floor furniture that blocks the agent
        self.floor_ids = np.zeros(0, dtype=int)  # and their instance indices
        self.keep_clear = np.zeros((0, 4))
        gx, gy = _centred_lattice(lw), _centred_lattice(ld)
        self.lattice_shape = (len(gx), len(gy))
        xs, ys = np.meshgrid(gx, gy, indexing="ij")
        self.lattice = np.stack([xs.ravel(), ys.ravel()], axis=1)
        inside = (
            (self.lattice[:, 0] >= AGENT_RADIUS)
            & (self.lattice[:, 0] <= lw - AGENT_RADIUS)
            & (self.lattice[:, 1] >= AGENT_RADIUS)
            & (self.lattice[:, 1] <= ld - AGENT_RADIUS)
        )
        self.lattice_free = inside

    # -- drawing -----------------------------------------------------------------------------
    def _colour(self, palette: tuple[str, ...]) -> Rgb:
        base = np.array(hex_rgb(palette[int(self.rng.integers(len(palette)))]))
        jitter = 1.0 + self.rng.uniform(-COLOUR_JITTER, COLOUR_JITTER, 3)
        return tuple(float(v) for v in np.clip(base * jitter, 0.0, 1.0))  # type: ignore[return-value]

    def _size(self, cls: ObjectClass) -> tuple[float, float, float]:
        lo, hi = np.array(cls.size_min), np.array(cls.size_max)
        return tuple(float(round(v, 3)) for v in lo + (hi - lo) * self.rng.random(3))  # type: ignore[return-value]

    def _count(self, occ: Occurrence) -> int:
        if self.rng.random() >= occ.probability:
            return 0
        return int(self.rng.integers(occ.low, occ.high + 1))

    # -- candidates --------------------------------------------------------------------------
    def _wall_candidate(self, size: tuple[float, float, float]) -> tuple[float, float, int] | None:
        """A random spot with the object's back against a wall: (x, y, quarter turns)."""
        w, d, _ = size
        lw, ld = self.layout.width, self.layout.depth
        wall = min(int(np.searchsorted(self.wall_cdf, self.rng.random(), side="right")), 3)
        length = lw if wall % 2 == 0 else ld
        if w > length:
            return None
        t = float(self.rng.uniform(w / 2, length - w / 2))
        # south (front +y), east (front -x), north (front -y), west (front +x)
        return [(t, d / 2, 0), (lw - d / 2, t, 1), (lw - t, ld - d / 2, 2), (d / 2, ld - t, 3)][wall]

    def _along(self, a0: float, a1: float, w: float) -> float:
        """A centre for something `w` wide beside the span a0..a1: it covers the span or lies
        within it, whichever is wider, so a sofa stays centred on the TV it faces."""
        slack = abs(a1 - a0 - w) / 2
        return float(self.rng.uniform((a0 + a1) / 2 - slack, (a0 + a1) / 2 + slack))

    def _open_candidate(
        self, cls: ObjectClass, size: tuple[float, float, float], anchor: Instance | None
    ) -> tuple[float, float, int] | None:
        """A free-standing spot: anywhere in the room, or `near_distance` off a side of `anchor`
        (its front for `in_front` classes), turned to face it (chairs at a table, a sofa before
        the TV, a coffee table before the sofa)."""
        w, d, _ = size
        lw, ld = self.layout.width, self.layout.depth
        if anchor is None:
            margin = max(w, d) / 2 + OPEN_FURNITURE_AISLE
            if 2 * margin >= min(lw, ld):
                return None
            return (
                float(self.rng.uniform(margin, lw - margin)),
                float(self.rng.uniform(margin, ld - margin)),
                int(self.rng.integers(4)),
            )
        fx0, fy0, fx1, fy1 = anchor.footprint
        # the anchor's south, east, north, west side; its front is the side it faces
        side = (anchor.quarter_turns + 2) % 4 if cls.in_front else int(self.rng.integers(4))
        off = cls.near_distance + d / 2 + 0.02
        if side in (0, 2):
            x = self._along(fx0, fx1, w)
            y = fy0 - off if side == 0 else fy1 + off
        else:
            y = self._along(fy0, fy1, w)
            x = fx1 + off if side == 1 else fx0 - off
        return x, y, side

    def _surface_candidate(
        self, cls: ObjectClass, size: tuple[float, float, float], carrier: Instance
    ) -> tuple[float, float, float, int] | None:
        """A spot on (or hanging in front of) `carrier`: (x, y, z, quarter turns)."""
        w, d, h = size
        cw, cd, ch = carrier.size
        if cls.on == "hang":
            u = float(self.rng.uniform(-max(cw - w, 0) / 2, max(cw - w, 0) / 2))
            ox, oy = _rotate(u, cd / 2 + d / 2, carrier.quarter_turns)
            return carrier.x + ox, carrier.y + oy, carrier.z + ch - h, carrier.quarter_turns
        options = [s for s in get_class(carrier.cls).surfaces if s.clearance is None or h <= s.clearance * ch]
        if not options:
            return None
        surf = options[int(self.rng.integers(len(options)))]
        r = 0 if cls.on == "back" else int(self.rng.integers(4))
        ex, ey = (w, d) if r % 2 == 0 else (d, w)
        x0, x1 = -cw / 2 + surf.x0 * cw + ex / 2, -cw / 2 + surf.x1 * cw - ex / 2
        y0, y1 = -cd / 2 + surf.y0 * cd + ey / 2, -cd / 2 + surf.y1 * cd - ey / 2
        if x0 > x1 or y0 > y1:
            return None
        u = float(self.rng.uniform(x0, x1))
        v = y0 if cls.on == "back" else float(self.rng.uniform(y0, y1))
        ox, oy = _rotate(u, v, carrier.quarter_turns)
        return carrier.x + ox, carrier.y + oy, carrier.z + surf.z * ch, (carrier.quarter_turns + r) % 4

    def _candidate(
        self, cls: ObjectClass, size: tuple[float, float, float], choices: list[str | Instance], anchors: list[Instance]
    ) -> Spot | None:
        """One random spot on the floor, a wall or a carrier from `choices`; near one of `anchors`
        (if any) when free-standing."""
        pick = choices[int(self.rng.integers(len(choices)))]
        if isinstance(pick, Instance):
            spot = self._surface_candidate(cls, size, pick)
            return None if spot is None else (*spot, pick.index)
        if pick == "wall":
            z = float(self.rng.uniform(*cls.mount))
            flat = self._wall_candidate(size)
        elif cls.placement == "open":
            z = 0.0
            flat = self._open_candidate(cls, size, anchors[int(self.rng.integers(len(anchors)))] if anchors else None)
        else:
            z = 0.0
            flat = self._wall_candidate(size)
        return None if flat is None else (flat[0], flat[1], z, flat[2], None)

    def _reserved(self, cls: ObjectClass, size: tuple[float, float, float]) -> list[Part]:
        """Room kept in front of a holder for the largest of what always hangs from it (a towel
        on its rail), so that the holder is not put where that could never hang."""
        w, d, h = size
        reserved = []
        for dep in self.hanging.get(cls.name, ()):
            dw, dd, dh = dep.size_max
            reserved.append(Part("box", (0.0, (d + dd) / 2, h - dh / 2), (max(w, dw) / 2, dd / 2, dh / 2), (0, 0, 0)))
        return reserved

    # -- validity ----------------------------------------------------------------------------
    def _valid(self, cls: ObjectClass, boxes: np.ndarray, anchor_ids: np.ndarray) -> np.ndarray:
        """Which candidates (C, parts, 6) fit: inside the room, into nothing else, and as floor
        furniture keeping free-standing aisles (except to its anchors; a seating group's to the
        walls too) and the door's area clear."""
        lo, hi = boxes[:, :, :3].min(axis=1), boxes[:, :, 3:].max(axis=1)
        floor = np.array([self.layout.width, self.layout.depth])
        ok = (lo >= -EPS).all(axis=1) & (hi[:, :2] <= floor + EPS).all(axis=1) & (hi[:, 2] <= self.layout.height)
        inside = np.flatnonzero(ok)
        ok[inside] = ~_colliding(boxes[inside], self.part_boxes)
        if not cls.on_floor:
            return ok
        rects = np.concatenate([lo[:, :2], hi[:, :2]], axis=1)
        standing = lo[:, 2] < EPS
        if cls.in_front:  # a seating group stands free in the room, with an aisle to every wall
            aisle = OPEN_FURNITURE_AISLE
            ok &= (lo[:, :2] >= aisle).all(axis=1) & (hi[:, :2] <= floor - aisle).all(axis=1)
        if cls.placement == "open" and len(self.floor_rects):
            aisles = np.where(np.isin(self.floor_ids, anchor_ids), 0.0, OPEN_FURNITURE_AISLE)
            ok &= ~(standing & (_gaps(rects, self.floor_rects) < aisles - EPS).any(axis=1))
        if len(self.keep_clear):
            blocking = standing & (hi[:, 2] > FLOOR_CLUTTER)
            ok &= ~(blocking & (_gaps(rects, self.keep_clear) <= 0.0).any(axis=1))
        return ok

    def _stays_connected(self, box: np.ndarray) -> bool:
        if box[2] >= AGENT_HEIGHT or box[5] <= FLOOR_CLUTTER:
            return True
        rect = np.array([[box[0], box[1], box[3], box[4]]])
        free = self.lattice_free & (point_rect_distance(self.lattice, rect)[:, 0] >= AGENT_RADIUS)
        count = int(free.sum())
        return count > 0 and _largest_region(free.reshape(self.lattice_shape)) >= CONNECTED_FRACTION * count

    # -- placing -----------------------------------------------------------------------------
    def place(self, cls: ObjectClass) -> bool:
        """One instance of `cls` at the best of CANDIDATES random valid spots (closest to the
        preferred distance from what it is near); False if none is valid."""
        size = self._size(cls)
        rgb = self._colour(cls.palette)
        anchors = [i for i in self.layout.instances if i.cls in cls.near]
        honour_near = bool(anchors) and (cls.in_front or self.rng.random() < NEAR_PROBABILITY)
        carrier_classes = set(cls.carriers)
        carriers = [i for i in self.layout.instances if i.cls in carrier_classes]
        places = [place for place, ok in (("floor", cls.on_floor), ("wall", cls.on_wall)) if ok]
        choices: list[str | Instance] = [*places, *carriers]
        if not choices:
            return False
        drawn = (self._candidate(cls, size, choices, anchors if honour_near else []) for _ in range(CANDIDATES))
        spots = [s for s in drawn if s is not None]
        if not spots:
            return False
        local = build_parts(cls.shape, size, rgb)
        xyz = np.array([s[:3] for s in spots])
        turned = _turned_boxes(local + self._reserved(cls, size))
        boxes = turned[[s[3] for s in spots]] + np.tile(xyz, 2)[:, None, :]
        valid = np.flatnonzero(self._valid(cls, boxes, np.array([a.index for a in anchors], dtype=int)))
        own = _union_boxes(boxes[:, : len(local)])  # each candidate's box without what it reserves
        for c in self._ranked(cls, own, valid, anchors if honour_near else [])[:CONNECTED_TRIES]:
            x, y, z, q, carrier = spots[c]
            if cls.on_floor and z == 0.0 and not self._stays_connected(own[c]):
                continue
            self._add(cls, size, x, y, z, q, rgb, carrier, _to_world(local, x, y, z, q))
            return True
        return False

    def _ranked(self, cls: ObjectClass, own: np.ndarray, valid: np.ndarray, anchors: list[Instance]) -> np.ndarray:
        """The `valid` candidates (boxes `own`) best first: closest to the preferred distance from
        the nearest of `anchors` (all equal without), ties in random order."""
        score = np.zeros(len(valid))
        if anchors and len(valid):
            gaps = _gaps(own[valid][:, [0, 1, 3, 4]], np.array([a.footprint for a in anchors]))
            score = np.abs(gaps.min(axis=1) - cls.near_distance)
        return valid[np.lexsort((self.rng.random(len(valid)), score))]

    def _add(
        self,
        cls: ObjectClass,
        size: tuple[float, float, float],
        x: float,
        y: float,
        z: float,
        q: int,
        rgb: Rgb,
        carrier: int | None,
        parts: tuple[Part, ...],
    ) -> None:
        inst = Instance(len(self.layout.instances), cls.name, size, x, y, z, q, rgb, carrier, parts)
        self.layout.instances.append(inst)
        boxes = np.array([[*(np.array(p.center) - p.half), *(np.array(p.center) + p.half)] for p in parts])
        self.part_boxes = np.concatenate([self.part_boxes, boxes])
        box = inst.aabb
        if box[2] < AGENT_HEIGHT and box[5] > FLOOR_CLUTTER:
            rect = inst.footprint
            if z == 0.0 and cls.on_floor:
                self.floor_rects = np.vstack([self.floor_rects, rect])
                self.floor_ids = np.append(self.floor_ids, inst.index)
            self.lattice_free &= point_rect_distance(self.lattice, rect[None])[:, 0] >= AGENT_RADIUS
        if cls.keep_clear > 0:
            fx, fy = _rotate(0.0, size[1] / 2 + cls.keep_clear / 2, q)
            hx, hy = (size[0] / 2, cls.keep_clear / 2) if q % 2 == 0 else (cls.keep_clear / 2, size[0] / 2)
            zone = np.array([x + fx - hx, y + fy - hy, x + fx + hx, y + fy + hy])
            self.keep_clear = np.vstack([self.keep_clear, zone])

    def _place_all(self, classes: list[ObjectClass]) -> None:
        """Every drawn instance of `classes`, in placement order; each retried, then skipped."""
        for cls in _order(classes):
            for _ in range(self._count(cls.rooms[self.layout.room_type])):
                if not any(self.place(cls) for _ in range(PLACE_TRIES)):
                    self.layout.skipped.append(cls.name)

    def _first_phase(self, cls: ObjectClass) -> bool:
        return cls.structural or cls.name in self.fixtures

    def place_fixtures(self) -> _Generator:
        """The door and the fixtures, before anything can take their place."""
        self._place_all([c for c in classes_in(self.layout.room_type) if self._first_phase(c)])
        present = set(self.layout.classes_present())
        self.layout.missing_fixtures = [f for f in self.fixtures if f not in present]
        return self

    def place_rest(self) -> SceneLayout:
        """Everything else, around the fixtures."""
        self._place_all([c for c in classes_in(self.layout.room_type) if not self._first_phase(c)])
        return self.layout


def _with_fixtures(room_type: str, index: int) -> _Generator:
    """The first of FIXTURE_ATTEMPTS fresh draws whose fixtures all fit, else the one missing fewest
    (reported: the layout lists them and a warning names them)."""
    best = _Generator(room_type, index).place_fixtures()
    attempts = 1
    while best.layout.missing_fixtures and attempts < FIXTURE_ATTEMPTS:
        again = _Generator(room_type, index, attempts).place_fixtures()
        attempts += 1
        if len(again.layout.missing_fixtures) < len(best.layout.missing_fixtures):
            best = again
    if best.layout.missing_fixtures:
        log.warning(
            "%s: no spot for fixtures %s in %d attempts", best.layout.name, best.layout.missing_fixtures, attempts
        )
    return best


def generate_layout(room_type: str, index: int) -> SceneLayout:
    """The layout of scene (room type, index); deterministic in both arguments. Generating one takes
    about 40 ms, so each is made once per process and handed out as a copy."""
    return copy.deepcopy(_generated(room_type, index))


@functools.lru_cache(maxsize=256)  # a layout is a few kB
def _generated(room_type: str, index: int) -> SceneLayout:
    return _with_fixtures(room_type, index).place_rest()
