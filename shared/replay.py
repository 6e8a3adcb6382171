"""Recorded episodes: every action and state of an episode, so that it can be watched and filmed later.

The evaluator keeps only each episode's statistics (`EpisodeStats`), so a recording plays the fixed
evaluation episodes of a checkpoint again: the same `EvaluationSuite` episode list, the same
`run_episodes` loop, slot count and seeded action sampling as `ctxnav eval`, so with the same
evaluation flags the recorded episodes are the ones `ctxnav eval` scored (tests/test_replay.py checks
it). People's episodes (`ctxnav play`, `ctxnav.human`) are recorded in the same line format.

A recording is a folder: `recording.json` (what was played: the run config, the evaluation config,
the method, and for a checkpoint its version and frames) and `episodes.jsonl`, one JSON line per
episode (`episode_record`). `Recording` reads one back and rebuilds any episode's scene and target
map (`Recording.replayed`), for the frames of `ctxnav.video`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

from ctxnav.config import from_dict, to_dict
from ctxnav.evaluation import EvalConfig, EvaluationSuite
from ctxnav.experiment import ExperimentConfig, make_model, make_vec, with_local_cache
from ctxnav.learning.checkpoint import Checkpoint
from ctxnav.learning.evaluate import run_episodes
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.storage import write_json, write_text
from ctxnav.world.scene import Scene
from ctxnav.world.task import SearchEpisode, StepResult, TargetMap

RECORDING_FILE, EPISODES_FILE = "recording.json", "episodes.jsonl"
RECORDING_FORMAT = 1  # bump when recording.json or the episode lines change


class RecordedEpisode(SearchEpisode):
    """A `SearchEpisode` that keeps its actions, the state after each step and its total reward."""

    def __init__(self, scene: Scene, target_map: TargetMap, start: int, config) -> None:
        super().__init__(scene, target_map, start, config)
        self.actions: list[int] = []
        self.states: list[int] = [self.start]  # states[t]: where the agent is after t steps
        self.total_reward = 0.0

    @classmethod
    def of(cls, episode: SearchEpisode) -> RecordedEpisode:
        """A fresh, recording copy of an unplayed episode (same scene, target, start and rules)."""
        return cls(episode.scene, episode.target_map, episode.start, episode.config)

    def step(self, action: int) -> StepResult:
        result = super().step(action)
        self.actions.append(int(action))
        self.states.append(result.state)
        self.total_reward += result.reward
        return result


def episode_record(episode: RecordedEpisode, split: str, mode: str, index: int) -> dict:
    """One finished episode as a JSON line: where it is in the fixed list (`split`, `mode`,
    `index`), what the evaluator's `EpisodeStats` hold, and the start, actions and states."""
    scene = episode.scene
    return {
        "split": split,
        "mode": mode,
        "index": index,
        "scene": scene.name,
        "room_type": scene.layout.room_type,
        "scene_index": scene.layout.index,
        "target": episode.target_map.target,
        "outcome": episode.outcome,
        "steps": episode.steps,
        "shortest": episode.shortest,
        "spl": episode.spl,
        "total_reward": episode.total_reward,
        "start": episode.start,
        "actions": episode.actions,
        "states": episode.states,
    }


def stats_of(record: dict) -> EpisodeStats:
    """The evaluator's statistics of an episode line."""
    return EpisodeStats(**{f.name: record[f.name] for f in fields(EpisodeStats)})


def recording_meta(experiment: ExperimentConfig, eval_config: EvalConfig, method: str, **extra) -> dict:
    """recording.json: enough to rebuild every episode's scene and rules."""
    return {
        "format": RECORDING_FORMAT,
        "method": method,
        "experiment": to_dict(experiment),
        "eval": to_dict(eval_config),
        "created": time.time(),
        **extra,
    }


def record_checkpoint(
    checkpoint: Checkpoint, source: str, out_dir: str | Path, eval_config: EvalConfig, cache_dir: str | None = None
) -> Path:
    """Play `checkpoint`'s evaluation episodes (every split and done mode of `eval_config`) as
    `ctxnav eval` does, keeping every action, into the recording folder `out_dir`. `source` names
    the checkpoint in recording.json."""
    import torch

    experiment = with_local_cache(from_dict(ExperimentConfig, checkpoint.config), cache_dir)
    model = make_model(experiment)
    model.load_state_dict(checkpoint.model)
    torch.set_num_threads(1)  # as `ctxnav eval`
    suite = EvaluationSuite(experiment, eval_config)
    lines = []
    for split in eval_config.splits:
        for done in eval_config.done_modes:
            fixed, inputs = suite.episodes(split, done)
            episodes = [RecordedEpisode.of(e) for e in fixed]
            run_episodes(
                model,
                episodes,
                lambda src, n, i=inputs: make_vec(experiment, i, src, n),
                num_envs=eval_config.num_envs,
                seed=eval_config.seed,
            )
            mode = "done" if done else "no_done"
            lines += [json.dumps(episode_record(e, split, mode, k)) for k, e in enumerate(episodes)]
    out = Path(out_dir)
    write_text(out / EPISODES_FILE, "".join(line + "\n" for line in lines))
    meta = recording_meta(
        experiment, eval_config, experiment.model.name, checkpoint=source, version=checkpoint.version,
        frames=checkpoint.frames,
    )  # fmt: skip
    write_json(out / RECORDING_FILE, meta)  # last: a folder with recording.json is complete
    return out


@dataclass
class Replayed:
    """A recorded episode with its scene and target map rebuilt; `at(t)` is how it stood after t steps."""

    record: dict
    scene: Scene
    target_map: TargetMap

    @property
    def steps(self) -> int:
        return len(self.record["actions"])

    def at(self, t: int) -> EpisodeAt:
        r = self.record
        t = min(max(t, 0), self.steps)
        return EpisodeAt(
            self.scene,
            self.target_map,
            r["start"],
            r["states"][: t + 1],
            r["outcome"] if t == self.steps else None,
            t,
            r["shortest"],
            r["actions"][t - 1] if t else None,
        )


@dataclass
class EpisodeAt:
    """An episode after `steps` steps, shaped as `SearchEpisode` for `ctxnav.learning.plots`' drawings."""

    scene: Scene
    target_map: TargetMap
    start: int
    trajectory: list[int]  # the states so far, the current one last
    outcome: str | None
    steps: int
    shortest: int
    action: int | None  # the action that led here (None at the start)

    @property
    def state(self) -> int:
        return self.trajectory[-1]


class RecordingError(ValueError):
    """A folder that is not a readable recording (the message says why)."""


class Recording:
    """A recording folder read back. Episode lines are re-read when the file grows (people's
    recordings gain a line per episode played); scenes are built once, from the local scene cache."""

    def __init__(self, folder: str | Path, cache_dir: str | None = None) -> None:
        self.folder = Path(folder)
        try:
            self.meta = json.loads((self.folder / RECORDING_FILE).read_text())
        except (OSError, ValueError) as e:
            raise RecordingError(f"{self.folder} has no readable {RECORDING_FILE}: {e}") from e
        if not isinstance(self.meta, dict) or self.meta.get("format") != RECORDING_FORMAT:
            raise RecordingError(f"{self.folder / RECORDING_FILE} is not a recording of format {RECORDING_FORMAT}")
        self.experiment = with_local_cache(from_dict(ExperimentConfig, self.meta["experiment"]), cache_dir)
        self.eval_config = from_dict(EvalConfig, self.meta["eval"])
        self._scenes: dict[tuple[str, int], Scene] = {}
        self._maps: dict[tuple[str, str, str], TargetMap] = {}
        self._lines: list[dict] = []
        self._size = -1

    @property
    def episodes(self) -> list[dict]:
        """Every episode line, in the order written."""
        path = self.folder / EPISODES_FILE
        size = path.stat().st_size if path.exists() else 0
        if size != self._size:
            text = path.read_text() if size else ""
            self._lines = [json.loads(line) for line in text.splitlines() if line.strip()]
            self._size = size
        return self._lines

    def episode(self, number: int) -> dict:
        """Episode line `number` (its position in the file); IndexError if there is none."""
        if not 0 <= number < len(self.episodes):
            raise IndexError(f"no episode {number}: the recording has {len(self.episodes)}")
        return self.episodes[number]

    def title(self, record: dict) -> str:
        """Who played an episode (the player, or the method and weights version), where, and what for."""
        version = self.meta.get("version")
        who = record.get("player") or self.meta.get("method", "") + (f" v{version}" if version is not None else "")
        return f"{who} {record['scene']} {record['target']}"

    def scene(self, room: str, index: int) -> Scene:
        if (room, index) not in self._scenes:
            scene = Scene(room, index, self.experiment.world)
            scene.ensure_observed()
            self._scenes[room, index] = scene
        return self._scenes[room, index]

    def replayed(self, number: int) -> Replayed:
        """Episode `number` with its scene and target map, under the rules it was played by."""
        record = self.episode(number)
        scene = self.scene(record["room_type"], record["scene_index"])
        key = (scene.name, record["target"], record["mode"])
        if key not in self._maps:
            task = replace(
                self.experiment.task, max_steps=self.eval_config.max_steps, done_signal=record["mode"] == "done"
            )
            self._maps[key] = TargetMap(scene, record["target"], task)
        return Replayed(record, scene, self._maps[key])
