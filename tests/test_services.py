"""Real processes on real Zenoh over loopback: a learner, actors, faults."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch

from ctxnav import wire
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.checkpoint import read_checkpoint
from ctxnav.services.actor.service import ActorServiceConfig
from ctxnav.services.evaluator.service import EvaluatorServiceConfig
from ctxnav.services.learner.service import LearnerServiceConfig
from ctxnav.services.processes import start_service
from ctxnav.world.pool import PoolConfig
from tests.helpers import SMALL_RUN, free_port, scrape, wait_for, wait_for_training

pytestmark = pytest.mark.cluster  # real service processes: not in the quick loop (pytest -m "not cluster")

EXPERIMENT = [
    "--rooms",
    "bathroom",
    "--indices",
    "1",
    "--targets",
    "LightSwitch",
    "--width",
    "96",
    "--height",
    "72",
    "--num-envs",
    "8",
]  # SMALL_RUN for the command line (tests/test_prometheus.py)


class Cluster:
    """Starts services from their configs as subprocesses, with their own cache folder; stops them all at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.zenoh_port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self.env = {**os.environ, "CTXNAV_CACHE": str(tmp / "cache"), "PYTHONUNBUFFERED": "1"}
        self.procs: list[subprocess.Popen] = []
        self.checkpoints = tmp / "checkpoints"

    def start(self, service: str, config, experiment: ExperimentConfig | None = None) -> subprocess.Popen:
        name = f"{service}-{len(self.procs)}"
        proc = start_service(
            service, config, self.tmp / "services", name, experiment, self.tmp / f"{name}.log", env=self.env
        )
        self.procs.append(proc)
        return proc

    def learner(self, metrics_port: int, experiment: ExperimentConfig = SMALL_RUN, **config) -> subprocess.Popen:
        learner = LearnerServiceConfig(
            listen=(self.endpoint,),
            checkpoint_dir=str(self.checkpoints),
            checkpoint_seconds=3,
            metrics_port=metrics_port,
            **config,
        )
        return self.start("learner", learner, experiment)

    def actor(self, metrics_port: int, actor_id: str) -> subprocess.Popen:
        return self.start(
            "actor", ActorServiceConfig(connect=(self.endpoint,), actor_id=actor_id, metrics_port=metrics_port)
        )

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def metric(port: int, name: str, **labels) -> float:
    try:
        values = scrape(port)
    except OSError:
        return float("nan")
    key = (name, tuple(sorted(labels.items())))
    return values.get(key, float("nan"))


@pytest.fixture()
def cluster(tmp_path):
    c = Cluster(tmp_path)
    yield c
    c.stop()


def test_learner_and_two_actors_train_and_recover_from_faults(cluster):
    lp, a1, a2 = free_port(), free_port(), free_port()
    learner = cluster.learner(lp)
    actors = [cluster.actor(a1, "actor-1"), cluster.actor(a2, "actor-2")]
    procs = [learner, *actors]
    wait_for_training(metric, lp, [a1, a2], procs, version=20, actor_version=4)  # actors on broadcast weights
    assert metric(a1, "ctxnav_env_frames_total", service="actor") > 0
    assert metric(lp, "ctxnav_rollouts_received_total") > 0

    # junk on the weights key reaches the actors: dropped and counted there, and they act on.
    # (Peers do not forward: this session listens too, so gossip links the actors to it.)
    session = wire.open_session(connect=[cluster.endpoint], listen=["tcp/127.0.0.1:0"])
    try:
        junk = wire.declare_publisher(session, wire.Keys("default").weights)
        wait_for("a route to the actors", lambda: junk.matching_status.matching, procs=procs)
        bad = [
            b"\x92not weights",
            wire.encode_weight_arrays(10**6, {"name": "ours_grid"}, {"w": np.ones(2, np.float32)}),
        ]

        def dropped(port):
            return sum(
                v
                for (n, lab), v in scrape(port).items()
                if n == "ctxnav_messages_dropped_total" and dict(lab).get("kind") == "weights"
            )

        def sent_and_dropped():
            # actors keep only the newest weights message, and the learner broadcasts often: resend
            for payload in bad:
                junk.put(payload)
            return dropped(a1) >= 1 and dropped(a2) >= 1

        wait_for("weights junk dropped", sent_and_dropped, procs=procs)
    finally:
        session.close()
    frames = metric(a1, "ctxnav_env_frames_total", service="actor")
    wait_for(
        "the actor acting on", lambda: metric(a1, "ctxnav_env_frames_total", service="actor") > frames, procs=procs
    )

    # kill -9 one actor: its liveliness goes away and the learner keeps training
    actors[0].kill()
    actors[0].wait()
    wait_for("one actor alive", lambda: metric(lp, "ctxnav_actors_alive") == 1, procs=[learner, actors[1]])
    v = metric(lp, "ctxnav_weights_version", service="learner")
    wait_for(
        "training to go on",
        lambda: metric(lp, "ctxnav_weights_version", service="learner") >= v + 10,
        procs=[learner, actors[1]],
    )

    # kill the learner and start it again: it resumes from its checkpoint, the actor reconnects
    wait_for("a checkpoint", lambda: any(cluster.checkpoints.glob("checkpoint-*.pt")), procs=[learner])
    time.sleep(3.5)  # let a newer checkpoint land
    seen = metric(lp, "ctxnav_weights_version", service="learner")
    learner.kill()
    learner.wait()
    saved = max(int(p.stem.split("-")[1]) for p in cluster.checkpoints.glob("checkpoint-*.pt"))
    checkpoint = read_checkpoint(cluster.checkpoints / f"checkpoint-{saved:010d}.pt")
    lp2 = free_port()
    learner2 = cluster.learner(lp2)
    wait_for(  # numbered above every version broadcast before the kill, though the checkpoint is older
        "the restarted learner",
        lambda: metric(lp2, "ctxnav_weights_version", service="learner") > seen,
        procs=[learner2, actors[1]],
    )
    assert metric(lp2, "ctxnav_resumed_updates") == checkpoint.updates > 0
    assert metric(lp2, "ctxnav_run_frames") >= checkpoint.frames  # the run's progress, not the process's
    wait_for("the actor to rejoin", lambda: metric(lp2, "ctxnav_actors_alive") == 1, procs=[learner2, actors[1]])
    wait_for(
        "training after the restart",
        lambda: metric(lp2, "ctxnav_weights_version", service="learner") >= seen + 10,
        procs=[learner2],
    )
    assert "resumed from" in Path(learner2.log_path).read_text()

    # SIGTERM: clean exits with status 0, and a final checkpoint
    for p in (actors[1], learner2):
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=30) == 0
    assert max(int(p.stem.split("-")[1]) for p in cluster.checkpoints.glob("checkpoint-*.pt")) > saved


def test_on_an_empty_cache_an_actor_trains_while_it_renders_and_rotates_its_pool(cluster):
    """No precompute step: the actor observes its scenes as its pool loads them, caching each, and the
    learner's frames advance meanwhile; a pool of 4 scenes rotates through a working set of 2."""
    pool = replace(
        SMALL_RUN,
        scene_indices=(1, 2, 3, 4),
        targets=("Sink",),
        pool=PoolConfig(working_set=2, rotate_every=4),
    )
    lp, ap = free_port(), free_port()
    procs = [cluster.learner(lp, pool), cluster.actor(ap, "actor-1")]
    cache = cluster.tmp / "cache"
    assert not list(cache.glob("*.npz"))
    wait_for("learned frames", lambda: metric(lp, "ctxnav_env_frames_total", service="learner") > 0, procs=procs)
    wait_for("the whole pool observed and cached", lambda: len(list(cache.glob("bathroom_*.npz"))) == 4, procs=procs)
    frames = metric(lp, "ctxnav_env_frames_total", service="learner")
    wait_for(
        "frames to advance", lambda: metric(lp, "ctxnav_env_frames_total", service="learner") > frames, procs=procs
    )


def test_a_cluster_of_learner_two_actors_and_evaluator_trains_and_reports(cluster):
    lp, ap, ap2, ep = free_port(), free_port(), free_port(), free_port()
    out = cluster.tmp / "eval"
    procs = [
        cluster.learner(lp),
        cluster.actor(ap, "actor-1"),
        cluster.actor(ap2, "actor-2"),
        cluster.start(
            "evaluator",
            EvaluatorServiceConfig(
                connect=(cluster.endpoint,),
                every_frames=2000,
                episodes_per_pair=1,
                out_dir=str(out),
                validation=True,
                metrics_port=ep,
            ),
        ),
    ]
    session = wire.open_session(connect=[cluster.endpoint], listen=["tcp/127.0.0.1:0"])
    received = []
    subscriber = session.declare_subscriber(
        wire.Keys("default").evaluation, lambda s: received.append(s.payload.to_bytes())
    )
    try:
        wait_for("an evaluation", lambda: (out / "table.md").exists(), timeout=180, procs=procs)
        results = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
        splits = results[0]["results"]
        assert set(splits) == {
            "known_scenes_known_targets",
            "unseen_scenes_known_targets",
            "unseen_scenes_unseen_targets",
            "validation_scenes_known_targets",
        }
        # --validation: the first evaluation's weights are the best so far, kept for `ctxnav eval`
        best = torch.load(out / "best.pt", weights_only=True)
        assert best["validation_spl"] == splits["validation_scenes_known_targets"]["done"]["overall"]["spl"]
        assert best["version"] == results[0]["version"]
        assert set(splits["unseen_scenes_known_targets"]) == {"done", "no_done"}
        overall = splits["unseen_scenes_known_targets"]["done"]["overall"]
        assert overall["episodes"] > 0 and 0 <= overall["spl"] <= overall["success"] <= 1
        assert "| unseen scenes known targets | ours_grid |" in (out / "table.md").read_text()
        assert list((out / "pictures").rglob("*-trajectory.png")) and list((out / "pictures").rglob("*-grid.png"))
        value = metric(
            ep, "ctxnav_eval_success", split="unseen_scenes_known_targets", room_type="bathroom", done_signal="true"
        )
        assert 0.0 <= value <= 1.0
        for port in (lp, ap, ap2, ep):  # every service's /metrics parses
            assert any(name.startswith("ctxnav_") for name, _ in scrape(port))
        # versions advance and both actors act on broadcast weights while the evaluator follows
        wait_for_training(metric, lp, [ap, ap2], procs, version=10, actor_version=1)
        assert metric(ep, "ctxnav_weights_version", service="evaluator") >= 0
        wait_for("the evaluation message", lambda: received, timeout=30, procs=procs)
        message = wire.decode_evaluation(received[0])
        assert message.split in splits and "done" in message.results
        offline = subprocess.run(
            [sys.executable, "-m", "ctxnav.services.cli", "eval", "--checkpoint", str(out / "best.pt")]
            + ["--episodes", "1", "--out-dir", str(cluster.tmp / "eval-best")],
            capture_output=True,
            text=True,
            env=cluster.env,
            timeout=300,
        )
        assert offline.returncode == 0 and "| unseen scenes known targets | ours_grid |" in offline.stdout, (
            offline.stderr
        )
    finally:
        subscriber.undeclare()
        session.close()


def test_malformed_messages_are_dropped_and_counted(cluster):
    lp = free_port()
    learner = cluster.learner(lp)
    session = wire.open_session(connect=[cluster.endpoint])
    keys = wire.Keys("default")
    try:
        answers = []
        wait_for(
            "the weights query",
            lambda: answers.append(wire.fetch(session, keys.weights_query, 2)) or answers[-1],
            procs=[learner],
        )
        assert wire.decode_weights(answers[-1])[0] == 0
        pub = wire.declare_publisher(session, keys.rollouts("intruder"))
        wait_for("a route to the learner", lambda: pub.matching_status.matching, procs=[learner])
        from ctxnav.learning.rollout import Rollout
        from ctxnav.models.policies import TARGET_ID

        t, b = 2, 3
        valid = wire.encode_rollout(
            "intruder",
            Rollout(
                {TARGET_ID: np.zeros((t + 1, b), np.int64)},
                np.zeros((t, b), np.int64),
                np.zeros((t, b), np.float32),
                np.zeros((t, b), bool),
                np.full((t, b), -2.0, np.float32),
                np.zeros((t + 1, b), bool),
                0,
            ),
        )
        fields = msgpack.unpackb(valid, raw=False)
        fields["rewards"]["data"] = np.full((t, b), np.nan, np.float32).tobytes()
        for payload in (
            msgpack.packb(fields, use_bin_type=True),
            b"\x00garbage",
            msgpack.packb({"kind": "rollout", "schema": 999}),
            msgpack.packb({"kind": "weights", "schema": 1}),
            b"x" * (65 * 2**20),
        ):
            pub.put(payload)
        wait_for(
            "drops counted",
            lambda: sum(v for (n, _), v in scrape(lp).items() if n == "ctxnav_messages_dropped_total") >= 5,
            procs=[learner],
        )
        reasons = {dict(k)["reason"] for (n, k), _ in scrape(lp).items() if n == "ctxnav_messages_dropped_total"}
        assert {"malformed", "wrong_schema", "wrong_kind", "oversized", "non_finite"} <= reasons
        assert learner.poll() is None  # still alive
    finally:
        session.close()


def test_a_corrupt_checkpoint_is_skipped_and_reported(cluster):
    lp = free_port()
    learner = cluster.learner(lp, max_seconds=4)
    assert learner.wait(timeout=60) == 0
    saved = sorted(cluster.checkpoints.glob("checkpoint-*.pt"))
    assert saved
    newer = cluster.checkpoints / "checkpoint-9999999999.pt"
    newer.write_bytes(saved[-1].read_bytes()[:1000])  # a truncated "newest" checkpoint
    lp2 = free_port()
    learner2 = cluster.learner(lp2, max_seconds=4)
    assert learner2.wait(timeout=60) == 0
    log = Path(learner2.log_path).read_text()
    assert "skipping corrupt checkpoint" in log and "checkpoint-9999999999.pt" in log and "resumed from" in log


def test_offline_eval_of_a_checkpoint_is_reproducible(cluster):
    learner = cluster.learner(free_port(), max_seconds=2)
    assert learner.wait(timeout=60) == 0
    checkpoint = sorted(cluster.checkpoints.glob("checkpoint-*.pt"))[-1]
    outputs = []
    for k in range(2):
        out = cluster.tmp / f"eval-{k}"
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "ctxnav.services.cli",
                "eval",
                "--checkpoint",
                str(checkpoint),
                "--episodes",
                "1",
                "--out-dir",
                str(out),
            ],
            capture_output=True,
            text=True,
            env=cluster.env,
            timeout=300,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        assert "| known scenes known targets | ours_grid |" in done.stdout and "without the Done signal" in done.stdout
        assert "evaluating unseen_scenes_unseen_targets (no_done):" in done.stderr  # a progress line per run
        outputs.append(json.loads((out / "results.jsonl").read_text().splitlines()[-1])["results"])
    assert outputs[0] == outputs[1]  # fixed episodes and seeded sampling: two evaluations agree


def test_an_actor_survives_a_bad_run_config(cluster):
    """A 'learner' that answers the config query with junk: the actor counts it and keeps asking."""
    session = wire.open_session(listen=[cluster.endpoint])
    keys = wire.Keys("default")
    asked = []

    def junk(query):
        asked.append(1)
        query.reply(query.key_expr, msgpack.packb({"kind": "config", "schema": wire.SCHEMA, "config": {"x": 1}}))

    queryable = session.declare_queryable(keys.config_query, junk)
    try:
        ap = free_port()
        actor = cluster.actor(ap, "actor-1")
        wait_for(
            "the bad config counted",
            lambda: (
                metric(ap, "ctxnav_messages_dropped_total", service="actor", kind="config", reason="bad_field") >= 1
            ),
            procs=[actor],
        )
        wait_for("another try", lambda: len(asked) >= 2, procs=[actor])
        assert actor.poll() is None
    finally:
        queryable.undeclare()
        session.close()
