"""The CPU a niced service in a session of its own gets beside an un-niced one, both on one core:
as the launcher started the evaluator before 2026-12-22 (nice 10 on the process only) and since
(the session's autogroup niced too, `ServiceProcess`). Prints a table and JSON."""

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ctxnav.services.processes import ServiceProcess

SPIN = [sys.executable, "-c", "while True: pass"]
SECONDS = 5.0


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def share(start_niced) -> float:
    """The niced spinner's part of the CPU the two spinners got in SECONDS."""
    with tempfile.TemporaryDirectory() as folder:
        first = ServiceProcess("first", SPIN, Path(folder) / "first.log", new_session=True)
        niced = start_niced(Path(folder))
        try:
            time.sleep(SECONDS)
            a, b = cpu_seconds(first.pid), cpu_seconds(niced.pid)
        finally:
            for p in (first, niced):
                p.kill()
                p.wait()
    return b / (a + b)


os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, inherited by the children
results = {
    "process nice only (before)": share(
        lambda f: subprocess.Popen(SPIN, start_new_session=True, preexec_fn=lambda: os.nice(10))
    ),
    "process and session nice (ServiceProcess)": share(
        lambda f: ServiceProcess("niced", SPIN, f / "niced.log", new_session=True, nice=10)
    ),
}
print("| nice 10 service in its own session | its share of one core beside an un-niced one |")
print("| --- | ---: |")
for name, value in results.items():
    print(f"| {name} | {100 * value:.1f}% |")
print(
    json.dumps(
        {
            "seconds": SECONDS,
            "autogroups": Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip(),
            "niced_share": results,
        }
    )
)
