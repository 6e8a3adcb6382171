"""The actor service: stateless, any number of them, joining and leaving at any time.

On start it fetches the run config and the latest weights from the learner by query (retrying
with backoff while there is none), declares a liveliness token, builds its train scenes and runs
K episode slots with batched inference, publishing each rollout (with its behaviour
log-probabilities, the policy version used and the episodes it finished). New weights from the
broadcast are swapped in between rollouts. Without a learner it keeps acting on the weights it
has, and picks up again when one returns. SIGTERM/SIGINT: finish the rollout, close, exit 0.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import zlib
from dataclasses import dataclass, replace

import torch
import zenoh

from ctxnav import wire
from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.experiment import (
    ExperimentConfig,
    build_scenes,
    load_inputs,
    make_model,
    make_sampler,
    make_vec,
    with_local_cache,
)  # fmt: skip
from ctxnav.lifecycle import serve_until_signal
from ctxnav.metrics import Metrics

log = logging.getLogger("ctxnav.actor")


@dataclass(frozen=True)
class ActorServiceConfig:
    run: str = "default"
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)  # the learner's endpoint (or a zenohd router)
    actor_id: str = ""  # "" -> <host>-<pid>
    num_envs: int | None = None  # episode slots; None: the run config's
    seed: int | None = None  # None: derived from the actor id, so actors explore differently
    zenoh_config: str | None = None  # a Zenoh json5 file (TLS, access control); `connect` overrides its endpoints
    cache_dir: str | None = (
        None  # scene caches on this host; None: $CTXNAV_CACHE or ~/.cache/ctxnav (not the learner's)
    )
    metrics_address: str = "127.0.0.1"
    metrics_port: int = 0  # 0: any free port (several actors per host)
    max_seconds: float | None = None
    query_timeout: float = 5.0  # seconds per config/weights query
    max_backoff: float = 10.0  # seconds between retries at most

    def __post_init__(self) -> None:
        wire.check_name("actor.run", self.run)
        if self.actor_id:
            wire.check_name("actor.actor_id", self.actor_id)
        if self.num_envs is not None and self.num_envs < 1:
            raise ValueError(f"actor.num_envs must be >= 1, got {self.num_envs}")

    def resolved_id(self) -> str:
        return self.actor_id or f"{socket.gethostname().split('.')[0]}-{os.getpid()}".replace(".", "-")


class ActorService:
    def __init__(self, config: ActorServiceConfig = ActorServiceConfig()) -> None:
        self.config = config
        self.actor_id = config.resolved_id()
        wire.check_name("actor id", self.actor_id)
        self.keys = wire.Keys(config.run)
        self.metrics = Metrics("actor")
        self.drops = wire.DropCounter(log, self.metrics.count_drop)
        self.stopping = threading.Event()
        self.weights = wire.Latest()
        self.version = -1

    def _swap_weights(self, model: torch.nn.Module, payload: bytes | None) -> None:
        if payload is None:
            return
        try:
            message = wire.decode_weights(payload)
        except wire.WireError as e:
            self.drops.drop(wire.WEIGHTS, e)
            return
        version, _, state = message
        if version == self.version:
            return
        try:
            model.load_state_dict(state)
        except RuntimeError as e:  # weights of another model: keep acting on the ones we have
            error = wire.WireError("bad_field", f"weights do not fit this run's model: {e}")
            self.drops.drop(wire.WEIGHTS, error)
            return
        if version < self.version:
            log.info(
                "weights went back from version %d to %d (learner restarted from a checkpoint)", self.version, version
            )
        self.version = version
        self.metrics.weights_version.set(version)

    def run(self) -> int:
        cfg = self.config
        port = self.metrics.serve(cfg.metrics_port, cfg.metrics_address)
        session = wire.open_session(
            connect=cfg.connect, config_file=cfg.zenoh_config, stop=self.stopping, max_backoff=cfg.max_backoff
        )
        if session is None:
            return 0  # asked to stop before a client-mode session could open
        log.info(
            "actor %s of run %r connecting to %s; metrics on http://%s:%d/metrics",
            self.actor_id,
            cfg.run,
            ", ".join(cfg.connect),
            cfg.metrics_address,
            port,
        )
        try:
            joined = wire.join_run(session, self.keys, self.stopping, self.drops, cfg.query_timeout, cfg.max_backoff)
            if joined is None:
                return 0  # asked to stop while waiting
            experiment, weights = joined
            experiment = with_local_cache(experiment, cfg.cache_dir)
            self._act(session, experiment, weights)
        finally:
            session.close()
        return 0

    def _act(self, session: zenoh.Session, experiment: ExperimentConfig, weights: bytes) -> None:
        cfg = self.config
        seed = cfg.seed if cfg.seed is not None else zlib.crc32(self.actor_id.encode())
        experiment = replace(experiment, seed=seed, num_envs=cfg.num_envs or experiment.num_envs)
        torch.set_num_threads(1)
        scenes = build_scenes(experiment)
        inputs = load_inputs(experiment, scenes)
        model = make_model(experiment, inputs)
        self._swap_weights(model, weights)
        vec = make_vec(experiment, inputs, make_sampler(experiment, scenes).sample, experiment.num_envs)
        collector = RolloutCollector(vec, model, experiment.learner.rollout_length, seed=seed)
        # Held until the session closes: a declaration whose handle is dropped may be undeclared.
        token = session.liveliness().declare_token(self.keys.actor_alive(self.actor_id))
        subscriber = session.declare_subscriber(self.keys.weights, self.weights.put)
        publisher = wire.declare_publisher(session, self.keys.rollouts(self.actor_id))
        start = last_rate = time.monotonic()
        frames = frames_at_rate = 0
        while not self.stopping.is_set():
            if cfg.max_seconds is not None and time.monotonic() - start >= cfg.max_seconds:
                break
            self._swap_weights(model, self.weights.take())
            rollout, finished = collector.collect(self.version)
            publisher.put(wire.encode_rollout(self.actor_id, rollout, finished))
            frames += rollout.frames
            self.metrics.frames.inc(rollout.frames)
            for episode in finished:
                self.metrics.episodes.labels("actor", episode.outcome).inc()
            now = time.monotonic()
            if now - last_rate >= 5.0:
                self.metrics.fps.set((frames - frames_at_rate) / (now - last_rate))
                frames_at_rate, last_rate = frames, now
        token.undeclare()
        subscriber.undeclare()

    def stop(self, *_: object) -> None:
        self.stopping.set()


def serve(config: ActorServiceConfig) -> int:
    return serve_until_signal(ActorService(config))
