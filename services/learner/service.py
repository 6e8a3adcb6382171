"""The learner service: the one stateful process of a run.

It listens on the run's rendezvous endpoint, receives rollouts from any number of actors into a
bounded inbox (full: the oldest is dropped and counted), decodes and validates them on its own
thread, applies the learner core's update (V-trace corrected, stale rollouts dropped), broadcasts
versioned weights every few updates, answers late joiners' weights and config queries, counts
live actors by their liveliness tokens, checkpoints atomically every so often and on SIGTERM,
and on start resumes from the newest valid checkpoint with version and frames continuing.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field

import torch
import zenoh

from ctxnav import wire
from ctxnav.config import to_dict
from ctxnav.learning.checkpoint import load_latest, save_checkpoint
from ctxnav.learning.experiment import ExperimentConfig, make_model, model_config
from ctxnav.learning.learner import Learner
from ctxnav.learning.rollout import concatenate
from ctxnav.lifecycle import serve_until_signal
from ctxnav.metrics import Metrics

log = logging.getLogger("ctxnav.learner")


@dataclass(frozen=True)
class LearnerServiceConfig:
    """How the learner process runs (what it learns is the ExperimentConfig)."""

    run: str = "default"  # key expressions live under ctxnav/<run>/
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # the rendezvous endpoint actors connect to
    connect: tuple[str, ...] = ()  # e.g. a zenohd router, if the deployment uses one
    zenoh_config: str | None = None  # a Zenoh json5 file (TLS, access control); the endpoints above override it
    metrics_address: str = "127.0.0.1"
    metrics_port: int = 9100  # /metrics; 0 picks a free port
    checkpoint_dir: str = "runs/default/checkpoints"
    checkpoint_seconds: float = 120.0  # Sample Factory's default interval
    keep_checkpoints: int = 3
    broadcast_every: int = 4  # updates between weight broadcasts
    inbox_size: int = 16  # rollouts waiting to be learned from; beyond this the oldest is dropped. Small, so
    # that what is learned from stays within max_policy_lag versions of the current weights
    rollouts_per_update: int = 2  # rollouts concatenated into one update when available
    max_seconds: float | None = None  # stop after this long (None: at the frame budget)

    def __post_init__(self) -> None:
        wire.check_name("learner.run", self.run)
        for name in ("checkpoint_seconds", "broadcast_every", "inbox_size", "rollouts_per_update", "keep_checkpoints"):
            if getattr(self, name) <= 0:
                raise ValueError(f"learner service {name} must be > 0, got {getattr(self, name)}")


@dataclass
class _Inbox:
    """Raw rollout payloads handed over from Zenoh's thread; bounded, dropping the oldest."""

    size: int
    items: collections.deque = field(default_factory=collections.deque)
    lock: threading.Lock = field(default_factory=threading.Lock)
    ready: threading.Event = field(default_factory=threading.Event)
    overflow: int = 0

    def put(self, payload: bytes) -> None:
        with self.lock:
            if len(self.items) >= self.size:
                self.items.popleft()
                self.overflow += 1
            self.items.append(payload)
            self.ready.set()

    def take(self, n: int, timeout: float) -> list[bytes]:
        self.ready.wait(timeout)
        with self.lock:
            out = [self.items.popleft() for _ in range(min(n, len(self.items)))]
            if not self.items:
                self.ready.clear()
            return out


class LearnerService:
    def __init__(self, experiment: ExperimentConfig, config: LearnerServiceConfig = LearnerServiceConfig()) -> None:
        self.experiment = experiment
        self.config = config
        self.keys = wire.Keys(config.run)
        self.metrics = Metrics("learner")
        self.drops = wire.DropCounter(log, self.metrics.count_drop)
        self.model_config = model_config(experiment)
        self.model = make_model(experiment)
        self.learner = Learner(self.model, experiment.learner)
        self.inbox = _Inbox(config.inbox_size)
        self.alive: set[str] = set()
        self.stopping = threading.Event()
        self._alive_lock = threading.Lock()
        self._weights = b""
        self._config_bytes = wire.encode_config(experiment)
        self._resume()

    # -- state ---------------------------------------------------------------------------
    def _resume(self) -> None:
        found = load_latest(self.config.checkpoint_dir)
        if found is None:
            log.info("no checkpoint in %s: starting at version 0", self.config.checkpoint_dir)
            return
        state, path = found
        self.model.load_state_dict(state["model"])
        if self.learner.optimizer is not None:
            self.learner.optimizer.load_state_dict(state["optimizer"])
        self.learner.version, self.learner.frames, self.learner.updates = (
            int(state["version"]),
            int(state["frames"]),
            int(state["updates"]),
        )
        torch.set_rng_state(state["torch_rng"])
        log.info("resumed from %s: version %d, %d frames", path, self.learner.version, self.learner.frames)

    def checkpoint(self) -> None:
        opt = self.learner.optimizer
        state = {
            "model": self.model.state_dict(),
            "optimizer": opt.state_dict() if opt else {},
            "version": self.learner.version,
            "frames": self.learner.frames,
            "updates": self.learner.updates,
            "torch_rng": torch.get_rng_state(),
            "config": to_dict(self.experiment),
        }
        path = save_checkpoint(self.config.checkpoint_dir, state, self.config.keep_checkpoints)
        log.info("checkpoint %s", path)

    def _encode_weights(self) -> bytes:
        self._weights = wire.encode_weights(
            self.learner.version, self.model_config, self.model.state_dict(), self.learner.frames
        )
        self.metrics.weights_version.set(self.learner.version)
        return self._weights

    # -- Zenoh callbacks (Zenoh's threads: no blocking, no Zenoh calls) -----------------------
    def _on_rollout(self, sample: zenoh.Sample) -> None:
        self.inbox.put(sample.payload.to_bytes())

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
            self.metrics.policy_lag.observe(stats.policy_lag)
            for term, value in (("total", stats.loss), ("policy", stats.policy_loss), ("value", stats.value_loss)):
                self.metrics.loss.labels(term).set(value)
            self.metrics.entropy.set(stats.entropy)
            self.metrics.learning_rate.set(stats.learning_rate)

    def run(self) -> int:
        cfg = self.config
        torch.set_num_threads(1)  # small networks: one thread is fastest and leaves the cores to actors
        port = self.metrics.serve(cfg.metrics_port, cfg.metrics_address)
        session = wire.open_session(cfg.listen, cfg.connect, cfg.zenoh_config, self.stopping)
        if session is None:
            return 0  # asked to stop before a client-mode session could open
        log.info(
            "learner of run %r on %s, metrics on http://%s:%d/metrics",
            cfg.run,
            ", ".join(cfg.listen),
            cfg.metrics_address,
            port,
        )
        try:
            publisher = wire.declare_publisher(session, self.keys.weights)
            self._encode_weights()
            # Held until the session closes: a declaration whose handle is dropped may be undeclared.
            declared = [
                session.declare_subscriber(self.keys.rollouts_wildcard, self._on_rollout),
                session.declare_queryable(self.keys.weights_query, self._on_weights_query),
                session.declare_queryable(self.keys.config_query, self._on_config_query),
                session.liveliness().declare_subscriber(
                    self.keys.actor_alive_wildcard, self._on_liveliness, history=True
                ),
            ]
            publisher.put(self._weights)
            self._loop(publisher)
            del declared
        finally:
            self.checkpoint()
            session.close()
        return 0

    def _loop(self, publisher) -> None:
        cfg = self.config
        start = last_checkpoint = last_rate = time.monotonic()
        frames_at_rate, overflow_seen, since_broadcast = self.learner.frames, 0, 0
        budget = self.experiment.learner.total_frames
        while not self.stopping.is_set() and self.learner.frames < budget:
            if cfg.max_seconds is not None and time.monotonic() - start >= cfg.max_seconds:
                break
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
            now = time.monotonic()
            if now - last_rate >= 5.0:
                self.metrics.fps.set((self.learner.frames - frames_at_rate) / (now - last_rate))
                frames_at_rate, last_rate = self.learner.frames, now
                log.info(
                    "version %d, %d frames, %d actors alive", self.learner.version, self.learner.frames, len(self.alive)
                )
            if now - last_checkpoint >= cfg.checkpoint_seconds:
                self.checkpoint()
                last_checkpoint = now
        publisher.put(self._encode_weights())

    def stop(self, *_: object) -> None:
        """SIGTERM/SIGINT: finish the current update, checkpoint, close, exit 0."""
        self.stopping.set()


def serve(experiment: ExperimentConfig, config: LearnerServiceConfig) -> int:
    return serve_until_signal(LearnerService(experiment, config))
