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
