"""Services on separate hosts: network namespaces joined by veth links stand in for the machines.

Each namespace has its own interfaces, loopback and routes, so a service in one reaches another
only over the links made here, as separate hosts on a LAN would, without leaving this machine.
The addresses are from 198.18.0.0/15 (RFC 2544, set aside for network tests) and exist only
inside the namespaces. Needs root and iproute2 (`ip netns`, `tc`): elsewhere these tests are
skipped, except under CI, where they must run.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from ctxnav import wire
from ctxnav.services.actor.service import ActorServiceConfig
from ctxnav.services.learner.service import LearnerServiceConfig
from ctxnav.services.processes import service_command
from tests.helpers import SMALL_RUN, free_port, wait_for, wait_for_training

REPO = Path(__file__).parent.parent
log = logging.getLogger(__name__)
pytestmark = pytest.mark.cluster  # not in the quick loop (pytest -m "not cluster")
CTXNAV = Path(sys.executable).parent / "ctxnav"  # the entry point next to this interpreter (.venv/bin/ctxnav)
GET = "import sys, urllib.request; sys.stdout.write(urllib.request.urlopen(sys.argv[1], timeout=3).read().decode())"


def _can_make_namespaces() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "network namespaces need iproute2's `ip`"
    probe = f"ctxnav-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], check=True)
    return None


class Hosts:
    """Namespaces as hosts, veth pairs as cables; runs processes on a host; removes it all at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.names: dict[str, str] = {}
        self.procs: list[subprocess.Popen] = []
        self.env = {**os.environ, "CTXNAV_CACHE": str(tmp / "cache"), "PYTHONUNBUFFERED": "1"}

    def host(self, name: str) -> None:
        ns = f"ctxnav-{os.getpid()}-{name}"
        self._ip("netns", "add", ns)
        self.names[name] = ns
        self._ip("-n", ns, "link", "set", "lo", "up")

    def cable(self, a: str, address_a: str, b: str, address_b: str) -> None:
        """A veth pair between hosts a and b with these /24 addresses, e.g. "198.18.0.1"."""
        ends = ((a, f"to-{b}", address_a), (b, f"to-{a}", address_b))
        (_, if_a, _), (_, if_b, _) = ends
        self._ip(
            "link", "add", if_a, "netns", self.names[a], "type", "veth", "peer", "name", if_b, "netns", self.names[b]
        )
        for host, interface, address in ends:
            self._ip("-n", self.names[host], "addr", "add", f"{address}/24", "dev", interface)
            self._ip("-n", self.names[host], "link", "set", interface, "up")

    def run(self, host: str, *argv: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """Start argv on `host`; its output goes to a log file (the process's `log_path`)."""
        log = open(self.tmp / f"{host}-{len(self.procs)}.log", "w")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            ["ip", "netns", "exec", self.names[host], *argv],
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**self.env, **(env or {})},
            cwd=REPO,
            start_new_session=True,  # its own process group: close() kills what a script started too
        )
        proc.log_path = log.name  # type: ignore[attr-defined]
        self.procs.append(proc)
        return proc

    def metrics(self, host: str, url: str) -> dict[tuple[str, tuple], float]:
        """Scrape a /metrics URL from `host` (as a Prometheus there would); {} while unreachable."""
        got = subprocess.run(
            ["ip", "netns", "exec", self.names[host], sys.executable, "-c", GET, url], capture_output=True, text=True
        )
        if got.returncode != 0:
            return {}
        return {
            (s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(got.stdout)
            for s in family.samples
        }

    def metric(self, where: tuple[str, str], name: str, **labels: str) -> float:
        """One sample from the /metrics URL of `where` = (host scraped from, URL); NaN if absent."""
        return self.metrics(*where).get((name, tuple(sorted(labels.items()))), float("nan"))

    def reaches(self, host: str, address: str, port: int) -> bool:
        """Whether a TCP connection from `host` to address:port is accepted."""
        code = f"import socket; socket.create_connection(('{address}', {port}), timeout=2)"
        argv = ["ip", "netns", "exec", self.names[host], sys.executable, "-c", code]
        return subprocess.run(argv, capture_output=True).returncode == 0

    def routes(self, host: str, address: str) -> bool:
        """Whether `host` has any route to `address`."""
        return (
            subprocess.run(["ip", "-n", self.names[host], "route", "get", address], capture_output=True).returncode == 0
        )

    def cut(self, a: str, b: str) -> None:
        """Make the cable between a and b drop everything, silently: a blackhole qdisc on both ends
        discards each packet as if sent, while links, addresses and routes stay up. As with a switch
        failing between the hosts, no socket hears of it (no RST, no ICMP, no link event); Zenoh only
        notices the keep-alives stopping."""
        for here, there in ((a, b), (b, a)):
            subprocess.run(
                ["tc", "-n", self.names[here], "qdisc", "add", "dev", f"to-{there}", "root", "blackhole"],
                check=True,
                capture_output=True,
            )

    def mend(self, a: str, b: str) -> None:
        """Undo `cut`."""
        for here, there in ((a, b), (b, a)):
            subprocess.run(
                ["tc", "-n", self.names[here], "qdisc", "del", "dev", f"to-{there}", "root"],
                check=True,
                capture_output=True,
            )

    def close(self) -> None:
        for p in self.procs:
            with contextlib.suppress(ProcessLookupError):  # gone: every process in the group has exited
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=20)
        for ns in self.names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)

    @staticmethod
    def _ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture()
def hosts(tmp_path):
    why_not = _can_make_namespaces()
    if why_not:
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the multi-host tests, but {why_not}")
        pytest.skip(why_not)
    h = Hosts(tmp_path)
    yield h
    h.close()


def stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError("no exit after SIGTERM; log:\n" + Path(proc.log_path).read_text()[-3000:]) from None


def test_actors_on_another_host_join_the_learners_endpoint(hosts):
    """docs/deploy.md, "Several hosts": the learner listens on its address, remote-actors.sh starts
    actors on host B, and each side's /metrics is scraped from the other host."""
    hosts.host("a")
    hosts.host("b")
    hosts.cable("a", "198.18.0.1", "b", "198.18.0.2")
    learner_metrics, actor_metrics = "http://198.18.0.1:9100/metrics", "http://198.18.0.2:{}/metrics"
    learner = LearnerServiceConfig(
        run="exp1",
        listen=("tcp/198.18.0.1:7447",),
        metrics_address="198.18.0.1",
        checkpoint_dir=str(hosts.tmp / "checkpoints"),
    )
    learner = hosts.run("a", *service_command("learner", learner, hosts.tmp, experiment=SMALL_RUN))
    actors = hosts.run(
        "b",
        "bash",
        "deploy/remote-actors.sh",
        "tcp/198.18.0.1:7447",
        "2",
        "--run",
        "exp1",
        env={"SKIP_SETUP": "1", "CTXNAV": str(CTXNAV), "METRICS_ADDRESS": "198.18.0.2"},
    )
    procs = [learner, actors]
    actor_urls = [("a", actor_metrics.format(port)) for port in (9110, 9111)]
    wait_for_training(hosts.metric, ("b", learner_metrics), actor_urls, procs)
    assert hosts.metric(("b", learner_metrics), "ctxnav_rollouts_received_total") > 0
    assert stop(actors) == 0, Path(actors.log_path).read_text()[-3000:]
    wait_for(
        "the actors' liveliness to go",
        lambda: hosts.metric(("b", learner_metrics), "ctxnav_actors_alive") == 0,
        procs=[learner],
    )
    assert stop(learner) == 0


def test_client_mode_services_talk_only_through_a_router(hosts):
    """docs/deploy.md, "A Zenoh router": learner and actor hosts have no route to each other, only
    to the router host in between; with deploy/zenoh/client.json5 they train through it."""
    for name in ("learner", "router", "actor"):
        hosts.host(name)
    hosts.cable("learner", "198.18.1.2", "router", "198.18.1.1")
    hosts.cable("actor", "198.18.2.2", "router", "198.18.2.1")
    client = str(REPO / "deploy" / "zenoh" / "client.json5")
    learner = LearnerServiceConfig(
        run="exp1", zenoh_config=client, connect=("tcp/198.18.1.1:7447",), checkpoint_dir=str(hosts.tmp / "checkpoints")
    )
    learner = hosts.run("learner", *service_command("learner", learner, hosts.tmp, experiment=SMALL_RUN))
    actor = ActorServiceConfig(run="exp1", zenoh_config=client, connect=("tcp/198.18.2.1:7447",), metrics_port=9110)
    actor = hosts.run("actor", *service_command("actor", actor, hosts.tmp))
    # Started last: client-mode services wait for their router, so the order does not matter.
    for proc in (learner, actor):
        wait_for(
            "a client-mode service to wait for the router",
            lambda proc=proc: "cannot open the Zenoh session yet" in Path(proc.log_path).read_text(),
            procs=[learner, actor],
        )
    router = hosts.run(
        "router", str(CTXNAV), "router", "--zenoh-config", str(REPO / "deploy" / "zenoh" / "router.json5")
    )
    procs = [router, learner, actor]
    learner_metrics, actor_metrics = "http://127.0.0.1:9100/metrics", "http://127.0.0.1:9110/metrics"
    wait_for("the router to listen", lambda: hosts.reaches("actor", "198.18.2.1", 7447), procs=procs)
    assert not hosts.routes("actor", "198.18.1.2") and not hosts.routes("learner", "198.18.2.2")
    wait_for_training(hosts.metric, ("learner", learner_metrics), [("actor", actor_metrics)], procs)
    for proc in (actor, learner, router):
        assert stop(proc) == 0, Path(proc.log_path).read_text()[-3000:]


@pytest.fixture()
def started():
    """Processes a test starts; any still running at the end (the test failed) are killed."""
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=20)


def start(started: list, log: Path, *argv: str) -> subprocess.Popen:
    proc = subprocess.Popen(argv, stdout=open(log, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115 - closed with it
    proc.log_path = str(log)  # type: ignore[attr-defined]
    started.append(proc)
    return proc


def test_the_router_forwards_between_client_sessions_on_loopback(tmp_path, started):
    """`ctxnav router` alone (no namespaces needed): client sessions opened before it is up wait for
    it, then exchange data through it; a client-mode service waiting for it stops on SIGTERM."""
    client = str(REPO / "deploy" / "zenoh" / "client.json5")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "actor.log"
    actor = start(
        started, log, str(CTXNAV), "actor", "--zenoh-config", client, "--connect", endpoint, "--metrics-port", "0"
    )
    wait_for("the actor to wait for its router", lambda: "cannot open the Zenoh session yet" in log.read_text())
    assert stop(actor) == 0

    opened: list = []
    give_up = threading.Event()  # set at the end: a failed test must not leave the opener retrying
    opener = threading.Thread(
        target=lambda: opened.extend(
            wire.open_session(connect=[endpoint], config_file=client, stop=give_up) for _ in "ab"
        )
    )
    opener.start()
    try:
        time.sleep(1.0)  # the sessions are now retrying
        router = start(started, tmp_path / "router.log", str(CTXNAV), "router", "--listen", endpoint)
        opener.join(timeout=30)
        assert len(opened) == 2 and None not in opened, "client sessions did not open once the router was up"
        got: list[bytes] = []
        sub = opened[0].declare_subscriber("ctxnav/test/x", lambda s: got.append(s.payload.to_bytes()))
        wait_for("data through the router", lambda: opened[1].put("ctxnav/test/x", b"hi") or got, procs=[router])
        assert got[0] == b"hi"
        sub.undeclare()
    finally:
        give_up.set()
        opener.join(timeout=10)
        for session in opened:
            if session is not None:
                session.close()
    assert stop(router) == 0
    assert "listening on" in Path(router.log_path).read_text()


def frames(hosts: Hosts, where: tuple[str, str], service: str = "learner") -> float:
    return hosts.metric(where, "ctxnav_env_frames_total", service=service)


def settled(hosts: Hosts, where: tuple[str, str], procs) -> float:
    """The learner's frames once they stop growing: it has learned what it had received."""
    seen = [frames(hosts, where)]

    def still() -> bool:
        time.sleep(1.5)
        seen.append(frames(hosts, where))
        return seen[-1] == seen[-2]

    wait_for("the learner's frames to settle", still, procs=procs)
    return seen[-1]


def seconds_until_learning(hosts: Hosts, where: tuple[str, str], base: float, procs) -> float:
    """Seconds until the learner's frames pass `base` (waits up to a minute, to measure a miss too)."""
    start = time.monotonic()
    wait_for("the learner to learn again", lambda: frames(hosts, where) > base, timeout=60, procs=procs)
    return time.monotonic() - start


def test_an_actor_host_cut_off_for_30_s_carries_on_and_rejoins(hosts):
    """Issue 13: the link between an actor host and the learner host goes silent for 30 s (`cut`:
    the hard case, where nothing tells either side). The learner keeps learning from the actor on its
    own host meanwhile, the cut-off actor keeps acting, and within 10 s of the link coming back the
    learner learns from it again, though its weights are by then hundreds of versions old.

    The near actor stops before the link comes back, so every frame learned after is the far one's."""
    hosts.host("a")
    hosts.host("b")
    hosts.cable("a", "198.18.0.1", "b", "198.18.0.2")
    endpoint = "tcp/198.18.0.1:7447"
    learner = LearnerServiceConfig(run="exp1", listen=(endpoint,), checkpoint_dir=str(hosts.tmp / "checkpoints"))
    learner = hosts.run("a", *service_command("learner", learner, hosts.tmp, experiment=SMALL_RUN))

    def actor(host: str, actor_id: str, port: int) -> subprocess.Popen:
        config = ActorServiceConfig(run="exp1", connect=(endpoint,), actor_id=actor_id, metrics_port=port)
        return hosts.run(host, *service_command("actor", config, hosts.tmp, name=actor_id))

    near, far = actor("a", "near", 9111), actor("b", "far", 9110)
    learner_at, near_at, far_at = (
        ("a", "http://127.0.0.1:9100/metrics"),
        ("a", "http://127.0.0.1:9111/metrics"),
        ("b", "http://127.0.0.1:9110/metrics"),
    )
    wait_for_training(hosts.metric, learner_at, [near_at, far_at], [learner, near, far])
    far_acted = frames(hosts, far_at, "actor")
    far_version = hosts.metric(far_at, "ctxnav_weights_version", service="actor")

    hosts.cut("a", "b")
    cut_at = time.monotonic()
    learned = [(cut_at, frames(hosts, learner_at))]  # (time, frames) while the near actor runs
    while time.monotonic() - cut_at < 20:
        time.sleep(1.0)
        learned.append((time.monotonic(), frames(hosts, learner_at)))
    assert stop(near) == 0
    base = settled(hosts, learner_at, [learner, far])
    time.sleep(max(0.0, cut_at + 30 - time.monotonic()))
    assert frames(hosts, far_at, "actor") > far_acted, "the cut-off actor stopped acting"
    hosts.mend("a", "b")
    cut = time.monotonic() - cut_at
    delay = seconds_until_learning(hosts, learner_at, base, [learner, far])

    values = [f for _, f in learned]
    assert not any(math.isnan(f) for f in values), f"the learner's /metrics stopped answering: {values}"
    grew = [cut_at] + [t for (t, f), (_, before) in zip(learned[1:], learned) if f > before] + [learned[-1][0]]
    stall = max(b - a for a, b in zip(grew, grew[1:]))
    # A weights broadcast (BLOCK) to the silent host waits up to Zenoh's wait_before_close, 5 s, and the
    # learner's session delivers no rollout meanwhile, the near actor's included: moving the put to a
    # thread of its own left the same 4.5 s without a learned frame (measured), so the pause is Zenoh's.
    assert stall < 10, f"the learner learned nothing for {stall:.1f} s of the cut: {values}"
    log.info(
        "link cut for %.1f s: learning stalled %.1f s at most; learned from the far actor %.1f s after",
        cut,
        stall,
        delay,
    )
    assert delay <= 10, f"learning from the cut-off actor resumed {delay:.1f} s after the link came back"
    wait_for(
        "the far actor on weights of after the cut",
        lambda: hosts.metric(far_at, "ctxnav_weights_version", service="actor") > far_version,
        procs=[learner, far],
    )
    for proc in (far, learner):
        assert stop(proc) == 0, Path(proc.log_path).read_text()[-3000:]


def test_training_resumes_after_a_router_restart(hosts):
    """Issue 13: in the router topology, the router is killed (SIGKILL) and started again on the same
    endpoint 10 s later; the client-mode learner and actor carry on (same processes), and training
    resumes within 10 s of the router being back."""
    for name in ("learner", "router", "actor"):
        hosts.host(name)
    hosts.cable("learner", "198.18.1.2", "router", "198.18.1.1")
    hosts.cable("actor", "198.18.2.2", "router", "198.18.2.1")
    client = str(REPO / "deploy" / "zenoh" / "client.json5")
    router_argv = (str(CTXNAV), "router", "--zenoh-config", str(REPO / "deploy" / "zenoh" / "router.json5"))
    router = hosts.run("router", *router_argv)
    learner = LearnerServiceConfig(
        run="exp1", zenoh_config=client, connect=("tcp/198.18.1.1:7447",), checkpoint_dir=str(hosts.tmp / "checkpoints")
    )
    learner = hosts.run("learner", *service_command("learner", learner, hosts.tmp, experiment=SMALL_RUN))
    actor = ActorServiceConfig(run="exp1", zenoh_config=client, connect=("tcp/198.18.2.1:7447",), metrics_port=9110)
    actor = hosts.run("actor", *service_command("actor", actor, hosts.tmp))
    learner_at, actor_at = ("learner", "http://127.0.0.1:9100/metrics"), ("actor", "http://127.0.0.1:9110/metrics")
    wait_for_training(hosts.metric, learner_at, [actor_at], [router, learner, actor])

    router.kill()
    router.wait(timeout=20)
    killed = time.monotonic()
    base = settled(hosts, learner_at, [learner, actor])
    time.sleep(max(0.0, killed + 10 - time.monotonic()))
    router = hosts.run("router", *router_argv)
    wait_for("the router to listen again", lambda: hosts.reaches("actor", "198.18.2.1", 7447), procs=[router])
    delay = seconds_until_learning(hosts, learner_at, base, [router, learner, actor])
    log.info("router back: learning again %.1f s after", delay)
    assert delay <= 10, f"training resumed {delay:.1f} s after the router came back"
    assert learner.poll() is None and actor.poll() is None  # carried on: neither was restarted
    for proc in (actor, learner, router):
        assert stop(proc) == 0, Path(proc.log_path).read_text()[-3000:]
