"""The discrete state space: reachable grid positions, headings, camera pitches, and moves.

A state is (position, heading, pitch). Positions lie on a square lattice of `grid_step` metres
centred in the room; a position is *free* when a disc of the agent's radius around it touches no
obstacle footprint and no wall, and *reachable* when it is in the largest region of free
positions connected by moves. Headings are 8 directions 45 degrees apart (heading 0 looks along
+x, heading k along k*45 degrees counter-clockwise); diagonal headings move to the diagonal
cell. Pitches are camera tilts, e.g. (-30, 0, +30) degrees, positive looking up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ctxnav.world.geometry import point_rect_distance
from ctxnav.world.layout import AGENT_RADIUS, SceneLayout

ACTIONS = ("MoveAhead", "MoveBack", "MoveLeft", "MoveRight", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Done")
MOVE_AHEAD, MOVE_BACK, MOVE_LEFT, MOVE_RIGHT, ROTATE_LEFT, ROTATE_RIGHT, LOOK_UP, LOOK_DOWN, DONE = range(9)
HEADINGS = 8
# Lattice offsets for each heading: heading k looks k*45 degrees counter-clockwise from +x.
HEADING_STEPS = np.array([(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)])
SWEEP_SAMPLE = 0.05  # metres between collision samples along a move


@dataclass(frozen=True)
class NavigationConfig:
    """How the agent moves. Defaults are the paper's (section V-A)."""

    grid_step: float = 0.5  # metres between lattice positions (the paper also ran 0.25 and 0.1)
    pitches: tuple[float, ...] = (-30.0, 0.0, 30.0)  # camera tilts in degrees, positive up
    agent_radius: float = AGENT_RADIUS  # metres of clearance to furniture and walls

    def __post_init__(self) -> None:
        if not 0.05 <= self.grid_step <= 2.0:
            raise ValueError(f"navigation.grid_step must be in [0.05, 2.0] metres, got {self.grid_step}")
        if 0.0 not in self.pitches or list(self.pitches) != sorted(self.pitches):
            raise ValueError(f"navigation.pitches must be ascending and include 0, got {self.pitches}")
        if not 0.05 <= self.agent_radius <= 0.5:
            raise ValueError(f"navigation.agent_radius must be in [0.05, 0.5] metres, got {self.agent_radius}")


class StateGraph:
    """Reachable positions and the transition table T[state, action] -> next state.

    States are numbered position * (8 * P) + heading * P + pitch, P being the number of pitches.
    `collided[state, action]` is True where a move was blocked (the state stays the same).
    """

    def __init__(self, layout: SceneLayout, config: NavigationConfig = NavigationConfig()) -> None:
        self.config = config
        step = config.grid_step
        nx = int(np.floor(layout.width / step + 1e-9))
        ny = int(np.floor(layout.depth / step + 1e-9))
        x0 = (layout.width - (nx - 1) * step) / 2
        y0 = (layout.depth - (ny - 1) * step) / 2
        self.origin = (x0, y0)
        self.shape = (nx, ny)
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        cells = np.stack([ii.ravel(), jj.ravel()], axis=1)
        points = np.stack([x0 + cells[:, 0] * step, y0 + cells[:, 1] * step], axis=1)
        self._obstacles = layout.obstacles()
        self._room = (layout.width, layout.depth)
        free = self._clear(points)
        cell_of = -np.ones((nx, ny), dtype=np.int64)
        cell_of[cells[free, 0], cells[free, 1]] = np.arange(int(free.sum()))
        free_cells = cells[free]
        moves = self._moves(free_cells, cell_of, points[free])
        keep = self._largest_component(moves)
        # Renumber the reachable positions 0..n-1 in lattice order.
        new_index = -np.ones(len(free_cells), dtype=np.int64)
        new_index[keep] = np.arange(int(keep.sum()))
        self.cells = free_cells[keep]
        self.positions = points[free][keep]
        self.cell_index = -np.ones((nx, ny), dtype=np.int64)
        self.cell_index[self.cells[:, 0], self.cells[:, 1]] = np.arange(len(self.cells))
        move_to = moves[keep]
        self.move_to = np.where(move_to >= 0, new_index[np.maximum(move_to, 0)], -1)  # (N, 8) per direction
        self.num_pitches = len(config.pitches)
        self.level_pitch = config.pitches.index(0.0)
        self._build_transitions()

    # -- geometry ----------------------------------------------------------------------------
    def _clear(self, points: np.ndarray) -> np.ndarray:
        r = self.config.agent_radius
        w, d = self._room
        ok = (points[:, 0] >= r - 1e-9) & (points[:, 0] <= w - r + 1e-9)
        ok &= (points[:, 1] >= r - 1e-9) & (points[:, 1] <= d - r + 1e-9)
        if len(self._obstacles):
            ok &= point_rect_distance(points, self._obstacles).min(axis=1) >= r - 1e-9
        return ok

    def _moves(self, cells: np.ndarray, cell_of: np.ndarray, points: np.ndarray) -> np.ndarray:
        """For each free cell and each of the 8 lattice directions, the free cell reached or -1."""
        nx, ny = cell_of.shape
        out = -np.ones((len(cells), HEADINGS), dtype=np.int64)
        step = self.config.grid_step
        samples = max(2, int(np.ceil(step * np.sqrt(2) / SWEEP_SAMPLE)))
        ts = np.linspace(0.0, 1.0, samples)[1:-1]
        for k, (dx, dy) in enumerate(HEADING_STEPS):
            tx, ty = cells[:, 0] + dx, cells[:, 1] + dy
            inside = (tx >= 0) & (tx < nx) & (ty >= 0) & (ty < ny)
            target = np.full(len(cells), -1)
            target[inside] = cell_of[tx[inside], ty[inside]]
            ok = target >= 0
            if len(ts) and ok.any():
                # The whole swept segment must stay clear, so diagonal moves cannot cut corners.
                idx = np.nonzero(ok)[0]
                seg = points[idx, None, :] + ts[None, :, None] * np.array([dx, dy]) * step
                clear = self._clear(seg.reshape(-1, 2)).reshape(len(idx), len(ts)).all(axis=1)
                ok[idx[~clear]] = False
            out[ok, k] = target[ok]
        return out

    @staticmethod
    def _largest_component(moves: np.ndarray) -> np.ndarray:
        n = len(moves)
        label = -np.ones(n, dtype=np.int64)
        sizes = []
        for start in range(n):
            if label[start] >= 0:
                continue
            comp = len(sizes)
            label[start] = comp
            stack, size = [start], 0
            while stack:
                c = stack.pop()
                size += 1
                for nb in moves[c]:
                    if nb >= 0 and label[nb] < 0:
                        label[nb] = comp
                        stack.append(nb)
            sizes.append(size)
        if not sizes:
            return np.zeros(0, dtype=bool)
        return label == int(np.argmax(sizes))

    # -- states ------------------------------------------------------------------------------
    @property
    def num_positions(self) -> int:
        return len(self.positions)

    @property
    def num_states(self) -> int:
        return self.num_positions * HEADINGS * self.num_pitches

    def state(self, position: int, heading: int, pitch: int) -> int:
        return (position * HEADINGS + heading) * self.num_pitches + pitch

    def decompose(self, state: int | np.ndarray) -> tuple:
        """(position, heading, pitch) of a state id (or arrays of them)."""
        pitch = state % self.num_pitches
        rest = state // self.num_pitches
        return rest // HEADINGS, rest % HEADINGS, pitch

    @property
    def yaws(self) -> tuple[float, ...]:
        """The camera yaw of each heading, degrees from +x counter-clockwise."""
        return tuple(360.0 / HEADINGS * h for h in range(HEADINGS))

    def pose(self, state: int) -> tuple[float, float, float, float]:
        """(x, y, yaw degrees, pitch degrees) of a state."""
        p, h, t = self.decompose(state)
        x, y = self.positions[p]
        return float(x), float(y), self.yaws[h], self.config.pitches[t]

    def _build_transitions(self) -> None:
        s = np.arange(self.num_states)
        pos, head, pitch = self.decompose(s)
        t = np.tile(s[:, None], (1, len(ACTIONS)))
        collided = np.zeros_like(t, dtype=bool)
        for action, turn in ((MOVE_AHEAD, 0), (MOVE_BACK, 4), (MOVE_LEFT, 2), (MOVE_RIGHT, 6)):
            target = self.move_to[pos, (head + turn) % HEADINGS]
            blocked = target < 0
            t[:, action] = np.where(blocked, s, self.state(np.maximum(target, 0), head, pitch))
            collided[:, action] = blocked
        t[:, ROTATE_LEFT] = self.state(pos, (head + 1) % HEADINGS, pitch)
        t[:, ROTATE_RIGHT] = self.state(pos, (head - 1) % HEADINGS, pitch)
        t[:, LOOK_UP] = self.state(pos, head, np.minimum(pitch + 1, self.num_pitches - 1))
        t[:, LOOK_DOWN] = self.state(pos, head, np.maximum(pitch - 1, 0))
        self.transitions = t.astype(np.int32)
        self.collided = collided

    def level_states(self) -> np.ndarray:
        """States with the camera level: where episodes start."""
        s = np.arange(self.num_states)
        return s[self.decompose(s)[2] == self.level_pitch]
