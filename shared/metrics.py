"""Prometheus metrics: every name a service exports, and the /metrics HTTP endpoint.

Names follow Prometheus conventions: a `ctxnav_` prefix, base units (seconds, not ms), `_total`
on counters, histograms for latencies. Each service owns one `CollectorRegistry` (not the
process-global default), so several services can live in one test process, and registers only
the metrics it owns: an actor's page has no learner losses on it as zeros.

| name | type | labels | who |
| --- | --- | --- | --- |
| ctxnav_messages_dropped_total | counter | service, kind, reason | every service (malformed wire messages) |
| ctxnav_weights_version | gauge | service | every service (the version in use) |
| ctxnav_env_frames_total | counter | service | actor (acted), learner (learned from) |
| ctxnav_frames_per_second | gauge | service | actor, learner |
| ctxnav_episodes_total | counter | service, outcome | actor |
| ctxnav_scene_loads_total | counter | | actor (train scenes its pool loaded) |
| ctxnav_scenes_held | gauge | | actor (its working set) |
| ctxnav_scene_load_share | gauge | | actor (share of its time spent loading scenes) |
| ctxnav_rollouts_received_total | counter | | learner |
| ctxnav_rollouts_dropped_total | counter | reason | learner (queue_full, stale, invalid) |
| ctxnav_update_seconds | histogram | | learner |
| ctxnav_loss | gauge | term | learner (total, policy, value) |
| ctxnav_entropy | gauge | | learner |
| ctxnav_learning_rate | gauge | | learner |
| ctxnav_policy_lag | histogram | | learner (versions behind) |
| ctxnav_actors_alive | gauge | | learner |
| ctxnav_run_frames | gauge | | learner (frames the run learned from, over restarts: checkpointed) |
| ctxnav_run_updates | gauge | | learner (updates the run applied, over restarts) |
| ctxnav_resumed_updates | gauge | | learner (the updates of the checkpoint it resumed from; 0: fresh) |
| ctxnav_checkpoints_total | counter | result | learner (written, failed) |
| ctxnav_checkpoint_seconds | histogram | | learner (writing one checkpoint) |
| ctxnav_run_evaluation | gauge | measure, split, room_type, done_signal | learner (the evaluator's latest report) |
| ctxnav_run_evaluated_version | gauge | | learner (the weights version of that report) |
| ctxnav_eval_<measure> | gauge | split, room_type, done_signal | evaluator (one per registered measure) |
| ctxnav_restarts_total | counter | service | cluster launcher (children restarted, by kind) |
"""

from __future__ import annotations

from collections.abc import Mapping
from wsgiref.simple_server import WSGIServer

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

from ctxnav.learning.measures import MEASURES

EVALUATION_LABELS = ("split", "room_type", "done_signal")


class ServiceMetrics:
    """What every service exports, in the service's own registry, and its /metrics endpoint."""

    def __init__(self, service: str) -> None:
        self.service = service
        self.registry = CollectorRegistry()
        r = self.registry
        self.messages_dropped = Counter(
            "ctxnav_messages_dropped", "Invalid wire messages dropped", ["service", "kind", "reason"], registry=r
        )
        self.weights_version = Gauge(
            "ctxnav_weights_version", "Weights version in use", ["service"], registry=r
        ).labels(service)

    def count_drop(self, kind: str, reason: str) -> None:
        """A dropped wire message (hand this to `wire.DropCounter` as `on_drop`)."""
        self.messages_dropped.labels(self.service, kind, reason).inc()

    def serve(self, port: int, address: str = "127.0.0.1") -> int:
        """Serve /metrics on address:port (port 0: any free port); returns the port."""
        return serve_registry(self.registry, port, address).server_port


def serve_registry(registry: CollectorRegistry, port: int, address: str = "127.0.0.1") -> WSGIServer:
    """/metrics of `registry` on address:port, from a daemon thread; `shutdown()` the server to stop it."""
    server, _ = start_http_server(port, addr=address, registry=registry)
    return server


class _FramesMetrics(ServiceMetrics):
    """Services that count environment frames: actors act them, the learner learns from them."""

    def __init__(self, service: str) -> None:
        super().__init__(service)
        r = self.registry
        self.frames = Counter(
            "ctxnav_env_frames", "Environment frames (acted or learned from)", ["service"], registry=r
        ).labels(service)
        self.fps = Gauge("ctxnav_frames_per_second", "Recent frames per second", ["service"], registry=r).labels(
            service
        )


class ActorMetrics(_FramesMetrics):
    def __init__(self) -> None:
        super().__init__("actor")
        self.episodes = Counter(
            "ctxnav_episodes", "Finished episodes by outcome", ["service", "outcome"], registry=self.registry
        )
        self.scene_loads = Counter(
            "ctxnav_scene_loads", "Train scenes the actor's pool loaded (cache or render)", registry=self.registry
        )
        self.scenes_held = Gauge(
            "ctxnav_scenes_held", "Train scenes in the actor's working set", registry=self.registry
        )
        self.load_share = Gauge(
            "ctxnav_scene_load_share", "Share of the actor's time spent loading scenes", registry=self.registry
        )


class LearnerMetrics(_FramesMetrics):
    def __init__(self) -> None:
        super().__init__("learner")
        r = self.registry
        self.rollouts_received = Counter("ctxnav_rollouts_received", "Rollouts received by the learner", registry=r)
        self.rollouts_dropped = Counter(
            "ctxnav_rollouts_dropped", "Rollouts dropped by the learner", ["reason"], registry=r
        )
        self.update_seconds = Histogram(
            "ctxnav_update_seconds",
            "Learner update time",
            registry=r,
            buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
        )
        self.loss = Gauge("ctxnav_loss", "Learner loss terms", ["term"], registry=r)
        self.entropy = Gauge("ctxnav_entropy", "Mean policy entropy per step (nats)", registry=r)
        self.learning_rate = Gauge("ctxnav_learning_rate", "Current learning rate", registry=r)
        self.policy_lag = Histogram(
            "ctxnav_policy_lag", "Versions between acting and learning", registry=r, buckets=(0, 1, 2, 4, 8, 16, 32, 64)
        )
        self.actors_alive = Gauge("ctxnav_actors_alive", "Actors with a liveliness token", registry=r)
        # The run's progress, not the process's: a resumed learner starts these at its checkpoint's figures
        # (ctxnav_env_frames_total, a counter, starts again at 0 as Prometheus counters do).
        self.run_frames = Gauge("ctxnav_run_frames", "Frames the run has learned from, over restarts", registry=r)
        self.run_updates = Gauge("ctxnav_run_updates", "Updates the run has applied, over restarts", registry=r)
        self.resumed_updates = Gauge(
            "ctxnav_resumed_updates", "Updates of the checkpoint the learner resumed from (0: fresh)", registry=r
        )
        self.checkpoints = Counter("ctxnav_checkpoints", "Checkpoint saves by result", ["result"], registry=r)
        for result in ("written", "failed"):
            self.checkpoints.labels(result)  # at 0 from the start, so that a failure shows as a change
        self.checkpoint_seconds = Histogram(
            "ctxnav_checkpoint_seconds",
            "Time to write one checkpoint",
            registry=r,
            buckets=(0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0),
        )
        self.run_evaluation = Gauge(
            "ctxnav_run_evaluation",
            "The run's quality as the evaluator last reported it, by measure",
            ["measure", *EVALUATION_LABELS],
            registry=r,
        )
        self.run_evaluated_version = Gauge(
            "ctxnav_run_evaluated_version", "Weights version of the evaluator's latest report", registry=r
        )

    def report_evaluation(self, version: int, split: str, modes: Mapping) -> None:
        """One split of an evaluation message, as `ctxnav_run_evaluation` gauges."""
        self.run_evaluated_version.set(version)
        for name, done, room, value in evaluation_values(split, modes):
            self.run_evaluation.labels(name, split, room, done).set(value)


class LauncherMetrics:
    """The cluster launcher's own /metrics: how often it restarted its children."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.restarts = Counter(
            "ctxnav_restarts", "Children the cluster launcher restarted, by kind", ["service"], registry=self.registry
        )


class EvaluatorMetrics(ServiceMetrics):
    def __init__(self) -> None:
        super().__init__("evaluator")
        self.eval = {
            name: Gauge(f"ctxnav_eval_{name}", m.description, list(EVALUATION_LABELS), registry=self.registry)
            for name, m in MEASURES.items()
        }

    def report(self, results: Mapping) -> None:
        """Evaluation results ({split: {mode: summary}}) as the ctxnav_eval_* gauges."""
        for split, modes in results.items():
            for name, done, room, value in evaluation_values(split, modes):
                self.eval[name].labels(split, room, done).set(value)


def evaluation_values(split: str, modes: Mapping):
    """(measure, done_signal label, room type or "all", value) of one split's summaries, for every
    registered measure they hold; room types without episodes are left out."""
    for mode, summary in modes.items():
        done = "true" if mode == "done" else "false"
        for room, values in {"all": summary["overall"], **summary["rooms"]}.items():
            if not values.get("episodes"):
                continue
            for name in MEASURES:
                if name in values:
                    yield name, done, room, values[name]
