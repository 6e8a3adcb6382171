"""Starting service processes from config objects: the one way the cluster launcher, the throughput
benchmark and the tests start a learner, actors, an evaluator or a router.

A service's config (and, for the learner, the run's ExperimentConfig) is written to a JSON file
and the process started as `python -m ctxnav.services.<service> --service-config FILE`: the
child reads back exactly the dataclass the parent built, with no flags in between to drift.
"""

from __future__ import annotations

import ctypes
import os
import random
import signal
import socket
import subprocess
import sys
import urllib.request
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from prometheus_client.parser import text_string_to_metric_families

from ctxnav.config import to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.storage import write_json

SERVICES = ("learner", "actor", "evaluator", "router")


def service_command(
    service: str,
    config: Any,
    folder: str | Path,
    name: str | None = None,
    experiment: str | Path | ExperimentConfig | None = None,
) -> list[str]:
    """The command line that starts `service` with `config`, written to `<folder>/<name>.json`
    (`name` defaults to the service's). `experiment` (learner only): a config file, or a config to
    write to `<folder>/experiment.json`."""
    if service not in SERVICES:
        raise ValueError(f"unknown service {service!r}; known: {', '.join(SERVICES)}")
    folder = Path(folder)
    path = write_json(folder / f"{name or service}.json", to_dict(config))
    command = [sys.executable, "-m", f"ctxnav.services.{service}", "--service-config", str(path)]
    if isinstance(experiment, ExperimentConfig):
        experiment = write_json(folder / "experiment.json", to_dict(experiment))
    if experiment is not None:
        command += ["--config", str(experiment)]
    return command


PR_SET_PDEATHSIG = 1  # prctl(2): the signal a child gets when the thread that started it dies
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None  # loaded before any fork


AUTOGROUP = Path("/proc/self/autogroup")  # Linux's scheduler autogroup of this process's session


def _child_setup(nice: int, own_session: bool) -> Callable[[], None]:
    """What a service's child runs before exec: its niceness, and on Linux a SIGTERM when its parent
    dies, so a launcher killed with kill -9 leaves no service behind (they checkpoint and exit).

    Where Linux shares the CPU out by session first (the scheduler's autogroups, on by default in
    many kernels), a nice only ranks a process inside its own session: a child started in a session
    of its own would compete as an equal with the others whatever its nice. So such a child also
    gives its nice to its session's autogroup, which ranks the session."""

    def setup() -> None:
        if nice:
            os.nice(nice)
            if own_session and AUTOGROUP.exists():
                AUTOGROUP.write_text(str(nice))
        if _LIBC is not None:
            _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)

    return setup


class ServiceProcess(subprocess.Popen):
    """A started service: a `subprocess.Popen` that knows its name and where its log is. It gets
    SIGTERM if the process that started it dies (Linux). `append`: add to the log (a restarted
    child), rather than start it afresh."""

    def __init__(
        self,
        name: str,
        command: Sequence[str],
        log_path: str | Path,
        env: Mapping[str, str] | None = None,
        new_session: bool = False,
        nice: int = 0,
        append: bool = False,
    ) -> None:
        self.name = name
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "a" if append else "w") as log:  # the child keeps its own copy of the descriptor
            super().__init__(
                list(command),
                stdout=log,
                stderr=subprocess.STDOUT,
                env=dict(env) if env is not None else None,
                start_new_session=new_session,
                preexec_fn=_child_setup(nice, own_session=new_session),
            )


def start_service(
    service: str,
    config: Any,
    folder: str | Path,
    name: str | None = None,
    experiment: str | Path | ExperimentConfig | None = None,
    log_path: str | Path | None = None,
    prefix: Sequence[str] = (),
    **options: Any,
) -> ServiceProcess:
    """Start `service` with `config` (see `service_command`), its output in `log_path` (default
    `<folder>/<name>.log`). `prefix` goes before the command (e.g. `ip netns exec host-b`);
    `options` are ServiceProcess's (env, new_session, nice, append)."""
    name = name or service
    command = [*prefix, *service_command(service, config, folder, name, experiment)]
    return ServiceProcess(name, command, log_path or Path(folder) / f"{name}.log", **options)


EPHEMERAL_PORTS = Path("/proc/sys/net/ipv4/ip_local_port_range")  # Linux: the ports bind(0) and connect() take
FREE_PORT_SPAN = 16384  # free_port draws from this many ports just below that range


def port_free(port: int) -> bool:
    """Whether a TCP port can be bound on 127.0.0.1 now."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def ephemeral_low() -> int:
    """The lowest port of the kernel's ephemeral range (Linux's default where it cannot be read)."""
    try:
        return int(EPHEMERAL_PORTS.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # elsewhere the range differs, and free_port skips a taken port all the same


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for Zenoh endpoints and /metrics), drawn at random from just
    below the kernel's ephemeral range. A port from inside that range (what bind(0) gives) can be taken by any
    process's outgoing connection or bind(0) between this check and the service's own bind, which a parallel
    test run showed as "Address already in use"; a port below it only by another explicit choice."""
    low = ephemeral_low()
    candidates = range(max(1024, low - FREE_PORT_SPAN), low)
    for port in random.SystemRandom().sample(candidates, min(200, len(candidates))):
        if port_free(port):
            return port
    with socket.socket() as s:  # none free below the range (or no room below it): the kernel's choice
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scrape(port: int, address: str = "127.0.0.1") -> dict[str, float]:
    """A service's /metrics as {sample name: value} (of a labelled family, the last sample's)."""
    return {name: value for (name, _), value in scrape_samples(port, address).items()}


def scrape_samples(port: int, address: str = "127.0.0.1", timeout: float = 2.0) -> dict[tuple[str, tuple], float]:
    """A service's /metrics as {(sample name, sorted (label, value) pairs): value}."""
    text = urllib.request.urlopen(f"http://{address}:{port}/metrics", timeout=timeout).read().decode()
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


def child_services(pid: int) -> dict[int, str]:
    """The service processes that `pid` started, {pid: name} (the name of the config file each was
    started with, e.g. "actor-0"), from /proc (Linux): what a test or the soak benchmark kills."""
    found = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            argv = (stat.parent / "cmdline").read_bytes().decode().split("\0")
        except (OSError, IndexError, UnicodeDecodeError):
            continue
        if int(fields[1]) == pid and fields[0] != "Z" and "--service-config" in argv:
            found[int(stat.parent.name)] = Path(argv[argv.index("--service-config") + 1]).stem
    return found
