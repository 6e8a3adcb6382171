"""`ctxnav train`: the learner core with in-process acting, for debugging and small runs (the
distributed run of the same learner is `ctxnav cluster`).

Acting and learning alternate in one process: collect a rollout with the current weights
(policy lag 0), update, repeat, until the learner's frame budget is spent or time runs out.
A status line shows frames, frames/s, episodes and every registered measure over the recent
episodes; the same figures go to `curve.jsonl` in the run folder as a learning curve. The final
weights are a checkpoint in the one format (`<run dir>/checkpoints/`), which `ctxnav eval
--checkpoint` evaluates like the cluster's.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch

from ctxnav.config import to_dict
from ctxnav.experiment import ExperimentConfig, build_agent, build_scenes, make_sampler, make_vec
from ctxnav.learning.checkpoint import CheckpointDir
from ctxnav.learning.evaluate import run_episodes
from ctxnav.learning.learner import Learner
from ctxnav.learning.measures import measure_all, summarize, summary_text
from ctxnav.learning.plots import curve_image
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.progress import Progress
from ctxnav.storage import append_line, write_image, write_json, write_text
from ctxnav.world.task import TaskConfig

STATS_WINDOW = 200  # recent episodes the progress figures average over


@dataclass
class TrainResult:
    frames: int
    seconds: float
    episodes: int
    curve: list[dict]
    final: dict | None  # summary of the final fixed evaluation, if one was run
    checkpoint: Path | None  # the final weights, if a run folder was given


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
    agent = build_agent(config)
    model, inputs = agent.model, agent.inputs
    learner = Learner(model, config.learner)
    out = Path(run_dir) if run_dir else None
    if out:
        write_json(out / "config.json", to_dict(config))
        write_text(out / "curve.jsonl", "")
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
            **(measure_all(window) if window else {}),  # over the last STATS_WINDOW episodes
            "episodes": episodes,  # finished so far
            **({k: v for k, v in asdict(stats).items() if k != "frames"} if stats else {}),
        }
        curve.append(point)
        if out:
            append_line(out / "curve.jsonl", json.dumps(point))
        eta = (budget - learner.frames) / max(point["fps"], 1e-9)
        stream.write(
            f"frames {learner.frames}/{budget} ({100 * learner.frames / budget:.0f}%)"
            f" {point['fps']:.0f} fps | episodes {episodes} | {summary_text(point) or 'none finished yet'}"
            f" | ETA {eta:.0f}s\n"
        )
        stream.flush()

    while learner.frames < budget and (max_seconds is None or time.monotonic() - start < max_seconds):
        rollout, finished = agent.collector.collect(learner.version)
        window.extend(finished)
        episodes += len(finished)
        stats = learner.update(rollout) or stats
        if time.monotonic() - last_log >= log_interval:
            last_log = time.monotonic()
            report()
    if not curve or curve[-1]["frames"] < learner.frames:
        report()  # the end, however it came
    final = None
    if eval_episodes:
        eval_task = replace(config.task, max_steps=TaskConfig().max_steps)
        scenes = build_scenes(config)  # every train scene, not just the pool's working set
        for scene in scenes:
            inputs.add_scene(scene)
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
            write_json(out / "final_eval.json", final)
    checkpoint = None
    if out:
        checkpoint = CheckpointDir(out / "checkpoints").save(learner.checkpoint(to_dict(config)))
        if curve:
            title = f"{config.model.name}: {len(config.scene_ids())} train scenes ({', '.join(config.room_types)})"
            write_image(out / "curve.png", curve_image(curve, title))
    return TrainResult(learner.frames, time.monotonic() - start, episodes, curve, final, checkpoint)
