"""The evaluator service: follows the learner's weights and keeps reporting how well they search.

Every `every_frames` learned frames it runs the evaluation suite (the paper's three splits, with
and without Done, on a fixed seeded episode list) and reports per split and room type: success,
SPL, lost- and done-failure rates and mean episode length, as Prometheus gauges, as JSON lines
(`results.jsonl`), as a markdown table laid out like the paper's Table I (`table.md`), as a
picture of success and SPL per split over the frames learned (`history.png`), and as trajectory
maps and grid heat maps of a few episodes (`pictures/v<version>/`). It also publishes
each result on the run's evaluation key. With `validation` it also runs the validation scenes and
keeps the weights that score best there as `best.pt`, for `ctxnav eval --checkpoint`.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import torch

from ctxnav import wire
from ctxnav.config import to_dict
from ctxnav.learning.checkpoint import save_atomically
from ctxnav.learning.evaluate import Stopped
from ctxnav.learning.experiment import ExperimentConfig, make_model, with_local_cache
from ctxnav.learning.suite import (
    PAPER_EPISODES,
    PAPER_SPLITS,
    VALIDATION,
    EvalConfig,
    EvaluationSuite,
    history_image,
    markdown_table,
)
from ctxnav.lifecycle import serve_until_signal
from ctxnav.metrics import Metrics

PROGRESS_SECONDS = 30.0  # an evaluation's status line in the log at most this often

log = logging.getLogger("ctxnav.evaluator")


@dataclass(frozen=True)
class EvaluatorServiceConfig:
    run: str = "default"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_config: str | None = None  # a Zenoh json5 file (TLS, access control); `connect` overrides its endpoints
    cache_dir: str | None = (
        None  # scene caches on this host; None: $CTXNAV_CACHE or ~/.cache/ctxnav (not the learner's)
    )
    metrics_address: str = "127.0.0.1"
    metrics_port: int = 9102
    every_frames: int = 500_000  # learned frames between evaluations
    episodes_per_pair: int = 5  # quick; `full` uses the paper's 250
    full: bool = False
    out_dir: str = "runs/default/eval"
    # Also evaluate the validation scenes (20-24) and keep the weights that score the best SPL there
    # as <out_dir>/best.pt: the last weights are not the best once training overfits its scenes.
    validation: bool = False
    max_seconds: float | None = None
    query_timeout: float = 5.0

    def __post_init__(self) -> None:
        wire.check_name("evaluator.run", self.run)
        if self.every_frames < 1 or self.episodes_per_pair < 1:
            raise ValueError("evaluator every_frames and episodes_per_pair must be >= 1")


def report(metrics: Metrics, results: dict) -> None:
    """Evaluation results as the ctxnav_eval_* gauges (per split, room type and Done mode)."""
    for split, modes in results.items():
        for mode, summary in modes.items():
            done = "true" if mode == "done" else "false"
            for room, m in {"all": summary["overall"], **summary["rooms"]}.items():
                if not m.get("episodes"):
                    continue
                for measure, key in (
                    ("success", "success"),
                    ("spl", "spl"),
                    ("lost_failure", "lost_failure"),
                    ("done_failure", "done_failure"),
                    ("episode_length", "mean_length"),
                ):
                    metrics.eval[measure].labels(split, room, done).set(m[key])


def write_reports(out: Path, version: int, frames: int, results: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.jsonl", "a") as f:
        f.write(json.dumps({"version": version, "frames": frames, "time": time.time(), "results": results}) + "\n")
    tables = [
        f"# Evaluation of weights version {version} ({frames} frames)",
        "",
        "## With the Done signal (paper Table I)",
        "",
        markdown_table(results, mode="done"),
        "",
        "## Without the Done signal (paper Table II)",
        "",
        markdown_table(results, mode="no_done"),
        "",
    ]
    tmp = out / "table.md.tmp"
    tmp.write_text("\n".join(tables))
    tmp.replace(out / "table.md")
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines() if line.strip()]
    if len(records) >= 2:  # a curve needs two evaluations
        cv2.imwrite(str(out / "history.png"), history_image(records, f"evaluations up to version {version}"))


BEST_FILE = "best.pt"


class BestWeights:
    """The weights with the best validation SPL so far, kept as a checkpoint-like file that
    `ctxnav eval --checkpoint` reads. The score survives an evaluator restart (it is in the file)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.score = -1.0
        if path.exists():
            try:
                self.score = float(torch.load(path, map_location="cpu", weights_only=True)["validation_spl"])
            except Exception as e:  # unreadable: the next evaluation replaces it
                log.error("ignoring %s: %s: %s", path, type(e).__name__, e)

    def offer(
        self, score: float, model: torch.nn.Module, experiment: ExperimentConfig, weights: wire.WeightsMessage
    ) -> bool:
        """Keep `model` if `score` beats the best so far; True if it did."""
        if score <= self.score:
            return False
        state = {
            "model": model.state_dict(),
            "config": to_dict(experiment),
            "version": weights.version,
            "frames": weights.frames,
            "validation_spl": score,
        }
        save_atomically(state, self.path)
        self.score = score
        log.info(
            "version %d is the best on the validation scenes so far (SPL %.3f): %s", weights.version, score, self.path
        )
        return True


class EvaluatorService:
    def __init__(self, config: EvaluatorServiceConfig = EvaluatorServiceConfig()) -> None:
        self.config = config
        self.keys = wire.Keys(config.run)
        self.metrics = Metrics("evaluator")
        self.drops = wire.DropCounter(log, self.metrics.count_drop)
        self.stopping = threading.Event()
        self.weights = wire.Latest()

    def _take(self) -> wire.WeightsMessage | None:
        payload = self.weights.take()
        if payload is None:
            return None
        try:
            return wire.decode_weight_arrays(payload)
        except wire.WireError as e:
            self.drops.drop(wire.WEIGHTS, e)
            return None

    def run(self) -> int:
        cfg = self.config
        port = self.metrics.serve(cfg.metrics_port, cfg.metrics_address)
        session = wire.open_session(connect=cfg.connect, config_file=cfg.zenoh_config, stop=self.stopping)
        if session is None:
            return 0  # asked to stop before a client-mode session could open
        log.info(
            "evaluator of run %r; metrics on http://%s:%d/metrics; reports in %s",
            cfg.run,
            cfg.metrics_address,
            port,
            cfg.out_dir,
        )
        try:
            joined = wire.join_run(session, self.keys, self.stopping, self.drops, cfg.query_timeout)
            if joined is None:
                return 0
            experiment, weights = joined
            self.weights = wire.Latest(weights)
            subscriber = session.declare_subscriber(self.keys.weights, self.weights.put)
            publisher = wire.declare_publisher(session, self.keys.evaluation)
            self._follow(with_local_cache(experiment, cfg.cache_dir), publisher)
            subscriber.undeclare()
        finally:
            session.close()
        return 0

    def _follow(self, experiment: ExperimentConfig, publisher) -> None:
        cfg = self.config
        torch.set_num_threads(1)
        episodes = PAPER_EPISODES if cfg.full else cfg.episodes_per_pair
        splits = (*PAPER_SPLITS, VALIDATION) if cfg.validation else PAPER_SPLITS
        suite = EvaluationSuite(experiment, EvalConfig(episodes_per_pair=episodes, seed=experiment.seed, splits=splits))
        model = make_model(experiment)
        best = BestWeights(Path(cfg.out_dir) / BEST_FILE) if cfg.validation else None
        start, last_frames = time.monotonic(), None
        while not self.stopping.is_set():
            if cfg.max_seconds is not None and time.monotonic() - start >= cfg.max_seconds:
                return
            message = self._take()
            if message is None or (last_frames is not None and message.frames < last_frames + cfg.every_frames):
                self.stopping.wait(0.5)
                continue
            model.load_state_dict(wire.weights_state_dict(message))
            self.metrics.weights_version.set(message.version)
            t0 = time.monotonic()
            try:
                # A half-done evaluation is worth nothing, and finishing one can take minutes (the
                # launcher kills what has not stopped 60 s after SIGTERM): stop checks every step.
                results = suite.evaluate(
                    model,
                    Path(cfg.out_dir) / "pictures" / f"v{message.version}",
                    progress_seconds=PROGRESS_SECONDS,
                    stop=self.stopping,
                )
            except Stopped:
                log.info("stopped while evaluating version %d: that evaluation is not reported", message.version)
                return
            last_frames = message.frames
            report(self.metrics, results)
            write_reports(Path(cfg.out_dir), message.version, message.frames, results)
            for split, modes in results.items():
                publisher.put(wire.encode_evaluation(message.version, message.frames, split, modes))
            if best is not None:
                best.offer(results[VALIDATION]["done"]["overall"]["spl"], model, experiment, message)
            done = results.get("unseen_scenes_known_targets", {}).get("done", {}).get("overall", {})
            log.info(
                "evaluated version %d (%d frames) in %.0f s: unseen scenes, known targets: success %.1f%%, SPL %.3f",
                message.version,
                message.frames,
                time.monotonic() - t0,
                100 * done.get("success", 0.0),
                done.get("spl", 0.0),
            )

    def stop(self, *_: object) -> None:
        self.stopping.set()


def serve(config: EvaluatorServiceConfig) -> int:
    return serve_until_signal(EvaluatorService(config))
