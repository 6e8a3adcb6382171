"""Running a service until SIGTERM or SIGINT asks it to stop (then it finishes cleanly)."""

from __future__ import annotations

import signal
from typing import Protocol


class Service(Protocol):
    def run(self) -> int: ...

    def stop(self, *_: object) -> None: ...


def serve_until_signal(service: Service) -> int:
    """Run `service`; SIGTERM and SIGINT call its `stop`, so it finishes what it is doing, closes
    its session and returns (exit status 0) instead of dying mid-write."""
    signal.signal(signal.SIGTERM, service.stop)
    signal.signal(signal.SIGINT, service.stop)
    return service.run()
