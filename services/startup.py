"""`ctxnav bench startup`: how long the README's main command takes to start learning on a fresh
machine, i.e. with an empty scene cache.

It runs `ctxnav cluster` as `deploy/run-local.sh` does (default run config, one actor per CPU
beyond the first, the evaluator) in a temporary run folder with an empty `$CTXNAV_CACHE`, scrapes
the learner's /metrics every half second, and reports the seconds from the launch to the first
learned frames and the frames learned by each mark. Then it stops the cluster with Ctrl-C.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ctxnav.services.launcher import LEARNER_METRICS
from ctxnav.services.processes import free_port, scrape

MARKS = (30, 60, 90, 120, 180)  # seconds after the launch at which the learned frames are read


def run(quick: bool = False, extra_args: tuple[str, ...] = ()) -> dict:
    seconds = 60 if quick else MARKS[-1]
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "CTXNAV_CACHE": str(Path(tmp) / "cache"), "PYTHONUNBUFFERED": "1"}
        cmd = [sys.executable, "-m", "ctxnav.services.cli", "cluster", "--zenoh-port", str(free_port()), *extra_args]
        log = Path(tmp) / "cluster.log"
        with open(log, "w") as out:
            start = time.monotonic()
            cluster = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=out, stderr=subprocess.STDOUT)
        first, frames_at, samples = None, {}, []
        try:
            while (elapsed := time.monotonic() - start) < seconds and cluster.poll() is None:
                try:
                    frames = scrape(LEARNER_METRICS).get("ctxnav_env_frames_total", 0.0)
                except OSError:
                    frames = 0.0
                samples.append((round(elapsed, 1), frames))
                if first is None and frames > 0:
                    first = elapsed
                for mark in MARKS:
                    if elapsed >= mark and mark not in frames_at:
                        frames_at[mark] = frames
                time.sleep(0.5)
        finally:
            cluster.send_signal(signal.SIGINT)
            try:
                cluster.wait(timeout=90)
            except subprocess.TimeoutExpired:
                cluster.kill()
        if cluster.returncode not in (0, -signal.SIGINT):
            raise RuntimeError(f"the cluster exited with {cluster.returncode}:\n{log.read_text()[-3000:]}")
        cached = len(list((Path(tmp) / "cache").glob("*.npz")))
    return {
        "command": " ".join(["ctxnav", "cluster", *extra_args]),
        "cpus": os.cpu_count(),
        "first_frames_s": first,
        "frames_at_s": frames_at,
        "scenes_cached_by_the_end": cached,
        "samples": samples[::4],
    }


def table(result: dict) -> str:
    first = result["first_frames_s"]
    lines = [
        f"`{result['command']}` on an empty scene cache, {result['cpus']} CPUs:",
        f"  first learned frames {first:.1f} s after the launch" if first is not None else "  no frames learned",
    ]
    for mark, frames in result["frames_at_s"].items():
        lines.append(f"  by {mark:>4} s: {frames:>12,.0f} frames learned")
    lines.append(f"  scenes cached by the end: {result['scenes_cached_by_the_end']}")
    return "\n".join(lines)
