"""The `ctxnav` command line: one entry point with a subcommand per job."""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from dataclasses import asdict, fields
from pathlib import Path

from ctxnav.world.cache import default_cache_dir
from ctxnav.world.classes import CLASSES, ROOM_TYPES
from ctxnav.world.navigation import NavigationConfig
from ctxnav.world.render import RenderConfig
from ctxnav.world.rooms import Splits
from ctxnav.world.scene import WorldConfig


def _add_world_args(p: argparse.ArgumentParser, defaults: bool = True) -> None:
    """defaults=False (the experiment flags): unset flags stay None, so a --config file's values hold."""
    width, height, step, cache = (
        (RenderConfig.width, RenderConfig.height, NavigationConfig.grid_step, str(default_cache_dir()))
        if defaults
        else (None, None, None, None)
    )
    g = p.add_argument_group("world")
    g.add_argument("--width", type=int, default=width, help="render width in pixels (default 400)")
    g.add_argument("--height", type=int, default=height, help="render height in pixels (default 300)")
    g.add_argument(
        "--grid-step",
        type=float,
        default=step,
        help="metres between positions (default 0.5; 0.25 and 0.1 also work)",
    )
    g.add_argument(
        "--cache-dir",
        default=cache,
        help="scene cache folder (default $CTXNAV_CACHE or ~/.cache/ctxnav); 'none' disables it",
    )


def _world_config(args: argparse.Namespace, cache_rgb: bool = False) -> WorldConfig:
    cache_dir = None if args.cache_dir.lower() == "none" else args.cache_dir
    return WorldConfig(
        render=RenderConfig(width=args.width, height=args.height),
        navigation=NavigationConfig(grid_step=args.grid_step),
        cache_dir=cache_dir,
        cache_rgb=cache_rgb,
    )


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
    import cv2

    from ctxnav.world.describe import scene_summary
    from ctxnav.world.preview import scene_preview
    from ctxnav.world.scene import Scene

    scene = Scene(args.room, args.index, _world_config(args))
    if args.image:
        Path(args.image).parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(args.image, scene_preview(scene)):
            raise SystemExit(f"could not write image {args.image!r} (use a .png or .jpg name)")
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
    scenes = _scene_list(args.rooms, args.split, args.indices, Splits(train_scenes=args.train_scenes))
    reports = precompute(scenes, config, workers=args.workers)
    fresh = sum(r.rendered for r in reports)
    print(f"{len(reports)} scenes in {config.cache_dir}: {fresh} rendered, {len(reports) - fresh} already cached")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from ctxnav.benchmarks import learning, throughput, world

    suite = {"world": world, "learning": learning, "throughput": throughput}[args.suite]
    result = suite.run(quick=args.quick)
    print(suite.table(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


def _add_experiment_args(p: argparse.ArgumentParser) -> None:
    """What to train on and with what; each flag overrides --config, which overrides the defaults."""
    g = p.add_argument_group("experiment (defaults: ExperimentConfig and its parts)")
    g.add_argument("--config", help="an ExperimentConfig as .json or .toml (flags override it)")
    g.add_argument("--model", help="random, baseline, ours, ours_grid (default), ours_no_context or ours_lstm")
    g.add_argument("--rooms", nargs="+", choices=ROOM_TYPES, help="room types (default: all four)")
    g.add_argument("--indices", help="scene indices, e.g. 0-1 (default: the train split)")
    g.add_argument("--train-scenes", type=int, help="train scenes per room type (default 10)")
    g.add_argument("--targets", help="known (default), unseen, or class names, e.g. Toaster,Microwave")
    g.add_argument("--frames", type=int, help="frame budget; the learning rate decays to 0 over it (default 25M)")
    g.add_argument("--num-envs", type=int, help="episode slots stepped together per actor (default 16)")
    g.add_argument("--max-steps", type=int, help="training episode step limit (default 200, as the public code)")
    g.add_argument("--embedding", choices=["spatial", "semantic", "vectors"], help="default spatial")
    g.add_argument("--vectors", help="a word2vec or GloVe file, for --embedding vectors")
    g.add_argument("--gamma", type=float, help="discount (default 0.99; public code 0.7)")
    g.add_argument("--lr", type=float, help="RMSProp learning rate (default 7e-4)")
    g.add_argument("--rmsprop-eps", type=float, help="RMSProp epsilon (default 1e-5; public code 0.1)")
    g.add_argument("--entropy", type=float, help="entropy bonus coefficient (default 0.01)")
    g.add_argument("--reward-clip", type=float, help="clip rewards to [-c, c] in the update (default off)")
    g.add_argument("--seed", type=int, help="default 0")
    _add_world_args(p, defaults=False)


def _experiment(args: argparse.Namespace):
    """The ExperimentConfig: defaults, then --config, then the flags given."""
    from ctxnav.config import load_config_file, merge
    from ctxnav.learning.experiment import ExperimentConfig

    base = load_config_file(ExperimentConfig, args.config) if args.config else ExperimentConfig()
    overrides: dict = {}

    def put(path: str, value) -> None:
        if value is not None:
            node = overrides
            *parents, leaf = path.split(".")
            for name in parents:
                node = node.setdefault(name, {})
            node[leaf] = value

    targets = args.targets
    if targets is not None and targets not in ("known", "unseen"):
        targets = [t for t in targets.split(",") if t]
    for path, value in (
        ("room_types", args.rooms),
        ("scene_indices", _index_range(args.indices) if args.indices else None),
        ("targets", targets),
        ("splits.train_scenes", args.train_scenes),
        ("task.max_steps", args.max_steps),
        ("model.name", args.model),
        ("learner.total_frames", args.frames),
        ("learner.gamma", args.gamma),
        ("learner.learning_rate", args.lr),
        ("learner.rmsprop_eps", args.rmsprop_eps),
        ("learner.entropy_coef", args.entropy),
        ("learner.reward_clip", args.reward_clip),
        ("embedding.name", args.embedding),
        ("embedding.vectors_path", args.vectors),
        ("num_envs", args.num_envs),
        ("seed", args.seed),
        ("world.render.width", args.width),
        ("world.render.height", args.height),
        ("world.navigation.grid_step", args.grid_step),
    ):
        put(path, value)
    cache = args.cache_dir if args.cache_dir is not None else (base.world.cache_dir or str(default_cache_dir()))
    put("world.cache_dir", None if cache.lower() == "none" else cache)
    return merge(base, overrides)


def cmd_train(args: argparse.Namespace) -> int:
    from ctxnav.learning.local import train_local

    if not args.local:
        raise SystemExit("only --local training exists so far (the distributed services are issue 4)")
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
        print(
            f"final evaluation ({o['episodes']} episodes, 300-step limit): success {100 * o['success']:.1f}%,"
            f" SPL {o['spl']:.3f}, lost {100 * o['lost_failure']:.1f}%, done failures {100 * o['done_failure']:.1f}%"
        )
    return 0


def _add_learner_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.learner.service import LearnerServiceConfig as C

    g = p.add_argument_group("learner service")
    g.add_argument("--run", default=C.run, help="run name: key expressions live under ctxnav/<run>/")
    g.add_argument(
        "--listen",
        nargs="+",
        help=f"Zenoh endpoints to listen on (default {C.listen[0]}, or the --zenoh-config file's)",
    )
    g.add_argument("--connect", nargs="*", default=list(C.connect), help="Zenoh endpoints to connect to")
    g.add_argument("--zenoh-config", help="a Zenoh json5 config (TLS, access control; see deploy/zenoh/)")
    g.add_argument("--metrics-address", default=C.metrics_address)
    g.add_argument("--metrics-port", type=int, default=C.metrics_port, help="0: any free port")
    g.add_argument("--checkpoint-dir", default=C.checkpoint_dir)
    g.add_argument("--checkpoint-seconds", type=float, default=C.checkpoint_seconds)
    g.add_argument("--keep-checkpoints", type=int, default=C.keep_checkpoints)
    g.add_argument("--broadcast-every", type=int, default=C.broadcast_every, help="updates between broadcasts")
    g.add_argument("--max-seconds", type=float, help="stop after this long")


def _config_from_flags(cls, args: argparse.Namespace, **values):
    """A config dataclass (a service's, the cluster's) from the flags named like its fields;
    `values` (endpoints, renamed flags) override. Fields without a flag keep their defaults."""
    flags = {f.name: getattr(args, f.name) for f in fields(cls) if hasattr(args, f.name)}
    return cls(**{**flags, **values})


def _endpoints(given: list[str] | None, zenoh_config: str | None, default: tuple[str, ...]) -> tuple[str, ...]:
    """Endpoints from the flag; else the Zenoh config file's (none here); else the default."""
    return tuple(given) if given else (() if zenoh_config else default)


def cmd_learner(args: argparse.Namespace) -> int:
    from ctxnav.services.learner.service import LearnerServiceConfig, serve

    config = _config_from_flags(
        LearnerServiceConfig,
        args,
        listen=_endpoints(args.listen, args.zenoh_config, LearnerServiceConfig.listen),
        connect=tuple(args.connect),
    )
    return serve(_experiment(args), config)


def _add_peer_args(p: argparse.ArgumentParser, C) -> None:  # noqa: N803 - the service's config class
    """The flags actors and the evaluator share: which run, how to reach it, where to cache, metrics."""
    p.add_argument("--run", default=C.run, help="run name: key expressions live under ctxnav/<run>/")
    p.add_argument(
        "--connect",
        nargs="+",
        help=f"the learner's (or a router's) endpoints (default {C.connect[0]}, or the --zenoh-config file's)",
    )
    p.add_argument("--zenoh-config", help="a Zenoh json5 config (TLS, access control; see deploy/zenoh/)")
    p.add_argument("--cache-dir", help="scene caches on this host (default $CTXNAV_CACHE or ~/.cache/ctxnav)")
    p.add_argument("--metrics-address", default=C.metrics_address, help="default 127.0.0.1")
    p.add_argument(
        "--metrics-port", type=int, default=C.metrics_port, help=f"default {C.metrics_port} (0: any free port)"
    )
    p.add_argument("--max-seconds", type=float, help="stop after this long")


def _add_actor_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.actor.service import ActorServiceConfig as C

    _add_peer_args(p, C)
    p.add_argument("--actor-id", default=C.actor_id, help="default <host>-<pid>")
    p.add_argument("--num-envs", type=int, help="episode slots (default: the run config's)")
    p.add_argument("--seed", type=int, help="default: derived from the actor id")


def cmd_actor(args: argparse.Namespace) -> int:
    from ctxnav.services.actor.service import ActorServiceConfig, serve

    connect = _endpoints(args.connect, args.zenoh_config, ActorServiceConfig.connect)
    return serve(_config_from_flags(ActorServiceConfig, args, connect=connect))


def _add_evaluator_args(p: argparse.ArgumentParser) -> None:
    from ctxnav.services.evaluator.service import EvaluatorServiceConfig as C

    _add_peer_args(p, C)
    p.add_argument("--every-frames", type=int, default=C.every_frames, help="learned frames between evaluations")
    p.add_argument("--episodes", type=int, default=C.episodes_per_pair, help="episodes per scene and target")
    p.add_argument("--full", action="store_true", help="the paper's 250 episodes per scene and target")
    p.add_argument("--out-dir", default=C.out_dir, help="results.jsonl, table.md, pictures/")
    p.add_argument(
        "--validation", action="store_true", help="also evaluate scenes 20-24 and keep the best weights there (best.pt)"
    )


def cmd_evaluator(args: argparse.Namespace) -> int:
    from ctxnav.services.evaluator.service import EvaluatorServiceConfig, serve

    connect = _endpoints(args.connect, args.zenoh_config, EvaluatorServiceConfig.connect)
    return serve(_config_from_flags(EvaluatorServiceConfig, args, connect=connect, episodes_per_pair=args.episodes))


def cmd_router(args: argparse.Namespace) -> int:
    from ctxnav.lifecycle import serve_until_signal
    from ctxnav.services.router import DEFAULT_LISTEN, Router

    listen = _endpoints(args.listen, args.zenoh_config, DEFAULT_LISTEN)
    return serve_until_signal(Router(listen, args.connect, args.zenoh_config))


def cmd_eval(args: argparse.Namespace) -> int:
    """Offline: the same evaluation as the evaluator service, for one checkpoint file."""
    import torch

    from ctxnav.config import from_dict
    from ctxnav.learning.experiment import ExperimentConfig, make_model
    from ctxnav.learning.suite import PAPER_EPISODES, EvalConfig, EvaluationSuite, markdown_table
    from ctxnav.services.evaluator.service import write_reports

    state = torch.load(args.checkpoint, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or "model" not in state or "config" not in state:
        raise SystemExit(f"{args.checkpoint} is not a ctxnav learner checkpoint (needs 'model' and 'config')")
    experiment = from_dict(ExperimentConfig, state["config"])
    if args.cache_dir is not None:
        from dataclasses import replace

        cache = None if args.cache_dir.lower() == "none" else args.cache_dir
        experiment = replace(experiment, world=replace(experiment.world, cache_dir=cache))
    model = make_model(experiment)
    model.load_state_dict(state["model"])
    episodes = PAPER_EPISODES if args.full else args.episodes
    suite = EvaluationSuite(experiment, EvalConfig(episodes_per_pair=episodes, seed=args.seed))
    results = suite.evaluate(model, Path(args.out_dir) / "pictures" / f"v{state['version']}", progress_seconds=1.0)
    write_reports(Path(args.out_dir), int(state["version"]), int(state["frames"]), results)
    print(f"weights version {state['version']} ({state['frames']} frames), {episodes} episodes per scene and target")
    print("\nwith the Done signal:\n" + markdown_table(results, mode="done"))
    print("\nwithout the Done signal:\n" + markdown_table(results, mode="no_done"))
    print(f"\nresults in {args.out_dir}/results.jsonl and table.md, pictures in {args.out_dir}/pictures/")
    return 0


def cmd_cluster(args: argparse.Namespace) -> int:
    """The main job: a learner, actors and an evaluator, as processes on Zenoh peers over loopback."""
    from ctxnav.services.launcher import ClusterConfig, run_cluster

    return run_cluster(_experiment(args), _config_from_flags(ClusterConfig, args))


SERVICES = ("learner", "actor", "evaluator", "router", "cluster")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ctxnav", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("classes", help="print the object class table")
    p.add_argument("--json", action="store_true", help="the full table as JSON")
    p.set_defaults(func=cmd_classes)

    p = sub.add_parser("scene", help="preview a scene (image) and/or summarise it (JSON)")
    p.add_argument("--room", required=True, choices=ROOM_TYPES)
    p.add_argument("--index", required=True, type=_scene_index, help="scene index (0-19 train, 20-24 val, 25-29 test)")
    p.add_argument("--image", help="write the preview PNG here")
    p.add_argument("--json", action="store_true", help="print the summary (renders every state once, then cached)")
    _add_world_args(p)
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("precompute", help="render scenes' states into the disk cache, in parallel")
    p.add_argument("--rooms", nargs="+", choices=ROOM_TYPES, default=list(ROOM_TYPES))
    p.add_argument("--split", choices=["train", "validation", "test", "all"], default="train")
    p.add_argument("--indices", help="explicit indices, e.g. 0-9 or 3,25 (overrides --split)")
    p.add_argument("--train-scenes", type=int, default=Splits.train_scenes, help="train scenes used per room type")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: all CPUs)")
    p.add_argument("--rgb", action="store_true", help="also cache RGB frames (large; see docs/benchmarks.md)")
    _add_world_args(p)
    p.set_defaults(func=cmd_precompute)

    p = sub.add_parser("bench", help="benchmarks: print a table, optionally write JSON")
    p.add_argument(
        "suite",
        choices=["world", "learning", "throughput"],
        help="world: scenes, renders, steps, cache; learning: context grid, policy inference, learner updates",
    )
    p.add_argument("--quick", action="store_true", help="smaller images and fewer repeats")
    p.add_argument("--json", help="write the results as JSON here")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("train", help="train a policy (--local: in-process actors, for debugging and small runs)")
    p.add_argument("--local", action="store_true", help="run the learner with in-process actors")
    p.add_argument("--minutes", type=float, help="stop after this many minutes even if frames are left")
    p.add_argument("--eval-episodes", type=int, default=0, help="fixed evaluation episodes per scene and target")
    p.add_argument("--log-interval", type=float, default=10.0, help="seconds between status lines")
    p.add_argument("--run-dir", default="runs/train-local", help="learning curve, config, model, evaluation")
    _add_experiment_args(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("learner", help="the learner service (python -m ctxnav.services.learner)")
    _add_learner_args(p)
    _add_experiment_args(p)
    p.set_defaults(func=cmd_learner)

    p = sub.add_parser("actor", help="an actor service (python -m ctxnav.services.actor)")
    _add_actor_args(p)
    p.set_defaults(func=cmd_actor)

    p = sub.add_parser("evaluator", help="the evaluator service (python -m ctxnav.services.evaluator)")
    _add_evaluator_args(p)
    p.set_defaults(func=cmd_evaluator)

    p = sub.add_parser("router", help="a Zenoh router (zenohd's job) for client-mode services on other networks")
    p.add_argument("--listen", nargs="+", help="endpoints (default tcp/127.0.0.1:7447, or the --zenoh-config file's)")
    p.add_argument("--connect", nargs="*", default=[], help="other routers to connect to")
    p.add_argument(
        "--zenoh-config", help="a Zenoh json5 config, e.g. deploy/zenoh/router.json5 (mode is set to router)"
    )
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("eval", help="evaluate a checkpoint offline and print the paper's tables")
    p.add_argument("--checkpoint", required=True, help="a learner checkpoint (checkpoint-*.pt)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per scene and target (quick)")
    p.add_argument("--full", action="store_true", help="the paper's 250 episodes per scene and target")
    p.add_argument("--seed", type=int, default=0, help="fixes the episodes and the policy's sampling")
    p.add_argument("--out-dir", default="runs/eval", help="results.jsonl, table.md, pictures/")
    p.add_argument("--cache-dir", help="scene cache folder (default: the run's)")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("cluster", help="the main job: learner, actors and evaluator on this machine")
    p.add_argument("--run", default="local", help="run name (key expressions under ctxnav/<run>/)")
    p.add_argument("--run-dir", default="runs/local", help="checkpoints, logs, evaluation reports, previews")
    p.add_argument("--actors", type=int, help="actor processes (default: one per CPU beyond the first)")
    p.add_argument("--zenoh-port", type=int, default=7447, help="the learner's loopback endpoint port")
    p.add_argument("--eval-every-frames", type=int, default=500_000, help="learned frames between evaluations")
    p.add_argument("--validation", action="store_true", help="the evaluator keeps the best weights on scenes 20-24")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes for scene precompute")
    p.add_argument("--max-seconds", type=float, help="stop the cluster after this long")
    _add_experiment_args(p)
    p.set_defaults(func=cmd_cluster)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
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
