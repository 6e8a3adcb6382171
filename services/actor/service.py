"""The actor service: stateless, any number of them, joining and leaving at any time.

On start it fetches the run config and the latest weights from the learner by query (retrying
with backoff while there is none), declares a liveliness token, builds its acting agent on the
train scenes and runs K episode slots with batched inference, publishing each rollout (with its
behaviour log-probabilities, the policy version used and the episodes it finished). New weights
from the broadcast are swapped in between rollouts. Without a learner (a cut link, a router or
learner restart) it keeps acting on the weights it has; when the learner is back, it fetches its
weights again, as on joining, and picks up. SIGTERM/SIGINT: finish the rollout, close, exit 0.
"""

from __future__ import annotations

import os
import socket
import time
import zlib
from dataclasses import dataclass, replace

import torch
import zenoh

from ctxnav import wire
from ctxnav.experiment import build_agent
from ctxnav.metrics import ActorMetrics
from ctxnav.service import Follower, FollowerConfig, RateMeter, setup_compute

POOL_LOG_SECONDS = 60.0  # seconds between the log lines on the actor's scene pool


@dataclass(frozen=True)
class ActorServiceConfig(FollowerConfig):
    actor_id: str = ""  # the actor's name in key expressions and logs ("": <host>-<pid>)
    num_envs: int | None = None  # episode slots stepped together (None: the run config's)
    seed: int | None = None  # seeds episodes and action sampling (None: from the actor id, so actors explore
    # differently)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.actor_id:
            wire.check_name("actor.actor_id", self.actor_id)
        if self.num_envs is not None and self.num_envs < 1:
            raise ValueError(f"actor.num_envs must be >= 1, got {self.num_envs}")

    def resolved_id(self) -> str:
        return self.actor_id or f"{socket.gethostname().split('.')[0]}-{os.getpid()}".replace(".", "-")


class ActorService(Follower):
    name = "actor"
    config: ActorServiceConfig
    metrics: ActorMetrics

    def __init__(self, config: ActorServiceConfig = ActorServiceConfig()) -> None:
        super().__init__(config, ActorMetrics())
        self.actor_id = wire.check_name("actor id", config.resolved_id())
        self.version = -1

    def _swap_weights(self, model: torch.nn.Module, message: wire.WeightsMessage | None) -> None:
        """`message`'s weights into `model`, unless they are the ones it has or do not fit."""
        if message is None or message.version == self.version:
            return
        try:
            model.load_state_dict(wire.weights_state_dict(message))
        except RuntimeError as e:  # weights of another model: keep acting on the ones we have
            self.drops.drop(wire.WEIGHTS, wire.WireError("bad_field", f"weights do not fit this run's model: {e}"))
            return
        if message.version < self.version:
            self.log.info(
                "weights went back from version %d to %d (learner restarted from a checkpoint)",
                self.version,
                message.version,
            )
        self.version = message.version
        self.metrics.weights_version.set(message.version)

    def _fetch_weights(self, session: zenoh.Session) -> wire.WeightsMessage | None:
        """The learner's current weights by query, as when joining; None if it does not answer."""
        payload = wire.fetch(session, self.keys.weights_query, self.config.query_timeout)
        try:
            return None if payload is None else wire.decode_weight_arrays(payload)
        except wire.WireError as e:
            self.drops.drop(wire.WEIGHTS, e)
            return None

    def describe(self, session: zenoh.Session) -> str:
        cfg = self.config
        return f"actor {self.actor_id} of run {cfg.run!r} connecting to {cfg.shown(cfg.endpoints()[1])}"

    def work(self, session: zenoh.Session) -> None:
        cfg = self.config
        experiment = self.join(session)
        if experiment is None:
            return  # asked to stop while waiting for a learner
        seed = cfg.seed if cfg.seed is not None else zlib.crc32(self.actor_id.encode())
        experiment = replace(experiment, seed=seed, num_envs=cfg.num_envs or experiment.num_envs)
        setup_compute()
        agent = build_agent(experiment)
        # Held until the session closes: a declaration whose handle is dropped may be undeclared.
        token = session.liveliness().declare_token(self.keys.actor_alive(self.actor_id))
        publisher = wire.declare_publisher(session, self.keys.rollouts(self.actor_id))
        deadline, meter, frames = self.deadline(), RateMeter(), 0
        pool, loads, logged = agent.pool, agent.pool.loads, time.monotonic()
        self.metrics.scene_loads.inc(loads)
        # Whether the learner's rollout subscriber went out of reach (a cut link, a router restart,
        # a learner restart). When it is back, the weights are fetched as on joining: the learner
        # broadcasts only after updates, and it makes none from rollouts more than max_policy_lag
        # versions behind, so an actor back from a long cut could wait for a broadcast for ever.
        lost = False
        while self.keep_going(deadline):
            self._swap_weights(agent.model, self.take_weights())
            if not publisher.matching_status.matching:
                if not lost:
                    self.log.info("the learner is out of reach: acting on weights version %d", self.version)
                lost = True
            elif lost:
                self.log.info("the learner is back: fetching its weights")
                fetched = self._fetch_weights(session)
                self._swap_weights(agent.model, fetched)
                lost = fetched is None  # unanswered: asked again after the next rollout
            rollout, finished = agent.collector.collect(self.version)
            publisher.put(wire.encode_rollout(self.actor_id, rollout, finished))
            frames += rollout.frames
            self.metrics.frames.inc(rollout.frames)
            for episode in finished:
                self.metrics.episodes.labels("actor", episode.outcome).inc()
            rate = meter.rate(frames)
            if rate is not None:
                self.metrics.fps.set(rate)
            self.metrics.scene_loads.inc(pool.loads - loads)
            loads = pool.loads
            self.metrics.scenes_held.set(len(pool.held))
            self.metrics.load_share.set(pool.time_share())
            if time.monotonic() - logged >= POOL_LOG_SECONDS:
                logged = time.monotonic()
                self.log.info(
                    "pool: %d scene loads, %d of %d scenes held, %.0f%% of the time loading",
                    loads,
                    len(pool.held),
                    len(pool.order),
                    100 * pool.time_share(),
                )
        token.undeclare()
