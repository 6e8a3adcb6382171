"""`ctxnav bench evaluation`: a full evaluation's wall time on one process and on every core
(`EvalConfig.workers`, what a reproduction's final evaluation uses), on the same episodes, with the
figures checked equal. The policy is an untrained ours_grid (grid only: no CNN features to compute),
so most episodes without Done run their 300 steps, the slow case."""

from __future__ import annotations

import os
import time

import torch

from ctxnav.evaluation import EvalConfig, EvaluationSuite
from ctxnav.experiment import ExperimentConfig, make_model
from ctxnav.models.policies import ModelConfig


def run(quick: bool = False) -> dict:
    experiment = ExperimentConfig(room_types=("bathroom",), model=ModelConfig(name="ours_grid"))
    episodes = 5 if quick else 50  # the reproduction's final evaluation: 50 per scene and target
    EvaluationSuite(experiment).episodes("known_scenes_known_targets", True)  # renders what the cache lacks,
    EvaluationSuite(experiment).episodes("unseen_scenes_known_targets", True)  # untimed
    torch.manual_seed(0)
    model = make_model(experiment)
    torch.set_num_threads(1)
    rows, figures = [], []
    for workers in sorted({1, os.cpu_count() or 1}):
        suite = EvaluationSuite(experiment, EvalConfig(episodes_per_pair=episodes, workers=workers, pictures=0))
        start = time.perf_counter()
        results = suite.evaluate(model)
        seconds = time.perf_counter() - start
        played = sum(modes[mode]["overall"]["episodes"] for modes in results.values() for mode in modes)
        rows.append({"workers": workers, "seconds": seconds, "episodes": played, "per_second": played / seconds})
        figures.append(results)
    return {
        "room_types": list(experiment.room_types),
        "model": experiment.model.name,
        "episodes_per_pair": episodes,
        "runs": rows,
        "speedup": rows[0]["seconds"] / rows[-1]["seconds"],
        "same_figures": all(f == figures[0] for f in figures),
    }


def table(result: dict) -> str:
    lines = [
        f"evaluation of an untrained {result['model']} on {', '.join(result['room_types'])}, the paper's three"
        f" splits with and without Done, {result['episodes_per_pair']} episodes per scene and target",
        f"{'workers':>7} {'seconds':>8} {'episodes':>8} {'episodes/s':>10}",
    ]
    for r in result["runs"]:
        lines.append(f"{r['workers']:>7} {r['seconds']:>8.1f} {r['episodes']:>8} {r['per_second']:>10.1f}")
    lines.append(f"speedup {result['speedup']:.2f}x; the same figures: {result['same_figures']}")
    return "\n".join(lines)
