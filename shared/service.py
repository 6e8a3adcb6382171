"""The skeleton every service process shares (learner, actor, evaluator, router).

A service serves its /metrics, opens its Zenoh session (a client-mode one retries while its router
is down, and gives up quietly if asked to stop meanwhile), says where it is, does its own work
until SIGTERM/SIGINT or its `max_seconds`, finishes (the learner checkpoints) and closes the
session, and exits 0. Subclasses write only `describe` and `work` (and `finish` if they must).
Followers (actors, the evaluator) also join the run: the config and the latest weights from the
learner, and a mailbox for the weights it broadcasts.

The configs here are the fields services share; each service's config adds its own. The comment
after a field is its documentation, and the command line's help (ctxnav.config.field_docs).
"""

from __future__ import annotations

import ctypes
import logging
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import ClassVar

import torch
import zenoh

from ctxnav import wire
from ctxnav.experiment import ExperimentConfig, with_local_cache
from ctxnav.metrics import ServiceMetrics

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # the learner's rendezvous endpoint, on loopback unless told otherwise
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt(3) parameters


def setup_compute() -> None:
    """One torch thread (small networks: one is fastest, and leaves the other cores to the other
    processes; two took 13x the CPU time per update on a busy 2-core host), and glibc's allocator
    told to keep what is freed. By default it hands blocks of a few MB back to the kernel as they
    are freed (mmap, heap trimming), so each update faulted its activations and gradients in
    afresh: 1,500-2,700 page faults and a seventh of an update of `ours` (docs/benchmarks.md). The
    process's memory stays at its peak instead."""
    torch.set_num_threads(1)
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None)
        libc.mallopt(M_MMAP_THRESHOLD, 32 << 20)  # glibc's largest; larger blocks are still mapped
        libc.mallopt(M_TRIM_THRESHOLD, 1 << 30)


@dataclass(frozen=True)
class SessionConfig:
    """How a process joins the Zenoh network."""

    listen: tuple[str, ...] | None = ()  # Zenoh endpoints to listen on
    connect: tuple[str, ...] | None = ()  # Zenoh endpoints to connect to
    zenoh_config: str | None = None  # a Zenoh json5 config (TLS, access control; see deploy/zenoh/); endpoints given
    # replace its own
    max_backoff: float = 10.0  # seconds between retries at most (a client session waiting for its router, a joiner
    # for the learner)

    def endpoints(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """(listen, connect): None stands for the default endpoint, or for the --zenoh-config file's own."""

        def resolve(given: tuple[str, ...] | None) -> tuple[str, ...]:
            if given is not None:
                return given
            return () if self.zenoh_config else (DEFAULT_ENDPOINT,)

        return resolve(self.listen), resolve(self.connect)

    def shown(self, endpoints: tuple[str, ...]) -> str:
        """Endpoints for a log line (an empty list means the --zenoh-config file's own)."""
        return ", ".join(endpoints) or (f"the endpoints in {self.zenoh_config}" if self.zenoh_config else "none")


@dataclass(frozen=True)
class ServiceConfig(SessionConfig):
    """A service of one run, with its /metrics."""

    run: str = "default"  # run name: key expressions live under ctxnav/<run>/
    metrics_address: str = "127.0.0.1"  # the address /metrics listens on
    metrics_port: int = 0  # the /metrics port; 0: any free port
    max_seconds: float | None = None  # stop after this long (None: until stopped)

    def __post_init__(self) -> None:
        wire.check_name("run", self.run)


@dataclass(frozen=True)
class FollowerConfig(ServiceConfig):
    """A service that follows a run's learner (actors, the evaluator)."""

    connect: tuple[str, ...] | None = None  # the learner's (or a router's) endpoints (None: tcp/127.0.0.1:7447, or
    # the --zenoh-config file's)
    cache_dir: str | None = None  # scene caches on this host (None: $CTXNAV_CACHE or ~/.cache/ctxnav; "none": no
    # disk cache)
    query_timeout: float = 5.0  # seconds per config or weights query to the learner


class Deadline:
    """`seconds` from now (None: never)."""

    def __init__(self, seconds: float | None) -> None:
        self._end = None if seconds is None else time.monotonic() + seconds

    def passed(self) -> bool:
        return self._end is not None and time.monotonic() >= self._end


class RateMeter:
    """The rate of a growing count over windows of at least `period` seconds (the frames/s gauges)."""

    def __init__(self, count: int = 0, period: float = 5.0) -> None:
        self.period = period
        self._count, self._time = count, time.monotonic()

    def rate(self, count: int) -> float | None:
        """The rate since the last window closed, if `period` has passed (and a new window starts)."""
        now = time.monotonic()
        if now - self._time < self.period:
            return None
        rate = (count - self._count) / (now - self._time)
        self._count, self._time = count, now
        return rate


class Service:
    """One service process; `serve()` runs it until SIGTERM/SIGINT (exit status 0)."""

    name: ClassVar[str]  # the logger's name (ctxnav.<name>)
    session_mode: ClassVar[str | None] = None  # Zenoh mode to force (the router's); None: peer, or the file's

    def __init__(self, config: SessionConfig, metrics: ServiceMetrics | None = None) -> None:
        self.config = config
        self.metrics = metrics
        self.log = logging.getLogger(f"ctxnav.{self.name}")
        self.drops = wire.DropCounter(self.log, metrics.count_drop if metrics else None)
        self.stopping = threading.Event()

    def stop(self, *_: object) -> None:
        """Ask the service to finish what it is doing, close its session and return."""
        self.stopping.set()

    def serve(self) -> int:
        """`run()`, with SIGTERM and SIGINT calling `stop`, so that a signal never kills it mid-write."""
        signal.signal(signal.SIGTERM, self.stop)
        signal.signal(signal.SIGINT, self.stop)
        return self.run()

    def run(self) -> int:
        cfg = self.config
        where = ""
        if self.metrics is not None:
            port = self.metrics.serve(cfg.metrics_port, cfg.metrics_address)
            where = f"; metrics on http://{cfg.metrics_address}:{port}/metrics"
        listen, connect = cfg.endpoints()
        session = wire.open_session(
            listen, connect, cfg.zenoh_config, self.stopping, cfg.max_backoff, self.session_mode
        )
        if session is None:
            return 0  # asked to stop before a client-mode session could open
        self.log.info("%s%s", self.describe(session), where)
        try:
            self.work(session)
        finally:
            try:
                self.finish()
            finally:
                session.close()
        self.log.info("%s stopped", self.name)
        return 0

    def describe(self, session: zenoh.Session) -> str:
        """The opening log line: who this is and where it listens or connects."""
        raise NotImplementedError

    def work(self, session: zenoh.Session) -> None:
        """The service's own loop; return when `self.stopping` is set (see `keep_going`)."""
        raise NotImplementedError

    def finish(self) -> None:
        """Last words before the session closes (stopped, out of time, or failed)."""

    def deadline(self) -> Deadline:
        return Deadline(getattr(self.config, "max_seconds", None))

    def keep_going(self, deadline: Deadline) -> bool:
        return not self.stopping.is_set() and not deadline.passed()


class Follower(Service):
    """A service that joins a learner's run: it asks for the run config and the latest weights (with
    backoff while there is no learner) and keeps the newest broadcast weights in a mailbox."""

    config: FollowerConfig

    def __init__(self, config: FollowerConfig, metrics: ServiceMetrics) -> None:
        super().__init__(config, metrics)
        self.keys = wire.Keys(config.run)
        self.weights = wire.Latest()

    def join(self, session: zenoh.Session) -> ExperimentConfig | None:
        """The run config (with this host's scene cache), and the learner's current weights in the
        mailbox; then the mailbox follows the broadcast. None if stopped while waiting."""
        cfg = self.config
        joined = wire.join_run(session, self.keys, self.stopping, self.drops, cfg.query_timeout, cfg.max_backoff)
        if joined is None:
            return None
        experiment, weights = joined
        self.weights = wire.Latest(weights)
        # Held until the session closes: a declaration whose handle is dropped may be undeclared.
        self._subscriber = session.declare_subscriber(self.keys.weights, self.weights.put)
        return with_local_cache(experiment, cfg.cache_dir)

    def take_weights(self) -> wire.WeightsMessage | None:
        """The newest weights since the last call, if any arrived and decode (bad ones are counted)."""
        payload = self.weights.take()
        if payload is None:
            return None
        try:
            return wire.decode_weight_arrays(payload)
        except wire.WireError as e:
            self.drops.drop(wire.WEIGHTS, e)
            return None
