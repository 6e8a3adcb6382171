"""deploy/slurm/ctxnav.sbatch under a real Slurm (Debian's slurm-wlm and munge): a one-node cluster on
this host runs the job, trains, and stops cleanly on scancel."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import free_port, wait_for
from tests.test_services import EXPERIMENT, metric

REPO = Path(__file__).parent.parent
SCRIPT = REPO / "deploy" / "slurm" / "ctxnav.sbatch"
MAX_CPUS = 4  # the node's CPUs at most (config_overrides lets it declare fewer): an actor on each costs memory
PROGRAMS = {"sbatch": "slurm-client", "slurmctld": "slurmctld", "slurmd": "slurmd", "munged": "munge"}
SLURM_CONF = """\
ClusterName=ctxnavtest
SlurmctldHost={host}
SlurmUser=root
SlurmdUser=root
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={tmp}/munge/socket
StateSaveLocation={tmp}/ctld
SlurmdSpoolDir={tmp}/spool
SlurmctldPidFile={tmp}/slurmctld.pid
SlurmdPidFile={tmp}/slurmd.pid
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SlurmdParameters=config_overrides
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory={memory} State=UNKNOWN
PartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP
"""


class Slurm:
    """munged, slurmctld and slurmd in the foreground, all state in `tmp`, this host the only node."""

    def __init__(self, tmp: Path, cpus: int) -> None:
        self.tmp = tmp
        self.cpus = cpus
        self.daemons: list[subprocess.Popen] = []
        self.logs: list = []
        self.jobs: list[str] = []
        env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "SBATCH_", "SRUN_"))}
        self.env = {**env, "SLURM_CONF": str(tmp / "slurm.conf")}

    def start(self, name: str, *command: str) -> subprocess.Popen:
        log = open(self.tmp / f"{name}.log", "w")  # noqa: SIM115 (open while the daemon runs)
        self.logs.append(log)
        proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=self.env)
        proc.log_path = log.name
        self.daemons.append(proc)
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()[-2000:]

    def run(self, *command: str, cwd: Path | None = None, env: dict | None = None) -> str:
        return subprocess.run(
            command, cwd=cwd, env={**self.env, **(env or {})}, check=True, capture_output=True, text=True
        ).stdout

    def job_state(self, job: str) -> str:
        return re.search(r"JobState=(\S+)", self.run("scontrol", "-o", "show", "job", job))[1]

    def stop(self) -> None:
        """Cancel the jobs and wait for their processes (Slurm kills what outlives KillWait), then the daemons."""
        try:
            for job in self.jobs:
                subprocess.run(["scancel", job], env=self.env, capture_output=True)
            for job in self.jobs:
                wait_for(f"job {job}'s processes to end", lambda job=job: not job_processes(job), timeout=60)
        finally:
            for proc in reversed(self.daemons):
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            for log in self.logs:
                log.close()


def job_processes(job: str) -> list[str]:
    """The command lines of the processes running for Slurm job `job` (from their environment)."""
    found = []
    for environ in Path("/proc").glob("[0-9]*/environ"):
        try:
            if f"SLURM_JOB_ID={job}".encode() in environ.read_bytes().split(b"\0"):
                found.append((environ.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode())
        except OSError:
            continue
    return found


def require_slurm() -> None:
    """Debian's slurm-wlm and munge: skipped where missing, a failure under CI (deploy/run-tests.sh installs them)."""
    missing = [name for name in PROGRAMS if shutil.which(name) is None]
    if missing:
        packages = " ".join(sorted({PROGRAMS[name] for name in missing}))
        reason = f"no {', '.join(missing)} (apt-get install {packages}; deploy/run-tests.sh installs them as root)"
        if os.environ.get("CI"):
            pytest.fail(f"{reason}: CI must run this test")
        pytest.skip(reason)


@pytest.fixture()
def slurm(tmp_path):
    require_slurm()
    if os.geteuid() != 0:
        pytest.skip("slurmd must run as root to start jobs' processes; this test runs as an ordinary user")
    # this host, its real memory and CPU count (up to MAX_CPUS), as slurmd finds them
    found = subprocess.run(["slurmd", "-C"], check=True, capture_output=True, text=True).stdout
    host, cpus, memory = re.search(r"NodeName=(\S+) CPUs=(\d+) .*RealMemory=(\d+)", found).groups()
    cpus = min(int(cpus), MAX_CPUS)
    if cpus < 2:
        pytest.skip("one CPU: the job would start the learner and no actor")
    tmp = tmp_path / "slurm"
    for folder in ("munge", "ctld", "spool"):
        (tmp / folder).mkdir(parents=True)
    key = tmp / "munge" / "key"
    key.write_bytes(os.urandom(128))
    key.chmod(0o600)
    ports = {"ctld_port": free_port(), "slurmd_port": free_port()}
    conf = SLURM_CONF.format(host=host, cpus=cpus, memory=memory, tmp=tmp, **ports)
    (tmp / "slurm.conf").write_text(conf)
    cluster = Slurm(tmp, cpus)
    try:
        munge = tmp / "munge"
        munged = cluster.start(
            "munged",
            *("munged", "--foreground", "--force", f"--key-file={key}", f"--socket={munge / 'socket'}"),
            *(f"--pid-file={munge / 'pid'}", f"--log-file={munge / 'log'}", f"--seed-file={munge / 'seed'}"),
        )
        try:
            wait_for("munged's socket", (munge / "socket").exists, timeout=10, procs=[munged])
        except AssertionError as e:
            pytest.skip(f"munged does not start here: {e}")
        cluster.start("slurmctld", "slurmctld", "-D", "-i")
        cluster.start("slurmd", "slurmd", "-D")

        def idle() -> bool:
            found = subprocess.run(["sinfo", "-h", "-N", "-o", "%t"], env=cluster.env, capture_output=True, text=True)
            return found.stdout.split() == ["idle"]

        try:
            wait_for("the node to show idle in sinfo", idle, timeout=30, procs=cluster.daemons)
        except AssertionError as e:
            pytest.skip(
                f"slurmctld and slurmd do not run here: {e}\n{cluster.log('slurmctld')}\n{cluster.log('slurmd')}"
            )
        yield cluster
    finally:
        cluster.stop()


def test_the_job_script_documents_its_settings_and_refuses_to_run_outside_slurm():
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)
    script = SCRIPT.read_text()
    shown = subprocess.run(["bash", str(SCRIPT), "--help"], capture_output=True, text=True)
    assert shown.returncode == 0 and "sbatch" in shown.stdout
    settings = {name for name in re.findall(r"\$\{([A-Z_]+):-", script) if not name.startswith("SLURM_")}
    assert {"RUN_DIR", "METRICS_ADDRESS", "ZENOH_PORT", "CTXNAV"} <= settings
    for name in settings:
        assert re.search(rf"^ {{2,}}{name} ", shown.stdout, re.M), f"{name} is not documented at the top"
    env = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
    outside = subprocess.run(["bash", str(SCRIPT)], capture_output=True, text=True, env=env)
    assert outside.returncode == 2 and "not in a Slurm job" in outside.stderr


@pytest.mark.cluster
def test_sbatch_trains_scancel_stops_it_cleanly_and_a_resubmission_resumes(slurm, tmp_path):
    submit_dir = tmp_path / "submit"
    submit_dir.mkdir()
    learner_port, evaluator_port, actor_base = free_port(), free_port(), free_port()
    actors = slurm.cpus - 1  # one per CPU but the learner's
    env = {
        "CTXNAV": str(Path(sys.executable).parent / "ctxnav"),
        "CTXNAV_CACHE": str(tmp_path / "cache"),
        "ZENOH_PORT": str(free_port()),
        "LEARNER_METRICS_PORT": str(learner_port),
        "EVALUATOR_METRICS_PORT": str(evaluator_port),
        "ACTOR_METRICS_PORT_BASE": str(actor_base),
        "EVALUATOR_FLAGS": "--episodes 1",  # its first evaluation (of version 0) stays short
    }
    run_dir = submit_dir / "runs" / "slurm-ctxnav-test"  # the default: under the submit directory, by job name
    logs = run_dir / "logs"

    def submit() -> str:
        # --max-seconds: a learner left behind by a failed test still ends, and its job with it
        command = ("sbatch", "--parsable", "-J", "ctxnav-test", str(SCRIPT), *EXPERIMENT, "--max-seconds", "300")
        job = slurm.run(*command, cwd=submit_dir, env=env).strip()
        slurm.jobs.append(job)
        return job

    def output(job: str) -> str:
        """The job's output and its services' log tails."""
        files = [*submit_dir.glob(f"slurm-*-{job}.out"), *sorted(logs.glob("*.log"))]
        return "\n".join(f"--- {p.name}:\n{p.read_text()[-1500:]}" for p in files)

    def running(job: str) -> bool:
        state = slurm.job_state(job)
        assert state in ("PENDING", "RUNNING"), f"job {job} is {state}:\n{output(job)}"
        return state == "RUNNING"

    def cancel(job: str) -> str:
        """scancel, then the learner's log from Slurm's cancel message on, once every process of the job ended."""
        assert job_processes(job), "no process of the job found by its SLURM_JOB_ID"
        slurm.run("scancel", job)
        wait_for(f"job {job} to be CANCELLED", lambda: slurm.job_state(job) == "CANCELLED", timeout=30)
        wait_for(f"every process of job {job} to end", lambda: not job_processes(job), timeout=45)
        after = (logs / "learner.log").read_text().rsplit(f"*** STEP {job}.", 1)[-1]
        assert "learner stopped" in after and "the learner's step exited with 0" in output(job), output(job)
        return after

    def frames(port: int, service: str) -> float:
        return metric(port, "ctxnav_env_frames_total", service=service)

    job = submit()
    wait_for("the job to run", lambda: running(job), timeout=30)
    wait_for("frames at the learner", lambda: running(job) and frames(learner_port, "learner") > 0, timeout=150)
    first = frames(learner_port, "learner")
    wait_for("the learner's frames to grow", lambda: running(job) and frames(learner_port, "learner") > first)
    assert metric(learner_port, "ctxnav_actors_alive") == actors, output(job)
    assert all(frames(actor_base + i, "actor") > 0 for i in range(actors)), output(job)
    wait_for(
        "the evaluator's /metrics", lambda: metric(evaluator_port, "ctxnav_weights_version", service="evaluator") >= 0
    )
    targets = json.loads((run_dir / "prometheus-actors.json").read_text())
    assert [t for group in targets for t in group["targets"]] == [f"127.0.0.1:{actor_base + i}" for i in range(actors)]
    assert json.loads((run_dir / "prometheus-learner.json").read_text())[0]["targets"] == [f"127.0.0.1:{learner_port}"]

    after = cancel(job)
    saved = re.search(r"INFO checkpoint (\S+\.pt)\n", after)  # written after Slurm's SIGTERM
    assert saved and Path(saved[1]).is_file(), output(job)
    for log in (logs / "evaluator.log", *logs.glob("actor-*.log")):
        assert f"*** STEP {job}." in log.read_text() and log.read_text().endswith("stopped\n"), output(job)

    again = submit()  # the same job again, so the same run folder: it resumes from that checkpoint
    resumed = f"resumed from {saved[1]}"
    wait_for("the learner to resume", lambda: running(again) and resumed in (logs / "learner.log").read_text())
    assert "INFO checkpoint " in cancel(again), output(again)
