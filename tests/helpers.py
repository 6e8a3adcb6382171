"""Small helpers for the tests that start real processes and sessions."""

from __future__ import annotations

import socket
import time
from pathlib import Path


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for Zenoh endpoints and /metrics)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(what: str, condition, timeout: float = 90.0, procs=()) -> None:
    """Poll `condition` every 0.5 s until true; fail with `what` on timeout, or with the log tail of
    any of `procs` (subprocesses with a `log_path`) that exits meanwhile."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(
                    f"{what}: process exited with {p.returncode}; log:\n" + Path(p.log_path).read_text()[-3000:]
                )
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def wait_for_training(metric, learner, actors: list, procs, version: int = 5, actor_version: int = 1) -> None:
    """Every actor alive at the learner, the learner's weights version at `version` or more, and each
    actor acting on broadcast weights of `actor_version` or more. `metric(where, name, **labels)`
    reads one sample from the /metrics at `where` (the learner or an actor: a port, a host's URL)."""
    wait_for(
        f"{len(actors)} actor(s) alive at the learner",
        lambda: metric(learner, "ctxnav_actors_alive") == len(actors),
        procs=procs,
    )
    wait_for(
        f"the learner's weights version to reach {version}",
        lambda: metric(learner, "ctxnav_weights_version", service="learner") >= version,
        procs=procs,
    )
    wait_for(
        f"every actor on broadcast weights of version {actor_version} or more",
        lambda: min(metric(actor, "ctxnav_weights_version", service="actor") for actor in actors) >= actor_version,
        procs=procs,
    )
