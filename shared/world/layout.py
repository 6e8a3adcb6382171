"""Procedural room layouts: which objects a scene holds, where, how big and in what colour.

A layout is a pure function of (room type, index): one numpy generator seeded from that pair
drives every draw, so the same pair gives the same layout on any machine. Generation follows
the class table: furniture first (against walls or free-standing), then what hangs on the walls,
then small objects on the surfaces of the classes that carry them, each preferring a spot close
to the classes it is usually near. Floor furniture is only accepted if the free floor stays
connected, so the agent can walk everywhere that is left.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass, field

import numpy as np

from ctxnav.world.classes import CLASS_INDEX, ObjectClass, Occurrence, classes_in, get_class, placement_level
from ctxnav.world.geometry import boxes_overlap, point_rect_distance, rect_rect_distance
from ctxnav.world.rooms import get_room
from ctxnav.world.shapes import Part, Rgb, build_parts

#: Bumped whenever a change alters what any (room type, index) pair generates; part of cache keys.
GENERATOR_VERSION = 1

AGENT_RADIUS = 0.2  # metres; the agent never stands closer than this to furniture or walls
AGENT_HEIGHT = 1.6  # metres; things mounted entirely above this do not block the agent
FLOOR_CLUTTER = 0.05  # metres; flat things lower than this (rugs, mats) do not block the agent
OPEN_FURNITURE_AISLE = 0.55  # metres kept free around free-standing furniture, except to its anchor
NEAR_PROBABILITY = 0.85  # chance that an instance honours its `near` preference (else: anywhere valid)
CANDIDATES = 40  # positions tried per instance
COLOUR_JITTER = 0.08  # relative jitter of each colour channel, so instances of one class differ
CONNECTIVITY_STEP = 0.25  # metres; lattice on which floor connectivity is checked while generating
CONNECTED_FRACTION = 0.95  # share of the free lattice that must stay in one walkable region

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


def _flood_fill_largest(free: np.ndarray) -> int:
    """Size of the largest 4-connected region of a boolean lattice."""
    seen = np.zeros_like(free)
    best = 0
    nx, ny = free.shape
    for sx, sy in zip(*np.nonzero(free)):
        if seen[sx, sy]:
            continue
        stack = [(sx, sy)]
        seen[sx, sy] = True
        size = 0
        while stack:
            cx, cy = stack.pop()
            size += 1
            for ax, ay in ((cx + 1, cy), (cx - 1, cy), (cx, cy + 1), (cx, cy - 1)):
                if 0 <= ax < nx and 0 <= ay < ny and free[ax, ay] and not seen[ax, ay]:
                    seen[ax, ay] = True
                    stack.append((ax, ay))
        best = max(best, size)
    return best


class _Generator:
    """Places the instances of one scene; holds the scene-so-far and the random generator."""

    def __init__(self, room_type: str, index: int) -> None:
        if index < 0:
            raise ValueError(f"scene index must be >= 0, got {index}")
        room = get_room(room_type)
        self.rng = np.random.default_rng(np.random.SeedSequence([_ROOM_SEED[room_type], index, GENERATOR_VERSION]))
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
        self.part_boxes = np.zeros((0, 6))
        self.floor_rects: list[tuple[np.ndarray, int]] = []  # (footprint, instance index)
        self.keep_clear: list[np.ndarray] = []
        lw, ld = self.layout.width, self.layout.depth
        gx = np.arange(CONNECTIVITY_STEP / 2, lw, CONNECTIVITY_STEP)
        gy = np.arange(CONNECTIVITY_STEP / 2, ld, CONNECTIVITY_STEP)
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
    def _wall_candidate(self, size: tuple[float, float, float], z: float) -> tuple[float, float, int] | None:
        """A random spot with the object's back against a wall: (x, y, quarter turns)."""
        w, d, _ = size
        lw, ld = self.layout.width, self.layout.depth
        lengths = np.array([lw, ld, lw, ld])
        wall = int(self.rng.choice(4, p=lengths / lengths.sum()))
        if w > lengths[wall]:
            return None
        t = float(self.rng.uniform(w / 2, lengths[wall] - w / 2))
        # south (front +y), east (front -x), north (front -y), west (front +x)
        return [(t, d / 2, 0), (lw - d / 2, t, 1), (lw - t, ld - d / 2, 2), (d / 2, ld - t, 3)][wall]

    def _open_candidate(
        self, size: tuple[float, float, float], anchor: Instance | None, distance: float
    ) -> tuple[float, float, int] | None:
        """A free-standing spot: anywhere in the room, or `distance` off a side of `anchor`,
        turned to face it (chairs at a table, a sofa before the TV)."""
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
        side = int(self.rng.integers(4))  # the anchor's south, east, north, west side
        off = distance + d / 2 + 0.02
        if side in (0, 2):
            x = float(self.rng.uniform(fx0 + w / 2, max(fx1 - w / 2, fx0 + w / 2)))
            y = fy0 - off if side == 0 else fy1 + off
            q = 0 if side == 0 else 2
        else:
            y = float(self.rng.uniform(fy0 + w / 2, max(fy1 - w / 2, fy0 + w / 2)))
            x = fx1 + off if side == 1 else fx0 - off
            q = 1 if side == 1 else 3
        return x, y, q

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

    # -- validity ----------------------------------------------------------------------------
    def _fits(self, cls: ObjectClass, parts: tuple[Part, ...], anchors: set[int]) -> bool:
        box = _union_aabb(parts)
        lw, ld, lh = self.layout.width, self.layout.depth, self.layout.height
        eps = 1e-6
        if box[0] < -eps or box[1] < -eps or box[2] < -eps or box[3] > lw + eps or box[4] > ld + eps or box[5] > lh:
            return False
        for p in parts:
            c, hh = np.array(p.center), np.array(p.half)
            if boxes_overlap(np.concatenate([c - hh, c + hh]), self.part_boxes).any():
                return False
        if cls.on_floor and box[2] < eps:
            rect = np.array([box[0], box[1], box[3], box[4]])
            for other, idx in self.floor_rects:
                aisle = OPEN_FURNITURE_AISLE if cls.placement == "open" and idx not in anchors else 0.0
                if rect_rect_distance(rect, other[None])[0] < aisle - eps:
                    return False
            for zone in self.keep_clear:
                if rect_rect_distance(rect, zone[None])[0] <= 0.0 and box[5] > FLOOR_CLUTTER:
                    return False
        return True

    def _stays_connected(self, parts: tuple[Part, ...]) -> bool:
        box = _union_aabb(parts)
        if box[2] >= AGENT_HEIGHT or box[5] <= FLOOR_CLUTTER:
            return True
        rect = np.array([[box[0], box[1], box[3], box[4]]])
        free = self.lattice_free & (point_rect_distance(self.lattice, rect)[:, 0] >= AGENT_RADIUS)
        count = int(free.sum())
        return count > 0 and _flood_fill_largest(free.reshape(self.lattice_shape)) >= CONNECTED_FRACTION * count

    # -- placing -----------------------------------------------------------------------------
    def _anchor_distance(self, parts: tuple[Part, ...], anchors: list[Instance]) -> float:
        if not anchors:
            return 0.0
        box = _union_aabb(parts)
        rect = np.array([box[0], box[1], box[3], box[4]])
        return float(rect_rect_distance(rect, np.array([a.footprint for a in anchors])).min())

    def place(self, cls: ObjectClass) -> bool:
        size = self._size(cls)
        rgb = self._colour(cls.palette)
        anchors = [i for i in self.layout.instances if i.cls in cls.near]
        honour_near = bool(anchors) and self.rng.random() < NEAR_PROBABILITY
        carriers = [i for i in self.layout.instances if i.cls in cls.carriers]
        scored: list[tuple[float, float, tuple[Part, ...], float, float, float, int, int | None]] = []
        local = build_parts(cls.shape, size, rgb)
        for _ in range(CANDIDATES):
            carrier: Instance | None = None
            choices = (["floor"] if cls.on_floor else []) + (["wall"] if cls.on_wall else []) + carriers
            pick = choices[int(self.rng.integers(len(choices)))] if choices else None
            if pick is None:
                return False
            if isinstance(pick, Instance):
                carrier = pick
                spot = self._surface_candidate(cls, size, carrier)
                if spot is None:
                    continue
                x, y, z, q = spot
            elif pick == "wall":
                z = float(self.rng.uniform(*cls.mount))
                spot2 = self._wall_candidate(size, z)
                if spot2 is None:
                    continue
                x, y, q = spot2
            elif cls.placement == "open":
                anchor = anchors[int(self.rng.integers(len(anchors)))] if honour_near else None
                spot2 = self._open_candidate(size, anchor, cls.near_distance)
                if spot2 is None:
                    continue
                x, y, q = spot2
                z = 0.0
            else:
                spot2 = self._wall_candidate(size, 0.0)
                if spot2 is None:
                    continue
                x, y, q = spot2
                z = 0.0
            parts = _to_world(local, x, y, z, q)
            anchor_ids = {a.index for a in anchors}
            if not self._fits(cls, parts, anchor_ids):
                continue
            score = abs(self._anchor_distance(parts, anchors) - cls.near_distance) if honour_near else 0.0
            scored.append(
                (score, float(self.rng.random()), parts, x, y, z, q, carrier.index if carrier is not None else None)
            )
        scored.sort(key=lambda s: (s[0], s[1]))
        for _, _, parts, x, y, z, q, carrier_index in scored[:6]:
            if cls.on_floor and z == 0.0 and not self._stays_connected(parts):
                continue
            self._add(cls, size, x, y, z, q, rgb, carrier_index, parts)
            return True
        return False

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
                self.floor_rects.append((rect, inst.index))
            self.lattice_free &= point_rect_distance(self.lattice, rect[None])[:, 0] >= AGENT_RADIUS
        if cls.keep_clear > 0:
            fx, fy = _rotate(0.0, size[1] / 2 + cls.keep_clear / 2, q)
            hx, hy = (size[0] / 2, cls.keep_clear / 2) if q % 2 == 0 else (cls.keep_clear / 2, size[0] / 2)
            self.keep_clear.append(np.array([x + fx - hx, y + fy - hy, x + fx + hx, y + fy + hy]))

    def run(self) -> SceneLayout:
        order = sorted(
            classes_in(self.layout.room_type),
            key=lambda c: (placement_level(c), not c.structural, -np.prod(c.size_max)),
        )
        for cls in order:
            for _ in range(self._count(cls.rooms[self.layout.room_type])):
                if not self.place(cls):
                    self.layout.skipped.append(cls.name)
        return self.layout


def generate_layout(room_type: str, index: int) -> SceneLayout:
    """The layout of scene (room type, index); deterministic in both arguments. Generating one takes
    about 150 ms of pure Python, so each is made once per process and handed out as a copy."""
    return copy.deepcopy(_generated(room_type, index))


@functools.lru_cache(maxsize=256)  # a layout is a few kB
def _generated(room_type: str, index: int) -> SceneLayout:
    return _Generator(room_type, index).run()
