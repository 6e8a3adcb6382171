"""The paper's evaluation protocol (V-C, Table I) over the three splits, with and without Done.

- known scenes & known targets: the train scenes, the known targets;
- unseen scenes & known targets: the test scenes (25-29 by default), the known targets;
- unseen scenes & unseen targets: the test scenes, the unseen targets;
- (ours, optional) validation scenes & known targets: scenes 20-24, for choosing among weights
  without looking at the test scenes.

Each split runs a fixed, seeded episode list (`episodes_per_pair` per scene and target: a quick
size during training, the paper's 250 in full mode) with the paper's 300-step limit, once with
the Done signal and once without it (Table II). Results are plain data per split, mode and room
type, one entry per registered measure (`ctxnav.learning.measures`). A few episodes of each run
are drawn as trajectory maps (Fig. 5) and context-grid heat maps (Fig. 4).

The reports of an evaluation (what the evaluator service and `ctxnav eval` write): a JSON line per
evaluation (`results.jsonl`), the paper's Table I and II as markdown naming the evaluated model
(`table.md`), success and SPL per split over training (`history.png`), and, when choosing weights
on the validation scenes, the best weights so far (`best.pt`, a weights-only checkpoint).
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ctxnav.config import to_dict
from ctxnav.experiment import (
    AgentInputs,
    ExperimentConfig,
    build_scenes,
    load_inputs,
    make_model,
    make_sampler,
    make_vec,
)
from ctxnav.learning.checkpoint import Checkpoint, CheckpointError, read_checkpoint, write_checkpoint
from ctxnav.learning.evaluate import run_episodes
from ctxnav.learning.measures import MEASURES, summarize
from ctxnav.learning.plots import Line, curve_image, grid_figure, trajectory_map
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.progress import Progress
from ctxnav.storage import append_line, key_text, write_image, write_json, write_text
from ctxnav.world.scene import Scene
from ctxnav.world.task import SearchEpisode

log = logging.getLogger(__name__)

SPLITS = {  # name: (scene split, targets)
    "known_scenes_known_targets": ("train", "known"),
    "unseen_scenes_known_targets": ("test", "known"),
    "unseen_scenes_unseen_targets": ("test", "unseen"),
    "validation_scenes_known_targets": ("validation", "known"),  # ours: for choosing weights, not reporting
}
PAPER_SPLITS = tuple(SPLITS)[:3]  # Table I
VALIDATION = "validation_scenes_known_targets"
HEADLINE = "unseen_scenes_known_targets"  # the split that log lines show: generalising is the point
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
    known_scenes: int = 10  # train scenes per room type in the known-scenes split: the first of the pool
    # (the paper's 10), so a pool of hundreds is not all evaluated
    workers: int = 1  # processes playing the (split, mode) runs side by side, for an evaluation that has
    # the machine to itself (a reproduction's final one); the results do not depend on it

    def __post_init__(self) -> None:
        for name in self.splits:
            if name not in SPLITS:
                raise ValueError(f"eval.splits: unknown split {name!r}; allowed: {', '.join(SPLITS)}")
        if self.episodes_per_pair < 1:
            raise ValueError(f"eval.episodes_per_pair must be >= 1, got {self.episodes_per_pair}")
        if self.known_scenes < 1:
            raise ValueError(f"eval.known_scenes must be >= 1, got {self.known_scenes}")
        if self.workers < 1:
            raise ValueError(f"eval.workers must be >= 1, got {self.workers}")


def evaluation_key(model: nn.Module, experiment: ExperimentConfig, config: EvalConfig) -> dict:
    """What decides an evaluation's episodes and how they play out: the weights (a digest of every
    tensor), the experiment, and the episode settings (not the workers or pictures, which change nothing)."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    episodes = {k: v for k, v in to_dict(config).items() if k not in ("workers", "pictures", "splits", "done_modes")}
    return {"weights_sha256": digest.hexdigest(), "experiment": to_dict(experiment), "episodes": episodes}


class RunStore:
    """Finished split-and-mode runs of one evaluation, a JSON file each in `folder`, keyed by `key`
    (`evaluation_key`), so a run saved for other weights or settings is never taken for this one."""

    def __init__(self, folder: str | Path, key: dict) -> None:
        self.folder = Path(folder)
        self.key = key_text(key)
        self.loaded = 0  # runs taken from the folder rather than played

    def _path(self, split: str, done: bool) -> Path:
        return self.folder / f"{split}-{'done' if done else 'no_done'}.json"

    def load(self, split: str, done: bool) -> list[EpisodeStats] | None:
        """The run's episodes if saved for this key; None if not saved, for another key, or unreadable."""
        path = self._path(split, done)
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
            if data["key"] != self.key:
                log.warning("%s was saved for other weights or settings: it will be played again", path)
                return None
            stats = [EpisodeStats(**episode) for episode in data["episodes"]]
            self.loaded += 1
            return stats
        except (OSError, ValueError, KeyError, TypeError) as e:
            log.warning("ignoring saved evaluation run %s (%s: %s): it will be played again", path, type(e).__name__, e)
            return None

    def save(self, split: str, done: bool, stats: list[EpisodeStats]) -> None:
        write_json(self._path(split, done), {"key": self.key, "episodes": [asdict(e) for e in stats]})


class EvaluationSuite:
    """Scenes and inputs for every split, built once; `evaluate(model)` runs them all."""

    def __init__(self, experiment: ExperimentConfig, config: EvalConfig = EvalConfig()) -> None:
        self.experiment = experiment
        self.config = config
        self._scenes: dict[str, tuple[list[Scene], AgentInputs]] = {}

    def _scene_set(self, which: str, stop: threading.Event | None = None) -> tuple[list[Scene], AgentInputs]:
        if which not in self._scenes:
            exp = self.experiment
            per_room = self.config.known_scenes if which == "train" else None
            scenes = build_scenes(exp, exp.scene_ids(which, per_room), stop)
            self._scenes[which] = (scenes, load_inputs(exp, scenes))
        return self._scenes[which]

    def _targets(self, which: str):
        exp = self.experiment
        if which == "known" and not isinstance(exp.targets, str):
            return exp.target_lists()  # the experiment trained on its own list: that is "known"
        return which

    def episodes(
        self, split: str, done: bool, stop: threading.Event | None = None
    ) -> tuple[list[SearchEpisode], AgentInputs]:
        """The fixed episode list of `split` with or without the Done signal (fresh, unplayed
        episodes: the same list every call) and the inputs of its scenes."""
        cfg = self.config
        scene_set, target_set = SPLITS[split]
        scenes, inputs = self._scene_set(scene_set, stop)
        task = replace(self.experiment.task, max_steps=cfg.max_steps, done_signal=done)
        sampler = make_sampler(self.experiment, scenes, task=task, targets=self._targets(target_set))
        sampler.rng = np.random.default_rng(cfg.seed)
        return sampler.fixed_episodes(cfg.episodes_per_pair, seed=cfg.seed), inputs

    def evaluate(
        self,
        model: nn.Module,
        out_dir: str | Path | None = None,
        tag: str = "",
        progress_seconds: float | None = None,
        stop: threading.Event | None = None,
        played: dict[str, dict[str, list[EpisodeStats]]] | None = None,
        parts: RunStore | None = None,
    ) -> dict:
        """{split: {"done" | "no_done": summary}} over the configured splits and modes.

        With `progress_seconds`, a status line per split and mode (episodes, rate, ETA) at most that
        often on stderr: a full evaluation takes minutes. `stop` set meanwhile raises `Stopped`.
        `played`, if given, receives every finished episode as {split: {mode: [EpisodeStats]}}
        (the reproduction's bootstrap intervals are over episodes). With `config.workers` > 1 the
        split-and-mode runs play in that many processes, to the same figures. With `parts`, each
        split-and-mode run is saved there as it finishes and one saved before is not played again:
        a killed evaluation goes on from its finished runs."""
        cfg = self.config
        runs = [(split, done) for split in cfg.splits for done in cfg.done_modes]
        played_runs = {run: stats for run in runs if parts is not None and (stats := parts.load(*run)) is not None}
        todo = [run for run in runs if run not in played_runs]

        def finished(run: tuple[str, bool], stats: list[EpisodeStats]) -> None:
            played_runs[run] = stats
            if parts is not None:
                parts.save(*run, stats)

        if cfg.workers > 1 and len(todo) > 1:
            if stop is not None:
                raise ValueError("eval.workers > 1 cannot be stopped mid-evaluation: use one worker")
            for run, stats in self._in_workers(model, todo, out_dir, tag, progress_seconds):
                finished(run, stats)
        else:
            for run in todo:
                finished(run, self._play(model, *run, out_dir, tag, progress_seconds, stop))
        results: dict[str, dict] = {}
        for split, done in runs:
            mode = "done" if done else "no_done"
            stats = played_runs[split, done]
            results.setdefault(split, {})[mode] = summarize(stats)
            if played is not None:
                played.setdefault(split, {})[mode] = stats
        return results

    def _play(
        self,
        model: nn.Module,
        split: str,
        done: bool,
        out_dir: str | Path | None,
        tag: str,
        progress_seconds: float | None,
        stop: threading.Event | None = None,
    ) -> list[EpisodeStats]:
        """One split in one mode: its fixed episodes played, a few of them drawn."""
        cfg = self.config
        episodes, inputs = self.episodes(split, done, stop)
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
        if out_dir is not None and cfg.pictures:
            self._pictures(
                Path(out_dir),
                f"{tag}{split}-{mode}",
                episodes[:: max(1, len(episodes) // cfg.pictures)][: cfg.pictures],
                inputs,
            )
        return stats

    def _in_workers(
        self, model: nn.Module, runs: list[tuple[str, bool]], out_dir, tag: str, progress_seconds: float | None
    ) -> Iterator[tuple[tuple[str, bool], list[EpisodeStats]]]:
        """The runs on `workers` spawned processes, each with its own copy of the model and of the scenes it
        needs, yielded as each finishes; the runs without Done (up to 300 steps an episode) first, so the
        last to finish is short. Each run is seeded on its own, so it plays exactly as it would here."""
        ordered = sorted(runs, key=lambda run: run[1])
        state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
        setup = (self.experiment, self.config, state)
        jobs = [(split, done, out_dir, tag, progress_seconds) for split, done in ordered]
        with mp.get_context("spawn").Pool(min(self.config.workers, len(jobs)), _start_worker, setup) as pool:
            yield from pool.imap_unordered(_worker_play, jobs)

    def _pictures(self, out: Path, name: str, episodes, inputs: AgentInputs) -> None:
        out.mkdir(parents=True, exist_ok=True)
        for k, ep in enumerate(episodes):
            write_image(out / f"{name}-{k}-trajectory.png", trajectory_map(ep))
            if inputs.cosine is not None:
                write_image(out / f"{name}-{k}-grid.png", grid_figure(ep, inputs.cosine))


_WORKER: tuple[EvaluationSuite, nn.Module] | None = None  # an evaluation worker process's suite and model


def _start_worker(experiment: ExperimentConfig, config: EvalConfig, state: dict) -> None:
    global _WORKER
    torch.set_num_threads(1)  # one process per core, as `ctxnav eval`
    model = make_model(experiment)
    model.load_state_dict(state)
    _WORKER = (EvaluationSuite(experiment, config), model)


def _worker_play(job: tuple) -> tuple[tuple[str, bool], list[EpisodeStats]]:
    split, done, out_dir, tag, progress_seconds = job
    suite, model = _WORKER
    return (split, done), suite._play(model, split, done, out_dir, tag, progress_seconds)


def markdown_table(results: dict, method: str, mode: str = "done") -> str:
    """The paper's Table I layout: per room type and their average, the measures that have a table
    column (SPL and success, in %), one row per split; `method` names the evaluated model."""
    columns = [m for m in MEASURES.values() if m.column]
    rooms = sorted({room for split in results.values() for room in split.get(mode, {}).get("rooms", {})})
    head = [f"{r} {m.column}" for r in rooms for m in columns] + [f"Average {m.column}" for m in columns]
    lines = ["| Eval. set | Method | " + " | ".join(head) + " |", "|" + " --- |" * (2 + len(head))]
    for split, modes in results.items():
        if mode not in modes:
            continue
        per_room = modes[mode]["rooms"]
        cells = []
        for r in rooms:
            cells += [f"{100 * per_room[r][m.name]:.1f}" if r in per_room else "-" for m in columns]
        for m in columns:  # Average: the mean over room types, as the paper's
            cells.append(f"{100 * np.mean([v[m.name] for v in per_room.values()]):.1f}" if per_room else "nan")
        lines.append(f"| {split.replace('_', ' ')} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def history_image(records: list[dict], title: str) -> np.ndarray:
    """The measures with a `thickness` (success thick, SPL thin) with the Done signal of every split
    over the frames learned, from the records of results.jsonl ({"frames", "results"}): how far it
    generalises as training goes on (the paper reports only the end point, Table I)."""
    drawn = [m for m in MEASURES.values() if m.thickness]
    points = [
        {"frames": r["frames"]}
        | {
            f"{split}/{m.name}": modes["done"]["overall"][m.name]
            for split, modes in r["results"].items()
            if "done" in modes
            for m in drawn
            if m.name in modes["done"]["overall"]
        }
        for r in records
    ]
    evaluated = {split for r in records for split in r["results"]}
    lines = tuple(
        Line(f"{split}/{m.name}", f"{split.replace('_', ' ')} {m.label}", colour, m.thickness)
        for split, colour in SPLIT_COLOURS.items()
        if split in evaluated
        for m in drawn
    )
    return curve_image(points, title, lines, x_key="frames", x_unit=(1e6, "million frames"), width=900, height=420)


def write_reports(out: Path, version: int, frames: int, results: dict, method: str) -> None:
    """Add an evaluation of `method`'s weights `version` to results.jsonl, rewrite table.md, and
    from the second evaluation on draw history.png."""
    out.mkdir(parents=True, exist_ok=True)
    record = {"version": version, "frames": frames, "time": time.time(), "method": method, "results": results}
    append_line(out / "results.jsonl", json.dumps(record))
    tables = [
        f"# Evaluation of {method}, weights version {version} ({frames} frames)",
        "",
        "## With the Done signal (paper Table I)",
        "",
        markdown_table(results, method, mode="done"),
        "",
        "## Without the Done signal (paper Table II)",
        "",
        markdown_table(results, method, mode="no_done"),
        "",
    ]
    write_text(out / "table.md", "\n".join(tables))
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line.strip()]
    if len(records) >= 2:  # a curve needs two evaluations
        write_image(out / "history.png", history_image(records, f"{method}: evaluations up to version {version}"))


BEST_FILE = "best.pt"


class BestWeights:
    """The weights with the best validation SPL so far, kept as a weights-only checkpoint that
    `ctxnav eval --checkpoint` reads. The score survives an evaluator restart (it is in the file)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.score = -1.0
        if path.exists():
            try:
                self.score = float(read_checkpoint(path).validation_spl)
            except (CheckpointError, TypeError) as e:  # unreadable or unscored: the next evaluation replaces it
                log.error("ignoring %s: %s: %s", path, type(e).__name__, e)

    def offer(self, score: float, model: nn.Module, experiment: ExperimentConfig, version: int, frames: int) -> bool:
        """Keep `model` (weights `version`, after `frames`) if `score` beats the best so far; True if it did."""
        if score <= self.score:
            return False
        checkpoint = Checkpoint(to_dict(experiment), model.state_dict(), version, frames, validation_spl=score)
        write_checkpoint(self.path, checkpoint)
        self.score = score
        log.info("version %d is the best on the validation scenes so far (SPL %.3f): %s", version, score, self.path)
        return True
