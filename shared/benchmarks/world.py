"""`ctxnav bench world`: step latency, render cost, scene build time and cache size."""

from __future__ import annotations

import platform
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pybullet as p

from ctxnav.world.classes import ROOM_TYPES
from ctxnav.world.env import EnvConfig, ObjectSearchEnv
from ctxnav.world.layout import generate_layout
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig, shared_renderer
from ctxnav.world.task import EpisodeSampler, TaskConfig


def _median_us(samples: list[float]) -> float:
    return statistics.median(samples) * 1e6


def bench_build(index: int = 0, repeats: int = 5) -> list[dict]:
    """Scene construction (layout + state graph) and PyBullet body creation, per room type."""
    rows = []
    renderer = shared_renderer(RenderConfig())
    for room in ROOM_TYPES:
        layout_s, scene_s, bullet_s = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            generate_layout(room, index)
            t1 = time.perf_counter()
            scene = Scene(room, index)
            t2 = time.perf_counter()
            renderer.build(scene.layout)
            t3 = time.perf_counter()
            layout_s.append(t1 - t0)
            scene_s.append(t2 - t1)
            bullet_s.append(t3 - t2)
        rows.append(
            {
                "room": room,
                "scene": scene.name,
                "layout_ms": 1e3 * statistics.median(layout_s),
                "scene_ms": 1e3 * statistics.median(scene_s),
                "pybullet_build_ms": 1e3 * statistics.median(bullet_s),
                "states": scene.num_states,
                "objects": len(scene.layout.instances),
            }
        )
    return rows


def bench_render(config: RenderConfig, states: int = 40) -> list[dict]:
    """First render of a state's view through Scene (render + boxes, the direct box pass) against bare
    getCameraImage. (The cube pass observes a position at a time: `ctxnav bench states` times it.)"""
    config = replace(config, box_pass="direct")
    rows = []
    for room in ROOM_TYPES:
        scene = Scene(room, 0, WorldConfig(render=config))
        picks = np.linspace(0, scene.num_states - 1, states).astype(int)
        ours = []
        for s in picks:
            t0 = time.perf_counter()
            scene.boxes(int(s))
            ours.append(time.perf_counter() - t0)
        renderer = shared_renderer(config)
        h = config.camera_height
        raw = []
        for s in picks:
            x, y, yaw, pitch = scene.graph.pose(int(s))
            yaw_r, pitch_r = np.radians(yaw), np.radians(pitch)
            view = p.computeViewMatrix(
                [x, y, h],
                [x + np.cos(yaw_r), y + np.sin(yaw_r), h + np.sin(pitch_r)],
                [0, 0, 1],
                physicsClientId=renderer.client,
            )
            t0 = time.perf_counter()
            p.getCameraImage(
                config.width,
                config.height,
                view,
                renderer._projection,
                renderer=p.ER_TINY_RENDERER,
                shadow=0,
                physicsClientId=renderer.client,
            )
            raw.append(time.perf_counter() - t0)
        rows.append(
            {
                "room": room,
                "resolution": f"{config.width}x{config.height}",
                "first_render_ms": 1e3 * statistics.median(ours),
                "tinyrenderer_ms": 1e3 * statistics.median(raw),
            }
        )
    return rows


def bench_steps(config: RenderConfig, steps: int = 20000) -> dict:
    """Median step latency on memoised states: the task core and the gymnasium env."""
    world = WorldConfig(render=config)
    scene = Scene("bathroom", 1, world)
    sampler = EpisodeSampler([scene], "known", TaskConfig())
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 8, steps)  # moves only, so episodes run long and states vary
    episode = sampler.sample()
    core = []
    for a in actions:
        t0 = time.perf_counter()
        r = episode.step(int(a))
        core.append(time.perf_counter() - t0)
        if r.terminated or r.truncated:
            episode = sampler.sample()
    env = ObjectSearchEnv(EnvConfig(room_types=("bathroom",), scene_indices=(1,), world=world), scenes=[scene])
    env.reset(seed=0)
    gym_t = []
    for a in actions:
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(int(a))
        gym_t.append(time.perf_counter() - t0)
        if term or trunc:
            env.reset()
    return {
        "scene": scene.name,
        "steps": steps,
        "core_step_median_us": _median_us(core),
        "env_step_median_us": _median_us(gym_t),
    }


def bench_cache(config: RenderConfig, room: str = "kitchen", index: int = 0) -> dict:
    """Bytes of one scene's cache file without RGB, and with RGB."""
    with tempfile.TemporaryDirectory() as tmp:
        world = WorldConfig(render=config, cache_dir=tmp)
        scene = Scene(room, index, world)
        t0 = time.perf_counter()
        scene.ensure_observed()
        render_s = time.perf_counter() - t0
        size = scene.cache_file().stat().st_size
        rgb_scene = Scene(room, index, replace(world, cache_rgb=True))
        frames = np.stack([scene.view(s).rgb for s in range(scene.num_states)])
        for s in range(scene.num_states):
            rgb_scene.set_boxes(s, scene.boxes(s))
        rgb_scene.save_cache(frames)
        rgb_size = rgb_scene.cache_file().stat().st_size
        t1 = time.perf_counter()
        Scene(room, index, world).load_cache()
        load_s = time.perf_counter() - t1
        files = sorted(Path(tmp).iterdir())
        assert len(files) == 2
    return {
        "scene": scene.name,
        "states": scene.num_states,
        "resolution": f"{config.width}x{config.height}",
        "render_all_s": render_s,
        "cache_mb": size / 1e6,
        "cache_rgb_mb": rgb_size / 1e6,
        "rgb_kb_per_state": (rgb_size - size) / scene.num_states / 1e3,
        "cache_load_ms": load_s * 1e3,
    }


def run(quick: bool = False) -> dict:
    config = RenderConfig(width=200, height=150) if quick else RenderConfig()
    return {
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine()},
        "build": bench_build(repeats=2 if quick else 5),
        "render": bench_render(config, states=10 if quick else 40),
        "steps": bench_steps(config, steps=2000 if quick else 20000),
        "cache": bench_cache(config, room="bathroom" if quick else "kitchen"),
    }


def table(result: dict) -> str:
    lines = [
        "scene build (median)",
        f"{'room':<12} {'layout ms':>10} {'total ms':>10} {'pybullet ms':>12} {'states':>7}",
    ]
    for r in result["build"]:
        lines.append(
            f"{r['room']:<12} {r['layout_ms']:>10.1f} {r['scene_ms']:>10.1f} {r['pybullet_build_ms']:>12.1f}"
            f" {r['states']:>7}"
        )
    lines += [
        "",
        "first render of a state (median)",
        f"{'room':<12} {'resolution':>10} {'ours ms':>9} {'TinyRenderer ms':>16}",
    ]
    for r in result["render"]:
        lines.append(
            f"{r['room']:<12} {r['resolution']:>10} {r['first_render_ms']:>9.1f} {r['tinyrenderer_ms']:>16.1f}"
        )
    st = result["steps"]
    lines += [
        "",
        f"step on memoised states ({st['scene']}, {st['steps']} steps): core {st['core_step_median_us']:.1f} us,"
        f" gymnasium env {st['env_step_median_us']:.1f} us (median)",
    ]
    c = result["cache"]
    lines += [
        f"cache {c['scene']} ({c['states']} states, {c['resolution']}): {c['cache_mb']:.2f} MB without RGB,"
        f" {c['cache_rgb_mb']:.1f} MB with RGB ({c['rgb_kb_per_state']:.0f} kB/state);"
        f" load {c['cache_load_ms']:.0f} ms;"
        f" rendering all states took {c['render_all_s']:.1f} s"
    ]
    return "\n".join(lines)
