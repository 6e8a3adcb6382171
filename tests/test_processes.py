"""Service processes die with what started them: a launcher killed with kill -9 leaves no service behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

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
