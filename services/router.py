"""`ctxnav router`: a Zenoh router for services that cannot reach the learner directly.

zenohd is not on PyPI, but the eclipse-zenoh package holds the same router: this opens a session
in router mode and keeps it until SIGTERM or SIGINT. Client-mode services (a `--zenoh-config`
with `mode: "client"`, such as deploy/zenoh/client.json5) are forwarded through it, so actors on
another subnet or behind NAT need only reach the router. Peer-mode services use a router only to
find each other and then need a direct link (docs/deploy.md, "a Zenoh router").
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from ctxnav.service import Service, SessionConfig


@dataclass(frozen=True)
class RouterConfig(SessionConfig):
    listen: tuple[str, ...] | None = None  # endpoints to listen on (None: tcp/127.0.0.1:7447, or the --zenoh-config
    # file's)
    connect: tuple[str, ...] | None = ()  # other routers to connect to


class Router(Service):
    """One router-mode Zenoh session: the file's settings (if any), the given endpoints, mode router."""

    name = "router"
    session_mode = "router"

    def __init__(self, config: RouterConfig = RouterConfig()) -> None:
        super().__init__(config)

    def describe(self, session: zenoh.Session) -> str:
        cfg = self.config
        listen, connect = cfg.endpoints()
        return (
            f"zenoh router {session.zid()} listening on {cfg.shown(listen)}"
            f" (connecting to {cfg.shown(connect)}); Ctrl-C stops it"
        )

    def work(self, session: zenoh.Session) -> None:
        self.stopping.wait()
