"""The `ctxnav` command line: one entry point with a subcommand per job."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import asdict
from pathlib import Path

from ctxnav.config import merge
from ctxnav.context.embeddings import EMBEDDING_NAMES
from ctxnav.services.flags import Flag, add_config_flags, add_path_flags, config_from_flags, path_overrides
from ctxnav.world.cache import resolve_cache_dir
from ctxnav.world.classes import CLASSES, ROOM_TYPES
from ctxnav.world.render import BOX_PASSES
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import WorldConfig


def _scene_index(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"scene index must be >= 0, got {value}")
    return value


def _index_range(text: str) -> list[int]:
    """'3', '0-9' or '0,2,5' -> indices."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        lo, hi = _scene_index(a), _scene_index(b) if b else _scene_index(a)
        out.extend(range(lo, hi + 1))
    return out


def _targets(text: str) -> str | list[str]:
    """The targets flag: "known", "unseen", or class names separated by commas."""
    return text if text in ("known", "unseen") else [t for t in text.split(",") if t]


def _done_mode(text: str) -> bool:
    if text not in ("done", "no_done"):
        raise argparse.ArgumentTypeError(f"a done mode is done or no_done, got {text!r}")
    return text == "done"


# The world's flags (`scene`, `precompute`, and inside the experiment's). --cache-dir means more than
# the field: unset is this host's default folder, and "none" turns the disk cache off.
WORLD_FLAGS = (
    Flag("--width", "render.width"),
    Flag("--height", "render.height"),
    Flag("--box-pass", "render.box_pass", choices=BOX_PASSES),
    Flag("--box-resolution", "render.box_resolution"),
    Flag("--grid-step", "navigation.grid_step"),
    Flag("--cache-dir", "cache_dir", help="scene cache folder ($CTXNAV_CACHE or ~/.cache/ctxnav); 'none' disables it"),
)
# What to train on and with what (the ExperimentConfig's fields that are worth a flag).
EXPERIMENT_FLAGS = (
    Flag("--model", "model.name"),
    Flag("--rooms", "room_types", parse=str, nargs="+", choices=ROOM_TYPES),
    Flag(
        "--indices",
        "scene_indices",
        parse=_index_range,
        help="train scene indices, e.g. 0-1 or 0,3 (unset: the split's)",
    ),
    Flag("--train-scenes", "splits.train_scenes", help="train scenes per room type: 0-19, then 30 onwards"),
    Flag("--working-set", "pool.working_set"),
    Flag("--rotate-every", "pool.rotate_every"),
    Flag("--load-share", "pool.load_share"),
    Flag(
        "--targets",
        "targets",
        parse=_targets,
        help="known, unseen (the paper's lists), or class names, e.g. Toaster,Microwave",
    ),
    Flag("--frames", "learner.total_frames"),
    Flag("--num-envs", "num_envs"),
    Flag("--max-steps", "task.max_steps", help="training episode step limit (the public code's)"),
    Flag("--embedding", "embedding.name", choices=EMBEDDING_NAMES),
    Flag(
        "--feature-size",
        "features.input_size",
        help="the CNN's input in pixels: frames are resized to it squared (>= 32; smaller is faster)",
    ),
    Flag("--vectors", "embedding.vectors_path"),
    Flag("--gamma", "learner.gamma"),
    Flag("--lr", "learner.learning_rate"),
    Flag("--rmsprop-eps", "learner.rmsprop_eps"),
    Flag("--products", "learner.products"),
    Flag("--entropy", "learner.entropy_coef"),
    Flag("--reward-clip", "learner.reward_clip"),
    Flag("--seed", "seed"),
    Flag(
        "--detector",
        "detector",
        help="whose boxes make the grid: gt (ground truth: the paper's Ours (GT)), learned:PATH"
        " (a `ctxnav detector train` file: the paper's Ours) or noisy:PATH (a `detector fit-noise` model)",
    ),
    *(flag.under("world") for flag in WORLD_FLAGS),
)

SPLITS_FLAGS = (Flag("--train-scenes", "train_scenes"),)
EVAL_FLAGS = (
    Flag("--episodes", "episodes_per_pair"),
    Flag("--seed", "seed"),
    Flag("--splits", "splits", parse=str, nargs="+", help="the splits to evaluate"),
    Flag(
        "--done-modes",
        "done_modes",
        parse=_done_mode,
        nargs="+",
        help="done (Table I, with the Done signal) and/or no_done (Table II); default both",
    ),
)
EVAL_RUN_FLAGS = (*EVAL_FLAGS, Flag("--workers", "workers"))  # `ctxnav eval` only: replay plays in one process


def _add_world_args(p: argparse.ArgumentParser) -> None:
    add_path_flags(p.add_argument_group("world"), WorldConfig, WORLD_FLAGS)


def _world_config(args: argparse.Namespace, cache_rgb: bool = False) -> WorldConfig:
    overrides = path_overrides(args, WORLD_FLAGS)
    overrides["cache_dir"] = resolve_cache_dir(args.cache_dir)  # unset: this host's default folder
    return merge(WorldConfig(cache_rgb=cache_rgb), overrides)


def cmd_classes(args: argparse.Namespace) -> int:
    if args.json:
        print(
            json.dumps([{**asdict(c), "rooms": {r: asdict(o) for r, o in c.rooms.items()}} for c in CLASSES], indent=1)
        )
    else:
        for c in CLASSES:
            print(f"{c.name:<18} {c.shape:<10} on {'/'.join(c.support):<40} rooms {','.join(c.rooms)}")
        print(f"{len(CLASSES)} classes")
    return 0


def cmd_scene(args: argparse.Namespace) -> int:
    from ctxnav.storage import write_image
    from ctxnav.world.describe import scene_summary
    from ctxnav.world.preview import scene_preview
    from ctxnav.world.scene import Scene

    scene = Scene(args.room, args.index, _world_config(args))
    if args.image:
        write_image(args.image, scene_preview(scene))
        print(f"wrote {args.image}", file=sys.stderr)
    if args.json or not args.image:
        from ctxnav.progress import Progress

        scene.ensure_observed(Progress(len(scene.missing_states()), f"rendering {scene.name}", unit="states"))
        print(json.dumps(scene_summary(scene), indent=1))
    return 0


def _scene_list(rooms: list[str], split: str, indices: str | None, splits: Splits) -> list[tuple[str, int]]:
    if indices:
        chosen = _index_range(indices)
    elif split == "all":
        chosen = [*splits.indices("train"), *splits.indices("validation"), *splits.indices("test")]
    else:
        chosen = list(splits.indices(split))
    return [(room, i) for room in rooms for i in chosen]


def cmd_precompute(args: argparse.Namespace) -> int:
    from ctxnav.world.precompute import precompute

    config = _world_config(args, cache_rgb=args.rgb)
    if config.cache_dir is None:
        raise SystemExit("precompute needs a cache folder: --cache-dir must not be 'none'")
    scenes = _scene_list(args.rooms, args.split, args.indices, merge(Splits(), path_overrides(args, SPLITS_FLAGS)))
    reports = precompute(scenes, config, workers=args.workers)
    fresh = sum(r.rendered for r in reports)
    print(f"{len(reports)} scenes in {config.cache_dir}: {fresh} rendered, {len(reports) - fresh} already cached")
    if args.features:
        from ctxnav.models.features import precompute_features

        computed = precompute_features(scenes, config, workers=args.workers)
        print(f"CNN features of {len(scenes)} scenes: {computed} computed, {len(scenes) - computed} already cached")
    if args.detector:
        from ctxnav.perception.learned import precompute_detections

        computed = precompute_detections(scenes, config, args.detector, workers=args.workers)
        print(f"detections of {len(scenes)} scenes: {computed} computed, {len(scenes) - computed} already cached")
    return 0


def cmd_context(args: argparse.Namespace) -> int:
    """How much the grid's values say about where the target is (ctxnav.context.informativeness)."""
    from ctxnav.context.embeddings import EmbeddingConfig, load_embedding
    from ctxnav.context.informativeness import measure_splits, table
    from ctxnav.evaluation import SPLITS
    from ctxnav.storage import write_json

    if args.permutations < 1:
        raise ValueError(f"--permutations must be >= 1, got {args.permutations}")
    tables = {name: load_embedding(EmbeddingConfig(name=name)).cosine for name in args.embeddings}
    splits = {name: SPLITS[name] for name in args.splits}
    rows = measure_splits(splits, args.rooms, _world_config(args), tables, args.permutations)
    print(table(rows))
    if args.json:
        write_json(args.json, {"permutations": args.permutations, "rows": rows})
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from ctxnav.benchmarks import detector, evaluation, learning, pool, states, world
    from ctxnav.services import soak, startup, throughput
    from ctxnav.storage import write_json

    suites = {"world": world, "states": states, "pool": pool, "learning": learning, "detector": detector}
    suites |= {"evaluation": evaluation}
    suites |= {"throughput": throughput, "startup": startup, "soak": soak}
    suite = suites[args.suite]
    options = {"model": args.model} if args.suite in ("throughput", "soak") else {}
    if args.suite == "throughput":
        options["products"] = args.products
    if args.suite == "detector":
        options["weights"] = args.weights
    if args.suite == "soak":
        options["config"] = config_from_flags(soak.SoakConfig, args)
    result = suite.run(quick=args.quick, **options)
    print(suite.table(result))
    if args.json:
        write_json(args.json, result)
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def _add_experiment_args(p: argparse.ArgumentParser, defaults=None) -> None:
    """What to train on and with what; each flag overrides --config, which overrides the defaults."""
    from ctxnav.experiment import ExperimentConfig

    g = p.add_argument_group("experiment (defaults: ExperimentConfig and its parts)")
    g.add_argument("--config", help="an ExperimentConfig as .json or .toml (flags override it)")
    add_path_flags(g, ExperimentConfig, EXPERIMENT_FLAGS, defaults)


def _experiment(args: argparse.Namespace, defaults=None):
    """The ExperimentConfig: `defaults` (else ExperimentConfig()'s), then --config, then the flags given."""
    from ctxnav.config import load_config_file
    from ctxnav.experiment import ExperimentConfig

    base = load_config_file(ExperimentConfig, args.config) if args.config else defaults or ExperimentConfig()
    overrides = path_overrides(args, EXPERIMENT_FLAGS)
    # A cache folder from --cache-dir, else the file's, else this host's default; "none": no disk cache.
    cache = resolve_cache_dir(args.cache_dir if args.cache_dir is not None else base.world.cache_dir)
    overrides.setdefault("world", {})["cache_dir"] = cache
    return merge(base, overrides)


def cmd_train(args: argparse.Namespace) -> int:
    from ctxnav.learning.measures import summary_text
    from ctxnav.training import train_local

    config = _experiment(args)
    result = train_local(
        config,
        run_dir=args.run_dir,
        max_seconds=args.minutes * 60 if args.minutes else None,
        log_interval=args.log_interval,
        eval_episodes=args.eval_episodes,
    )
    print(
        f"trained {result.frames} frames in {result.seconds:.0f} s ({result.frames / result.seconds:.0f} frames/s),"
        f" {result.episodes} episodes; learning curve in {args.run_dir}/curve.jsonl"
    )
    if result.final:
        o = result.final["overall"]
        print(f"final evaluation ({o['episodes']} episodes, 300-step limit): {summary_text(o)}")
    if result.checkpoint:
        print(f"weights in {result.checkpoint} (evaluate them: ctxnav eval --checkpoint {result.checkpoint})")
    return 0


def cmd_learner(args: argparse.Namespace) -> int:
    from ctxnav.services.learner.service import LearnerService, LearnerServiceConfig

    return LearnerService(_experiment(args), config_from_flags(LearnerServiceConfig, args)).serve()


def cmd_actor(args: argparse.Namespace) -> int:
    from ctxnav.services.actor.service import ActorService, ActorServiceConfig

    return ActorService(config_from_flags(ActorServiceConfig, args)).serve()


def cmd_evaluator(args: argparse.Namespace) -> int:
    from ctxnav.services.evaluator.service import EvaluatorService, EvaluatorServiceConfig

    return EvaluatorService(config_from_flags(EvaluatorServiceConfig, args)).serve()


def cmd_router(args: argparse.Namespace) -> int:
    from ctxnav.services.router import Router, RouterConfig

    return Router(config_from_flags(RouterConfig, args)).serve()


def cmd_eval(args: argparse.Namespace) -> int:
    """Offline: the same evaluation as the evaluator service, for one checkpoint (file or folder)."""
    import torch

    from ctxnav.config import from_dict
    from ctxnav.evaluation import PAPER_EPISODES, EvalConfig, EvaluationSuite, markdown_table, write_reports
    from ctxnav.experiment import ExperimentConfig, make_model, with_local_cache
    from ctxnav.learning.checkpoint import CheckpointError, find_checkpoint

    try:
        checkpoint = find_checkpoint(args.checkpoint)
    except CheckpointError as e:
        raise SystemExit(f"ctxnav eval: {e}") from None
    experiment = from_dict(ExperimentConfig, checkpoint.config)
    if args.cache_dir is not None:
        experiment = with_local_cache(experiment, args.cache_dir)
    if args.box_pass is not None:
        experiment = merge(experiment, {"world": {"render": {"box_pass": args.box_pass}}})
    if args.detector is not None:
        experiment = merge(experiment, {"detector": args.detector})
    model = make_model(experiment)
    model.load_state_dict(checkpoint.model)
    # Small networks, batches of 16: one thread is fastest, and on a busy machine a second one that
    # waits for a core made a 250-episode evaluation 25 times slower (docs/benchmarks.md).
    torch.set_num_threads(1)
    eval_config = merge(EvalConfig(), path_overrides(args, EVAL_RUN_FLAGS))
    if args.full:
        eval_config = merge(eval_config, {"episodes_per_pair": PAPER_EPISODES})
    suite = EvaluationSuite(experiment, eval_config)
    out, method = Path(args.out_dir), experiment.model.name
    results = suite.evaluate(model, out / "pictures" / f"v{checkpoint.version}", progress_seconds=1.0)
    write_reports(out, checkpoint.version, checkpoint.frames, results, method)
    print(
        f"{method}, weights version {checkpoint.version} ({checkpoint.frames} frames),"
        f" {eval_config.episodes_per_pair} episodes per scene and target\n"
    )
    print("with the Done signal:\n" + markdown_table(results, method, mode="done"))
    print("\nwithout the Done signal:\n" + markdown_table(results, method, mode="no_done"))
    print(f"\nresults in {out}/results.jsonl and table.md, pictures in {out}/pictures/")
    return 0


MAIN_JOB_TRAIN_SCENES = 160  # per room type: docs/scaling.md, where 160 gave the best SPL on unseen scenes


def main_job_experiment():
    """What `ctxnav cluster` trains when not told: the paper's setting but for the train pool, which is
    160 scenes per room type instead of 10 (docs/scaling.md says why); `--train-scenes 10` is the paper's."""
    from ctxnav.experiment import ExperimentConfig
    from ctxnav.world.rooms import Splits

    return ExperimentConfig(splits=Splits(train_scenes=MAIN_JOB_TRAIN_SCENES))


def cmd_cluster(args: argparse.Namespace) -> int:
    """The main job: a learner, actors and an evaluator, as processes on Zenoh peers over loopback."""
    from ctxnav.services.launcher import ClusterConfig, run_cluster

    return run_cluster(_experiment(args, main_job_experiment()), config_from_flags(ClusterConfig, args))


def cmd_reproduce(args: argparse.Namespace) -> int:
    """The paper's Tables I and II: the plan's cells through the cluster (resumable), or --report."""
    from ctxnav.experiment import ExperimentConfig
    from ctxnav.reproduce.plan import ReproduceConfig
    from ctxnav.reproduce.report import render_report
    from ctxnav.storage import write_text

    config = config_from_flags(ReproduceConfig, args)
    if args.report:
        out, notes = Path(args.report_out), Path(args.notes)
        notes_text = notes.read_text() if notes.exists() else None
        write_text(out, render_report(config.run_dir, out, notes_text, config.detector))
        print(f"wrote {out} from the results under {config.run_dir}")
        return 0
    from ctxnav.services.reproduce import PlanRunner

    base = ExperimentConfig(world=_world_config(args))
    return PlanRunner(config, base, "ctxnav " + " ".join(sys.argv[1:])).run()


DETECTOR_TRAIN_FLAGS = (
    Flag("--steps", "steps"),
    Flag("--batch-size", "batch_size"),
    Flag("--learning-rate", "learning_rate"),
    Flag("--seed", "seed"),
    Flag("--input-scale", "detector.input_scale"),
    Flag("--widths", "detector.widths", parse=int, nargs="+"),
    Flag("--head-width", "detector.head_width"),
    Flag("--output-stride", "detector.output_stride"),
    Flag("--init-from", "init_from"),
    Flag("--nms-iou", "nms_iou"),
)


def cmd_detector(args: argparse.Namespace) -> int:
    from ctxnav.perception.dataset import DetectorDataConfig
    from ctxnav.perception.training import DetectorTrainConfig
    from ctxnav.services import detector
    from ctxnav.storage import write_json

    world = _world_config(args)
    rooms = tuple(args.rooms)
    if args.action == "train":
        config = merge(DetectorTrainConfig(), path_overrides(args, DETECTOR_TRAIN_FLAGS))
        data = DetectorDataConfig(rooms=rooms, frames_per_scene=args.frames_per_scene)
        seconds = args.minutes * 60 if args.minutes else None
        return detector.train(config, data, world, args.run_dir, args.workers, seconds, args.threads)
    if not args.weights:
        raise ValueError(f"detector {args.action} needs --weights (a detector.pt that `ctxnav detector train` wrote)")
    if args.action == "eval":
        overall, single, result = detector.evaluate(
            args.weights, args.split, rooms, world, args.frames_per_scene, args.min_area
        )
        print(detector.metrics_table(overall, f"{args.split} scenes"))
        print(f"  at the one threshold: {detector.f1_line(single)}")
        print(detector.size_table(result["by_size"]))
        for room, figures in result["rooms"].items():
            print(f"  {room}: mAP@0.5 {100 * figures['map50']:.2f}, F1 {figures['f1']:.3f}")
        if args.json:
            write_json(args.json, result)
        return 0
    if args.action == "fit-noise":
        out = args.noise_out or str(Path(args.weights).with_name("noise.json"))
        model = detector.fit_noise(args.weights, rooms, world, args.frames_per_scene, out)
        print(f"noise model in {out}: misses {100 * model.miss.mean():.1f}% of boxes (mean over classes and sizes),"
              f" {model.false_positives.sum():.2f} false detections a frame, centre jitter"
              f" {model.jitter[0]:.3f} x {model.jitter[1]:.3f} of the box")  # fmt: skip
        return 0
    for path in detector.show(args.weights, args.split, rooms, world, args.out_dir, args.frames):
        print(f"wrote {path}")
    return 0


SERVICES = ("learner", "actor", "evaluator", "router", "cluster", "reproduce")


def _classes_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="the full table as JSON")


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--room", required=True, choices=ROOM_TYPES)
    p.add_argument("--index", required=True, type=_scene_index, help="scene index (0-19 train, 20-24 val, 25-29 test)")
    p.add_argument("--image", help="write the preview PNG here")
    p.add_argument("--json", action="store_true", help="print the summary (renders every state once, then cached)")
    _add_world_args(p)


def _precompute_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rooms", nargs="+", choices=ROOM_TYPES, default=list(ROOM_TYPES))
    p.add_argument("--split", choices=["train", "validation", "test", "all"], default="train")
    p.add_argument("--indices", help="explicit indices, e.g. 0-9 or 3,25 (overrides --split)")
    add_path_flags(p, Splits, SPLITS_FLAGS)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: all CPUs)")
    p.add_argument("--rgb", action="store_true", help="also cache RGB frames (large; see docs/benchmarks.md)")
    p.add_argument(
        "--features",
        action="store_true",
        help="also cache the CNN features (default backbone) that the Baseline, GCN and Ours models read",
    )
    p.add_argument("--detector", metavar="PATH", help="also cache this learned detector's detections (detector.pt)")
    _add_world_args(p)


def _context_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.evaluation import PAPER_SPLITS, SPLITS

    p.add_argument(
        "--splits", nargs="+", choices=list(SPLITS), default=list(PAPER_SPLITS), help="default: the paper's three"
    )
    p.add_argument("--rooms", nargs="+", choices=ROOM_TYPES, default=list(ROOM_TYPES), help="default: all four")
    p.add_argument(
        "--embeddings",
        nargs="+",
        choices=[n for n in EMBEDDING_NAMES if n != "vectors"],
        default=["semantic", "spatial", "spatial_table"],
        help="the cosine tables measured (an oracle table that knows each room is always added)",
    )
    p.add_argument(
        "--permutations", type=int, default=20, help="class-shuffled cosine tables whose mean is the null figure"
    )
    p.add_argument("--json", metavar="PATH", help="also write the rows as JSON")
    _add_world_args(p)


def _bench_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "suite",
        choices=["world", "states", "pool", "learning", "throughput", "startup", "detector", "soak", "evaluation"],
        help="world: scenes, renders, steps, cache; states: the box pass's cost and its agreement with 400x300"
        " renders; pool: an actor's memory rotating through 1,000 scenes per room type;"
        " learning: context grid, policy inference, learner updates; startup: the main command on an"
        " empty cache, seconds to the first learned frames;"
        " throughput: the learner and actors as processes; detector: the learned detector's inference,"
        " training step and scene labelling times; soak: the cluster under scheduled kill -9s against an"
        " undisturbed run (throughput retained, updates lost per learner kill, versions monotonic);"
        " evaluation: a full evaluation on one process and on every core, with the figures checked equal",
    )
    p.add_argument("--quick", action="store_true", help="smaller images and fewer repeats")
    p.add_argument("--model", default="ours_grid", help="throughput and soak: the policy the cluster runs")
    p.add_argument(
        "--products",
        default="float32",
        help="throughput: the learner's operand dtype for its largest products, float32 or bfloat16 (learner.products)",
    )
    p.add_argument(
        "--weights",
        help="detector: also time this trained file as labelling runs it (its thresholds and NMS), with and"
        " without its NMS",
    )
    p.add_argument("--json", help="write the results as JSON here")
    from ctxnav.services.soak import SoakConfig

    add_config_flags(p.add_argument_group("soak only"), SoakConfig, file_flag=False)


def _train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--local", action="store_true", help="accepted for older scripts: `ctxnav train` always trains in-process"
    )
    p.add_argument("--minutes", type=float, help="stop after this many minutes even if frames are left")
    p.add_argument("--eval-episodes", type=int, default=0, help="fixed evaluation episodes per scene and target")
    p.add_argument("--log-interval", type=float, default=10.0, help="seconds between status lines")
    p.add_argument("--run-dir", default="runs/train-local", help="learning curve, config, checkpoint, evaluation")
    _add_experiment_args(p)


def _learner_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.learner.service import LearnerServiceConfig

    add_config_flags(p.add_argument_group("learner service"), LearnerServiceConfig)
    _add_experiment_args(p)


def _actor_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.actor.service import ActorServiceConfig

    add_config_flags(p, ActorServiceConfig)


def _evaluator_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.evaluator.service import EvaluatorServiceConfig

    add_config_flags(p, EvaluatorServiceConfig, names={"episodes_per_pair": "--episodes"})


def _router_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.router import RouterConfig

    add_config_flags(p, RouterConfig)


def _eval_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.evaluation import EvalConfig

    p.add_argument("--checkpoint", required=True, help="a checkpoint file, or a folder of them (its newest)")
    add_path_flags(p, EvalConfig, EVAL_RUN_FLAGS)
    p.add_argument("--full", action="store_true", help="the paper's 250 episodes per scene and target")
    p.add_argument("--out-dir", default="runs/eval", help="results.jsonl, table.md, pictures/")
    p.add_argument("--cache-dir", help="scene cache folder (default: this host's; 'none' disables it)")
    p.add_argument(
        "--box-pass", choices=BOX_PASSES, help="observe with this box pass instead of the run's (e.g. the reference)"
    )
    p.add_argument(
        "--detector",
        help="evaluate with these boxes instead of the run's: gt, or learned:PATH (a policy trained on ground"
        " truth, tested against a real detector)",
    )


def _cluster_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.launcher import ClusterConfig

    add_config_flags(p.add_argument_group("cluster"), ClusterConfig, file_flag=False)
    _add_experiment_args(p, main_job_experiment())


def _reproduce_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.reproduce.plan import ROW_NAMES, ReproduceConfig

    add_config_flags(p.add_argument_group("plan"), ReproduceConfig, file_flag=False)
    p.add_argument("--report", action="store_true", help="only write the report from the results under --run-dir")
    p.add_argument("--report-out", default="docs/results.md", help="where --report writes (a PNG of curves beside it)")
    p.add_argument(
        "--notes", default="docs/results-notes.md", help="markdown written by hand that --report includes, if present"
    )
    p.epilog = "rows: " + ", ".join(ROW_NAMES)
    _add_world_args(p)


def _detector_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.perception.training import DetectorTrainConfig

    p.add_argument("action", choices=["train", "eval", "show", "fit-noise"], help="train: train (or resume) a"
                   " detector in --run-dir; eval: its mAP@0.5 and F1 on a split; show: pictures of its detections;"
                   " fit-noise: a noise model of it from train frames (--detector noisy:PATH)")  # fmt: skip
    p.add_argument("--rooms", nargs="+", choices=ROOM_TYPES, default=list(ROOM_TYPES))
    p.add_argument("--weights", help="eval, show: the detector file (<run-dir>/detector.pt)")
    p.add_argument("--frames-per-scene", type=int, default=256, help="frames sampled per scene (default: 256)")
    g = p.add_argument_group("train")
    g.add_argument("--run-dir", default="runs/detector", help="checkpoint and metrics folder (default: runs/detector)")
    g.add_argument("--minutes", type=float, help="stop after this long (the same command resumes)")
    g.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes rendering the frames")
    g.add_argument("--threads", type=int, default=1, help="torch threads of the training steps (default: 1, leaving"
                   " the other cores to a reproduction; with a 2-core machine to itself 2 took 0.56-0.68x the time of 1"
                   " a step, docs/benchmarks.md)")  # fmt: skip
    add_path_flags(g, DetectorTrainConfig, DETECTOR_TRAIN_FLAGS)
    g = p.add_argument_group("eval and show")
    g.add_argument("--split", choices=["train", "test", "validation"], default="test", help="default: test (unseen)")
    g.add_argument("--min-area", type=int, default=0, help="eval: ignore ground-truth boxes smaller than this")
    g.add_argument("--json", help="eval: write the metrics as JSON here")
    g.add_argument("--out-dir", default="docs", help="show: where the PNGs go (detector-<room>.png)")
    g.add_argument("--frames", type=int, default=3, help="show: frames per room type")
    g.add_argument("--noise-out", help="fit-noise: where the model goes (default: noise.json beside --weights)")
    _add_world_args(p)


def _play_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.web.app import WebConfig

    pages = p.add_argument_group("pages")
    add_config_flags(pages, WebConfig, names={"episodes_per_pair": "--episodes"}, file_flag=False)
    p.add_argument(
        "--config",
        help="an ExperimentConfig (.json or .toml) whose evaluation episodes to play: its rooms, splits, targets and"
        " world (default: ExperimentConfig's, the paper's)",
    )
    g = p.add_argument_group("report")
    g.add_argument(
        "--report",
        action="store_true",
        help="serve nothing: print the Human row of the episodes in --out-dir and write it as a reproduction result"
        " in <reproduce-dir>/human",
    )
    g.add_argument("--player", help="--report: only this player's episodes")
    g.add_argument("--reproduce-dir", default="runs/reproduce", help="the reproduction's run folder (--report)")
    _add_world_args(p)


def _play_experiment(args: argparse.Namespace):
    """--config's ExperimentConfig (else the default one) with the world flags given."""
    from ctxnav.config import load_config_file
    from ctxnav.experiment import ExperimentConfig

    base = load_config_file(ExperimentConfig, args.config) if args.config else ExperimentConfig()
    world = path_overrides(args, WORLD_FLAGS)
    world["cache_dir"] = resolve_cache_dir(args.cache_dir if args.cache_dir is not None else base.world.cache_dir)
    return merge(base, {"world": world})


def cmd_play(args: argparse.Namespace) -> int:
    """Serve the play and watch pages, or (--report) turn the episodes played into the Human row."""
    from ctxnav.human import PlayConfig, human_report, read_records, write_human_row
    from ctxnav.replay import EPISODES_FILE
    from ctxnav.services.web.app import WebConfig, serve

    config = config_from_flags(WebConfig, args)
    if not args.report:
        return serve(config, _play_experiment(args))
    records = read_records(Path(config.out_dir) / EPISODES_FILE)
    if args.player:
        records = [r for r in records if r["player"] == args.player]
    print(human_report(records))
    if any(not r.get("aids") for r in records):
        play = PlayConfig(episodes_per_pair=config.episodes_per_pair, seed=config.seed)
        path = write_human_row(Path(args.reproduce_dir) / "human", records, play, " ".join(["ctxnav", *sys.argv[1:]]))
        print(f"\nthe Human row: {path} (ctxnav reproduce --report --run-dir {args.reproduce_dir} shows it)")
    return 0


def _replay_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.evaluation import EvalConfig
    from ctxnav.reproduce.results import OUTCOMES
    from ctxnav.video import FPS

    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--checkpoint", help="record this checkpoint's evaluation episodes (a file, or a folder: its newest)"
    )
    source.add_argument("--recording", help="a recording folder (--checkpoint's, or ctxnav play's --out-dir)")
    g = p.add_argument_group("recording: the episodes of `ctxnav eval` with the same flags")
    add_path_flags(g, EvalConfig, EVAL_FLAGS)
    g.add_argument("--out-dir", help="the recording's folder (default: runs/replays/<checkpoint name>-v<version>)")
    g.add_argument("--cache-dir", help="scene cache folder (default: this host's; 'none' disables it)")
    g = p.add_argument_group("choosing an episode (--list, --video)")
    g.add_argument("--split", help="only episodes of this split")
    g.add_argument("--mode", choices=["done", "no_done"], help="only episodes of this done mode")
    g.add_argument("--room", choices=ROOM_TYPES, help="only episodes in this room type")
    g.add_argument("--outcome", choices=OUTCOMES, help="only episodes that ended so")
    g.add_argument("--episode", type=int, default=0, help="the n-th episode that matches (default: 0, the first)")
    g.add_argument("--list", action="store_true", help="print the matching episodes")
    g.add_argument("--video", help="export the chosen episode as this .mp4 or .gif (one frame per step and the start)")
    g.add_argument("--fps", type=float, default=FPS, help=f"the video's frames a second (default: {FPS})")


def cmd_replay(args: argparse.Namespace) -> int:
    """Record a checkpoint's evaluation episodes, list a recording's episodes, film one."""
    from ctxnav.context.embeddings import load_embedding
    from ctxnav.evaluation import EvalConfig
    from ctxnav.learning.checkpoint import CheckpointError, find_checkpoint
    from ctxnav.replay import Recording, record_checkpoint
    from ctxnav.video import episode_frames, write_video

    cache = resolve_cache_dir(args.cache_dir)
    folder = args.recording
    if args.checkpoint:
        try:
            checkpoint = find_checkpoint(args.checkpoint)
        except CheckpointError as e:
            raise SystemExit(f"ctxnav replay: {e}") from None
        eval_config = merge(EvalConfig(), path_overrides(args, EVAL_FLAGS))
        folder = args.out_dir or f"runs/replays/{Path(args.checkpoint).stem}-v{checkpoint.version}"
        record_checkpoint(checkpoint, str(Path(args.checkpoint).resolve()), folder, eval_config, cache)
    recording = Recording(folder, cache)
    wanted = {"split": args.split, "mode": args.mode, "room_type": args.room, "outcome": args.outcome}
    matches = [
        n for n, r in enumerate(recording.episodes) if all(v is None or r[k] == v for k, v in wanted.items())
    ]  # fmt: skip
    print(f"{folder}: {len(recording.episodes)} episodes, {len(matches)} matching", file=sys.stderr)
    if args.list:
        for n in matches:
            r = recording.episode(n)
            print(f"{n}\t{r['split']}\t{r['mode']}\t{r['scene']}\t{r['target']}\t{r['outcome']}\t{r['steps']}")
    if args.video:
        if not 0 <= args.episode < len(matches):
            raise SystemExit(f"ctxnav replay: no episode {args.episode} among the {len(matches)} that match")
        episode = recording.replayed(matches[args.episode])
        cosine = load_embedding(recording.experiment.embedding).cosine
        write_video(args.video, episode_frames(episode, cosine, recording.title(episode.record)), args.fps)
        r = episode.record
        print(
            f"wrote {args.video}: episode {matches[args.episode]} ({r['scene']}, {r['target']}, {r['outcome']},"
            f" {r['steps']} steps): {r['steps'] + 1} frames"
        )
    return 0


# name: (help, flags, run). A command's flags are built only when it is the one asked for: the services'
# flags come from their configs, whose modules import torch and zenoh, which `ctxnav classes` need not wait for.
COMMANDS = {
    "classes": ("print the object class table", _classes_args, cmd_classes),
    "scene": ("preview a scene (image) and/or summarise it (JSON)", _scene_args, cmd_scene),
    "precompute": ("render scenes' states into the disk cache, in parallel", _precompute_args, cmd_precompute),
    "bench": ("benchmarks: print a table, optionally write JSON", _bench_args, cmd_bench),
    "context": (
        "how much the context grid says about where the target is in this world's scenes, against"
        " class-shuffled cosines (a diagnostic of the world and the embeddings; no policy)",
        _context_args,
        cmd_context,
    ),
    "train": (
        "train a policy in this one process (acting and learning alternate: for debugging and small runs;"
        " the distributed run is `ctxnav cluster`)",
        _train_args,
        cmd_train,
    ),
    "learner": ("the learner service (python -m ctxnav.services.learner)", _learner_args, cmd_learner),
    "actor": ("an actor service (python -m ctxnav.services.actor)", _actor_args, cmd_actor),
    "evaluator": ("the evaluator service (python -m ctxnav.services.evaluator)", _evaluator_args, cmd_evaluator),
    "router": ("a Zenoh router (zenohd's job) for client-mode services on other networks", _router_args, cmd_router),
    "eval": ("evaluate a checkpoint offline and print the paper's tables", _eval_args, cmd_eval),
    "cluster": ("the main job: learner, actors and evaluator on this machine", _cluster_args, cmd_cluster),
    "detector": (
        "the learned object detector (the paper's YOLOv3): train it on train scenes, score it, picture it",
        _detector_args,
        cmd_detector,
    ),
    "reproduce": (
        "the paper's Tables I and II: train and evaluate each row through the cluster (resumable), then"
        " report (--report writes docs/results.md)",
        _reproduce_args,
        cmd_reproduce,
    ),
    "play": (
        "a web page to play the evaluation episodes and one to watch recorded episodes and export videos"
        " (--report: the Human row)",
        _play_args,
        cmd_play,
    ),
    "replay": (
        "record a checkpoint's evaluation episodes, list them, or export one as a video",
        _replay_args,
        cmd_replay,
    ),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only `command`'s flags are built (all of them when None)."""
    parser = argparse.ArgumentParser(prog="ctxnav", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (text, add_flags, run) in COMMANDS.items():
        p = sub.add_parser(name, help=text, description=text)
        if command is None or command == name:
            add_flags(p)
        p.set_defaults(func=run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command = next((a for a in argv if a in COMMANDS), None)  # the first word that names one; flags come after it
    parser = build_parser(command)
    args = parser.parse_args(argv)
    # Services report their status lines at INFO; one-shot commands only warnings unless -v.
    quiet = args.command not in SERVICES and not args.verbose
    logging.basicConfig(
        level=logging.WARNING if quiet else logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    logging.getLogger("gensim").setLevel(logging.WARNING)
    try:
        return args.func(args)
    except ValueError as e:
        parser.exit(2, f"ctxnav {args.command}: error: {e}\n")


if __name__ == "__main__":
    sys.exit(main())
