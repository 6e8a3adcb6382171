"""`ctxnav router`: a Zenoh router for services that cannot reach the learner directly.

zenohd is not on PyPI, but the eclipse-zenoh package holds the same router: this opens a session
in router mode and keeps it until SIGTERM or SIGINT. Client-mode services (a `--zenoh-config`
with `mode: "client"`, such as deploy/zenoh/client.json5) are forwarded through it, so actors on
another subnet or behind NAT need only reach the router. Peer-mode services use a router only to
find each other and then need a direct link (docs/deploy.md, "a Zenoh router").
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh

from ctxnav import wire

log = logging.getLogger("ctxnav.router")

DEFAULT_LISTEN = ("tcp/127.0.0.1:7447",)  # loopback unless told otherwise, like every service


class Router:
    """One router-mode Zenoh session: the file's settings (if any), the given endpoints, mode router."""

    def __init__(
        self, listen: Sequence[str] = (), connect: Sequence[str] = (), config_file: str | Path | None = None
    ) -> None:
        self.config = wire.session_config(listen, connect, config_file)
        self.config.insert_json5("mode", '"router"')
        self._stop = threading.Event()

    def run(self) -> int:
        session = zenoh.open(self.config)
        try:
            log.info(
                "zenoh router %s listening on %s (connecting to %s); Ctrl-C stops it",
                session.zid(),
                self.config.get_json("listen/endpoints"),
                self.config.get_json("connect/endpoints"),
            )
            self._stop.wait()
        finally:
            session.close()
        log.info("router stopped")
        return 0

    def stop(self, *_: object) -> None:
        self._stop.set()
