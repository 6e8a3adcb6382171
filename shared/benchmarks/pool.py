"""`ctxnav bench pool`: an actor's memory while it rotates through a train pool of 1,000 scenes per
room type, on an empty cache.

It builds the actor's own episode source (`ScenePool`, through `make_pool`) for the four room
types with `train_scenes=1000`, a working set of `WORKING_SET` scenes and a scene load every
episode, then draws episodes until `LOADS` scenes have been loaded (each rendered, as a cold
actor renders them), reading the process's resident memory after every load: it must level off
once the working set is full, whatever the pool's size.
"""

from __future__ import annotations

import platform
import tempfile
import time
from dataclasses import asdict

from ctxnav.experiment import ExperimentConfig, load_inputs, make_pool
from ctxnav.world.pool import PoolConfig
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import WorldConfig

WORKING_SET = 8
LOADS = 24


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def run(quick: bool = False) -> dict:
    loads = WORKING_SET + 4 if quick else LOADS
    with tempfile.TemporaryDirectory() as cache:
        config = ExperimentConfig(
            splits=Splits(train_scenes=1000),
            world=WorldConfig(cache_dir=cache),
            pool=PoolConfig(working_set=WORKING_SET, rotate_every=1),
        )
        inputs = load_inputs(config, [])
        start_rss, t0 = _rss_mb(), time.perf_counter()
        pool = make_pool(config, inputs)
        trace = []
        while pool.loads < loads:
            before = pool.loads
            pool.sample()
            if pool.loads > before:
                trace.append(
                    {
                        "loads": pool.loads,
                        "held": len(pool.held),
                        "rss_mb": _rss_mb(),
                        "seconds": time.perf_counter() - t0,
                        "scene": pool.held[-1].name,
                    }
                )
        held_states = sum(scene.num_states for scene in pool.held)
    return {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "pool_scenes": len(config.scene_ids()),
        "working_set": WORKING_SET,
        "rss_before_mb": start_rss,
        "trace": trace,
        "held_states_at_end": held_states,
        "rss_full_mb": max(t["rss_mb"] for t in trace if t["held"] == WORKING_SET),
        "seconds_per_load": trace[-1]["seconds"] / len(trace),
        "pool_config": asdict(config.pool),
    }


def table(result: dict) -> str:
    lines = [
        f"pool of {result['pool_scenes']} train scenes, working set {result['working_set']}, empty cache;"
        f" RSS before the pool {result['rss_before_mb']:.0f} MB",
        f"{'loads':>5} {'held':>4} {'RSS MB':>7} {'seconds':>8}  scene",
    ]
    for t in result["trace"]:
        lines.append(f"{t['loads']:>5} {t['held']:>4} {t['rss_mb']:>7.0f} {t['seconds']:>8.1f}  {t['scene']}")
    lines.append(
        f"largest RSS with the working set full: {result['rss_full_mb']:.0f} MB;"
        f" {result['seconds_per_load']:.1f} s a scene load (rendered)"
    )
    return "\n".join(lines)
