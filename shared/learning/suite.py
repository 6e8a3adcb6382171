"""The paper's evaluation protocol (V-C, Table I) over the three splits, with and without Done.

- known scenes & known targets: the train scenes, the known targets;
- unseen scenes & known targets: the test scenes (25-29 by default), the known targets;
- unseen scenes & unseen targets: the test scenes, the unseen targets;
- (ours, optional) validation scenes & known targets: scenes 20-24, for choosing among weights
  without looking at the test scenes.

Each split runs a fixed, seeded episode list (`episodes_per_pair` per scene and target: a quick
size during training, the paper's 250 in full mode) with the paper's 300-step limit, once with
the Done signal and once without it (Table II). Results are plain data per split, mode and room
type; `markdown_table` lays them out like the paper's Table I. A few episodes of each run are
drawn as trajectory maps (Fig. 5) and context-grid heat maps (Fig. 4).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from torch import nn

from ctxnav.learning.evaluate import run_episodes, summarize
from ctxnav.learning.experiment import AgentInputs, ExperimentConfig, build_scenes, load_inputs, make_sampler, make_vec
from ctxnav.learning.plots import Line, curve_image, grid_figure, trajectory_map
from ctxnav.progress import Progress
from ctxnav.world.scene import Scene

SPLITS = {  # name: (scene split, targets)
    "known_scenes_known_targets": ("train", "known"),
    "unseen_scenes_known_targets": ("test", "known"),
    "unseen_scenes_unseen_targets": ("test", "unseen"),
    "validation_scenes_known_targets": ("validation", "known"),  # ours: for choosing weights, not reporting
}
PAPER_SPLITS = tuple(SPLITS)[:3]  # Table I
VALIDATION = "validation_scenes_known_targets"
PAPER_EPISODES = 250  # per (scene, target), paper V-B
SPLIT_COLOURS = {  # BGR, for the history picture
    "known_scenes_known_targets": (60, 160, 60),
    "unseen_scenes_known_targets": (200, 90, 40),
    "unseen_scenes_unseen_targets": (40, 40, 200),
    VALIDATION: (40, 160, 220),
}


@dataclass(frozen=True)
class EvalConfig:
    episodes_per_pair: int = 5  # quick evaluation during training; --full uses the paper's 250
    max_steps: int = 300  # paper V-B
    done_modes: tuple[bool, ...] = (True, False)  # with the Done signal (Table I) and without (Table II)
    splits: tuple[str, ...] = PAPER_SPLITS  # add VALIDATION to pick the best weights by unseen scenes
    seed: int = 0  # fixes the episode list and the policy's action sampling
    num_envs: int = 16
    pictures: int = 2  # episodes drawn per split and mode

    def __post_init__(self) -> None:
        for name in self.splits:
            if name not in SPLITS:
                raise ValueError(f"eval.splits: unknown split {name!r}; allowed: {', '.join(SPLITS)}")
        if self.episodes_per_pair < 1:
            raise ValueError(f"eval.episodes_per_pair must be >= 1, got {self.episodes_per_pair}")


class EvaluationSuite:
    """Scenes and inputs for every split, built once; `evaluate(model)` runs them all."""

    def __init__(self, experiment: ExperimentConfig, config: EvalConfig = EvalConfig()) -> None:
        self.experiment = experiment
        self.config = config
        self._scenes: dict[str, tuple[list[Scene], AgentInputs]] = {}

    def _scene_set(self, which: str) -> tuple[list[Scene], AgentInputs]:
        if which not in self._scenes:
            exp = self.experiment
            scenes = build_scenes(exp, exp.scene_ids(which))
            self._scenes[which] = (scenes, load_inputs(exp, scenes))
        return self._scenes[which]

    def _targets(self, which: str):
        exp = self.experiment
        if which == "known" and not isinstance(exp.targets, str):
            return exp.target_lists()  # the experiment trained on its own list: that is "known"
        return which

    def evaluate(
        self,
        model: nn.Module,
        out_dir: str | Path | None = None,
        tag: str = "",
        progress_seconds: float | None = None,
        stop: threading.Event | None = None,
    ) -> dict:
        """{split: {"done" | "no_done": summary}} over the configured splits and modes.

        With `progress_seconds`, a status line per split and mode (episodes, rate, ETA) at most that
        often on stderr: a full evaluation takes minutes. `stop` set meanwhile raises `Stopped`."""
        cfg = self.config
        results: dict[str, dict] = {}
        for split in cfg.splits:
            scene_set, target_set = SPLITS[split]
            scenes, inputs = self._scene_set(scene_set)
            results[split] = {}
            for done in cfg.done_modes:
                task = replace(self.experiment.task, max_steps=cfg.max_steps, done_signal=done)
                sampler = make_sampler(self.experiment, scenes, task=task, targets=self._targets(target_set))
                sampler.rng = np.random.default_rng(cfg.seed)
                episodes = sampler.fixed_episodes(cfg.episodes_per_pair, seed=cfg.seed)
                mode = "done" if done else "no_done"
                progress = (
                    None
                    if progress_seconds is None
                    else Progress(len(episodes), f"evaluating {split} ({mode})", "episodes", progress_seconds)
                )
                stats = run_episodes(
                    model,
                    episodes,
                    lambda src, n, i=inputs: make_vec(self.experiment, i, src, n),
                    num_envs=cfg.num_envs,
                    seed=cfg.seed,
                    progress=progress,
                    stop=stop,
                )
                results[split][mode] = summarize(stats)
                if out_dir is not None and cfg.pictures:
                    self._pictures(
                        Path(out_dir),
                        f"{tag}{split}-{mode}",
                        episodes[:: max(1, len(episodes) // cfg.pictures)][: cfg.pictures],
                        inputs,
                    )
        return results

    def _pictures(self, out: Path, name: str, episodes, inputs: AgentInputs) -> None:
        out.mkdir(parents=True, exist_ok=True)
        for k, ep in enumerate(episodes):
            cv2.imwrite(str(out / f"{name}-{k}-trajectory.png"), trajectory_map(ep))
            if inputs.cosine is not None:
                cv2.imwrite(str(out / f"{name}-{k}-grid.png"), grid_figure(ep, inputs.cosine))


def markdown_table(results: dict, method: str = "Ours", mode: str = "done") -> str:
    """SPL and success (in %) per room type and their average, one row per split (Table I)."""
    rooms = sorted({room for split in results.values() for room in split.get(mode, {}).get("rooms", {})})
    head = (
        "| Eval. set | Method | "
        + " | ".join(f"{r} SPL | {r} Success" for r in rooms)
        + " | Average SPL | Average Success |"
    )
    lines = [head, "|" + " --- |" * (2 + 2 * len(rooms) + 2)]
    for split, modes in results.items():
        if mode not in modes:
            continue
        per_room = modes[mode]["rooms"]
        cells = []
        for r in rooms:
            m = per_room.get(r)
            cells += [f"{100 * m['spl']:.1f}", f"{100 * m['success']:.1f}"] if m else ["-", "-"]
        spl = np.mean([per_room[r]["spl"] for r in per_room]) if per_room else float("nan")
        success = np.mean([per_room[r]["success"] for r in per_room]) if per_room else float("nan")
        lines.append(
            f"| {split.replace('_', ' ')} | {method} | "
            + " | ".join(cells)
            + f" | {100 * spl:.1f} | {100 * success:.1f} |"
        )
    return "\n".join(lines)


def history_image(records: list[dict], title: str) -> np.ndarray:
    """Success (thick) and SPL (thin) with the Done signal of every split over the frames learned,
    from the evaluator's results.jsonl records ({"frames", "results"}): how far it generalises as
    training goes on (the paper reports only the end point, Table I)."""
    points = [
        {"frames": r["frames"]}
        | {
            f"{split}/{measure}": modes["done"]["overall"][measure]
            for split, modes in r["results"].items()
            if "done" in modes
            for measure in ("success", "spl")
        }
        for r in records
    ]
    evaluated = {split for r in records for split in r["results"]}
    lines = tuple(
        Line(f"{split}/{measure}", f"{split.replace('_', ' ')} {label}", colour, thickness)
        for split, colour in SPLIT_COLOURS.items()
        if split in evaluated
        for measure, label, thickness in (("success", "success", 2), ("spl", "SPL", 1))
    )
    return curve_image(points, title, lines, x_key="frames", x_unit=(1e6, "million frames"), width=900, height=420)
