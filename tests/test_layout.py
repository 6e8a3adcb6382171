import hashlib
import json

import numpy as np
import pytest

from ctxnav.world.classes import ROOM_TYPES, get_class
from ctxnav.world.geometry import OVERLAP_TOLERANCE, point_rect_distance
from ctxnav.world.layout import (
    AGENT_RADIUS,
    CONNECTED_FRACTION,
    GENERATOR_VERSION,
    SceneLayout,
    _largest_region,
    generate_layout,
)
from ctxnav.world.navigation import StateGraph
from ctxnav.world.rooms import get_room


def _fingerprint(layout: SceneLayout) -> str:
    data = [
        layout.width,
        layout.depth,
        layout.height,
        layout.floor_rgb,
        layout.wall_rgb,
        [(i.cls, i.size, i.x, i.y, i.z, i.quarter_turns, i.rgb, i.carrier) for i in layout.instances],
    ]
    return hashlib.sha256(json.dumps(data).encode()).hexdigest()


def test_same_pair_same_layout_and_different_pairs_differ():
    for room in ROOM_TYPES:
        a, b = generate_layout(room, 4), generate_layout(room, 4)
        assert _fingerprint(a) == _fingerprint(b)
        assert _fingerprint(a) != _fingerprint(generate_layout(room, 5))


def test_layout_is_pinned_to_the_generator_version():
    # If this fails, a change altered generated scenes: bump GENERATOR_VERSION (so no cache is
    # reused) and update the expected prefix below.
    assert GENERATOR_VERSION == 2
    assert _fingerprint(generate_layout("kitchen", 0))[:12] == KITCHEN_0_FINGERPRINT


KITCHEN_0_FINGERPRINT = "719409a27064"


def _part_boxes(layout: SceneLayout):
    rows, owner = [], []
    for inst in layout.instances:
        for p in inst.parts:
            c, h = np.array(p.center), np.array(p.half)
            rows.append(np.concatenate([c - h, c + h]))
            owner.append(inst.index)
    return np.array(rows), np.array(owner)


@pytest.mark.parametrize("room", ROOM_TYPES)
def test_no_object_inside_another_or_outside_the_room(room):
    for index in range(0, 30, 3):
        layout = generate_layout(room, index)
        boxes, owner = _part_boxes(layout)
        lo = np.maximum(boxes[:, None, :3], boxes[None, :, :3])
        hi = np.minimum(boxes[:, None, 3:], boxes[None, :, 3:])
        clash = np.all(hi - lo > OVERLAP_TOLERANCE, axis=2) & (owner[:, None] != owner[None, :])
        assert not clash.any(), f"{layout.name}: parts of different objects overlap"
        eps = 1e-6
        assert (boxes[:, :3] >= -eps).all() and (boxes[:, 3] <= layout.width + eps).all()
        assert (boxes[:, 4] <= layout.depth + eps).all() and (boxes[:, 5] <= layout.height + eps).all()


@pytest.mark.parametrize("room", ROOM_TYPES)
def test_objects_rest_on_what_carries_them(room):
    layout = generate_layout(room, 2)
    for inst in layout.instances:
        cls = get_class(inst.cls)
        if inst.carrier is None:
            assert cls.on_floor or cls.on_wall
            if not cls.on_wall:
                assert inst.z == 0.0
            continue
        carrier = layout.instances[inst.carrier]
        assert carrier.cls in cls.carriers
        if cls.on == "hang":
            assert inst.aabb[5] == pytest.approx(carrier.aabb[5], abs=1e-6)
        else:
            heights = [carrier.z + s.z * carrier.size[2] for s in get_class(carrier.cls).surfaces]
            assert min(abs(inst.z - h) for h in heights) < 1e-6, f"{inst.cls} floats above {carrier.cls}"
            fx0, fy0, fx1, fy1 = inst.footprint
            cx0, cy0, cx1, cy1 = carrier.footprint
            assert cx0 - 1e-6 <= fx0 and fx1 <= cx1 + 1e-6 and cy0 - 1e-6 <= fy0 and fy1 <= cy1 + 1e-6


def test_largest_region_counts_4_connected_cells():
    lattice = np.array(
        [
            [1, 1, 0, 1, 1, 1],
            [0, 1, 0, 0, 0, 1],
            [1, 1, 0, 1, 0, 1],
            [1, 0, 1, 0, 1, 1],  # diagonal neighbours are not connected
        ],
        dtype=bool,
    )
    assert _largest_region(lattice) == 7
    spiral = np.ones((7, 7), dtype=bool)
    spiral[1, 1:6] = spiral[1:6, 5] = spiral[5, 1:5] = spiral[3:5, 1] = spiral[3, 2:4] = False
    assert _largest_region(spiral) == int(spiral.sum())  # one long corridor
    assert _largest_region(np.zeros((3, 4), dtype=bool)) == 0


@pytest.mark.parametrize("room", ROOM_TYPES)
def test_the_state_graph_reaches_the_free_floor(room):
    """Generation checks connectivity on the default state graph's lattice, so the graph keeps at
    least CONNECTED_FRACTION of the positions where the agent fits (the rest is cut off)."""
    for index in range(30):
        layout = generate_layout(room, index)
        graph = StateGraph(layout)
        (nx, ny), step = graph.shape, graph.config.grid_step
        xs, ys = np.meshgrid(graph.origin[0] + step * np.arange(nx), graph.origin[1] + step * np.arange(ny))
        points = np.stack([xs.ravel(), ys.ravel()], axis=1)
        r = AGENT_RADIUS - 1e-9  # the state graph's tolerance
        inside = np.all((points >= r) & (points <= [layout.width - r, layout.depth - r]), axis=1)
        clear = point_rect_distance(points, layout.obstacles()).min(axis=1, initial=np.inf) >= r
        free = int((inside & clear).sum())
        assert graph.num_positions >= CONNECTED_FRACTION * free - 1e-9, f"{layout.name}: {graph.num_positions}/{free}"


def test_room_sizes_keep_bathrooms_small_and_living_rooms_broad():
    area = {
        r: np.mean([generate_layout(r, i).width * generate_layout(r, i).depth for i in range(10)]) for r in ROOM_TYPES
    }
    assert area["bathroom"] < area["bedroom"] < area["living_room"]
    assert area["bathroom"] < area["kitchen"] < area["living_room"]
    for room in ROOM_TYPES:
        lay = generate_layout(room, 0)
        r = get_room(room)
        assert r.width[0] <= lay.width <= r.width[1] and r.depth[0] <= lay.depth <= r.depth[1]


@pytest.mark.parametrize("room", ROOM_TYPES)
def test_paper_targets_appear_in_most_scenes(room):
    r = get_room(room)
    present = [set(generate_layout(room, i).classes_present()) for i in range(30)]
    for target in (*r.known_targets, *r.unseen_targets):
        share = np.mean([target in p for p in present])
        assert share >= 0.7, f"{target} is in only {share:.0%} of {room} scenes"


def test_co_occurrence_is_learnable():
    """Near-preferences show in the layouts: a DishSponge lies closer to the Sink than other
    counter objects do on average, and ToiletPaper hangs near the Toilet."""

    def dist(layout, a, b):
        ia = [i for i in layout.instances if i.cls == a]
        ib = [i for i in layout.instances if i.cls == b]
        if not ia or not ib:
            return None
        return min(np.hypot(x.x - y.x, x.y - y.y) for x in ia for y in ib)

    sponge, toaster, paper, plunger_far = [], [], [], []
    for i in range(20):
        k = generate_layout("kitchen", i)
        if (d := dist(k, "DishSponge", "Sink")) is not None and (e := dist(k, "Fridge", "Sink")) is not None:
            sponge.append(d)
            toaster.append(e)
        b = generate_layout("bathroom", i)
        if (d := dist(b, "ToiletPaper", "Toilet")) is not None and (e := dist(b, "ToiletPaper", "Mirror")) is not None:
            paper.append(d)
            plunger_far.append(e)
    assert np.median(sponge) < 0.6 * np.median(toaster)
    assert np.median(paper) < np.median(plunger_far)


def test_colours_and_sizes_are_redrawn_per_scene():
    fridges = [next(i for i in generate_layout("kitchen", k).instances if i.cls == "Fridge") for k in range(6)]
    assert len({f.size for f in fridges}) == 6
    assert len({f.rgb for f in fridges}) == 6


def test_bad_scene_requests_are_clear_errors():
    with pytest.raises(ValueError, match="unknown room type 'attic'"):
        generate_layout("attic", 0)
    with pytest.raises(ValueError, match="scene index must be >= 0, got -1"):
        generate_layout("kitchen", -1)
