"""Keeping a cluster's children running: what `ctxnav cluster` does when one of them dies.

A child that exits while the cluster runs (a kill -9, a crash, an out-of-memory kill) is started
again from the same config, and the launcher counts it. The learner resumes from its newest
checkpoint and the actors rejoin it on their own. A child that dies within the window after its
start failed to start: the wait before each such restart doubles (as Kubernetes' crash-loop backoff
does), and after `max_restarts` of them in a row the cluster stops with the child's last log lines,
rather than restarting a bad config forever. A child that ran longer than the window (killed once
it was working) is restarted after the first wait again, however often that happens. Which exits
end the cluster rather than being restarted (the learner's 0 at its frame budget) is the
launcher's call (`final`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from ctxnav.services.processes import ServiceProcess

LOG_LINES = 20  # lines of a child's log shown when the cluster gives up on it


@dataclass(frozen=True)
class RestartPolicy:
    """How dead children are restarted (the cluster's config is one, so these are its flags too)."""

    restart_backoff: float = 0.1  # seconds from a child's death to its restart (systemd's RestartSec default);
    # doubled for each death in a row within the window after its start
    restart_max_backoff: float = 30.0  # the longest wait before a restart
    max_restarts: int = 5  # restarts in a row of a child that died within the window after its start; dying so
    # once more stops the cluster
    restart_window: float = 30.0  # seconds a child must run for its death not to count as a failed start (the
    # services start in a few seconds)

    def __post_init__(self) -> None:
        for name in ("restart_backoff", "restart_max_backoff", "restart_window"):
            if getattr(self, name) <= 0:
                raise ValueError(f"restart policy {name} must be > 0, got {getattr(self, name)}")
        if self.max_restarts < 0:
            raise ValueError(f"restart policy max_restarts must be >= 0, got {self.max_restarts}")


@dataclass(frozen=True)
class Stop:
    """Why the cluster stops: a child's final exit (`ok`), or one restarted too often (not `ok`)."""

    reason: str
    ok: bool


@dataclass
class _Child:
    service: str  # its kind: learner, actor, evaluator (the restart counter's label)
    process: ServiceProcess
    started: float = field(default_factory=time.monotonic)
    failed_starts: int = 0  # deaths in a row, each within the window after a start
    due: float | None = None  # when it is to be started again (None: it is running)


class Supervisor:
    """The cluster's children by name; `start_all()` starts them, `check()` restarts the dead ones and
    says when to stop.

    `start(name, restart)` starts a child (again, with `restart`); `final(name, status)` says whether
    that exit ends the cluster; `restarted(service)` counts a restart."""

    def __init__(
        self,
        services: dict[str, str],
        start: Callable[[str, bool], ServiceProcess],
        policy: RestartPolicy = RestartPolicy(),
        final: Callable[[str, int], bool] = lambda name, status: False,
        restarted: Callable[[str], None] = lambda service: None,
    ) -> None:
        self.policy, self._start, self._final, self._restarted = policy, start, final, restarted
        self.services = services
        self.children: dict[str, _Child] = {}  # those started so far

    def start_all(self) -> None:
        """Start every child, in order (one interrupted meanwhile leaves `children` with those started)."""
        for name, service in self.services.items():
            self.children[name] = _Child(service, self._start(name, False))

    def check(self, now: float | None = None) -> Stop | None:
        """Restart what is due; schedule the restart of what died since the last check."""
        now = time.monotonic() if now is None else now
        policy = self.policy
        for name, child in self.children.items():
            if child.due is not None:
                if now >= child.due:
                    child.due, child.started = None, now
                    child.process = self._start(name, True)
                    self._restarted(child.service)
                continue
            status = child.process.poll()
            if status is None:
                continue
            if self._final(name, status):
                return Stop(f"the {name} exited ({status})", ok=True)
            lived = now - child.started
            child.failed_starts = child.failed_starts + 1 if lived < policy.restart_window else 0
            if child.failed_starts > policy.max_restarts:
                return Stop(self._giving_up(name, child, status), ok=False)
            wait = min(policy.restart_max_backoff, policy.restart_backoff * 2 ** max(0, child.failed_starts - 1))
            child.due = now + wait
            print(
                f"{name} exited ({status}) after {lived:.0f} s; restarting it in {wait:g} s"
                f" (log {child.process.log_path})",
                file=sys.stderr,
                flush=True,
            )
        return None

    def _giving_up(self, name: str, child: _Child, status: int) -> str:
        try:
            tail = child.process.log_path.read_text(errors="replace").splitlines()[-LOG_LINES:]
        except OSError as e:
            tail = [f"(its log cannot be read: {e})"]
        lines = "\n".join(f"  | {line}" for line in tail)
        return (
            f"{name} exited ({status}) within {self.policy.restart_window:.0f} s of its start"
            f" {child.failed_starts} times in a row; not restarting it again. The end of {child.process.log_path}:\n"
            f"{lines}"
        )
