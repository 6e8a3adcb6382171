"""Each service's /metrics page shows the metrics it owns, and no other service's as zeros."""

from __future__ import annotations

import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from ctxnav.learning.measures import MEASURES
from ctxnav.metrics import ActorMetrics, EvaluatorMetrics, LauncherMetrics, LearnerMetrics, serve_registry

EVERY_SERVICE = {"ctxnav_messages_dropped", "ctxnav_weights_version"}
FRAMES = {"ctxnav_env_frames", "ctxnav_frames_per_second"}
OWNED = {
    "actor": EVERY_SERVICE
    | FRAMES
    | {"ctxnav_episodes", "ctxnav_scene_loads", "ctxnav_scenes_held", "ctxnav_scene_load_share"},
    "learner": EVERY_SERVICE
    | FRAMES
    | {
        "ctxnav_rollouts_received",
        "ctxnav_rollouts_dropped",
        "ctxnav_update_seconds",
        "ctxnav_loss",
        "ctxnav_entropy",
        "ctxnav_learning_rate",
        "ctxnav_policy_lag",
        "ctxnav_actors_alive",
        "ctxnav_run_evaluation",
        "ctxnav_run_evaluated_version",
        "ctxnav_run_frames",
        "ctxnav_run_updates",
        "ctxnav_resumed_updates",
        "ctxnav_checkpoints",
        "ctxnav_checkpoint_seconds",
    },
    "evaluator": EVERY_SERVICE | {f"ctxnav_eval_{name}" for name in MEASURES},
}


def families(port: int) -> set[str]:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    # (prometheus_client's parser lists a counter's `_created` timestamps as a family of their own)
    return {f.name for f in text_string_to_metric_families(text) if not f.name.endswith("_created")}


def test_each_service_exports_only_its_own_metrics():
    for service, metrics in (
        ("actor", ActorMetrics()),
        ("learner", LearnerMetrics()),
        ("evaluator", EvaluatorMetrics()),
    ):
        assert families(metrics.serve(0)) == OWNED[service], service


def test_the_launcher_exports_its_restarts_only_and_its_page_can_be_shut_down():
    metrics = LauncherMetrics()
    server = serve_registry(metrics.registry, 0)
    try:
        assert families(server.server_port) == {"ctxnav_restarts"}
    finally:
        server.shutdown()
        server.server_close()
    with pytest.raises(OSError):  # a cluster run after it (reproduce's next cell) may bind the port again
        families(server.server_port)
