from collections import deque

import numpy as np
import pytest

from ctxnav.world.geometry import point_rect_distance
from ctxnav.world.layout import Instance, SceneLayout
from ctxnav.world.navigation import (
    DONE,
    LOOK_DOWN,
    LOOK_UP,
    MOVE_AHEAD,
    MOVE_BACK,
    MOVE_LEFT,
    MOVE_RIGHT,
    ROTATE_LEFT,
    ROTATE_RIGHT,
    NavigationConfig,
    StateGraph,
)
from ctxnav.world.scene import Scene
from ctxnav.world.shapes import Part
from ctxnav.world.task import bfs_to_goal


def box_room(width=3.0, depth=3.0, boxes=()):
    """A bare room with axis-aligned boxes (x0, y0, x1, y1) 1 m tall."""
    lay = SceneLayout("kitchen", 0, width, depth, 2.5, (0.5, 0.5, 0.5), (0.9, 0.9, 0.9))
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        part = Part("box", ((x0 + x1) / 2, (y0 + y1) / 2, 0.5), ((x1 - x0) / 2, (y1 - y0) / 2, 0.5), (1, 0, 0))
        lay.instances.append(
            Instance(k, "Box", (x1 - x0, y1 - y0, 1.0), (x0 + x1) / 2, (y0 + y1) / 2, 0.0, 0, (1, 0, 0), None, (part,))
        )
    return lay


def test_lattice_and_clearance_in_an_empty_room():
    g = StateGraph(box_room(3.0, 3.0))
    # 0.5 m lattice centred in 3 m: 0.25 .. 2.75, all at least the 0.2 m radius from the walls
    assert g.num_positions == 36
    assert g.num_states == 36 * 8 * 3
    assert np.allclose(sorted(set(g.positions[:, 0])), np.arange(0.25, 3.0, 0.5))


def test_agent_never_stands_inside_furniture():
    for room in ("kitchen", "living_room", "bedroom", "bathroom"):
        scene = Scene(room, 7)
        d = point_rect_distance(scene.graph.positions, scene.layout.obstacles()).min(axis=1)
        assert (d >= scene.graph.config.agent_radius - 1e-9).all()


def test_moves_rotations_looks_and_collisions():
    g = StateGraph(box_room(3.0, 3.0, [(1.0, 1.0, 2.0, 2.0)]))  # an obstacle in the middle
    T, C = g.transitions, g.collided
    p0 = g.cell_index[0, 0]  # corner cell at (0.25, 0.25)
    s = g.state(p0, 0, g.level_pitch)  # looking along +x
    ahead = T[s, MOVE_AHEAD]
    assert g.decompose(ahead)[0] == g.cell_index[1, 0] and not C[s, MOVE_AHEAD]
    # backing into the wall is blocked: same state, collision reported
    assert T[s, MOVE_BACK] == s and C[s, MOVE_BACK]
    assert T[s, MOVE_RIGHT] == s and C[s, MOVE_RIGHT]  # right of +x is -y: the wall
    assert g.decompose(T[s, MOVE_LEFT])[0] == g.cell_index[0, 1]
    # heading 1 (45 degrees) moves to the diagonal cell
    s45 = g.state(p0, 1, g.level_pitch)
    assert g.decompose(T[s45, MOVE_AHEAD])[0] == g.cell_index[1, 1]
    assert T[s, ROTATE_LEFT] == s45 and T[s45, ROTATE_RIGHT] == s
    assert g.decompose(T[s, ROTATE_RIGHT])[1] == 7
    up = T[s, LOOK_UP]
    assert g.decompose(up)[2] == 2 and T[up, LOOK_UP] == up and not C[up, LOOK_UP]
    assert g.decompose(T[s, LOOK_DOWN])[2] == 0
    assert T[s, DONE] == s
    # cells next to the obstacle cannot step into it: (0.75, 1.25) moving +x would enter it
    p = g.cell_index[1, 2]
    blocked = g.state(p, 0, 1)
    assert T[blocked, MOVE_AHEAD] == blocked and C[blocked, MOVE_AHEAD]
    assert g.cell_index[2, 2] == -1  # inside the obstacle: not a position


def test_diagonal_moves_do_not_cut_corners():
    # a thin wall piece leaves both cells free but blocks the diagonal between them
    g = StateGraph(box_room(2.0, 2.0, [(0.95, 0.95, 1.05, 1.05)]), NavigationConfig(grid_step=0.5, agent_radius=0.1))
    a, b = g.cell_index[1, 1], g.cell_index[2, 2]
    assert a >= 0 and b >= 0
    s = g.state(a, 1, 1)
    assert g.transitions[s, MOVE_AHEAD] == s


@pytest.mark.parametrize("step", [0.5, 0.25, 0.1])
def test_finer_grids_work(step):
    scene = Scene("bedroom", 3)
    coarse = scene.graph.num_positions
    g = StateGraph(scene.layout, NavigationConfig(grid_step=step))
    assert g.num_positions >= coarse * (0.5 / step) ** 2 * 0.6
    assert (g.transitions >= 0).all() and (g.transitions < g.num_states).all()


def test_bad_navigation_config_names_the_field():
    with pytest.raises(ValueError, match="navigation.grid_step"):
        NavigationConfig(grid_step=0.0)
    with pytest.raises(ValueError, match="navigation.pitches"):
        NavigationConfig(pitches=(30.0, 0.0))


def _brute_force(transitions, goal, start):
    seen = {start: 0}
    q = deque([start])
    while q:
        s = q.popleft()
        if goal[s]:
            return seen[s]
        for a in range(8):
            t = int(transitions[s, a])
            if t not in seen:
                seen[t] = seen[s] + 1
                q.append(t)
    return -1


def test_bfs_matches_brute_force_on_a_small_scene():
    g = StateGraph(box_room(3.0, 2.5, [(1.2, 0.0, 1.6, 1.6)]))
    rng = np.random.default_rng(0)
    goal = np.zeros(g.num_states, dtype=bool)
    goal[rng.choice(g.num_states, 3, replace=False)] = True
    dist = bfs_to_goal(g.transitions, goal)
    for s in range(g.num_states):
        assert dist[s] == _brute_force(g.transitions, goal, s)
    assert (dist[goal] == 0).all() and dist.max() > 5
