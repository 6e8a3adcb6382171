"""The local cluster: what `ctxnav cluster` (the README's main command) starts and watches.

It renders nothing up front: each actor observes its train scenes as its rotating pool first
needs them (and caches them on this host), the evaluator its evaluation scenes in its own niced
process, so learning starts within seconds on an empty cache (`ctxnav precompute` warms a cache
ahead of time, optionally). It writes previews of a few train scenes and the run config, then
starts the learner (the rendezvous peer on 127.0.0.1), the actors and the evaluator as processes
from their config objects (`ctxnav.services.processes`), all Zenoh peers
over loopback with multicast scouting off. It lists the actors for Prometheus (a targets file in
the run dir), prints where the metrics and reports are, shows a status line scraped from the
learner's /metrics (the run's frames, so a resumed run's progress and ETA are the run's), restarts
any child that dies (`ctxnav.services.supervisor`: backoff, a cap per window, counted on its own
/metrics as ctxnav_restarts_total), and on Ctrl-C (or SIGTERM, or the learner finishing its frame
budget) stops everything cleanly. A child restarted too often stops the cluster with its last log
lines and exit status 1.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ctxnav.config import to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.metrics import LauncherMetrics, serve_registry
from ctxnav.service import Deadline
from ctxnav.services.actor.service import ActorServiceConfig
from ctxnav.services.evaluator.service import EvaluatorServiceConfig
from ctxnav.services.learner.service import LearnerServiceConfig
from ctxnav.services.processes import ServiceProcess, scrape, start_service
from ctxnav.services.supervisor import RestartPolicy, Stop, Supervisor
from ctxnav.storage import write_image, write_json
from ctxnav.world.preview import scene_preview
from ctxnav.world.scene import Scene

LEARNER_METRICS, LAUNCHER_METRICS, EVALUATOR_METRICS, FIRST_ACTOR_METRICS = 9100, 9101, 9102, 9110  # as
# deploy/prometheus.yml scrapes
LAUNCHER_OFFSET, EVALUATOR_OFFSET = LAUNCHER_METRICS - LEARNER_METRICS, EVALUATOR_METRICS - LEARNER_METRICS
FIRST_ACTOR_OFFSET = FIRST_ACTOR_METRICS - LEARNER_METRICS
ACTOR_TARGETS = "prometheus-actors.json"  # in the run dir; deploy/prometheus.yml reads runs/local/'s (file_sd_configs)
PREVIEWS_PER_ROOM = 2  # train scenes per room type previewed before the services start (about 0.3 s each)


@dataclass(frozen=True)
class ClusterConfig(RestartPolicy):
    run: str = "local"  # run name (key expressions under ctxnav/<run>/)
    run_dir: str = "runs/local"  # checkpoints, logs, evaluation reports, previews, the services' configs
    actors: int | None = None  # actor processes (None: one per CPU beyond the first, the learner's)
    zenoh_port: int = 7447  # the learner's loopback endpoint port
    eval_every_frames: int = 500_000  # learned frames between evaluations
    eval_episodes: int = 5  # fixed episodes per scene and target in each evaluation (the paper's final one: 250)
    validation: bool = False  # the evaluator also runs the validation scenes and keeps eval/best.pt
    eval_nice: int = 10  # the evaluator's niceness (0-19): acting and learning come first on a busy machine, where
    # at 10 it gets about a tenth of a core beside busy ones; 0 where evaluations should keep pace (a host of its own)
    max_seconds: float | None = None  # stop the cluster after this long (None: at the frame budget, or Ctrl-C)
    status_seconds: float = 10.0  # seconds between status lines
    metrics_port: int = LEARNER_METRICS  # the learner's /metrics; the launcher's is 1 above, the evaluator's 2, the
    # actors' from 10 above (the defaults are what deploy/prometheus.yml scrapes; move them to run two clusters on
    # one host)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("eval_every_frames", "eval_episodes"):  # checked here, where the flags' names are
            if getattr(self, name) < 1:
                raise ValueError(f"cluster {name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.eval_nice <= 19:
            raise ValueError(f"cluster eval_nice must be in 0..19, got {self.eval_nice}")


def write_actor_targets(path: Path, ports: list[int]) -> None:
    """The actors' /metrics addresses as a Prometheus file_sd targets file: the config's static list
    stops at 9117, and the cluster starts one actor per CPU beyond the first. The labels are the
    static targets' own, so an actor listed in both is scraped once. Replaced atomically, since
    Prometheus watches the file."""
    write_json(path, [{"targets": [f"127.0.0.1:{p}" for p in ports], "labels": {"host": "local"}}])


def write_previews(experiment: ExperimentConfig, run_dir: Path) -> None:
    """A preview image of the first few train scenes of each room type (renders only their views)."""
    ids = experiment.scene_ids()
    for room in experiment.room_types:
        for _, index in [i for i in ids if i[0] == room][:PREVIEWS_PER_ROOM]:
            scene = Scene(room, index, experiment.world)
            write_image(run_dir / "previews" / f"{scene.name}.png", scene_preview(scene))


def service_configs(config: ClusterConfig, actors: int) -> dict[str, tuple[str, object]]:
    """Each process of the cluster: name -> (service, its config)."""
    run_dir, endpoint = Path(config.run_dir), (f"tcp/127.0.0.1:{config.zenoh_port}",)
    return {
        "learner": (
            "learner",
            LearnerServiceConfig(
                run=config.run,
                listen=endpoint,
                metrics_port=config.metrics_port,
                checkpoint_dir=str(run_dir / "checkpoints"),
            ),
        ),
        **{
            f"actor-{i}": (
                "actor",
                ActorServiceConfig(
                    run=config.run,
                    connect=endpoint,
                    actor_id=f"local-{i}",
                    metrics_port=config.metrics_port + FIRST_ACTOR_OFFSET + i,
                ),
            )
            for i in range(actors)
        },
        "evaluator": (
            "evaluator",
            EvaluatorServiceConfig(
                run=config.run,
                connect=endpoint,
                metrics_port=config.metrics_port + EVALUATOR_OFFSET,
                out_dir=str(run_dir / "eval"),
                every_frames=config.eval_every_frames,
                episodes_per_pair=config.eval_episodes,
                validation=config.validation,
            ),
        ),
    }


def actor_count(requested: int | None, cpus: int | None = None) -> int:
    """The actors to start: `requested`, or one per CPU beyond the learner's; more than CPUs warns."""
    cpus = cpus or os.cpu_count() or 2
    actors = requested if requested is not None else max(1, cpus - 1)
    if actors > cpus:
        print(f"warning: {actors} actors on {cpus} CPUs: they will take turns, not act faster", file=sys.stderr)
    return actors


def status_line(metrics: dict[str, float], budget: int) -> str:
    """The cluster's periodic status line, from a scrape of the learner's /metrics."""
    frames = metrics.get("ctxnav_run_frames", 0.0)
    fps = metrics.get("ctxnav_frames_per_second", 0.0)
    eta = f"{(budget - frames) / fps:.0f}s" if fps > 0 else "?"
    return (
        f"frames {frames:.0f}/{budget} ({100 * frames / budget:.1f}%) {fps:.0f} fps | version"
        f" {metrics.get('ctxnav_weights_version', 0):.0f} | actors alive {metrics.get('ctxnav_actors_alive', 0):.0f}"
        f" | ETA {eta}"
    )


def run_cluster(
    experiment: ExperimentConfig, config: ClusterConfig, status: Callable[[dict[str, float]], str] | None = None
) -> int:
    """Start the cluster and watch it until Ctrl-C, SIGTERM, the deadline or the learner's end (exit
    status 0), or a child restarted too often (1). `status` makes the status line from the learner's
    metrics (default: `status_line`)."""
    run_dir = Path(config.run_dir)
    logs = run_dir / "logs"
    print(f"{len(experiment.scene_ids())} train scenes; actors observe them as they first need them", file=sys.stderr)
    write_previews(experiment, run_dir)
    experiment_file = write_json(run_dir / "experiment.json", to_dict(experiment))
    endpoint = f"tcp/127.0.0.1:{config.zenoh_port}"
    actors = actor_count(config.actors)
    configs = service_configs(config, actors)
    metrics = LauncherMetrics()
    for service, _ in configs.values():
        metrics.restarts.labels(service)  # at 0 from the start, so that dashboards show a series
    launcher_port = config.metrics_port + LAUNCHER_OFFSET
    try:
        server = serve_registry(metrics.registry, launcher_port)
    except OSError as e:
        message = f"the launcher's /metrics port {launcher_port} is taken ({e}); --metrics-port moves them all"
        raise SystemExit(message) from e

    def start(name: str, restart: bool) -> ServiceProcess:
        service, service_config = configs[name]
        return start_service(
            service,
            service_config,
            run_dir / "services",
            name=name,
            experiment=experiment_file if service == "learner" else None,
            log_path=logs / f"{name}.log",
            new_session=True,
            nice=config.eval_nice if service == "evaluator" else 0,
            append=restart,
        )

    supervisor = Supervisor(
        {name: service for name, (service, _) in configs.items()},
        start,
        policy=config,
        final=lambda name, code: name == "learner" and code == 0,  # the learner ends at its frame budget
        restarted=lambda service: metrics.restarts.labels(service).inc(),
    )
    stopping = []
    previous = signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))
    # Ctrl-C even where SIGINT came in ignored (a background job of a non-interactive shell), where Python
    # would leave it ignored and the cluster could only be stopped with SIGTERM
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        supervisor.start_all()
        targets = run_dir / ACTOR_TARGETS
        first_actor = config.metrics_port + FIRST_ACTOR_OFFSET
        write_actor_targets(targets, [first_actor + i for i in range(actors)])
        print(
            f"run {config.run!r}: learner on {endpoint}, {actors} actor(s), evaluator; logs in {logs}/\n"
            f"  metrics: learner http://127.0.0.1:{config.metrics_port}/metrics, evaluator"
            f" http://127.0.0.1:{config.metrics_port + EVALUATOR_OFFSET}/metrics, actors from port {first_actor}"
            f" (Prometheus targets in {targets}), this launcher's restarts http://127.0.0.1:{launcher_port}/metrics\n"
            f"  reports: {run_dir / 'eval'}/table.md, history.png and results.jsonl;"
            f" checkpoints in {run_dir / 'checkpoints'}\n"
            f"  Prometheus: prometheus --config.file=deploy/prometheus.yml; Ctrl-C stops everything",
            file=sys.stderr,
        )
        budget = experiment.learner.total_frames
        stop = _watch(supervisor, status or (lambda m: status_line(m, budget)), config, stopping)
    except KeyboardInterrupt:
        print("\nstopping the cluster", file=sys.stderr)
        stop = None
    finally:
        _stop(supervisor.children)
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
        server.shutdown()
        server.server_close()
    if stop is not None:
        print(f"{stop.reason}; stopping the cluster", file=sys.stderr)
    return 0 if stop is None or stop.ok else 1


def _watch(
    supervisor: Supervisor, status: Callable[[dict[str, float]], str], config: ClusterConfig, stopping: list
) -> Stop | None:
    """Restart dead children and show the status until a stop (None: SIGTERM or the deadline)."""
    deadline = Deadline(config.max_seconds)
    last = 0.0
    while not stopping and not deadline.passed():
        stop = supervisor.check()
        if stop is not None:
            return stop
        now = time.monotonic()
        if now - last >= config.status_seconds:
            last = now
            try:
                m = scrape(config.metrics_port)
            except OSError:
                m = {}
            print(status(m), file=sys.stderr, flush=True)
        time.sleep(0.1)  # a dead child is seen within 0.1 s: an actor killed on a 2-core host is all its acting
    return None


def _stop(children: dict) -> None:
    procs = {name: child.process for name, child in children.items()}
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
