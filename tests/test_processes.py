"""Service processes die with what started them: a launcher killed with kill -9 leaves no service behind."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ctxnav.services.processes import ServiceProcess, ephemeral_low, free_port, port_free

PARENT = r"""
import sys, time
from ctxnav.services.processes import ServiceProcess
child = (
    "import signal, sys, time;"
    "signal.signal(signal.SIGTERM, lambda *a: (open(sys.argv[1], 'w').write('term'), sys.exit(0)));"
    "time.sleep(60)"
)
p = ServiceProcess("sleeper", [sys.executable, "-c", child, sys.argv[1]], sys.argv[1] + ".log")
print(p.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_service_gets_sigterm_when_its_parent_is_killed(tmp_path):
    flag = tmp_path / "flag"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(flag)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    time.sleep(0.5)  # the child has installed its handler
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.monotonic() + 10
    while not (flag.exists() and flag.read_text() == "term"):  # the handler may be mid-write
        assert time.monotonic() < deadline, "the orphaned service never got SIGTERM"
        time.sleep(0.1)
    deadline = time.monotonic() + 10
    while not exited(child):  # and it exited (reaped, or a zombie awaiting its new parent's wait)
        assert time.monotonic() < deadline, "the service did not exit after SIGTERM"
        time.sleep(0.1)


def exited(pid: int) -> bool:
    try:
        return "State:\tZ" in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not Path("/proc/self/autogroup").exists(), reason="the kernel has no scheduler autogroups")
def test_a_niced_service_in_a_session_of_its_own_nices_its_session_too(tmp_path):
    """With autogroups the CPU is shared out by session first, so a niced evaluator in its own
    session (how the launcher starts it) would otherwise take as much as the learner."""
    sleeper = [sys.executable, "-c", "import time; time.sleep(30)"]
    ours = Path("/proc/self/autogroup").read_text()
    started = {
        own: ServiceProcess(f"own{own}", sleeper, tmp_path / f"{own}.log", new_session=own, nice=10)
        for own in (True, False)
    }
    try:
        time.sleep(0.5)  # exec'd
        for process in started.values():
            assert os.getpriority(os.PRIO_PROCESS, process.pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + 10)
        own_group = Path(f"/proc/{started[True].pid}/autogroup").read_text()
        assert own_group != ours and own_group.split()[-2:] == ["nice", "10"]
        # a child left in our session leaves its autogroup (ours, the launcher's) as it was
        assert (
            Path(f"/proc/{started[False].pid}/autogroup").read_text()
            == ours
            == Path("/proc/self/autogroup").read_text()
        )
    finally:
        for process in started.values():
            process.kill()
            process.wait()


def test_free_ports_are_bindable_and_below_the_kernels_ephemeral_range():
    """Ports the kernel hands out for bind(0) and outgoing connections can be taken between free_port's check
    and a service's bind, so free_port stays below them."""
    low = ephemeral_low()
    ports = {free_port() for _ in range(20)}
    assert len(ports) > 1, "free_port always gave the same port"
    for port in ports:
        assert 1024 <= port < low and port_free(port)
    with socket.socket() as held:
        held.bind(("127.0.0.1", ports.pop()))
        assert not port_free(held.getsockname()[1])
