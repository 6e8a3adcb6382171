"""Prometheus metrics: every name a service exports, and the /metrics HTTP endpoint.

Names follow Prometheus conventions: a `ctxnav_` prefix, base units (seconds, not ms), `_total`
on counters, histograms for latencies. Each service owns one `CollectorRegistry` (not the
process-global default), so several services can live in one test process.

| name | type | labels | who |
| --- | --- | --- | --- |
| ctxnav_env_frames_total | counter | service | actor, learner (consumed) |
| ctxnav_frames_per_second | gauge | service | actor, learner |
| ctxnav_episodes_total | counter | service, outcome | actor |
| ctxnav_rollouts_received_total | counter | | learner |
| ctxnav_rollouts_dropped_total | counter | reason | learner (queue_full, stale, invalid) |
| ctxnav_messages_dropped_total | counter | service, kind, reason | all (malformed wire messages) |
| ctxnav_update_seconds | histogram | | learner |
| ctxnav_loss | gauge | term | learner (total, policy, value) |
| ctxnav_entropy | gauge | | learner |
| ctxnav_learning_rate | gauge | | learner |
| ctxnav_policy_lag | histogram | | learner (versions behind) |
| ctxnav_weights_version | gauge | service | all |
| ctxnav_actors_alive | gauge | | learner |
| ctxnav_eval_<measure> (success, spl, lost_failure, done_failure, episode_length) | gauge | split, room_type, |
| | | done_signal | evaluator |
"""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

EVAL_MEASURES = ("success", "spl", "lost_failure", "done_failure", "episode_length")


class Metrics:
    """All metrics of one service, registered in its own registry."""

    def __init__(self, service: str) -> None:
        self.service = service
        self.registry = CollectorRegistry()
        r = self.registry
        self.frames = Counter(
            "ctxnav_env_frames", "Environment frames (acted or learned from)", ["service"], registry=r
        ).labels(service)
        self.fps = Gauge("ctxnav_frames_per_second", "Recent frames per second", ["service"], registry=r).labels(
            service
        )
        self.episodes = Counter("ctxnav_episodes", "Finished episodes by outcome", ["service", "outcome"], registry=r)
        self.rollouts_received = Counter("ctxnav_rollouts_received", "Rollouts received by the learner", registry=r)
        self.rollouts_dropped = Counter(
            "ctxnav_rollouts_dropped", "Rollouts dropped by the learner", ["reason"], registry=r
        )
        self.messages_dropped = Counter(
            "ctxnav_messages_dropped", "Invalid wire messages dropped", ["service", "kind", "reason"], registry=r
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
        self.weights_version = Gauge(
            "ctxnav_weights_version", "Weights version in use", ["service"], registry=r
        ).labels(service)
        self.actors_alive = Gauge("ctxnav_actors_alive", "Actors with a liveliness token", registry=r)
        self.eval = {
            m: Gauge(
                f"ctxnav_eval_{m}",
                f"Evaluation {m.replace('_', ' ')}",
                ["split", "room_type", "done_signal"],
                registry=r,
            )
            for m in EVAL_MEASURES
        }

    def count_drop(self, kind: str, reason: str) -> None:
        """A dropped wire message (hand this to `wire.DropCounter` as `on_drop`)."""
        self.messages_dropped.labels(self.service, kind, reason).inc()

    def serve(self, port: int, address: str = "127.0.0.1") -> int:
        """Serve /metrics on address:port (port 0: any free port); returns the port."""
        server, _ = start_http_server(port, addr=address, registry=self.registry)
        return server.server_port
