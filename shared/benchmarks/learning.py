"""`ctxnav bench learning`: context-grid build cost, policy inference, learner update speed and what
a learner checkpoint costs (the learner service's checkpoint period is chosen from it), and each
update's FLOPs against this CPU's matrix-product rate: the most samples/s one core could learn from."""

from __future__ import annotations

import functools
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from ctxnav.context.grid import GridConfig, build_grid, target_similarity
from ctxnav.context.relations import class_graph
from ctxnav.learning.checkpoint import CheckpointDir
from ctxnav.learning.learner import Learner, LearnerConfig
from ctxnav.learning.rollout import Rollout
from ctxnav.models.gcn import GraphInputs, example_graph
from ctxnav.models.policies import MODELS, ModelConfig, build_model, example_inputs
from ctxnav.world.cache import default_cache_dir
from ctxnav.world.classes import CLASS_INDEX
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import Scene, WorldConfig


def bench_grid(world: WorldConfig, repeats: int = 2000) -> dict:
    """Median build time of one grid from a real view with many boxes (kitchen 0, the busiest states)."""
    scene = Scene("kitchen", 0, world)
    scene.ensure_observed()
    counts = np.array([len(scene.boxes(s)) for s in range(scene.num_states)])
    busy = np.argsort(-counts)[:50]
    rng = np.random.default_rng(0)
    sim = target_similarity(rng.uniform(-1, 1, (len(CLASS_INDEX),) * 2).astype(np.float32), CLASS_INDEX["Toaster"])
    rc = world.render
    out = np.zeros((16, 16), np.float32)
    times = []
    for i in range(repeats):
        boxes = scene.boxes(int(busy[i % len(busy)]))
        t0 = time.perf_counter()
        build_grid(boxes, sim, rc.width, rc.height, 16, out)
        times.append(time.perf_counter() - t0)
    return {
        "scene": scene.name,
        "boxes_median": float(np.median(counts[busy])),
        "boxes_max": int(counts.max()),
        "boxes_mean_all_states": float(counts.mean()),
        "grid_us": statistics.median(times) * 1e6,
    }


def matmul_gflops(
    m: int = 2048,
    k: int = 2048,
    n: int = 2048,
    repeats: int = 20,
    warmup_s: float = 1.0,
    dtype: torch.dtype = torch.float32,
) -> float:
    """One thread's rate (GFLOP/s) on an (m, k) x (k, n) matrix product in `dtype`, the best of `repeats`
    after `warmup_s` of products (on the project's VM the rate climbed from about 55 to 95 GFLOP/s over
    the first second). On a large square float32 product it is about the most this CPU computes a
    second in float32, so an update's FLOPs over it bound the update's samples/s from above."""
    torch.set_num_threads(1)
    a, b, out = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype), torch.empty(m, n, dtype=dtype)
    start = time.perf_counter()
    while time.perf_counter() - start < warmup_s:
        torch.mm(a, b, out=out)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.mm(a, b, out=out)
        best = min(best, time.perf_counter() - t0)
    return 2 * m * k * n / best / 1e9


# The products of an `ours_lstm` update of 2 rollouts (T = 5 steps of 32 slots; hidden 512, 4 gates):
# how near the ceiling such thin products come.
LSTM_PRODUCTS = {
    "recurrent step (32 x 512) x (512 x 2048)": (32, 512, 2048),
    "input projection (160 x 512) x (512 x 2048)": (160, 512, 2048),
    "weight gradient (2048 x 160) x (160 x 512)": (2048, 160, 512),
}


def _addmm_in_place_flops(self_shape, a_shape, b_shape, *args, out_shape=None, **kwargs) -> int:
    return 2 * a_shape[0] * a_shape[1] * b_shape[1]


def count_flops(work: Callable[[], object]) -> int:
    """Matrix-product and convolution FLOPs of `work()` (forward and backward passes alike), counted by
    torch's FlopCounterMode. Its table has no in-place `addmm_`, which `ctxnav.models.lstm` uses for
    each step's recurrent product: counted here as `addmm` is."""
    with FlopCounterMode(display=False, custom_mapping={torch.ops.aten.addmm_: _addmm_in_place_flops}) as counter:
        work()
    return counter.get_total_flops()


def example_rollout(model: torch.nn.Module, t_len: int, batch: int, starts: np.ndarray | None = None) -> Rollout:
    """A rollout of random inputs of `model`'s shapes (t_len steps of `batch` slots) to time updates on;
    `starts` (t_len + 1, batch) marks episode starts (default none)."""
    obs = {k: v.numpy() for k, v in example_inputs(model.spec, t_len + 1, batch).items()}
    state = model.initial_state(batch)
    return Rollout(
        obs,
        np.zeros((t_len, batch), np.int64),
        np.zeros((t_len, batch), np.float32),
        np.zeros((t_len, batch), bool),
        np.full((t_len, batch), -2.2, np.float32),
        np.zeros((t_len + 1, batch), bool) if starts is None else starts,
        0,
        tuple(s.numpy() for s in state) if state is not None else None,
    )


def bench_models(gflops: float, batch: int = 16, repeats: int = 200) -> list[dict]:
    """Per model: parameters, inference of one batch (acting), one learner update (T=5 x batch) and its
    FLOPs, and the samples/s the update could reach if it ran at `gflops` (`matmul_gflops`)."""
    torch.set_num_threads(1)
    # the GCN's real class graph (how far a frame's classes reach through it sets the model's cost), random words
    graph = GraphInputs(class_graph().adjacency, example_graph(ModelConfig().embedding_dim).words)
    rows = []
    for name in MODELS:
        if name == "random":
            continue
        model = build_model(ModelConfig(name=name), GridConfig(), graph)
        spec = model.spec
        x = example_inputs(spec, 1, batch)
        state = model.initial_state(batch)
        with torch.inference_mode():
            for _ in range(10):
                model(x, state)
            t0 = time.perf_counter()
            for _ in range(repeats):
                model(x, state)
            infer = (time.perf_counter() - t0) / repeats
        t_len = 5
        rollout = example_rollout(model, t_len, batch)
        learner = Learner(model, LearnerConfig())
        n = max(10, repeats // 10)
        update = _update_seconds(learner, rollout, n)
        # the learner's option of bfloat16 operands for its largest products (LearnerConfig.products)
        bf16 = _update_seconds(Learner(model, LearnerConfig(products="bfloat16")), rollout, n)
        rollout.policy_version = learner.version
        flops_per_sample = count_flops(functools.partial(learner.update, rollout)) / (t_len * batch)
        checkpoint_ms, checkpoint_mb = bench_checkpoint(learner)
        rows.append(
            {
                "model": name,
                "parameters": sum(p.numel() for p in model.parameters()),
                "infer_batch": batch,
                "infer_ms": infer * 1e3,
                "update_ms": update * 1e3,
                "update_samples_per_s": t_len * batch / update,
                "update_ms_bfloat16": bf16 * 1e3,
                "update_mflop_per_sample": flops_per_sample / 1e6,
                "ceiling_samples_per_s": gflops * 1e9 / flops_per_sample,
                "checkpoint_ms": checkpoint_ms,
                "checkpoint_mb": checkpoint_mb,
            }
        )
    return rows


def _update_seconds(learner: Learner, rollout: Rollout, repeats: int) -> float:
    """Mean wall time of one update, after one untimed (the first allocates the optimiser's state); the
    rollout made as fresh as in a running cluster each time, so that none is dropped as stale."""
    times = []
    for _ in range(repeats + 1):
        rollout.policy_version = learner.version
        t0 = time.perf_counter()
        learner.update(rollout)
        times.append(time.perf_counter() - t0)
    return statistics.mean(times[1:])


def bench_checkpoint(learner: Learner, repeats: int = 5) -> tuple[float, float]:
    """Median ms to take and write (fsync'd, atomically) a resumable checkpoint, as the learner service
    does, and the file's size in MB."""
    with tempfile.TemporaryDirectory() as folder:
        checkpoints = CheckpointDir(folder, keep=2)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            path = checkpoints.save(learner.checkpoint({}))
            times.append(time.perf_counter() - t0)
            learner.version += 1  # the next file, as after an update
        return statistics.median(times) * 1e3, path.stat().st_size / 1e6


def run(quick: bool = False) -> dict:
    world = WorldConfig(
        render=RenderConfig(width=200, height=150) if quick else RenderConfig(), cache_dir=str(default_cache_dir())
    )
    gflops = matmul_gflops(repeats=5 if quick else 20, warmup_s=0.3 if quick else 1.0)
    return {
        "grid": bench_grid(world, repeats=200 if quick else 2000),
        "matmul_gflops": gflops,
        "lstm_products_gflops": {name: matmul_gflops(*shape, repeats=50) for name, shape in LSTM_PRODUCTS.items()},
        "lstm_products_gflops_bfloat16": {
            name: matmul_gflops(*shape, repeats=50, dtype=torch.bfloat16) for name, shape in LSTM_PRODUCTS.items()
        },
        "models": bench_models(gflops, repeats=20 if quick else 200),
    }


def table(result: dict) -> str:
    g = result["grid"]
    lines = [
        f"context grid from {g['scene']} views (median {g['boxes_median']:.0f} boxes, max {g['boxes_max']};"
        f" all states average {g['boxes_mean_all_states']:.1f}): {g['grid_us']:.1f} us per grid (median)",
        f"one thread's float32 matrix product (2048 x 2048): {result['matmul_gflops']:.1f} GFLOP/s; an update's"
        " MFLOP per sample at that rate give its ceiling in samples/s; ours_lstm's own products:",
        *(
            f"  {name}: {rate:.1f} GFLOP/s (bfloat16: {result['lstm_products_gflops_bfloat16'][name]:.1f})"
            for name, rate in result["lstm_products_gflops"].items()
        ),
        "bf16: the update with bfloat16 operands for the visual branch's and the LSTM's products (learner.products)",
        "",
        f"{'model':<20} {'params':>9} {'infer ms (b=16)':>16} {'update ms (5x16)':>17} {'bf16':>7} {'samples/s':>10}"
        f" {'MFLOP/sample':>13} {'ceiling':>8} {'checkpoint ms':>14} {'MB':>6}",
    ]
    for r in result["models"]:
        lines.append(
            f"{r['model']:<20} {r['parameters']:>9} {r['infer_ms']:>16.2f} {r['update_ms']:>17.2f}"
            f" {r['update_ms_bfloat16']:>7.2f}"
            f" {r['update_samples_per_s']:>10.0f} {r['update_mflop_per_sample']:>13.1f}"
            f" {r['ceiling_samples_per_s']:>8.0f} {r['checkpoint_ms']:>14.1f} {r['checkpoint_mb']:>6.1f}"
        )
    return "\n".join(lines)
