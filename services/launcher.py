"""The local cluster: what `ctxnav cluster` (the README's main command) starts and watches.

It renders the train and test scenes into the cache first (in parallel, with progress), writes
the run config, then starts the learner (the rendezvous peer on 127.0.0.1), the actors and the
evaluator as processes, all Zenoh peers over loopback with multicast scouting off. It lists the
actors for Prometheus (a targets file in the run dir), prints where the metrics and reports are,
shows a status line scraped from the learner's /metrics, and on Ctrl-C (or SIGTERM, or the
learner finishing its frame budget) stops everything cleanly.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import cv2
from prometheus_client.parser import text_string_to_metric_families

from ctxnav.config import to_dict
from ctxnav.learning.experiment import ExperimentConfig
from ctxnav.world.precompute import precompute
from ctxnav.world.preview import scene_preview
from ctxnav.world.scene import Scene

LEARNER_METRICS, EVALUATOR_METRICS, FIRST_ACTOR_METRICS = 9100, 9102, 9110  # as deploy/prometheus.yml scrapes
ACTOR_TARGETS = "prometheus-actors.json"  # in the run dir; deploy/prometheus.yml reads runs/local/'s (file_sd_configs)


@dataclass(frozen=True)
class ClusterConfig:
    run: str = "local"
    run_dir: str = "runs/local"
    actors: int | None = None  # None: one per CPU beyond the first (the learner's)
    zenoh_port: int = 7447
    eval_every_frames: int = 500_000
    validation: bool = False  # the evaluator also runs the validation scenes and keeps eval/best.pt
    workers: int = os.cpu_count() or 1
    max_seconds: float | None = None
    status_seconds: float = 10.0


def _scrape(port: int) -> dict[str, float]:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2).read().decode()
    return {s.name: s.value for family in text_string_to_metric_families(text) for s in family.samples}


def write_actor_targets(path: Path, ports: list[int]) -> None:
    """The actors' /metrics addresses as a Prometheus file_sd targets file: the config's static list
    stops at 9117, and the cluster starts one actor per CPU beyond the first. The labels are the
    static targets' own, so an actor listed in both is scraped once. Replaced atomically, since
    Prometheus watches the file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps([{"targets": [f"127.0.0.1:{p}" for p in ports], "labels": {"host": "local"}}]) + "\n")
    os.replace(tmp, path)


def prepare(experiment: ExperimentConfig, run_dir: Path, workers: int, validation: bool = False) -> None:
    """Scene caches for every scene the run touches, and a preview of each train scene."""
    train = experiment.scene_ids()
    held_out = ("test", "validation") if validation else ("test",)
    evaluated = [scene for split in held_out for scene in experiment.scene_ids(split)]
    if experiment.world.cache_dir:
        precompute(train + evaluated, experiment.world, workers=workers)
    previews = run_dir / "previews"
    previews.mkdir(parents=True, exist_ok=True)
    for room, index in train:
        scene = Scene(room, index, experiment.world)
        cv2.imwrite(str(previews / f"{scene.name}.png"), scene_preview(scene))


def run_cluster(experiment: ExperimentConfig, config: ClusterConfig) -> int:
    run_dir = Path(config.run_dir)
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    print(f"preparing {len(experiment.scene_ids())} train scenes and their test scenes", file=sys.stderr)
    prepare(experiment, run_dir, config.workers, config.validation)
    config_file = run_dir / "experiment.json"
    config_file.write_text(json.dumps(to_dict(experiment), indent=1))
    endpoint = f"tcp/127.0.0.1:{config.zenoh_port}"
    actors = config.actors if config.actors is not None else max(1, (os.cpu_count() or 2) - 1)
    py = [sys.executable, "-m"]
    commands = {
        "learner": [
            *py,
            "ctxnav.services.learner",
            "--config",
            str(config_file),
            "--run",
            config.run,
            "--listen",
            endpoint,
            "--metrics-port",
            str(LEARNER_METRICS),
            "--checkpoint-dir",
            str(run_dir / "checkpoints"),
        ],
        **{
            f"actor-{i}": [
                *py,
                "ctxnav.services.actor",
                "--run",
                config.run,
                "--connect",
                endpoint,
                "--actor-id",
                f"local-{i}",
                "--metrics-port",
                str(FIRST_ACTOR_METRICS + i),
            ]
            for i in range(actors)
        },
        "evaluator": [
            *py,
            "ctxnav.services.evaluator",
            "--run",
            config.run,
            "--connect",
            endpoint,
            "--metrics-port",
            str(EVALUATOR_METRICS),
            "--out-dir",
            str(run_dir / "eval"),
            "--every-frames",
            str(config.eval_every_frames),
            *(["--validation"] if config.validation else []),
        ],
    }
    procs: dict[str, subprocess.Popen] = {}
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    try:
        for name, cmd in commands.items():
            # The evaluator runs niced: acting and learning come first on a busy machine.
            nice = (lambda: os.nice(10)) if name == "evaluator" else None
            with open(logs / f"{name}.log", "w") as log:
                procs[name] = subprocess.Popen(
                    cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=nice
                )
        targets = run_dir / ACTOR_TARGETS
        write_actor_targets(targets, [FIRST_ACTOR_METRICS + i for i in range(actors)])
        print(
            f"run {config.run!r}: learner on {endpoint}, {actors} actor(s), evaluator; logs in {logs}/\n"
            f"  metrics: learner http://127.0.0.1:{LEARNER_METRICS}/metrics, evaluator"
            f" http://127.0.0.1:{EVALUATOR_METRICS}/metrics, actors from port {FIRST_ACTOR_METRICS}"
            f" (Prometheus targets in {targets})\n"
            f"  reports: {run_dir / 'eval'}/table.md, history.png and results.jsonl;"
            f" checkpoints in {run_dir / 'checkpoints'}\n"
            f"  Prometheus: prometheus --config.file=deploy/prometheus.yml; Ctrl-C stops everything",
            file=sys.stderr,
        )
        _watch(procs, experiment.learner.total_frames, config, stopping)
    except KeyboardInterrupt:
        print("\nstopping the cluster", file=sys.stderr)
    finally:
        _stop(procs)
    return 0


def _watch(procs: dict[str, subprocess.Popen], budget: int, config: ClusterConfig, stopping: list) -> None:
    start = time.monotonic()
    last = 0.0
    while not stopping:
        if procs["learner"].poll() is not None:
            print(f"the learner exited ({procs['learner'].returncode}); stopping the cluster", file=sys.stderr)
            return
        if config.max_seconds is not None and time.monotonic() - start >= config.max_seconds:
            return
        now = time.monotonic()
        if now - last >= config.status_seconds:
            last = now
            try:
                m = _scrape(LEARNER_METRICS)
            except OSError:
                m = {}
            frames = m.get("ctxnav_env_frames_total", 0.0)
            fps = m.get("ctxnav_frames_per_second", 0.0)
            eta = f"{(budget - frames) / fps:.0f}s" if fps > 0 else "?"
            print(
                f"frames {frames:.0f}/{budget} ({100 * frames / budget:.1f}%) {fps:.0f} fps | version"
                f" {m.get('ctxnav_weights_version', 0):.0f} | actors alive {m.get('ctxnav_actors_alive', 0):.0f}"
                f" | ETA {eta}",
                file=sys.stderr,
                flush=True,
            )
        time.sleep(0.5)


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 60
    for name, p in procs.items():
        try:
            p.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            print(f"{name} did not stop within 60 s of SIGTERM: killed it", file=sys.stderr)
            p.kill()
            p.wait()
