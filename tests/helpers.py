"""Small helpers for the tests that start real processes and sessions."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from ctxnav.experiment import ExperimentConfig
from ctxnav.services.processes import free_port, scrape_samples
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import WorldConfig

__all__ = ["SMALL_RUN", "free_port", "require_program", "scrape", "wait_for", "wait_for_training"]

# A run small enough for tests: one bathroom, one target, 96x72 renders, 8 episode slots.
SMALL_RUN = ExperimentConfig(
    room_types=("bathroom",),
    scene_indices=(1,),
    targets=("LightSwitch",),
    world=WorldConfig(render=RenderConfig(width=96, height=72)),
    num_envs=8,
)


def require_program(name: str, missing: str) -> str:
    """The path of a program the test needs (Debian's prometheus, chromium): skipped where it is
    missing, but a failure under CI, which must run every test (deploy/run-tests.sh installs them)."""
    path = shutil.which(name)
    if path is None:
        reason = f"{missing} (apt-get install {name}; deploy/run-tests.sh installs it as root)"
        if os.environ.get("CI"):
            pytest.fail(f"{reason}: CI must run this test")
        pytest.skip(reason)
    return path


def scrape(port: int) -> dict[tuple[str, tuple], float]:
    """A /metrics page on 127.0.0.1 as {(sample name, sorted labels): value}."""
    return scrape_samples(port, timeout=5)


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


def record_layouts(monkeypatch, module) -> list[tuple[str, int]]:
    """Which (room, index) layouts `module` builds from now on (its `generate_layout`, recorded)."""
    from ctxnav.world.layout import generate_layout

    read: list[tuple[str, int]] = []

    def recording(room: str, index: int):
        read.append((room, index))
        return generate_layout(room, index)

    monkeypatch.setattr(module, "generate_layout", recording)
    return read
