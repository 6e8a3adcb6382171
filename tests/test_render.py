import hashlib
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from ctxnav.world.boxes import CLASS_ID, PIXELS, X1, X2, Y1, Y2, boxes_from_segmentation
from ctxnav.world.render import RenderConfig, Renderer
from ctxnav.world.scene import Scene, WorldConfig
from tests.test_navigation import box_room

RENDER_HASH = """
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig
import hashlib
s = Scene("{room}", {index}, WorldConfig(render=RenderConfig(width=160, height=120)))
v = s.view({state})
print(hashlib.sha256(v.rgb.tobytes() + v.instance.tobytes()).hexdigest())
"""


def _hash(room, index, state):
    out = subprocess.run(
        [sys.executable, "-c", RENDER_HASH.format(room=room, index=index, state=state)],
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def test_renders_are_byte_identical_across_processes(small_world):
    scene = Scene("kitchen", 2, small_world)
    v = scene.view(40)
    here = hashlib.sha256(v.rgb.tobytes() + v.instance.tobytes()).hexdigest()
    assert _hash("kitchen", 2, 40) == here
    assert _hash("kitchen", 3, 40) != here


def test_boxes_from_segmentation_on_a_known_mask():
    mask = -np.ones((6, 8), dtype=np.int32)
    mask[1:3, 2:5] = 0  # 2 rows x 3 columns of instance 0
    mask[4, 7] = 1
    mask[0, 0] = 1  # instance 1 split in two places: its box spans both
    classes = np.array([5, 9])
    b = boxes_from_segmentation(mask, classes)
    assert b.tolist() == [[0, 5, 2, 1, 5, 3, 6], [1, 9, 0, 0, 8, 5, 2]]
    assert len(boxes_from_segmentation(-np.ones((3, 3), np.int32), classes)) == 0


def test_depth_is_metric_and_segmentation_maps_to_instances():
    lay = box_room(4.0, 4.0, [(2.8, 1.6, 3.2, 2.4)])  # a box whose near face is 0.8 m ahead of x=2.0
    cfg = RenderConfig(width=64, height=48, camera_height=0.5)  # the box is 1 m tall
    r = Renderer(cfg)
    r.build(lay)
    view = r.render(2.0, 2.0, 0.0, 0.0)
    cy, cx = cfg.height // 2, cfg.width // 2
    assert view.instance[cy, cx] == 0
    assert abs(float(view.depth[cy, cx]) - 0.8) < 0.03
    # looking away from the box: the far wall at x=0 is 2.0 m away and is not an object
    back = r.render(2.0, 2.0, 180.0, 0.0)
    assert back.instance[cy, cx] == -1 and abs(float(back.depth[cy, cx]) - 2.0) < 0.05
    r.close()


def test_each_state_is_rendered_at_most_once(small_world):
    scene = Scene("bathroom", 3, small_world)
    per_position = scene.num_states // scene.graph.num_positions
    for _ in range(3):
        for s in (0, 5, 9, per_position + 1):
            scene.boxes(s)
    assert scene.renders == 2 * per_position  # one cube pass observes every state at its position
    direct = Scene("bathroom", 3, replace(small_world, render=replace(small_world.render, box_pass="direct")))
    for _ in range(3):
        for s in (0, 5, 9):
            direct.boxes(s)
    assert direct.renders == 3


def test_the_cube_pass_sees_what_the_direct_views_see(small_world):
    """The cube pass resamples six faces into every view: at the frame's own angular resolution its
    instance maps match direct renders except along object edges."""
    render = replace(small_world.render, box_resolution=1.0)
    r = Renderer(render)
    scene = Scene("living_room", 2, replace(small_world, render=render))
    r.build(scene.layout)
    yaws, pitches = tuple(45.0 * h for h in range(8)), scene.graph.config.pitches
    agreement = []
    for position in (0, scene.graph.num_positions // 2):
        x, y = scene.graph.positions[position]
        maps = r.render_position(float(x), float(y), yaws, pitches)
        assert maps.shape == (len(yaws) * len(pitches), render.height, render.width)
        for k in (0, 4, 13, 23):  # (heading, pitch) = (0, -30), (1, 0), (4, 0), (7, +30)
            direct = r.render(float(x), float(y), yaws[k // 3], pitches[k % 3]).instance
            agreement.append((maps[k] == direct).mean())
            assert agreement[-1] > 0.96, (position, k)  # at 160x120 edges are a few % of the pixels
    assert np.mean(agreement) > 0.975
    r.close()


def test_a_cube_pass_finds_a_box_straight_ahead_and_none_behind():
    lay = box_room(4.0, 4.0, [(2.8, 1.6, 3.2, 2.4)])
    cfg = RenderConfig(width=64, height=48, camera_height=0.5)
    r = Renderer(cfg)
    r.build(lay)
    maps = r.render_position(2.0, 2.0, (0.0, 180.0), (0.0,))
    cy, cx = cfg.height // 2, cfg.width // 2
    assert maps[0, cy, cx] == 0 and maps[1, cy, cx] == -1
    r.close()


def test_boxes_are_consistent_with_the_view(small_world):
    scene = Scene("bedroom", 1, replace(small_world, render=replace(small_world.render, box_pass="direct")))
    for s in range(0, scene.num_states, 97):
        view = scene.view(s)
        for row in scene.boxes(s):
            pix = view.instance == row[0]
            ys, xs = np.nonzero(pix)
            assert row[PIXELS] == pix.sum() and row[CLASS_ID] == scene.class_of_instance[row[0]]
            assert (row[X1], row[Y1], row[X2], row[Y2]) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)


def test_render_config_errors_name_the_field():
    with pytest.raises(ValueError, match="render.width/height"):
        RenderConfig(width=4)
    with pytest.raises(ValueError, match="render.vertical_fov"):
        RenderConfig(vertical_fov=0)
    with pytest.raises(ValueError, match="render.box_pass must be one of cube, direct"):
        RenderConfig(box_pass="raytrace")
    with pytest.raises(ValueError, match="render.box_resolution"):
        RenderConfig(box_resolution=0.0)
    assert WorldConfig().render.width == 400


def test_out_of_range_states_are_named(small_world):
    scene = Scene("bathroom", 3, small_world)
    with pytest.raises(ValueError, match=r"state 99999 is out of range for bathroom_003: allowed 0\.\."):
        scene.boxes(99999)
