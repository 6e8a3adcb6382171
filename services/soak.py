"""`ctxnav bench soak`: the real cluster under scheduled kill -9s, against an undisturbed run.

Two runs of `ctxnav cluster` of the same length on the same experiment, each in a fresh run folder:
one left alone, one whose children are killed on a schedule (actors round robin, the learner, the
evaluator). What a user of a self-healing cluster wants to know, from the learner's and the
launcher's /metrics sampled every second:
- frames/s retained: the run's learned frames (`ctxnav_run_frames`) against the undisturbed run's;
- per learner kill, the updates lost (the learner's updates just before the kill minus those of the
  checkpoint it resumed from, `ctxnav_resumed_updates`), as seconds of the undisturbed update rate,
  and the seconds from the kill to learned frames growing again;
- whether the learner's weights version ever went backwards (over restarts too);
- messages and rollouts dropped (summed over learner restarts, as Prometheus' increase() does) and
  the launcher's restarts by kind.
The experiment is the throughput benchmark's (two kitchen train scenes, warm caches, `--model`,
default `ours_grid`), or with `--quick` one bathroom at 96x72. The evaluator evaluates only the first weights it gets
(its period is longer than the run), in both runs alike.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ctxnav.config import to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.plots import Line, curve_image
from ctxnav.services import throughput
from ctxnav.services.launcher import LAUNCHER_OFFSET
from ctxnav.services.processes import child_services, free_port, port_free, scrape_samples
from ctxnav.storage import write_image, write_json
from ctxnav.world.cache import default_cache_dir
from ctxnav.world.render import RenderConfig

SAMPLE_SECONDS = 1.0
END_MARGIN = 5.0  # seconds before a run's end in which nothing is killed (no time left to see it recover)
# A frame budget no soak reaches, so that both runs last their minutes: at the default 25 M a fast
# host's undisturbed run would stop at its budget first (this one's, at 10,000 frames/s, after 42
# minutes) and the two runs would be compared at the same frames. The learning rate then stays at its
# start value, in both runs alike.
UNREACHABLE_FRAMES = 10**13
QUICK = ExperimentConfig(room_types=("bathroom",), scene_indices=(1,), targets=("LightSwitch",), num_envs=8)


@dataclass(frozen=True)
class SoakConfig:
    """What `ctxnav bench soak` runs (its flags)."""

    minutes: float = 60.0  # length of each of the two runs
    kill_actor_every: float | None = 60.0  # seconds between kill -9s of an actor, round robin (None: never)
    kill_learner_every: float | None = 600.0  # seconds between kill -9s of the learner (None: never)
    kill_evaluator_every: float | None = None  # seconds between kill -9s of the evaluator (None: never)
    actors: int | None = None  # actor processes (None: the cluster's default, one per CPU beyond the first)
    plot: str | None = None  # also draw both runs' learned frames over time as a PNG here


def experiment(model: str, quick: bool) -> ExperimentConfig:
    """The throughput benchmark's run with `model` and this host's cache ($CTXNAV_CACHE now); `quick`:
    one bathroom at 96x72 instead."""
    exp = throughput.experiment(model)
    exp = replace(exp, world=replace(exp.world, cache_dir=str(default_cache_dir())),
                  learner=replace(exp.learner, total_frames=UNREACHABLE_FRAMES))  # fmt: skip
    if quick:
        return replace(exp, **{f: getattr(QUICK, f) for f in ("room_types", "scene_indices", "targets", "num_envs")},
                       world=replace(exp.world, render=RenderConfig(width=96, height=72)))  # fmt: skip
    return exp


def _counter_increase(samples: list[float]) -> float:
    """What a counter grew by over samples that may restart at 0 (a restarted process), as increase()."""
    total, last = 0.0, 0.0
    for value in samples:
        total += value - last if value >= last else value
        last = value
    return total


class ClusterRun:
    """One `ctxnav cluster` process on free ports in `folder`, its /metrics sampled."""

    def __init__(self, exp: ExperimentConfig, config: SoakConfig, folder: Path) -> None:
        self.metrics_port, zenoh_port = _free_port_block(), free_port()
        write_json(folder / "experiment.json", to_dict(exp))
        seconds = config.minutes * 60
        command = [sys.executable, "-m", "ctxnav.services.cli", "cluster", "--config", str(folder / "experiment.json")]
        command += ["--run-dir", str(folder / "run"), "--max-seconds", str(seconds), "--status-seconds", "30"]
        command += ["--metrics-port", str(self.metrics_port), "--zenoh-port", str(zenoh_port)]
        command += ["--eval-every-frames", str(10**12)]  # the first weights only, in both runs
        command += ["--restart-window", "5"]  # kills come often; only a death within 5 s of a start backs off
        if config.actors is not None:
            command += ["--actors", str(config.actors)]
        self.log_path = folder / "cluster.log"
        with open(self.log_path, "w") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        self.start = time.monotonic()
        self.samples: list[tuple[float, dict]] = []  # (seconds since start, the learner's samples)
        self.launcher: dict = {}

    def sample(self) -> dict | None:
        """The learner's /metrics now (None while it is down), recorded; the launcher's kept too."""
        with contextlib.suppress(OSError):  # the launcher's page is up as long as the cluster runs
            self.launcher = scrape_samples(self.metrics_port + LAUNCHER_OFFSET, timeout=1)
        try:
            learner = scrape_samples(self.metrics_port, timeout=1)
        except OSError:
            return None
        self.samples.append((time.monotonic() - self.start, learner))
        return learner

    def children(self) -> dict[str, int]:
        return {name: pid for pid, name in child_services(self.process.pid).items()}

    def series(self, name: str, **labels: str) -> list[float]:
        key = (name, tuple(sorted(labels.items())))
        return [s[key] for _, s in self.samples if key in s]

    def total(self, name: str) -> float:
        """A counter's increase over the run, summed over its label sets."""
        keys = {k for _, s in self.samples for k in s if k[0] == name}
        return sum(_counter_increase([s.get(k, 0.0) for _, s in self.samples]) for k in keys)

    def stop(self) -> int:
        """The cluster's exit status, after SIGTERM if it is still running (the soak was interrupted)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        return self.process.wait(timeout=120)


def _free_port_block() -> int:
    """A learner /metrics port whose cluster ports (itself, +1, +2, +10 on) are free now."""
    while True:
        port = free_port()
        if port < 65000 and all(port_free(port + k) for k in (1, 2, *range(10, 26))):
            return port


def _value(samples: dict | None, name: str) -> float | None:
    return None if samples is None else samples.get((name, ()))


class Killer:
    """The disturbed run's schedule: kill -9 a child of each kind every so often (actors round robin),
    and for each learner kill, what it lost and how soon learning came back."""

    def __init__(self, config: SoakConfig) -> None:
        self.every = {
            "actor": config.kill_actor_every,
            "learner": config.kill_learner_every,
            "evaluator": config.kill_evaluator_every,
        }
        self.due = {kind: seconds for kind, seconds in self.every.items() if seconds}
        self.kills = dict.fromkeys(self.every, 0)
        self.learner_kills: list[dict] = []

    def step(self, run: ClusterRun, now: float, learner: dict | None, end: float) -> None:
        """Kill what is due, but not in the last `END_MARGIN` seconds before `end` (nothing to measure)."""
        last = self.learner_kills[-1] if self.learner_kills else None
        if last is not None and "recovery_seconds" not in last and learner is not None:
            resumed = _value(learner, "ctxnav_resumed_updates")
            if "resumed_updates" not in last and resumed:  # the new learner, resumed from a checkpoint
                last["resumed_updates"], last["resumed_frames"] = resumed, _value(learner, "ctxnav_run_frames")
            if "resumed_frames" in last and _value(learner, "ctxnav_run_frames") > last["resumed_frames"]:
                last["recovery_seconds"] = now - last["t"]
        for kind, due in list(self.due.items()):
            if now >= due and now < end - END_MARGIN:
                self.due[kind] = due + self.every[kind]
                self._kill(run, kind, now)

    def _kill(self, run: ClusterRun, kind: str, now: float) -> None:
        children = run.children()
        names = sorted(n for n in children if n == kind or n.startswith(f"{kind}-"))
        if not names:
            return  # being restarted right now: the next one is on schedule
        name = names[self.kills[kind] % len(names)]
        before = run.sample() if kind == "learner" else None
        os.kill(children[name], signal.SIGKILL)
        self.kills[kind] += 1
        if kind == "learner":
            self.learner_kills.append({"t": now, "updates_before": _value(before, "ctxnav_run_updates")})


def run_once(exp: ExperimentConfig, config: SoakConfig, folder: Path, disturbed: bool) -> dict:
    """One run; with `disturbed`, its children killed on the schedule. A progress line every minute."""
    run = ClusterRun(exp, config, folder)
    killer = Killer(config) if disturbed else None
    last_line = -60.0
    try:
        while run.process.poll() is None:
            now = time.monotonic() - run.start
            learner = run.sample()
            if killer is not None:
                killer.step(run, now, learner, config.minutes * 60)
            if now - last_line >= 60:
                last_line = now
                frames, left = _value(learner, "ctxnav_run_frames") or 0, config.minutes * 60 - now
                print(
                    f"soak ({'disturbed' if disturbed else 'undisturbed'}): {now / 60:.1f}/{config.minutes:g} min,"
                    f" {frames:,.0f} frames, kills {killer.kills if killer else 0}, ETA {left:.0f} s",
                    file=sys.stderr,
                    flush=True,
                )
            time.sleep(SAMPLE_SECONDS)
    finally:
        status = run.stop()
    lasted = time.monotonic() - run.start
    if lasted < config.minutes * 60 - END_MARGIN:  # its frames would not be a soak's of this length
        why = f"exit status {status}; see {run.log_path}"
        raise RuntimeError(f"the cluster stopped after {lasted:.0f} s of the soak's {config.minutes * 60:.0f} ({why})")
    versions = run.series("ctxnav_weights_version", service="learner")
    frames, updates = run.series("ctxnav_run_frames"), run.series("ctxnav_run_updates")
    first = next((t for t, s in run.samples if s.get(("ctxnav_run_frames", ()), 0) > 0), None)
    restarts = {dict(labels)["service"]: v for (n, labels), v in run.launcher.items() if n == "ctxnav_restarts_total"}
    return {
        "disturbed": disturbed,
        "exit_status": status,
        "seconds": config.minutes * 60,
        "first_frames_s": first,
        "frames": frames[-1] if frames else 0.0,
        "updates": updates[-1] if updates else 0.0,
        "kills": killer.kills if killer else {},
        "restarts": restarts,
        "learner_kills": killer.learner_kills if killer else [],
        "version_monotonic": all(b >= a for a, b in zip(versions, versions[1:])),
        "versions_sampled": len(versions),
        "messages_dropped": run.total("ctxnav_messages_dropped_total"),
        "rollouts_dropped": run.total("ctxnav_rollouts_dropped_total"),
        "checkpoint_failures": _counter_increase(run.series("ctxnav_checkpoints_total", result="failed")),
        "timeline": [[round(t, 1), s.get(("ctxnav_run_frames", ()), 0.0)] for t, s in run.samples],  # (s, frames)
        "log": str(run.log_path),
    }


def run_soak(config: SoakConfig, model: str = "ours_grid", quick: bool = False) -> dict:
    exp = experiment(model, quick)
    throughput.warm_cache(exp)
    keep = os.environ.get("CTXNAV_SOAK_DIR")  # keep the runs' folders (logs) there, for a look afterwards
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(keep or tmp)
        calm = run_once(exp, config, base / "undisturbed", disturbed=False)
        soak = run_once(exp, config, base / "disturbed", disturbed=True)
    train_seconds = calm["seconds"] - (calm["first_frames_s"] or 0)
    update_rate = calm["updates"] / train_seconds if train_seconds > 0 else 0.0
    for kill in soak["learner_kills"]:
        if "resumed_updates" in kill and kill["updates_before"] is not None:
            kill["lost_updates"] = kill["updates_before"] - kill["resumed_updates"]
            kill["lost_seconds"] = kill["lost_updates"] / update_rate if update_rate else None
    lost = [k["lost_seconds"] for k in soak["learner_kills"] if k.get("lost_seconds") is not None]
    if config.plot:
        write_image(config.plot, timeline_image(calm, soak, config))
    return {
        "config": to_dict(config),
        "model": exp.model.name,
        "undisturbed": calm,
        "disturbed": soak,
        "retained": soak["frames"] / calm["frames"] if calm["frames"] else 0.0,
        "update_rate": update_rate,
        "max_lost_seconds": max(lost) if lost else None,
    }


def timeline_image(calm: dict, soak: dict, config: SoakConfig) -> np.ndarray:
    """Both runs' learned frames over time, as shares of the undisturbed run's last figure."""
    scale = calm["frames"] or 1.0
    points = [{"seconds": t, "calm": f / scale} for t, f in calm["timeline"]]
    points += [{"seconds": t, "soak": f / scale} for t, f in soak["timeline"]]
    kills = ", ".join(f"{kind} {n}" for kind, n in soak["kills"].items() if n)
    lines = (Line("calm", "undisturbed", (60, 160, 60)), Line("soak", f"disturbed (kill -9: {kills})", (40, 40, 200)))
    title = f"learned frames over {config.minutes:g} min, as a share of the undisturbed run's"
    return curve_image(points, title, lines, width=900, height=400)


def run(quick: bool = False, model: str = "ours_grid", config: SoakConfig = SoakConfig()) -> dict:
    """The bench's entry (`ctxnav bench soak`, its flags SoakConfig's)."""
    return run_soak(config, model, quick)


def table(result: dict) -> str:
    calm, soak = result["undisturbed"], result["disturbed"]
    c = result["config"]
    lines = [
        f"soak: 2 x {c['minutes']:g} min of `ctxnav cluster` ({result['model']}); kills every actor"
        f" {c['kill_actor_every']} s, learner {c['kill_learner_every']} s, evaluator {c['kill_evaluator_every']} s",
        f"{'':<22} {'undisturbed':>12} {'disturbed':>12}",
        f"{'learned frames':<22} {calm['frames']:>12,.0f} {soak['frames']:>12,.0f}",
        f"{'kills':<22} {'':>12} {json.dumps(soak['kills']):>12}",
        f"{'restarts':<22} {json.dumps(calm['restarts']):>12} {json.dumps(soak['restarts']):>12}",
        f"{'messages dropped':<22} {calm['messages_dropped']:>12.0f} {soak['messages_dropped']:>12.0f}",
        f"{'rollouts dropped':<22} {calm['rollouts_dropped']:>12.0f} {soak['rollouts_dropped']:>12.0f}",
        f"{'version monotonic':<22} {calm['version_monotonic']!s:>12} {soak['version_monotonic']!s:>12}",
        f"frames/s retained: {100 * result['retained']:.1f}% (goal: 90%)",
    ]
    for i, k in enumerate(soak["learner_kills"], 1):
        lost = k.get("lost_seconds")
        lines.append(
            f"learner kill {i} at {k['t']:.0f} s: {k.get('lost_updates', '?')} updates lost"
            + (f" ({lost:.1f} s of updates; goal: at most 30)" if lost is not None else "")
            + (f", learning again {k['recovery_seconds']:.1f} s after the kill" if "recovery_seconds" in k else "")
        )
    return "\n".join(lines)
