"""The main job for real: `ctxnav cluster` scraped by a real Prometheus running deploy/prometheus.yml
as it is, every Grafana dashboard query answered by that Prometheus, and a clean stop on Ctrl-C."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from ctxnav.services.launcher import (
    ACTOR_TARGETS,
    EVALUATOR_METRICS,
    FIRST_ACTOR_METRICS,
    LAUNCHER_METRICS,
    LEARNER_METRICS,
)
from tests.helpers import free_port, require_program
from tests.test_services import EXPERIMENT, metric

pytestmark = pytest.mark.cluster  # not in the quick loop (pytest -m "not cluster")
REPO = Path(__file__).parent.parent
CONFIG = REPO / "deploy" / "prometheus.yml"
DASHBOARD = REPO / "deploy" / "grafana" / "ctxnav-dashboard.json"
FIXED_PORTS = {
    "learner": LEARNER_METRICS,
    "launcher": LAUNCHER_METRICS,
    "evaluator": EVALUATOR_METRICS,
    "actor-0": FIRST_ACTOR_METRICS,
}
STATIC_ACTOR_TARGETS = 8  # 9110-9117 in deploy/prometheus.yml
# What Grafana puts in for its built-in interval variables (5 s scrapes: $__rate_interval is at least 4 of them).
GRAFANA_INTERVALS = {"__rate_interval": "1m", "__interval": "15s", "__range": "1h"}


def port_in_use(port: int) -> bool:
    """Whether something listens on 127.0.0.1:port (bound as the services bind: address reuse on)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def children(pid: int) -> set[int]:
    """Processes whose parent is `pid`, from /proc."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            found.add(int(stat.parent.name))
    return found


def running(pid: int) -> bool:
    """Alive and not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Prometheus:
    """A real Prometheus on a free loopback port, with its TSDB in tmp."""

    def __init__(self, binary: str, config: Path, tmp: Path) -> None:
        self.port = free_port()
        self.log_path = tmp / "prometheus.log"
        with open(self.log_path, "w") as log:
            self.proc = subprocess.Popen(
                [
                    binary,
                    f"--config.file={config}",
                    f"--storage.tsdb.path={tmp / 'tsdb'}",
                    f"--web.listen-address=127.0.0.1:{self.port}",
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
            )

    def get(self, path: str, **params: str) -> dict:
        url = f"http://127.0.0.1:{self.port}{path}" + (f"?{urllib.parse.urlencode(params)}" if params else "")
        try:
            return json.loads(urllib.request.urlopen(url, timeout=5).read())
        except urllib.error.HTTPError as e:  # a rejected query: 400 with the error in the body
            return json.loads(e.read())

    def self_metrics(self) -> dict[tuple[str, tuple], float]:
        text = urllib.request.urlopen(f"http://127.0.0.1:{self.port}/metrics", timeout=5).read().decode()
        return {
            (s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(text)
            for s in family.samples
        }

    def log(self) -> str:
        return self.log_path.read_text()[-3000:]

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def dashboard_queries() -> tuple[list[tuple[str, str, str]], list[tuple[str, str, str]]]:
    """([(panel title, PromQL as Grafana sends it, legend format)], [(variable, series, label)]):
    the panels' targets with the variables substituted as Grafana does with every drop-down on All
    (the variable's allValue), and the drop-downs' label_values queries."""
    board = json.loads(DASHBOARD.read_text())
    values = dict(GRAFANA_INTERVALS)
    variables = []
    for var in board["templating"]["list"]:
        if var["type"] == "query":
            assert var["current"]["value"] == ["$__all"] and var["includeAll"], var["name"]
            values[var["name"]] = var["allValue"]
            series, label = re.fullmatch(r"label_values\((\w+),\s*(\w+)\)", var["definition"]).groups()
            variables.append((var["name"], series, label))

    def substitute(expr: str) -> str:
        def value(m: re.Match) -> str:
            assert m[1] in values, f"unknown Grafana variable ${m[1]} in {expr!r}"
            return values[m[1]]

        return re.sub(r"\$\{?(\w+)\}?", value, expr)

    panels = [p for top in board["panels"] for p in (top, *top.get("panels", ()))]
    queries = [
        (p["title"], substitute(t["expr"]), t.get("legendFormat", ""))
        for p in panels
        if p["type"] != "row"
        for t in p["targets"]
    ]
    return queries, variables


def test_the_cluster_is_scraped_by_prometheus_answers_the_dashboard_and_stops_on_ctrl_c(tmp_path):
    binary = require_program("prometheus", "no prometheus binary")
    busy = {name: port for name, port in FIXED_PORTS.items() if port_in_use(port)}
    assert not busy, f"fixed metrics ports already in use (another cluster running?): {busy}"
    queries, variables = dashboard_queries()
    assert len(queries) >= 12

    # The layout deploy/run-local.sh gives: the cluster's default run dir runs/local next to deploy/,
    # whose prometheus.yml is the real file (a link), so its ../runs/local targets path is this run's.
    (tmp_path / "deploy").mkdir()
    (tmp_path / "deploy" / "prometheus.yml").symlink_to(CONFIG)
    run_dir = tmp_path / "runs" / "local"
    env = {**os.environ, "CTXNAV_CACHE": str(tmp_path / "cache"), "PYTHONUNBUFFERED": "1"}
    err_path = tmp_path / "cluster.err"
    cmd = [sys.executable, "-m", "ctxnav.services.cli", "cluster", "--actors", "1"]
    # --eval-every-frames 2000: the evaluator reports soon and is evaluating again when Ctrl-C comes;
    # --eval-episodes 20: an evaluation lasts long enough (18 s in the suite, against 3 s at the default 5)
    # that Ctrl-C lands inside one; --eval-nice 0: at the default 10 the evaluator gets about a tenth of a
    # core beside the busy learner and actor on 2 cores, and its first report came after the 90 s below
    cmd += ["--zenoh-port", str(free_port()), "--eval-every-frames", "2000", "--eval-episodes", "20"]
    cmd += ["--eval-nice", "0"]
    cmd += ["--max-seconds", "240", *EXPERIMENT]
    with open(err_path, "w") as err:
        cluster = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=err)
    prometheus = Prometheus(binary, tmp_path / "deploy" / "prometheus.yml", tmp_path)
    started: set[int] = set()

    def logs() -> str:
        tails = [f"--- cluster stderr:\n{err_path.read_text()[-2000:]}", f"--- prometheus:\n{prometheus.log()}"]
        tails += [f"--- {p.name}:\n{p.read_text()[-1500:]}" for p in sorted((run_dir / "logs").glob("*.log"))]
        return "\n".join(tails)

    def wait_for(
        what: str, condition, timeout: float, watch: tuple[str, ...] = ("cluster", "prometheus"), detail=None
    ) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if condition():
                return
            for name in watch:
                proc = {"cluster": cluster, "prometheus": prometheus.proc}[name]
                assert proc.poll() is None, f"{what}: {name} exited with {proc.returncode}\n{logs()}"
            time.sleep(0.5)
        still = f" (still: {detail()})" if detail else ""
        raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}{still}\n{logs()}")

    def query(expr: str) -> dict:
        answer = prometheus.get("/api/v1/query", query=expr)
        assert answer["status"] == "success", f"Prometheus rejected {expr!r}: {answer.get('error')}"
        return answer["data"]

    try:
        wait_for("the cluster to start its services", lambda: "metrics:" in err_path.read_text(), timeout=120)

        def services() -> list[str]:
            return sorted(
                m[0] for pid in children(cluster.pid) if (m := re.search(r"ctxnav\.services\.\w+", cmdline(pid)))
            )

        expected = ["ctxnav.services.actor", "ctxnav.services.evaluator", "ctxnav.services.learner"]
        wait_for(f"the cluster's services to be {expected}", lambda: services() == expected, timeout=10)
        started = children(cluster.pid)  # the services
        service_pids = {m[1]: pid for pid in started if (m := re.search(r"ctxnav\.services\.(\w+)", cmdline(pid)))}
        niceness = {name: os.getpriority(os.PRIO_PROCESS, pid) for name, pid in service_pids.items()}
        assert niceness["evaluator"] == niceness["learner"], f"--eval-nice 0 not applied: {niceness}"
        # file-based discovery: the targets file lists exactly the actor started, and Prometheus
        # reads it (8 static + 1 discovered) but scrapes 9110, listed in both, once
        targets_file = run_dir / ACTOR_TARGETS
        assert json.loads(targets_file.read_text()) == [{"targets": ["127.0.0.1:9110"], "labels": {"host": "local"}}]

        def discovered() -> float:
            key = ("prometheus_sd_discovered_targets", (("config", "ctxnav-actor"), ("name", "scrape")))
            try:
                return prometheus.self_metrics().get(key, 0.0)
            except OSError:  # not listening yet
                return 0.0

        wait_for("Prometheus to read the targets file", lambda: discovered() == STATIC_ACTOR_TARGETS + 1, timeout=30)

        def health() -> dict[tuple[str, str], str]:
            active = prometheus.get("/api/v1/targets")["data"]["activeTargets"]
            return {(t["labels"]["job"], t["labels"]["instance"]): t["health"] for t in active}

        wanted = {
            ("ctxnav-learner", "127.0.0.1:9100"),
            ("ctxnav-launcher", "127.0.0.1:9101"),
            ("ctxnav-evaluator", "127.0.0.1:9102"),
            ("ctxnav-actor", "127.0.0.1:9110"),
        }
        wait_for("the four kinds of targets up", lambda: all(health().get(t) == "up" for t in wanted), 90)
        assert sum(job == "ctxnav-actor" for job, _ in health()) == STATIC_ACTOR_TARGETS

        # every panel's query is valid PromQL; once training runs and the evaluator has reported,
        # all of them have data except the drop counters (nothing was dropped)
        for _, expr, _ in queries:
            query(expr)
        must_have_data = [(title, expr, legend) for title, expr, legend in queries if "dropped" not in expr]

        def empty() -> list[str]:
            return [f"{title}: {expr}" for title, expr, _ in must_have_data if not query(expr)["result"]]

        wait_for("data for every dashboard panel", lambda: not empty(), timeout=90, detail=empty)
        for title, expr, legend in must_have_data:
            for series in query(expr)["result"]:
                missing = set(re.findall(r"\{\{\s*(\w+)\s*\}\}", legend)) - set(series["metric"])
                assert not missing, f"{title}: legend {legend!r} names labels {missing} that {expr!r} lacks"
        versions = query('ctxnav_weights_version{job="ctxnav-learner"}')["result"]
        assert float(versions[0]["value"][1]) > 0, versions
        splits = {"known_scenes_known_targets", "unseen_scenes_known_targets", "unseen_scenes_unseen_targets"}
        for name, series, label in variables:  # the drop-downs' label_values(series, label)
            answer = prometheus.get(f"/api/v1/label/{label}/values", **{"match[]": series})
            assert answer["status"] == "success" and answer["data"], (name, answer)
            if name == "split":
                assert set(answer["data"]) == splits
        assert (run_dir / "eval" / "table.md").exists()
        # on an empty cache, with no precompute step, the actor and the evaluator observed and cached the
        # scenes they use (one file per scene: both used the same settings)
        cached = sorted(p.name.split("-")[0] for p in (tmp_path / "cache").glob("*.npz"))
        assert cached == ["bathroom_001", *(f"bathroom_{i:03d}" for i in range(25, 30))], cached

        # the status line (every 10 s, from the learner's /metrics) shows the training
        status = re.compile(r"frames [1-9]\d*/\d+ \(.*\) \d+ fps \| version [1-9]\d* \| actors alive 1 \| ETA")
        wait_for("a status line of the training", lambda: status.search(err_path.read_text()), timeout=30)

        # Ctrl-C in the middle of an evaluation: the launcher stops every service and exits 0, and the
        # evaluator abandons that evaluation instead of finishing it or being killed after 60 s
        def evaluating() -> bool:
            reported = json.loads((run_dir / "eval" / "results.jsonl").read_text().splitlines()[-1])["version"]
            return metric(FIXED_PORTS["evaluator"], "ctxnav_weights_version", service="evaluator") > reported

        wait_for("the evaluator to start another evaluation", evaluating, timeout=30)
        cluster.send_signal(signal.SIGINT)
        try:
            returncode = cluster.wait(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the cluster did not stop within 30 s of SIGINT\n{logs()}") from None
        assert returncode == 0, logs()
        assert "stopped while evaluating version" in (run_dir / "logs" / "evaluator.log").read_text(), logs()
        wait_for(
            "every child of the cluster to exit",
            lambda: not [pid for pid in started if running(pid)],
            timeout=5,
            watch=("prometheus",),
        )
        stderr = err_path.read_text()
        assert "stopping the cluster" in stderr and "killed" not in stderr, logs()
        assert f"metrics: learner http://127.0.0.1:{FIXED_PORTS['learner']}/metrics" in stderr
    finally:
        if cluster.poll() is None:
            cluster.send_signal(signal.SIGTERM)
            try:
                cluster.wait(timeout=70)
            except subprocess.TimeoutExpired:
                cluster.kill()
        for pid in started:  # never leave a service holding the fixed ports for the next test
            if running(pid):
                os.kill(pid, signal.SIGKILL)
        prometheus.stop()
