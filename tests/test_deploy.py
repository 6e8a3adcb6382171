"""deploy/: the Grafana dashboard uses only exported metric names, and the TLS configs carry data."""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from ctxnav import wire
from ctxnav.metrics import ActorMetrics, EvaluatorMetrics, LauncherMetrics, LearnerMetrics
from tests.helpers import free_port

DEPLOY = Path(__file__).parent.parent / "deploy"
CLIENT_ROLES = ("actor", "evaluator", "stranger")  # certificate CNs ctxnav-<role>; "stranger" is in no ACL subject


def exported_series() -> dict[str, set[str]]:
    """Every series the three services and the launcher export (each labelled family used once), by name."""
    actor, learner, evaluator, launcher = ActorMetrics(), LearnerMetrics(), EvaluatorMetrics(), LauncherMetrics()
    launcher.restarts.labels("actor").inc()
    actor.episodes.labels("actor", "success").inc()
    learner.rollouts_dropped.labels("stale").inc()
    learner.count_drop("rollout", "malformed")
    learner.loss.labels("total").set(1)
    learner.update_seconds.observe(0.01)
    learner.policy_lag.observe(1)
    for gauge in evaluator.eval.values():
        gauge.labels("known_scenes_known_targets", "kitchen", "true").set(0.5)
    series: dict[str, set[str]] = {}
    for m in (actor, learner, evaluator, launcher):
        for family in text_string_to_metric_families(generate_latest(m.registry).decode()):
            for s in family.samples:
                series.setdefault(s.name, set()).update(s.labels)
    return series


def test_dashboard_queries_name_exported_metrics_and_labels():
    board = json.loads((DEPLOY / "grafana" / "ctxnav-dashboard.json").read_text())
    series = exported_series()
    exprs = [t["expr"] for p in board["panels"] if p["type"] != "row" for t in p["targets"]]
    assert len(exprs) >= 12
    for expr in exprs:
        names = re.findall(r"ctxnav_[a-z_]+", expr)
        assert names, expr
        for name in names:
            assert name in series, f"{name} (in {expr!r}) is not exported by ctxnav.metrics"
        for group in re.findall(r"by \(([^)]*)\)", expr):
            for label in (x.strip() for x in group.split(",")):
                assert label == "le" or label in series[names[0]], (label, expr)


def test_prometheus_config_scrapes_the_local_cluster_ports():
    text = (DEPLOY / "prometheus.yml").read_text()
    for port in (9100, 9101, 9102, 9110):
        assert f"127.0.0.1:{port}" in text


def _certs(tmp: Path) -> None:
    def run(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=tmp, check=True, capture_output=True)

    run("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", "ca-key.pem")
    run(
        "req",
        "-x509",
        "-new",
        "-key",
        "ca-key.pem",
        "-sha256",
        "-days",
        "2",
        "-subj",
        "/CN=ctxnav-test-ca",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        "-out",
        "ca.pem",
    )
    (tmp / "learner.ext").write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n"
    )
    (tmp / "client.ext").write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth\n"
    )
    for name, ext in (("learner", "learner.ext"), *((role, "client.ext") for role in CLIENT_ROLES)):
        run("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", f"{name}-key.pem")
        run("req", "-new", "-key", f"{name}-key.pem", "-subj", f"/CN=ctxnav-{name}", "-out", f"{name}.csr")
        run(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca-key.pem",
            "-CAcreateserial",
            "-days",
            "2",
            "-sha256",
            "-extfile",
            ext,
            "-out",
            f"{name}.pem",
        )


def _config(tmp: Path, name: str, port: int, role: str = "actor") -> Path:
    """A deploy/zenoh file with this test's certificate paths and port (and `role`'s client certificate)."""
    text = (DEPLOY / "zenoh" / name).read_text().replace("/etc/ctxnav/tls/actor", f"/etc/ctxnav/tls/{role}")
    text = text.replace("/etc/ctxnav/tls/", f"{tmp}/")
    text = text.replace("tls/0.0.0.0:7447", f"tls/127.0.0.1:{port}")
    text = text.replace("tls/learner.example.org:7447", f"tls/localhost:{port}")
    path = tmp / f"{role}-{name}"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def tls_dir(tmp_path_factory) -> Path:
    """A throwaway CA with learner and actor certificates, as docs/deploy.md makes them."""
    tmp = tmp_path_factory.mktemp("tls")
    _certs(tmp)
    return tmp


@pytest.mark.cluster
def test_mutual_tls_configs_carry_rollouts_and_weights(tls_dir):
    port = free_port()
    keys = wire.Keys("default")
    learner = wire.open_session(config_file=_config(tls_dir, "tls-peer.json5", port))
    actor = wire.open_session(config_file=_config(tls_dir, "tls-client.json5", port))
    try:
        rollouts, weights = [], []
        sub_r = learner.declare_subscriber(keys.rollouts_wildcard, lambda s: rollouts.append(s.payload.to_bytes()))
        sub_w = actor.declare_subscriber(keys.weights, lambda s: weights.append(s.payload.to_bytes()))
        end = time.monotonic() + 15
        while time.monotonic() < end and not (rollouts and weights):
            actor.put(keys.rollouts("a1"), b"rollout")
            learner.put(keys.weights, b"weights")
            time.sleep(0.2)
        assert rollouts and weights, "no data over the mutual-TLS link"
        sub_r.undeclare()
        sub_w.undeclare()
    finally:
        actor.close()
        learner.close()


@pytest.mark.cluster
def test_a_client_without_a_certificate_is_refused(tls_dir):
    port = free_port()
    client = _config(tls_dir, "tls-client.json5", port)
    text = re.sub(r"\n\s*connect_(private_key|certificate):[^\n]*", "", client.read_text())
    client.write_text(text.replace("enable_mtls: true", "enable_mtls: false"))
    keys = wire.Keys("default")
    learner = wire.open_session(config_file=_config(tls_dir, "tls-peer.json5", port))
    intruder = wire.open_session(config_file=client)
    try:
        got = []
        sub = learner.declare_subscriber(keys.rollouts_wildcard, lambda s: got.append(1))
        for _ in range(15):
            intruder.put(keys.rollouts("x"), b"rollout")
            time.sleep(0.2)
        assert not got
        sub.undeclare()
    finally:
        intruder.close()
        learner.close()


def _what_gets_through(tls_dir: Path, role: str) -> set[str]:
    """What a session with `role`'s certificate achieves against a learner run with access-control.json5.

    The learner side is a plain session with the learner's subscribers, queryable and liveliness
    subscriber; the client tries everything a service of any role does, on the run "exp1" (the
    file names no run). Positive outcomes are awaited up to 15 s, then 2 s more for forged ones.
    """
    port = free_port()
    keys = wire.Keys("exp1")
    learner = wire.open_session(config_file=_config(tls_dir, "access-control.json5", port))
    client = wire.open_session(config_file=_config(tls_dir, "tls-client.json5", port, role))
    seen: set[str] = set()

    # Each side's own puts also reach its own subscribers: tell them apart by payload.
    def forged(payload: bytes) -> None:
        if payload == b"forged weights":
            seen.add("put weights")

    def broadcast(payload: bytes) -> None:
        if payload == b"weights":
            seen.add("weights broadcast")

    try:
        entities = [
            learner.declare_subscriber(keys.rollouts_wildcard, lambda s: seen.add("put rollouts")),
            learner.declare_subscriber(keys.weights, lambda s: forged(s.payload.to_bytes())),
            learner.declare_subscriber(keys.evaluation, lambda s: seen.add("put evaluation")),
            learner.declare_queryable(keys.config_query, lambda q: q.reply(q.key_expr, b"config")),
            learner.liveliness().declare_subscriber(keys.actor_alive_wildcard, lambda s: seen.add("liveliness")),
            client.declare_subscriber(keys.weights, lambda s: broadcast(s.payload.to_bytes())),
            client.liveliness().declare_token(keys.actor_alive("a1")),
        ]
        expected = {"actor": ACTOR_MAY, "evaluator": EVALUATOR_MAY}.get(role, set())
        end = time.monotonic() + 15
        while time.monotonic() < end and not expected <= seen:
            client.put(keys.rollouts("a1"), b"rollout")
            client.put(keys.weights, b"forged weights")
            client.put(keys.evaluation, b"evaluation")
            learner.put(keys.weights, b"weights")
            if wire.fetch(client, keys.config_query, timeout=0.3) == b"config":
                seen.add("query config")
            time.sleep(0.1)
        for _ in range(10):  # a little longer for anything forbidden to arrive
            client.put(keys.rollouts("a1"), b"rollout")
            client.put(keys.weights, b"forged weights")
            client.put(keys.evaluation, b"evaluation")
            time.sleep(0.2)
        for entity in entities:
            entity.undeclare()
    finally:
        client.close()
        learner.close()
    return seen


ACTOR_MAY = {"put rollouts", "query config", "liveliness", "weights broadcast"}
EVALUATOR_MAY = {"put evaluation", "query config", "weights broadcast"}


@pytest.mark.cluster
@pytest.mark.parametrize(("role", "allowed"), [("actor", ACTOR_MAY), ("evaluator", EVALUATOR_MAY), ("stranger", set())])
def test_access_control_gives_each_certificate_only_its_role(tls_dir, role, allowed):
    assert _what_gets_through(tls_dir, role) == allowed


@pytest.mark.cluster
def test_without_access_control_a_certificate_can_forge_weights(tls_dir):
    """The control for the test above: the same traffic over plain mTLS lets forged weights in."""
    port = free_port()
    keys = wire.Keys("exp1")
    learner = wire.open_session(config_file=_config(tls_dir, "tls-peer.json5", port))
    actor = wire.open_session(config_file=_config(tls_dir, "tls-client.json5", port, "stranger"))
    try:
        forged = []
        sub = learner.declare_subscriber(keys.weights, lambda s: forged.append(1))
        end = time.monotonic() + 15
        while time.monotonic() < end and not forged:
            actor.put(keys.weights, b"forged weights")
            time.sleep(0.2)
        assert forged
        sub.undeclare()
    finally:
        actor.close()
        learner.close()


def _in_mode(path: Path, mode: str) -> zenoh.Config:
    config = wire.session_config(config_file=path)
    config.insert_json5("mode", f'"{mode}"')
    return config


@pytest.mark.cluster
def test_access_control_on_a_router_between_client_mode_learner_and_actor(tls_dir):
    """access-control.json5 enforced by a router (mode: "router"): the learner (CN ctxnav-learner)
    and an actor connect to it in client mode over mTLS; rollouts and the weights broadcast pass,
    the actor's forged weights do not."""
    port = free_port()
    keys = wire.Keys("exp1")
    router = zenoh.open(_in_mode(_config(tls_dir, "access-control.json5", port), "router"))
    learner = zenoh.open(_in_mode(_config(tls_dir, "tls-client.json5", port, "learner"), "client"))
    actor = zenoh.open(_in_mode(_config(tls_dir, "tls-client.json5", port, "actor"), "client"))
    try:
        seen: set[str] = set()
        subs = [
            learner.declare_subscriber(keys.rollouts_wildcard, lambda s: seen.add("rollouts")),
            learner.declare_subscriber(
                keys.weights, lambda s: seen.add("forged") if s.payload.to_bytes() == b"forged" else None
            ),
            actor.declare_subscriber(
                keys.weights, lambda s: seen.add("broadcast") if s.payload.to_bytes() == b"weights" else None
            ),
        ]
        end = time.monotonic() + 15
        while time.monotonic() < end and not {"rollouts", "broadcast"} <= seen:
            actor.put(keys.rollouts("a1"), b"rollout")
            actor.put(keys.weights, b"forged")
            learner.put(keys.weights, b"weights")
            time.sleep(0.2)
        for _ in range(10):  # a little longer for anything forged to arrive
            actor.put(keys.weights, b"forged")
            time.sleep(0.2)
        assert seen == {"rollouts", "broadcast"}
        for sub in subs:
            sub.undeclare()
    finally:
        for session in (actor, learner, router):
            session.close()
