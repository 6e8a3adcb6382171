"""The evaluator service: follows the learner's weights and keeps reporting how well they search.

Every `every_frames` learned frames it runs the evaluation suite (the paper's three splits, with
and without Done, on a fixed seeded episode list) and reports per split and room type every
registered measure (success, SPL, lost- and done-failure rates, episode length, ...), as
Prometheus gauges and as the reports of `ctxnav.evaluation` (results.jsonl, table.md naming the
model, history.png, trajectory maps and grid heat maps of a few episodes in `pictures/v<version>/`).
It also publishes each result on the run's evaluation key, which the learner reads. With
`validation` it also runs the validation scenes and keeps the weights that score best there as
`best.pt`, for `ctxnav eval --checkpoint`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import torch
import zenoh

from ctxnav import wire
from ctxnav.evaluation import (
    BEST_FILE,
    HEADLINE,
    PAPER_EPISODES,
    PAPER_SPLITS,
    VALIDATION,
    BestWeights,
    EvalConfig,
    EvaluationSuite,
    write_reports,
)
from ctxnav.experiment import make_model
from ctxnav.learning.evaluate import Stopped
from ctxnav.learning.measures import summary_text
from ctxnav.metrics import EvaluatorMetrics
from ctxnav.service import Follower, FollowerConfig

PROGRESS_SECONDS = 30.0  # an evaluation's status line in the log at most this often


@dataclass(frozen=True)
class EvaluatorServiceConfig(FollowerConfig):
    metrics_port: int = 9102  # the /metrics port; 0: any free port
    every_frames: int = 500_000  # learned frames between evaluations
    episodes_per_pair: int = 5  # episodes per scene and target (quick; `full` uses the paper's 250)
    full: bool = False  # the paper's 250 episodes per scene and target
    out_dir: str = "runs/default/eval"  # results.jsonl, table.md, history.png, pictures/ (and best.pt)
    validation: bool = False  # also evaluate the validation scenes (20-24) and keep the weights that score the best
    # SPL there as <out_dir>/best.pt: the last weights are not the best once training overfits its scenes

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.every_frames < 1 or self.episodes_per_pair < 1:
            raise ValueError("evaluator every_frames and episodes_per_pair must be >= 1")


class EvaluatorService(Follower):
    name = "evaluator"
    config: EvaluatorServiceConfig
    metrics: EvaluatorMetrics

    def __init__(self, config: EvaluatorServiceConfig = EvaluatorServiceConfig()) -> None:
        super().__init__(config, EvaluatorMetrics())

    def describe(self, session: zenoh.Session) -> str:
        return f"evaluator of run {self.config.run!r}; reports in {self.config.out_dir}"

    def work(self, session: zenoh.Session) -> None:
        cfg = self.config
        experiment = self.join(session)
        if experiment is None:
            return
        publisher = wire.declare_publisher(session, self.keys.evaluation)
        torch.set_num_threads(1)
        episodes = PAPER_EPISODES if cfg.full else cfg.episodes_per_pair
        splits = (*PAPER_SPLITS, VALIDATION) if cfg.validation else PAPER_SPLITS
        suite = EvaluationSuite(experiment, EvalConfig(episodes_per_pair=episodes, seed=experiment.seed, splits=splits))
        model = make_model(experiment)
        out = Path(cfg.out_dir)
        best = BestWeights(out / BEST_FILE) if cfg.validation else None
        deadline, last_frames = self.deadline(), None
        while self.keep_going(deadline):
            message = self.take_weights()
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
                    out / "pictures" / f"v{message.version}",
                    progress_seconds=PROGRESS_SECONDS,
                    stop=self.stopping,
                )
            except Stopped:
                self.log.info("stopped while evaluating version %d: that evaluation is not reported", message.version)
                return
            last_frames = message.frames
            # best.pt first: whoever sees this evaluation's reports or messages finds its weights kept
            if best is not None:
                best.offer(
                    results[VALIDATION]["done"]["overall"]["spl"], model, experiment, message.version, message.frames
                )
            self.metrics.report(results)
            write_reports(out, message.version, message.frames, results, experiment.model.name)
            for split, modes in results.items():
                publisher.put(wire.encode_evaluation(message.version, message.frames, split, modes))
            headline = results.get(HEADLINE, {}).get("done", {}).get("overall", {})
            self.log.info(
                "evaluated version %d (%d frames) in %.0f s: %s: %s",
                message.version,
                message.frames,
                time.monotonic() - t0,
                HEADLINE.replace("_", " "),
                summary_text(headline),
            )
