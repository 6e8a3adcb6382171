"""`ctxnav reproduce`: the paper's Tables I and II from one resumable command.

Each cell of the plan (`ctxnav.reproduce.plan`) is trained by the real cluster (`run_cluster`:
learner, actors, the evaluator with the validation scenes keeping `eval/best.pt`) in its own folder
`<run_dir>/cells/<row>/seed<k>/`, then its chosen weights are evaluated in full on the paper's
splits with and without Done, and the row result is written there (`result.json`, `episodes.npz`).

Resuming is by what is on disk: a cell with a result is skipped; a cell whose checkpoints stop short
of the budget is trained on from its newest checkpoint (the learner resumes it); a cell trained but
not evaluated is evaluated. Ctrl-C, SIGTERM or kill -9 at any moment lose at most the work since the
learner's last checkpoint and a half-done final evaluation (the services get SIGTERM when this
process dies, see `processes`). The report (`--report`) reads whatever results exist.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import time
from pathlib import Path

import torch

from ctxnav.config import merge, to_dict
from ctxnav.evaluation import (
    BEST_FILE,
    SPLITS,
    VALIDATION,
    BestWeights,
    EvalConfig,
    EvaluationSuite,
    RunStore,
    evaluation_key,
    write_reports,
)
from ctxnav.experiment import LEARNED, ExperimentConfig, make_model
from ctxnav.learning.chance import random_policy_expectation
from ctxnav.learning.checkpoint import Checkpoint, CheckpointDir, read_checkpoint
from ctxnav.models.features import precompute_features
from ctxnav.perception.learned import precompute_detections
from ctxnav.reproduce.plan import Cell, ReproduceConfig, evaluated_detector, plan_cells
from ctxnav.reproduce.report import render_report
from ctxnav.reproduce.results import OFFERED_FILE, RESULT_FILE, Played, machine, write_result
from ctxnav.services.launcher import ClusterConfig, run_cluster
from ctxnav.storage import write_json, write_text

PORT_WAIT_SECONDS = 60.0  # a previous cell's learner (killed with its launcher) may take this long to checkpoint
TRAIN_FILE = "train.json"  # a cell's accumulated training wall time, over resumes


def cell_folder(config: ReproduceConfig, cell: Cell) -> Path:
    return Path(config.run_dir) / "cells" / cell.row.name / f"seed{cell.seed}"


def cell_cluster(config: ReproduceConfig, cell: Cell) -> ClusterConfig:
    """The cluster that trains the cell: the evaluator on the validation scenes, at the plan's niceness."""
    return ClusterConfig(
        run=f"reproduce-{cell.row.name}-s{cell.seed}",
        run_dir=str(cell_folder(config, cell)),
        actors=config.actors,
        zenoh_port=config.zenoh_port,
        metrics_port=config.metrics_port,
        eval_every_frames=config.eval_every_frames,
        validation=True,
        eval_nice=config.eval_nice,
    )


def trained_frames(folder: Path) -> int:
    """Frames learned by the cell's newest resumable checkpoint (0: none)."""
    found = CheckpointDir(folder / "checkpoints").latest(resumable=True)
    return found[0].frames if found else 0


def _wait_port_free(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"port {port} is still taken after {timeout:.0f} s (another learner?)") from None
        time.sleep(1.0)


class PlanRunner:
    """Runs the cells in order, printing `cell i of n` progress with frames, frames/s and ETAs."""

    def __init__(self, config: ReproduceConfig, base: ExperimentConfig, command: str) -> None:
        self.config = config
        self.command = command
        self.cells = plan_cells(config, base)
        self.started = time.monotonic()

    def run(self) -> int:
        """0 when every cell has its result; 130 when interrupted (run the same command to resume)."""
        previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
        torch.set_num_threads(1)  # evaluations: small networks, and a waiting second thread costs 25x on a busy host
        try:
            self._precompute_inputs()
            for k, cell in enumerate(self.cells, 1):
                folder = cell_folder(self.config, cell)
                if (folder / RESULT_FILE).exists():
                    print(f"cell {k} of {len(self.cells)} ({cell.name}): done already", file=sys.stderr)
                    continue
                if cell.row.trains and not self._train(k, cell, folder):
                    print(f"cell {k} of {len(self.cells)} ({cell.name}) stopped before its budget:"
                          " run the same command again to resume it", file=sys.stderr)  # fmt: skip
                    return 130
                self._evaluate(k, cell, folder)
        except KeyboardInterrupt:
            print("\nreproduce: interrupted; run the same command again to resume", file=sys.stderr)
            return 130
        finally:
            signal.signal(signal.SIGTERM, previous)
        out = Path(self.config.run_dir) / "results.md"
        write_text(out, render_report(self.config.run_dir, out))
        print(f"every cell has its result; report in {out} (docs/results.md: ctxnav reproduce --report)")
        return 0

    def _precompute_inputs(self) -> None:
        """The CNN features and learned detections of every scene the unfinished cells train or evaluate
        on, computed first and in parallel: otherwise a cell's actors and evaluator would each render
        and compute them at its start."""
        features: dict[tuple, tuple[ExperimentConfig, set[tuple[str, int]]]] = {}
        detections: dict[tuple, set[tuple[str, int]]] = {}
        for cell in self.cells:
            if (cell_folder(self.config, cell) / RESULT_FILE).exists():
                continue
            # Evaluated with one experiment, trained with another where the detector or lattice differs
            # (a noise-trained row labels no scene it only trains on).
            uses = [(self._evaluated_experiment(cell), {SPLITS[split][0] for split in cell.row.splits})]
            if cell.row.trains:
                uses.append((cell.experiment, {"train", "validation"}))  # trained on; weights chosen on
            for exp, scene_sets in uses:
                scenes = {scene for which in sorted(scene_sets) for scene in exp.scene_ids(which)}
                if exp.model.spec.features:
                    features.setdefault((exp.world, exp.features), (exp, set()))[1].update(scenes)
                if exp.detector.startswith(LEARNED):
                    detections.setdefault((exp.world, exp.detector), set()).update(scenes)
        workers = os.cpu_count() or 1
        for exp, scenes in features.values():
            computed = precompute_features(sorted(scenes), exp.world, exp.features, workers=workers)
            print(f"reproduce: CNN features of {len(scenes)} scenes ready ({computed} computed now)", file=sys.stderr)
        for (world, detector), scenes in detections.items():
            computed = precompute_detections(sorted(scenes), world, detector[len(LEARNED) :], workers=workers)
            print(f"reproduce: detections of {len(scenes)} scenes ready ({computed} computed now)", file=sys.stderr)

    def _evaluated_experiment(self, cell: Cell) -> ExperimentConfig:
        """The cell's experiment at the lattice step and with the detector it is evaluated with."""
        experiment = merge(cell.experiment, {"detector": evaluated_detector(cell, self.config)})
        if cell.row.eval_grid_step is None:
            return experiment
        return merge(experiment, {"world": {"navigation": {"grid_step": cell.row.eval_grid_step}}})

    def _frames_left(self, after: int) -> int:
        """Training frames of the cells after the `after`-th that are not trained yet."""
        left = 0
        for cell in self.cells[after:]:
            if cell.row.trains and not (cell_folder(self.config, cell) / RESULT_FILE).exists():
                left += max(0, cell.frames - trained_frames(cell_folder(self.config, cell)))
        return left

    def _train(self, k: int, cell: Cell, folder: Path) -> bool:
        """Train the cell to its budget (resuming its checkpoints); True once it is there."""
        budget, n = cell.frames, len(self.cells)
        resumed = trained_frames(folder)
        if resumed >= budget:
            return True
        later = self._frames_left(k)
        print(f"cell {k} of {n} ({cell.name}): training {cell.row.label} from {resumed:,} of {budget:,} frames",
              file=sys.stderr)  # fmt: skip

        def status(metrics: dict[str, float]) -> str:
            frames = metrics.get("ctxnav_run_frames", resumed)  # the run's, over learner restarts
            fps = metrics.get("ctxnav_frames_per_second", 0.0)
            cell_eta = f"{(budget - frames) / fps:.0f}s" if fps > 0 else "?"
            plan_eta = f"{(budget - frames + later) / fps:.0f}s" if fps > 0 else "?"
            return (f"cell {k} of {n} ({cell.name}): frames {frames:,.0f}/{budget:,} ({100 * frames / budget:.1f}%)"
                    f" {fps:.0f} fps | ETA cell {cell_eta}, plan training {plan_eta} | version"
                    f" {metrics.get('ctxnav_weights_version', 0):.0f}")  # fmt: skip

        _wait_port_free(self.config.zenoh_port, PORT_WAIT_SECONDS)
        start = time.monotonic()
        try:
            if run_cluster(cell.experiment, cell_cluster(self.config, cell), status) != 0:
                raise SystemExit(f"reproduce: cell {cell.name} stopped on a child that kept dying (its log is above)")
        finally:
            spent = _train_seconds(folder) + time.monotonic() - start
            write_json(folder / TRAIN_FILE, {"seconds": spent})
        return trained_frames(folder) >= budget

    def _trained_folder(self, cell: Cell) -> Path:
        """The folder of the cell whose training gives this cell its weights (its own, or its source row's)."""
        if cell.row.weights_from is None:
            return cell_folder(self.config, cell)
        return Path(self.config.run_dir) / "cells" / cell.row.weights_from / f"seed{cell.seed}"

    def _weights(self, cell: Cell) -> Checkpoint | None:
        """The checkpoint whose weights the cell reports: the best on the validation scenes, once the
        final weights (which the evaluator may not have reached) were scored there too; none for Random."""
        if not cell.row.trains and cell.row.weights_from is None:
            return None
        folder = self._trained_folder(cell)
        best = BestWeights(folder / "eval" / BEST_FILE)
        if not (folder / OFFERED_FILE).exists():
            final, _ = CheckpointDir(folder / "checkpoints").latest(resumable=True)
            model = make_model(cell.experiment)
            model.load_state_dict(final.model)
            suite = EvaluationSuite(
                cell.experiment, EvalConfig(splits=(VALIDATION,), done_modes=(True,), seed=cell.seed)
            )
            print(f"{cell.name}: scoring the final weights on the validation scenes", file=sys.stderr)
            overall = suite.evaluate(model, progress_seconds=10.0)[VALIDATION]["done"]["overall"]
            best.offer(overall["spl"], model, cell.experiment, final.version, final.frames)
            write_json(folder / OFFERED_FILE, {"version": final.version, "frames": final.frames, "validation": overall})
        return read_checkpoint(best.path)

    def _evaluate(self, k: int, cell: Cell, folder: Path) -> None:
        """The full evaluation of the cell's weights; writes its row result."""
        checkpoint = self._weights(cell)
        experiment = self._evaluated_experiment(cell)
        model = make_model(experiment)
        if checkpoint is not None:
            model.load_state_dict(checkpoint.model)
        eval_config = EvalConfig(
            episodes_per_pair=self.config.episodes, splits=cell.row.splits, seed=0, workers=os.cpu_count() or 1
        )  # the cell's training is over: its final evaluation has every core
        suite = EvaluationSuite(experiment, eval_config)
        # each finished split and mode is kept, so a killed evaluation goes on from there
        parts = RunStore(folder / "final" / "runs", evaluation_key(model, experiment, eval_config))
        print(f"cell {k} of {len(self.cells)} ({cell.name}): evaluating {cell.row.label},"
              f" {self.config.episodes} episodes per scene and target", file=sys.stderr)  # fmt: skip
        start = time.monotonic()
        played: Played = {}
        results = suite.evaluate(
            model, folder / "final" / "pictures", progress_seconds=10.0, played=played, parts=parts
        )
        eval_seconds = time.monotonic() - start
        version, weights_frames = (checkpoint.version, checkpoint.frames) if checkpoint else (0, 0)
        write_reports(folder / "final", version, weights_frames, results, cell.row.label)
        trained_in = self._trained_folder(cell)
        frames, train_seconds = (trained_frames(trained_in), _train_seconds(trained_in)) if checkpoint else (0, 0.0)
        record = {
            "label": cell.row.label,
            "row": cell.row.name,
            "paper": cell.row.paper,
            "seed": cell.seed,
            "model": cell.row.model,
            "embedding": cell.row.embedding,
            "eval_grid_step": cell.row.eval_grid_step,
            "eval_detector": experiment.detector,
            "budget_frames": cell.experiment.learner.total_frames if checkpoint else 0,
            "frames": frames,
            "weights_version": version,
            "weights_frames": weights_frames,
            "train_seconds": train_seconds,
            "eval_seconds": eval_seconds,  # of the last start: runs saved by an earlier one are not counted
            "eval_runs_resumed": parts.loaded,
            "frames_per_second": frames / train_seconds if train_seconds > 0 else 0.0,
            "episodes_per_pair": self.config.episodes,
            "machine": machine(),
            "command": self.command,
            "experiment": to_dict(cell.experiment),
            "results": results,
        }
        if cell.row.model == "random":
            record["expected"] = self._expected(suite, cell)
        write_result(folder, record, played)
        print(f"cell {k} of {len(self.cells)} ({cell.name}): result in {folder / RESULT_FILE}"
              f" ({eval_seconds:.0f} s to evaluate; {time.monotonic() - self.started:.0f} s into the plan)",
              file=sys.stderr)  # fmt: skip

    @staticmethod
    def _expected(suite: EvaluationSuite, cell: Cell) -> dict:
        """The uniform policy's exact expectation per split, mode and room type, on the same episodes."""
        expected: dict = {}
        for split in cell.row.splits:
            for done in suite.config.done_modes:
                episodes, _ = suite.episodes(split, done)
                rooms = sorted({ep.scene.layout.room_type for ep in episodes})
                by_room = {
                    room: random_policy_expectation([ep for ep in episodes if ep.scene.layout.room_type == room])
                    for room in rooms
                }
                expected.setdefault(split, {})["done" if done else "no_done"] = {"rooms": by_room}
        return expected


def _train_seconds(folder: Path) -> float:
    path = folder / TRAIN_FILE
    return float(json.loads(path.read_text())["seconds"]) if path.exists() else 0.0
