"""Frames and videos of recorded episodes (`ctxnav.replay`): what the viewer page shows and exports.

A frame is the paper's two pictures side by side at one step: the first-person view with its boxes
beside the context grid they make for the target (`grid_figure`, Fig. 4), and the room from above
with the cells visited so far shaded and the agent's place and heading drawn (`trajectory_map`,
Fig. 5), over a caption line (step, action, outcome). An episode of n steps has n + 1 frames: the
start, then one after each action. Videos are MP4 (opencv's `mp4v`) or GIF (imageio).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np

from ctxnav.learning.plots import grid_figure, trajectory_map
from ctxnav.replay import EpisodeAt, Replayed
from ctxnav.world.navigation import ACTIONS, HEADING_STEPS
from ctxnav.world.preview import MAP_PIXELS_PER_METRE
from ctxnav.world.scene import Scene

FPS = 4  # frames a second: slow enough to follow each step
VIDEO_SUFFIXES = (".mp4", ".gif")
MAP_PAD = 20  # pixels around the room in `top_down_map`'s picture
CAPTION = 26  # pixels of the caption line
MIN_HEIGHT = 300  # smaller renders are scaled up to this, so that the map and captions stay legible
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def draw_agent(img: np.ndarray, scene: Scene, state: int) -> np.ndarray:
    """`img`, a `top_down_map` of `scene`, with the agent drawn at `state`: a disc and its heading."""
    position, heading, _ = scene.graph.decompose(state)
    x, y = scene.graph.positions[position]
    s = MAP_PIXELS_PER_METRE
    centre = np.array([MAP_PAD + x * s, img.shape[0] - MAP_PAD - y * s])
    dx, dy = HEADING_STEPS[heading] / np.hypot(*HEADING_STEPS[heading])
    tip = centre + np.array([dx, -dy]) * 0.35 * s  # image y points down
    cv2.circle(img, tuple(int(v) for v in centre), 8, (0, 120, 255), -1)
    cv2.arrowedLine(img, tuple(int(v) for v in centre), tuple(int(v) for v in tip), (0, 60, 200), 3, tipLength=0.4)
    return img


def episode_frame(at: EpisodeAt, cosine: np.ndarray, title: str = "") -> np.ndarray:
    """The BGR frame of an episode after `at.steps` steps (the same size at every step)."""
    left = grid_figure(at, cosine)
    right = draw_agent(trajectory_map(at), at.scene, at.state)
    h = max(left.shape[0], MIN_HEIGHT)
    left, right = (cv2.resize(img, (round(img.shape[1] * h / img.shape[0]), h), interpolation=cv2.INTER_AREA)
                   for img in (left, right))  # fmt: skip
    body = np.hstack([left, np.full((h, 10, 3), 255, np.uint8), right])
    caption = np.full((CAPTION, body.shape[1], 3), 255, np.uint8)
    action = "start" if at.action is None else ACTIONS[at.action]
    text = f"{title}  step {at.steps}: {action}" + (f"  -> {at.outcome}" if at.outcome else "")
    cv2.putText(caption, text.strip(), (6, 18), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    frame = np.vstack([body, caption])
    # Even sides: MP4 encoders halve the colour planes.
    return np.pad(frame, ((0, frame.shape[0] % 2), (0, frame.shape[1] % 2), (0, 0)), constant_values=255)


def episode_frames(episode: Replayed, cosine: np.ndarray, title: str = "") -> Iterator[np.ndarray]:
    """Every frame of a recorded episode, its start first: `episode.steps + 1` of them."""
    for t in range(episode.steps + 1):
        yield episode_frame(episode.at(t), cosine, title)


def write_video(path: str | Path, frames: Iterable[np.ndarray], fps: float = FPS) -> Path:
    """BGR frames of one size as an MP4 or GIF (by the suffix), written atomically."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"cannot write video {str(path)!r}: use a name ending in {' or '.join(VIDEO_SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=suffix)
    os.close(fd)
    try:
        if suffix == ".gif":
            import imageio.v3 as iio

            rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in frames]
            iio.imwrite(tmp, np.stack(rgb), extension=".gif", duration=1000 / fps, loop=0)
        else:
            _write_mp4(tmp, frames, fps)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _write_mp4(path: str, frames: Iterable[np.ndarray], fps: float) -> None:
    writer = None
    try:
        for frame in frames:
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
                if not writer.isOpened():
                    raise RuntimeError("opencv could not open an MP4 writer (mp4v)")
            writer.write(frame)
    finally:
        if writer is not None:
            writer.release()
    if writer is None:
        raise ValueError("a video needs at least one frame")
