"""A cluster that heals itself, for real: `ctxnav cluster` processes whose children are killed with
kill -9 (the short soak of `ctxnav bench soak`), and one whose learner cannot start at all."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from ctxnav.config import to_dict
from ctxnav.services import soak as soak_bench
from ctxnav.services.processes import free_port
from ctxnav.services.soak import SoakConfig, run_soak
from ctxnav.storage import write_json
from tests.helpers import SMALL_RUN

pytestmark = pytest.mark.cluster  # not in the quick loop (pytest -m "not cluster")
CHECKPOINT_SECONDS = 20  # the learner service's default period: what a kill -9 may lose, at most


def test_the_short_soak_kills_every_kind_of_child_and_the_cluster_heals_each_time(tmp_path, monkeypatch):
    monkeypatch.setenv("CTXNAV_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CTXNAV_SOAK_DIR", str(tmp_path / "soak"))
    config = SoakConfig(minutes=1.5, kill_actor_every=25, kill_learner_every=40, kill_evaluator_every=55)
    result = run_soak(config, quick=True)
    calm, soak = result["undisturbed"], result["disturbed"]
    logs = f"see {tmp_path / 'soak'}: {soak['log']}"
    assert calm["exit_status"] == soak["exit_status"] == 0, logs  # both ran to their deadline
    assert calm["frames"] > 0 and calm["restarts"] == {"actor": 0, "learner": 0, "evaluator": 0}, calm
    # each kill -9 was restarted: actors, the learner (twice) and the evaluator
    assert soak["kills"] == {"actor": 3, "learner": 2, "evaluator": 1}, soak["kills"]
    assert soak["restarts"] == {kind: float(n) for kind, n in soak["kills"].items()}, logs
    for kill in soak["learner_kills"]:  # it resumed from a checkpoint at most a period old, and learned again
        assert "recovery_seconds" in kill, (kill, logs)
        assert kill["lost_updates"] >= 0 and kill["lost_seconds"] <= CHECKPOINT_SECONDS + 5, kill
    assert soak["version_monotonic"], logs  # over both learner restarts (a restarted learner's /metrics included)
    assert soak["versions_sampled"] > 30, (soak["versions_sampled"], logs)
    assert soak["frames"] > soak["learner_kills"][-1]["resumed_frames"]
    assert soak["messages_dropped"] == 0 and soak["checkpoint_failures"] == 0


def test_a_soak_run_that_ends_before_its_minutes_is_an_error(tmp_path, monkeypatch):
    """A cluster that stops early (here: at a frame budget it reaches in seconds) is not a soak of
    that length: comparing its frames with the other run's would be wrong, so the soak refuses it."""
    monkeypatch.setenv("CTXNAV_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(soak_bench, "UNREACHABLE_FRAMES", 2_000)
    exp = soak_bench.experiment("ours_grid", quick=True)
    config = SoakConfig(minutes=2, kill_actor_every=None, kill_learner_every=None)
    with pytest.raises(RuntimeError, match=r"the cluster stopped after \d+ s of the soak's 120 \(exit status 0"):
        soak_bench.run_once(exp, config, tmp_path / "run", disturbed=False)


def test_a_child_that_fails_at_every_start_stops_the_cluster_with_its_last_log_lines(tmp_path):
    """The learner's endpoint is taken, so it dies at once every time: after the cap the launcher
    stops the cluster (exit status 1) and shows why, instead of restarting it forever."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        experiment = write_json(tmp_path / "experiment.json", to_dict(SMALL_RUN))
        cmd = [sys.executable, "-m", "ctxnav.services.cli", "cluster", "--config", str(experiment), "--actors", "1"]
        cmd += ["--run-dir", str(tmp_path / "run"), "--zenoh-port", str(taken.getsockname()[1])]
        cmd += ["--metrics-port", str(free_port()), "--restart-backoff", "0.2", "--max-restarts", "2"]
        env = {**os.environ, "CTXNAV_CACHE": str(tmp_path / "cache")}
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert done.returncode == 1, done.stderr[-3000:]
    err = done.stderr
    assert err.count("learner exited (1)") == 3 and "restarting it in 0.2 s" in err and "in 0.4 s" in err, err[-3000:]
    assert "within 30 s of its start 3 times in a row; not restarting it again" in err, err[-3000:]
    assert "Address already in use" in err  # the learner's own log line, shown by the launcher
    assert (tmp_path / "run" / "logs" / "learner.log").read_text().count("Address already in use") == 3
