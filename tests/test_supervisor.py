"""The cluster's restart policy on real (tiny) processes: backoff, the cap on failed starts, final exits."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

from ctxnav.services.launcher import actor_count, status_line
from ctxnav.services.processes import ServiceProcess
from ctxnav.services.supervisor import RestartPolicy, Stop, Supervisor

CRASH = "import sys; print('bad config: field learner.gamma must be in (0, 1]'); sys.exit(3)"


def starter(tmp: Path, code: str):
    started: list[bool] = []

    def start(name: str, restart: bool) -> ServiceProcess:
        started.append(restart)
        return ServiceProcess(name, [sys.executable, "-c", code], tmp / f"{name}.log", append=restart)

    return start, started


def dead(supervisor: Supervisor, name: str) -> None:
    supervisor.children[name].process.wait(timeout=30)


def test_a_child_that_dies_at_once_is_restarted_with_doubling_waits_then_given_up_with_its_log(tmp_path):
    start, started = starter(tmp_path, CRASH)
    restarts: list[str] = []
    policy = RestartPolicy(restart_backoff=2.0, restart_max_backoff=5.0, max_restarts=3, restart_window=30.0)
    supervisor = Supervisor({"learner": "learner"}, start, policy, restarted=restarts.append)
    supervisor.start_all()
    child = supervisor.children["learner"]
    now, waits = child.started, []
    for _ in range(3):
        dead(supervisor, "learner")
        now += 0.5
        assert supervisor.check(now) is None
        waits.append(child.due - now)
        now = child.due
        assert supervisor.check(now) is None  # due: started again
        assert child.due is None
    assert waits == [2.0, 4.0, 5.0]  # doubled, then capped
    assert restarts == ["learner"] * 3 and started == [False, True, True, True]
    dead(supervisor, "learner")
    stop = supervisor.check(now + 0.5)
    assert isinstance(stop, Stop) and not stop.ok
    assert "4 times in a row" in stop.reason and "bad config: field learner.gamma" in stop.reason
    assert (tmp_path / "learner.log").read_text().count("bad config") == 4  # a restart appends to the log


def test_a_child_that_ran_past_the_window_restarts_after_the_first_wait_however_often(tmp_path):
    start, _ = starter(tmp_path, "pass")
    policy = RestartPolicy(restart_backoff=1.0, max_restarts=1, restart_window=10.0)
    supervisor = Supervisor({"actor-0": "actor"}, start, policy)
    supervisor.start_all()
    child = supervisor.children["actor-0"]
    now = child.started
    for _ in range(4):  # each ran 60 s before it died: never a failed start
        dead(supervisor, "actor-0")
        now += 60
        assert supervisor.check(now) is None
        assert child.due - now == 1.0 and child.failed_starts == 0
        now = child.due
        supervisor.check(now)


def test_a_final_exit_stops_the_cluster_and_a_running_child_is_left_alone(tmp_path):
    start, started = starter(tmp_path, "import time; time.sleep(60)")
    final = ServiceProcess("learner", [sys.executable, "-c", "pass"], tmp_path / "learner.log")
    supervisor = Supervisor(
        {"actor-0": "actor", "learner": "learner"},
        lambda name, restart: final if name == "learner" else start(name, restart),
        final=lambda name, status: name == "learner" and status == 0,
    )
    supervisor.start_all()
    try:
        final.wait(timeout=30)
        stop = supervisor.check(time.monotonic())
        assert stop == Stop("the learner exited (0)", ok=True)
        assert supervisor.children["actor-0"].process.poll() is None and started == [False]
    finally:
        supervisor.children["actor-0"].process.kill()
        supervisor.children["actor-0"].process.wait()


@pytest.mark.parametrize("field", ["restart_backoff", "restart_max_backoff", "restart_window"])
def test_a_bad_policy_names_its_field(field):
    with pytest.raises(ValueError, match=field):
        RestartPolicy(**{field: 0})


def test_the_status_line_shows_the_runs_frames_not_the_processs():
    """A resumed learner's counter starts again at 0; the status line and its ETA use the run's frames."""
    metrics = {"ctxnav_run_frames": 600.0, "ctxnav_env_frames_total": 100.0, "ctxnav_frames_per_second": 50.0}
    line = status_line(metrics | {"ctxnav_weights_version": 1001, "ctxnav_actors_alive": 1}, budget=1000)
    assert line == "frames 600/1000 (60.0%) 50 fps | version 1001 | actors alive 1 | ETA 8s"


def test_more_actors_than_cpus_warns(capsys):
    assert actor_count(None, cpus=8) == 7 and actor_count(2, cpus=2) == 2
    assert capsys.readouterr().err == ""
    assert actor_count(5, cpus=2) == 5
    assert "warning: 5 actors on 2 CPUs" in capsys.readouterr().err
