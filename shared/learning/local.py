"""`ctxnav train --local`: the learner core with in-process acting, for debugging and small runs.

Acting and learning alternate in one process: collect a rollout with the current weights
(policy lag 0), update, repeat, until the learner's frame budget is spent or time runs out.
A status line shows frames, frames/s, episodes, success, SPL and mean episode reward; the same
figures go to `curve.jsonl` in the run folder as a learning curve.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch

from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.evaluate import run_episodes, summarize
from ctxnav.learning.experiment import (
    ExperimentConfig,
    build_scenes,
    load_inputs,
    make_model,
    make_sampler,
    make_vec,
)  # fmt: skip
from ctxnav.learning.learner import Learner
from ctxnav.learning.plots import curve_image
from ctxnav.learning.vec_env import EpisodeStats
from ctxnav.progress import Progress
from ctxnav.world.task import SUCCESS, TaskConfig

STATS_WINDOW = 200  # recent episodes the progress figures average over


@dataclass
class TrainResult:
    frames: int
    seconds: float
    episodes: int
    curve: list[dict]
    final: dict | None  # summary of the final fixed evaluation, if one was run


def _window_stats(window: deque[EpisodeStats]) -> dict:
    if not window:
        return {"success": 0.0, "spl": 0.0, "reward": 0.0}
    return {
        "success": float(np.mean([e.outcome == SUCCESS for e in window])),
        "spl": float(np.mean([e.spl for e in window])),
        "reward": float(np.mean([e.total_reward for e in window])),
    }


def train_local(
    config: ExperimentConfig,
    run_dir: str | Path | None = None,
    max_seconds: float | None = None,
    log_interval: float = 10.0,
    eval_episodes: int = 0,
    stream=sys.stderr,
) -> TrainResult:
    """Train until `config.learner.total_frames` (or `max_seconds`); optionally evaluate at the
    end on `eval_episodes` fixed episodes per (scene, target) with the paper's 300-step limit."""
    torch.set_num_threads(1)  # small networks: one thread is fastest and leaves cores to others
    scenes = build_scenes(config)
    sampler = make_sampler(config, scenes)
    inputs = load_inputs(config, scenes)
    model = make_model(config, inputs)
    learner = Learner(model, config.learner)
    vec = make_vec(config, inputs, sampler.sample, config.num_envs)
    collector = RolloutCollector(vec, model, config.learner.rollout_length, seed=config.seed)
    out = Path(run_dir) if run_dir else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(asdict(config), indent=1, default=str))
    curve_file = open(out / "curve.jsonl", "w") if out else None  # noqa: SIM115 - closed below
    window: deque[EpisodeStats] = deque(maxlen=STATS_WINDOW)
    episodes, curve = 0, []
    start = last_log = time.monotonic()
    budget = config.learner.total_frames
    stats = None

    def report() -> None:
        elapsed = time.monotonic() - start
        point = {
            "frames": learner.frames,
            "seconds": round(elapsed, 2),
            "fps": learner.frames / elapsed,
            "episodes": episodes,
            **_window_stats(window),
            **({k: v for k, v in asdict(stats).items() if k != "frames"} if stats else {}),
        }
        curve.append(point)
        if curve_file:
            curve_file.write(json.dumps(point) + "\n")
            curve_file.flush()
        eta = (budget - learner.frames) / max(point["fps"], 1e-9)
        stream.write(
            f"frames {learner.frames}/{budget} ({100 * learner.frames / budget:.0f}%)"
            f" {point['fps']:.0f} fps | episodes {episodes} | success {100 * point['success']:.1f}%"
            f" spl {point['spl']:.3f} | reward {point['reward']:.2f} | ETA {eta:.0f}s\n"
        )
        stream.flush()

    try:
        while learner.frames < budget and (max_seconds is None or time.monotonic() - start < max_seconds):
            rollout, finished = collector.collect(learner.version)
            window.extend(finished)
            episodes += len(finished)
            stats = learner.update(rollout) or stats
            if time.monotonic() - last_log >= log_interval:
                last_log = time.monotonic()
                report()
        if not curve or curve[-1]["frames"] < learner.frames:
            report()  # the end, however it came
    finally:
        if curve_file:
            curve_file.close()
    final = None
    if eval_episodes:
        eval_task = replace(config.task, max_steps=TaskConfig().max_steps)
        eval_sampler = make_sampler(config, scenes, task=eval_task)
        episodes_list = eval_sampler.fixed_episodes(eval_episodes, seed=config.seed)
        results = run_episodes(
            model,
            episodes_list,
            lambda src, n: make_vec(config, inputs, src, n),
            num_envs=config.num_envs,
            seed=config.seed,
            progress=Progress(len(episodes_list), "final evaluation", "episodes", log_interval, stream),
        )
        final = summarize(results)
        if out:
            (out / "final_eval.json").write_text(json.dumps(final, indent=1))
    if out:
        torch.save(model.state_dict(), out / "model.pt")
        if curve:
            title = f"{config.model.name}: {', '.join(s.name for s in scenes)}"
            cv2.imwrite(str(out / "curve.png"), curve_image(curve, title))
    return TrainResult(learner.frames, time.monotonic() - start, episodes, curve, final)
