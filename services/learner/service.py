"""The learner service: the one stateful process of a run.

It listens on the run's rendezvous endpoint, receives rollouts from any number of actors into a
bounded inbox (full: the oldest is dropped and counted), decodes and validates them on its own
thread, applies the learner core's update (V-trace corrected, stale rollouts dropped), broadcasts
versioned weights every few updates, answers late joiners' weights and config queries, counts
live actors by their liveliness tokens, logs the evaluator's reports and exports their latest
figures (so one scrape of the learner shows the run's quality), checkpoints atomically every so
often and on SIGTERM, and on start resumes from the newest valid checkpoint with version and
frames continuing. A checkpoint that cannot be written (a full disk, a read-only folder) is logged and
counted while training goes on; the previous one stays intact. Weights versions come from a lease
(`CheckpointDir.lease_versions`) so that they never go back, even after a kill -9.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import dataclass

import zenoh

from ctxnav import wire
from ctxnav.config import to_dict
from ctxnav.evaluation import HEADLINE
from ctxnav.experiment import ExperimentConfig, make_model, model_config
from ctxnav.learning.checkpoint import CheckpointDir
from ctxnav.learning.learner import Learner
from ctxnav.learning.measures import summary_text
from ctxnav.learning.rollout import concatenate
from ctxnav.metrics import LearnerMetrics
from ctxnav.service import RateMeter, Service, ServiceConfig, setup_compute

VERSION_LEASE_BLOCK = 1000  # versions leased per write of the lease file (about 100 s of updates of `ours`)


@dataclass(frozen=True)
class LearnerServiceConfig(ServiceConfig):
    """How the learner process runs (what it learns is the ExperimentConfig)."""

    listen: tuple[str, ...] | None = None  # the rendezvous endpoints actors connect to (None: tcp/127.0.0.1:7447, or
    # the --zenoh-config file's)
    connect: tuple[str, ...] | None = ()  # endpoints to connect to, e.g. a router, if the deployment uses one
    metrics_port: int = 9100  # the /metrics port; 0: any free port
    max_seconds: float | None = None  # stop after this long (None: at the frame budget)
    checkpoint_dir: str = "runs/default/checkpoints"  # where checkpoints are written and resumed from
    checkpoint_seconds: float = 20.0  # seconds between checkpoints: a kill -9 loses at most this much learning. A
    # checkpoint of the largest model (ours_lstm, 58 MB) takes 0.6 s to write on a busy 2-core host, 3% of 20 s
    # (docs/benchmarks.md); Sample Factory's 120 s lost too much
    keep_checkpoints: int = 3  # the newest this many are kept
    broadcast_every: int = 4  # updates between weight broadcasts
    inbox_size: int = 16  # rollouts waiting to be learned from; beyond this the oldest is dropped. Small, so
    # that what is learned from stays within max_policy_lag versions of the current weights
    rollouts_per_update: int = 2  # rollouts concatenated into one update when available

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("checkpoint_seconds", "broadcast_every", "inbox_size", "rollouts_per_update", "keep_checkpoints"):
            if getattr(self, name) <= 0:
                raise ValueError(f"learner service {name} must be > 0, got {getattr(self, name)}")


class LearnerService(Service):
    name = "learner"
    config: LearnerServiceConfig
    metrics: LearnerMetrics

    def __init__(self, experiment: ExperimentConfig, config: LearnerServiceConfig = LearnerServiceConfig()) -> None:
        super().__init__(config, LearnerMetrics())
        self.experiment = experiment
        self.keys = wire.Keys(config.run)
        self.model_config = model_config(experiment)
        self.model = make_model(experiment)
        self.learner = Learner(self.model, experiment.learner)
        self.checkpoints = CheckpointDir(config.checkpoint_dir, config.keep_checkpoints)
        self.inbox = wire.Inbox(config.inbox_size)
        self.evaluations = wire.Inbox(64)  # evaluation reports, one per split, logged on the learner's thread
        self.alive: set[str] = set()
        self._alive_lock = threading.Lock()
        self._weights = b""
        self._config_bytes = wire.encode_config(experiment)
        self._lease_due = 0  # the version at which the lease file is written again
        self._resume()

    # -- state ---------------------------------------------------------------------------
    def _resume(self) -> None:
        found = self.checkpoints.latest(resumable=True)
        if found is None:
            self.log.info("no checkpoint in %s: starting at version 0", self.config.checkpoint_dir)
        else:
            checkpoint, path = found
            self.learner.restore(checkpoint)
            self.metrics.resumed_updates.set(self.learner.updates)
            self._show_progress()
            self.log.info("resumed from %s: version %d, %d frames", path, self.learner.version, self.learner.frames)
        leased = self.checkpoints.leased_version()
        if leased and leased >= self.learner.version:  # versions up to the lease may have been broadcast already
            self.learner.version = leased + 1
            self.log.info("weights versions continue from %d, above every version leased before", leased + 1)
        # /metrics is served before the first broadcast: a scrape then must not read a restarted learner's 0
        self.metrics.weights_version.set(self.learner.version)

    def _show_progress(self) -> None:
        self.metrics.run_frames.set(self.learner.frames)
        self.metrics.run_updates.set(self.learner.updates)

    def checkpoint(self) -> None:
        """Write a checkpoint; a failure is logged and counted, and training goes on with the previous
        checkpoint intact (atomic writes replace a file only once the new one is complete)."""
        t0 = time.perf_counter()
        try:
            path = self.checkpoints.save(self.learner.checkpoint(to_dict(self.experiment)))
        except OSError as e:
            self.metrics.checkpoints.labels("failed").inc()
            self.log.error("checkpoint of version %d FAILED (%s); training goes on", self.learner.version, e)
            return
        self.metrics.checkpoints.labels("written").inc()
        self.metrics.checkpoint_seconds.observe(time.perf_counter() - t0)
        self.log.info("checkpoint %s", path)

    def _lease(self) -> None:
        """Lease versions a block ahead of the current one. A failure is logged and counted, and tried
        again a tenth of a block later: versions stay monotonic unless this learner is killed before then."""
        version = self.learner.version
        try:
            self.checkpoints.lease_versions(version + VERSION_LEASE_BLOCK)
        except OSError as e:
            self.metrics.checkpoints.labels("failed").inc()
            self.log.error("version lease FAILED (%s); training goes on", e)
            self._lease_due = version + VERSION_LEASE_BLOCK // 10
            return
        self._lease_due = version + VERSION_LEASE_BLOCK

    def _encode_weights(self) -> bytes:
        if self.learner.version >= self._lease_due:  # before these weights go out under their version
            self._lease()
        self._weights = wire.encode_weights(
            self.learner.version, self.model_config, self.model.state_dict(), self.learner.frames
        )
        self.metrics.weights_version.set(self.learner.version)
        return self._weights

    # -- Zenoh callbacks (Zenoh's threads: no blocking, no Zenoh calls) -----------------------
    def _on_weights_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, self._weights)

    def _on_config_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, self._config_bytes)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        actor = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._alive_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(actor)
            else:
                self.alive.discard(actor)
            self.metrics.actors_alive.set(len(self.alive))

    # -- the loop ------------------------------------------------------------------------------
    def _decode(self, payloads: list[bytes]) -> list:
        rollouts = []
        for payload in payloads:
            try:
                message = wire.decode_rollout(payload)
            except wire.WireError as e:
                self.drops.drop(wire.ROLLOUT, e)
                self.metrics.rollouts_dropped.labels("invalid").inc()
                continue
            self.metrics.rollouts_received.inc()
            if self.learner.too_stale(message.rollout):
                self.learner.dropped_rollouts += 1
                self.metrics.rollouts_dropped.labels("stale").inc()
                continue
            rollouts.append(message.rollout)
        return rollouts

    def _learn(self, rollouts: list) -> None:
        by_shape = collections.defaultdict(list)
        for r in rollouts:  # only rollouts of one length and layout can be concatenated
            by_shape[(r.length, tuple(sorted(r.observations)))].append(r)
        for group in by_shape.values():
            batch = concatenate(group)
            t0 = time.perf_counter()
            stats = self.learner.update(batch)
            self.metrics.update_seconds.observe(time.perf_counter() - t0)
            if stats is None:
                self.metrics.rollouts_dropped.labels("stale").inc()
                continue
            self.metrics.frames.inc(batch.frames)
            self._show_progress()
            self.metrics.policy_lag.observe(stats.policy_lag)
            for term, value in (("total", stats.loss), ("policy", stats.policy_loss), ("value", stats.value_loss)):
                self.metrics.loss.labels(term).set(value)
            self.metrics.entropy.set(stats.entropy)
            self.metrics.learning_rate.set(stats.learning_rate)

    def _read_evaluations(self) -> None:
        """The evaluator's reports: the latest as gauges, and a log line for the headline split."""
        for payload in self.evaluations.take(self.evaluations.size, timeout=0):
            try:
                message = wire.decode_evaluation(payload)
                self.metrics.report_evaluation(message.version, message.split, message.results)
            except (wire.WireError, KeyError, TypeError) as e:  # decodes, but is not a summary per mode
                error = e if isinstance(e, wire.WireError) else wire.WireError("bad_field", f"evaluation: {e!r}")
                self.drops.drop(wire.EVALUATION, error)
                continue
            if message.split == HEADLINE and "done" in message.results:
                figures = summary_text(message.results["done"]["overall"])
                self.log.info("evaluation of version %d, %s: %s", message.version, message.split, figures)

    def describe(self, session: zenoh.Session) -> str:
        cfg = self.config
        return f"learner of run {cfg.run!r} on {cfg.shown(cfg.endpoints()[0])}"

    def work(self, session: zenoh.Session) -> None:
        setup_compute()
        publisher = wire.declare_publisher(session, self.keys.weights)
        self._encode_weights()
        # Held until the session closes: a declaration whose handle is dropped may be undeclared.
        self._declared = [
            session.declare_subscriber(self.keys.rollouts_wildcard, self.inbox.put),
            session.declare_subscriber(self.keys.evaluation, self.evaluations.put),
            session.declare_queryable(self.keys.weights_query, self._on_weights_query),
            session.declare_queryable(self.keys.config_query, self._on_config_query),
            session.liveliness().declare_subscriber(self.keys.actor_alive_wildcard, self._on_liveliness, history=True),
        ]
        publisher.put(self._weights)
        cfg = self.config
        deadline, meter = self.deadline(), RateMeter(self.learner.frames)
        last_checkpoint = time.monotonic()
        overflow_seen, since_broadcast = 0, 0
        while self.keep_going(deadline) and self.learner.frames < self.experiment.learner.total_frames:
            rollouts = self._decode(self.inbox.take(cfg.rollouts_per_update, timeout=0.2))
            if self.inbox.overflow > overflow_seen:
                self.metrics.rollouts_dropped.labels("queue_full").inc(self.inbox.overflow - overflow_seen)
                overflow_seen = self.inbox.overflow
            if rollouts:
                version = self.learner.version
                self._learn(rollouts)
                since_broadcast += self.learner.version - version
            if since_broadcast >= cfg.broadcast_every:
                publisher.put(self._encode_weights())
                since_broadcast = 0
            self._read_evaluations()
            rate = meter.rate(self.learner.frames)
            if rate is not None:
                self.metrics.fps.set(rate)
                self.log.info(
                    "version %d, %d frames, %d actors alive", self.learner.version, self.learner.frames, len(self.alive)
                )
            if time.monotonic() - last_checkpoint >= cfg.checkpoint_seconds:
                self.checkpoint()
                last_checkpoint = time.monotonic()
        publisher.put(self._encode_weights())

    def finish(self) -> None:
        """SIGTERM/SIGINT, the budget or the deadline: the last checkpoint before the session closes."""
        self.checkpoint()
