"""`ctxnav bench throughput`: frames/s the learner consumes with 1 and 2 actor processes, the
cost of each stage per frame, and the memory of an actor process.

The cluster runs as real processes on Zenoh over loopback (learner + N actors, evaluator idle:
not started), started from their configs as the launcher starts them, one model (`--model`,
default `ours_grid`) on two kitchen train scenes at the default 400x300 with warm caches: the
scenes' boxes and, for a model with a visual branch, their CNN features are computed before
anything is timed. A cold run (models without CNN features) starts one actor on an empty cache
with the ten kitchen train scenes: it renders each as its pool first loads it, and the frames/s
it reports are those of an actor that renders while it acts. The stages run the actors' own
acting agent (`ctxnav.experiment.build_agent`) in one process.
"""

from __future__ import annotations

import os
import queue
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ctxnav import wire
from ctxnav.context.grid import GridConfig
from ctxnav.experiment import ExperimentConfig, build_agent
from ctxnav.learning.learner import Learner
from ctxnav.learning.rollout import concatenate
from ctxnav.models.features import FeatureExtractor, features_path, scene_features
from ctxnav.models.policies import ModelConfig
from ctxnav.service import setup_compute
from ctxnav.services.actor.service import ActorServiceConfig
from ctxnav.services.learner.service import LearnerServiceConfig
from ctxnav.services.processes import free_port, scrape, start_service
from ctxnav.world.cache import default_cache_dir
from ctxnav.world.precompute import precompute
from ctxnav.world.scene import Scene, WorldConfig

EXPERIMENT = ExperimentConfig(
    room_types=("kitchen",),
    scene_indices=(0, 1),
    targets=("Microwave", "CoffeeMachine"),
    model=ModelConfig(name="ours_grid"),
    world=WorldConfig(cache_dir=str(default_cache_dir())),
)


def experiment(model: str = "ours_grid", products: str = "float32") -> ExperimentConfig:
    """The bench's run with `model` in place of the default, its learner's largest products on `products`."""
    learner = replace(EXPERIMENT.learner, products=products)
    return replace(EXPERIMENT, model=ModelConfig(name=model), learner=learner)


def warm_cache(exp: ExperimentConfig) -> None:
    """Boxes of the run's scenes and, for a model with a visual branch, their CNN features, in the
    cache before anything is timed. Scenes without cached features have their RGB frames rendered
    first, in parallel (`ctxnav precompute --rgb`), and the features computed from those."""
    workers = os.cpu_count() or 1
    precompute(exp.scene_ids(), exp.world, workers=workers)
    if not exp.model.spec.features:
        return
    extractor = FeatureExtractor(exp.features)
    rgb_world = replace(exp.world, cache_rgb=True)
    scenes = {(room, i): Scene(room, i, rgb_world) for room, i in exp.scene_ids()}
    missing = {k: s for k, s in scenes.items() if not features_path(exp.world.cache_dir, s, extractor).exists()}
    precompute(list(missing), rgb_world, workers=workers)
    for scene in missing.values():
        scene.ensure_observed()  # loads the RGB frames just cached
        scene_features(scene, extractor, exp.world.cache_dir)


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far (all its threads)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def end_to_end(exp: ExperimentConfig, actors: int, seconds: float, warmup: float, cold: bool = False) -> dict:
    """Learner + `actors` actor processes on `exp`; frames/s the learner learned from, after warm-up,
    and the CPU time each process took meanwhile (on a shared machine, the learner's CPU time per
    frame is the figure that other processes disturb least). `cold`: the actors start on an empty
    cache with the ten kitchen train scenes and are measured from their first frame."""
    zport, lport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    with tempfile.TemporaryDirectory() as tmp:
        cache = str(Path(tmp) / "cache") if cold else None  # None: this host's warm cache
        learner = LearnerServiceConfig(listen=(endpoint,), metrics_port=lport, checkpoint_dir=tmp)
        start = time.monotonic()
        run_exp = replace(exp, scene_indices=None) if cold else exp
        procs = [start_service("learner", learner, tmp, experiment=run_exp)]
        procs += [
            start_service(
                "actor",
                ActorServiceConfig(connect=(endpoint,), actor_id=f"bench-{i}", cache_dir=cache),
                tmp,
                name=f"actor-{i}",
            )
            for i in range(actors)
        ]
        try:
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline:
                try:
                    if scrape(lport).get("ctxnav_env_frames_total", 0.0) > 0:
                        break
                except OSError:
                    pass
                time.sleep(0.5)
            first_frames_s = time.monotonic() - start
            time.sleep(warmup)
            f0, t0 = scrape(lport).get("ctxnav_env_frames_total", 0.0), time.monotonic()
            cpu0 = [_cpu_seconds(p.pid) for p in procs]
            time.sleep(seconds)
            f1, t1 = scrape(lport).get("ctxnav_env_frames_total", 0.0), time.monotonic()
            cpu = [_cpu_seconds(p.pid) - c for p, c in zip(procs, cpu0)]
            rss = [_rss_mb(p.pid) for p in procs[1:]]
            learner_rss = _rss_mb(procs[0].pid)
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.wait(timeout=60)
    return {
        "actors": actors,
        "cache": "cold" if cold else "warm",
        "first_frames_s": first_frames_s,
        "frames_per_s": (f1 - f0) / (t1 - t0),
        "seconds": t1 - t0,
        "actor_rss_mb": float(np.mean(rss)),
        "learner_rss_mb": learner_rss,
        "learner_cores": cpu[0] / (t1 - t0),  # CPU seconds per second
        "actor_cores": sum(cpu[1:]) / (t1 - t0),  # all actors together
        "learner_cpu_us_per_frame": 1e6 * cpu[0] / max(f1 - f0, 1.0),
    }


def stages(exp: ExperimentConfig, rollouts: int = 200) -> dict:
    """Per-frame cost of each stage, in microseconds, measured in one process set up as the services are."""
    setup_compute()
    agent = build_agent(exp)
    model, vec, collector = agent.model, agent.vec, agent.collector
    t0 = time.perf_counter()
    batch = [collector.collect(0) for _ in range(rollouts)]
    act = time.perf_counter() - t0
    frames = sum(r.frames for r, _ in batch)
    # acting split into its parts: env step + grid (VecSearch.step) and inference (the rest)
    actions = np.zeros(exp.num_envs, np.int64)
    t0 = time.perf_counter()
    for _ in range(rollouts * exp.learner.rollout_length):
        actions[:] = np.random.randint(0, 8, exp.num_envs)
        vec.step(actions)
        vec.observe()
    env_grid = time.perf_counter() - t0
    payloads = []
    t0 = time.perf_counter()
    for r, eps in batch:
        payloads.append(wire.encode_rollout("bench", r, eps))
    encode = time.perf_counter() - t0
    t0 = time.perf_counter()
    decoded = [wire.decode_rollout(p).rollout for p in payloads]
    decode = time.perf_counter() - t0
    inbox: queue.Queue = queue.Queue()
    port = free_port()
    a = wire.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    b = wire.open_session(connect=[f"tcp/127.0.0.1:{port}"])
    try:
        sub = a.declare_subscriber("bench/rollouts", lambda s: inbox.put(len(s.payload)))
        pub = wire.declare_publisher(b, "bench/rollouts")
        while not pub.matching_status.matching:
            time.sleep(0.05)
        t0 = time.perf_counter()
        for p in payloads:
            pub.put(p)
        for _ in payloads:
            inbox.get(timeout=30)
        transfer = time.perf_counter() - t0
        sub.undeclare()
    finally:
        b.close()
        a.close()
    learner = Learner(model, exp.learner)
    t0 = time.perf_counter()
    for k in range(0, len(decoded), 2):
        both = concatenate(decoded[k : k + 2])
        both.policy_version = learner.version  # as fresh as in a running cluster: none is dropped as stale
        learner.update(both)
    update = time.perf_counter() - t0
    us = 1e6 / frames
    return {
        "frames": frames,
        "rollout_kb": len(payloads[0]) / 1024,
        "act_us": act * us,
        "env_and_grid_us": env_grid * us,
        "inference_us": (act - env_grid) * us,
        "encode_us": encode * us,
        "decode_us": decode * us,
        "zenoh_us": transfer * us,
        "update_us": update * us,
    }


def run(quick: bool = False, model: str = "ours_grid", products: str = "float32") -> dict:
    """Stages, then 1 and 2 actors on a warm cache, then (models without CNN features) 1 on a cold one:
    a cold actor of a model with CNN features renders RGB frames and runs the CNN for minutes
    before its first frame (docs/features.md), which `ctxnav bench startup` is there to show."""
    exp = experiment(model, products)
    warm_cache(exp)
    load_before = os.getloadavg()[0]
    per_stage = stages(exp, 50 if quick else 200)
    seconds, warmup = (15.0, 10.0) if quick else (40.0, 20.0)
    runs = [end_to_end(exp, n, seconds, warmup) for n in (1, 2)]
    if not exp.model.spec.features:
        runs.append(end_to_end(exp, 1, 2 * seconds, 0, cold=True))
    return {
        "model": model,
        "products": products,
        "stages": per_stage,
        "end_to_end": runs,
        "grid": GridConfig().size,
        "cpus": os.cpu_count(),
        "load_average": [load_before, os.getloadavg()[0]],  # 1-minute, before and after
    }


def table(result: dict) -> str:
    s = result["stages"]
    lines = [
        f"model {result['model']} (learner's products: {result['products']}); per-frame cost of each"
        f" stage (one process, {s['frames']} frames,"
        f" rollout message {s['rollout_kb']:.0f} kB):"
    ]
    for key, label in (
        ("env_and_grid_us", "env step + context grid"),
        ("inference_us", "policy inference"),
        ("encode_us", "serialise (msgpack)"),
        ("decode_us", "deserialise + validate"),
        ("zenoh_us", "Zenoh transfer (loopback, BLOCK)"),
        ("update_us", "learner update"),
    ):
        lines.append(f"  {label:<34} {s[key]:8.1f} us/frame  ({1e6 / max(s[key], 1e-9):9.0f} frames/s)")
    lines += ["", "end to end (learner + actors as processes, evaluator idle):"]
    for e in result["end_to_end"]:
        lines.append(
            f"  {e['actors']} actor(s), {e['cache']} cache: {e['frames_per_s']:.0f} frames/s learned from"
            f" over {e['seconds']:.0f} s; first frames after {e['first_frames_s']:.1f} s;"
            f" actor RSS {e['actor_rss_mb']:.0f} MB, learner RSS {e['learner_rss_mb']:.0f} MB;"
            f" CPU: learner {e['learner_cores']:.2f} cores ({e['learner_cpu_us_per_frame']:.0f} us/frame),"
            f" actors {e['actor_cores']:.2f}"
        )
    before, after = result["load_average"]
    lines.append(f"{result['cpus']} CPUs; load average (1 min) {before:.2f} before the runs, {after:.2f} after")
    return "\n".join(lines)
