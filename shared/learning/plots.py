"""Pictures of learning: learning and evaluation curves, trajectory maps (Fig. 5), context-grid heat maps (Fig. 4)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ctxnav.context.grid import build_grid, target_similarity
from ctxnav.world.preview import draw_boxes, top_down_map
from ctxnav.world.task import SearchEpisode

_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Line:
    """One curve of a `curve_image`: the point key it plots (0..1), its legend label and look."""

    key: str
    label: str
    colour: tuple[int, int, int]  # BGR
    thickness: int = 2
    dashed: bool = False  # tells apart lines that share a colour (a plot with more lines than colours)


TRAINING_LINES = (Line("success", "success", (60, 160, 60)), Line("spl", "SPL", (200, 90, 40)))


def _polyline(img: np.ndarray, points: np.ndarray, line: Line, dash: int = 8) -> None:
    """`points` joined in `line`'s look; a dashed line draws every other `dash` pixels of each segment."""
    if not line.dashed:
        cv2.polylines(img, [points.astype(np.int32)], False, line.colour, line.thickness, cv2.LINE_AA)
        return
    for a, b in zip(points[:-1].astype(float), points[1:].astype(float), strict=True):
        pieces = max(1, int(np.hypot(*(b - a)) // dash))
        for i in range(0, pieces, 2):
            p, q = a + (b - a) * i / pieces, a + (b - a) * (i + 1) / pieces
            cv2.line(img, tuple(p.astype(int)), tuple(q.astype(int)), line.colour, line.thickness, cv2.LINE_AA)


def curve_image(
    points: list[dict],
    title: str,
    lines: tuple[Line, ...] = TRAINING_LINES,
    x_key: str = "seconds",
    x_unit: tuple[float, str] = (60.0, "minutes"),
    width: int = 720,
    height: int = 360,
) -> np.ndarray:
    """BGR image of measures in 0..1 (`lines`) over `x_key`, ticked in `x_unit` (divisor, name):
    the training curve of `curve.jsonl` points over minutes, the evaluator's history over frames."""
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 60, 20, 40 + 18 * ((len(lines) + 2) // 3), 50
    w, h = width - left - right, height - top - bottom
    x_max = max(p[x_key] for p in points) or 1.0
    divisor, unit = x_unit

    def xy(x: float, v: float) -> tuple[int, int]:
        return int(left + w * x / x_max), int(top + h * (1.0 - v))

    for v in np.linspace(0, 1, 6):
        cv2.line(img, xy(0, v), xy(x_max, v), (225, 225, 225), 1)
        cv2.putText(img, f"{v:.1f}", (10, xy(0, v)[1] + 4), _FONT, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    span = x_max / divisor
    # at most 10 ticks, at 1, 2 or 5 times a power of ten of the unit
    step = min(m * 10.0**e for e in range(-1, 9) for m in (1, 2, 5) if span / (m * 10.0**e) <= 10)
    for m in np.arange(0, span + 1e-9, step):
        x = xy(m * divisor, 0)[0]
        cv2.putText(img, f"{m:g}", (x - 4, height - bottom + 18), _FONT, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.putText(img, unit, (width // 2 - 4 * len(unit), height - 12), _FONT, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + w, top + h), (120, 120, 120), 1)
    for k, line in enumerate(lines):
        drawn = np.array([xy(p[x_key], p[line.key]) for p in points if line.key in p], np.int32)
        if len(drawn):
            _polyline(img, drawn, line)
        lx, ly = left + (k % 3) * (w // 3), 40 + 18 * (k // 3)  # the legend, three to a row
        _polyline(img, np.array([(lx, ly - 4), (lx + 20, ly - 4)]), line, dash=4)
        cv2.putText(img, line.label, (lx + 26, ly), _FONT, 0.42, (40, 40, 40), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 22), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _goal_state(episode: SearchEpisode) -> int:
    """The end of a shortest path from the episode's start (follow the BFS distances down)."""
    dist = episode.target_map.distance
    transitions = episode.scene.graph.transitions
    state = episode.start
    while dist[state] > 0:
        state = min((int(transitions[state, a]) for a in range(8)), key=lambda s: dist[s] if dist[s] >= 0 else 10**9)
    return state


def trajectory_map(episode: SearchEpisode) -> np.ndarray:
    """The room from above with the cells the agent visited shaded by count, its start and the
    goal of a shortest path marked (the paper's Fig. 5)."""
    graph = episode.scene.graph
    positions = graph.decompose(np.array(episode.trajectory))[0]
    visits = {int(p): int(n) for p, n in zip(*np.unique(positions, return_counts=True))}
    start = graph.positions[graph.decompose(episode.start)[0]]
    goal = graph.positions[graph.decompose(_goal_state(episode))[0]]
    img = top_down_map(episode.scene, visits=visits, marks={"start": tuple(start), "goal": tuple(goal)})
    text = (
        f"{episode.target_map.target}: {episode.outcome or 'running'}, {episode.steps} steps"
        f" (shortest {episode.shortest})"
    )
    cv2.putText(img, text, (24, 16), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def grid_figure(episode: SearchEpisode, cosine: np.ndarray, size: int = 16) -> np.ndarray:
    """The view where the target's box was largest in the episode, with its boxes, beside the
    context grid it made (the paper's Fig. 4)."""
    scene, tmap = episode.scene, episode.target_map
    state = max(episode.trajectory, key=lambda s: tmap.area[s])
    boxes = scene.boxes(state)
    view = draw_boxes(scene.rgb(state), boxes, {tmap.class_id})
    rc = scene.config.render
    grid = build_grid(boxes, target_similarity(cosine, tmap.class_id), rc.width, rc.height, size)
    cell = max(1, view.shape[0] // size)
    heat = cv2.applyColorMap((grid * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    heat = cv2.resize(heat, (cell * size, cell * size), interpolation=cv2.INTER_NEAREST)
    for r, c in zip(*np.nonzero(grid)):
        cv2.putText(
            heat,
            f"{grid[r, c]:.2f}",
            (c * cell + 1, r * cell + cell // 2 + 3),
            _FONT,
            0.25,
            (255, 255, 255) if grid[r, c] < 0.6 else (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    pad = np.full((view.shape[0], 10, 3), 255, np.uint8)
    heat = np.vstack([heat, np.full((view.shape[0] - heat.shape[0], heat.shape[1], 3), 255, np.uint8)])
    out = np.hstack([view, pad, heat])
    cv2.putText(out, f"target {tmap.target}", (6, 14), _FONT, 0.45, (0, 0, 255), 1, cv2.LINE_AA)
    return out
