"""People playing the task (`ctxnav play`): the episodes they play, their keys, the record of each
episode, and the Human row of the paper's Table I made from those records.

People play the fixed evaluation episodes, listed exactly as `ctxnav eval` lists them (the same
`EvaluationSuite`, seed and episodes per scene and target), one room type at a time, under the
evaluation's rules: 300 steps, success = Done while the target is visible, Done elsewhere = done
failure, the step limit = lost failure. Each finished episode becomes one line of `episodes.jsonl`
in the play folder (`ctxnav.replay`'s line format, so the viewer can replay it, plus the player's
name, the time, and the aids shown), appended atomically. The Human row counts only episodes played
without aids (the paper's people had only the first-person view).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

from ctxnav.evaluation import PAPER_SPLITS, SPLITS, VALIDATION, EvalConfig, EvaluationSuite, markdown_table
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.measures import summarize
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.models.policies import ModelConfig
from ctxnav.replay import EPISODES_FILE, RECORDING_FILE, RecordedEpisode, episode_record, recording_meta, stats_of
from ctxnav.reproduce.results import OUTCOMES, machine, write_result
from ctxnav.storage import append_line, write_json
from ctxnav.world.navigation import ACTIONS
from ctxnav.world.task import StepResult

HUMAN = "Human"  # the paper's label of the row
PLAYABLE_SPLITS = (*PAPER_SPLITS, VALIDATION)
AIDS = ("map", "boxes")  # what the page can show besides the view (off by default)
# KeyboardEvent.key -> action: WASD or the arrows walk and turn, R/F look, Space or Enter say Done.
KEYS = {
    "w": "MoveAhead", "ArrowUp": "MoveAhead",
    "s": "MoveBack", "ArrowDown": "MoveBack",
    "a": "MoveLeft",
    "d": "MoveRight",
    "q": "RotateLeft", "ArrowLeft": "RotateLeft",
    "e": "RotateRight", "ArrowRight": "RotateRight",
    "r": "LookUp", "PageUp": "LookUp",
    "f": "LookDown", "PageDown": "LookDown",
    " ": "Done", "Enter": "Done",
}  # fmt: skip


@dataclass(frozen=True)
class PlayConfig:
    """Which evaluation episodes people play; the defaults are `ctxnav eval`'s."""

    episodes_per_pair: int = 5  # fixed episodes per scene and target (`ctxnav eval --episodes`)
    seed: int = 0  # fixes the episode list (`ctxnav eval --seed`)
    max_steps: int = 300  # the paper's step limit

    def eval_config(self, split: str) -> EvalConfig:
        return EvalConfig(
            episodes_per_pair=self.episodes_per_pair,
            max_steps=self.max_steps,
            done_modes=(True,),
            splits=(split,),
            seed=self.seed,
        )


class PlayEpisodes:
    """The fixed evaluation episodes of each split and room type, built on first use (a room type's
    scenes only: the episodes of a scene and target do not depend on the other scenes)."""

    def __init__(self, experiment: ExperimentConfig, config: PlayConfig = PlayConfig()) -> None:
        # Acting needs no model inputs: a person looks at the frames.
        self.experiment = replace(experiment, model=ModelConfig(name="random"))
        self.config = config
        self._lists: dict[tuple[str, str], list] = {}

    def check(self, split: str, room: str) -> None:
        if split not in PLAYABLE_SPLITS:
            raise ValueError(f"unknown split {split!r}; allowed: {', '.join(PLAYABLE_SPLITS)}")
        if room not in self.experiment.room_types:
            raise ValueError(f"unknown room type {room!r}; allowed: {', '.join(self.experiment.room_types)}")

    def episodes(self, split: str, room: str) -> list:
        """The unplayed fixed episodes of `split` in `room`, in `ctxnav eval`'s order."""
        self.check(split, room)
        if (split, room) not in self._lists:
            suite = EvaluationSuite(replace(self.experiment, room_types=(room,)), self.config.eval_config(split))
            self._lists[split, room] = suite.episodes(split, True)[0]
        return self._lists[split, room]

    def game(self, player: str, split: str, room: str, index: int) -> Game:
        episodes = self.episodes(split, room)
        if not 0 <= index < len(episodes):
            raise IndexError(f"{split} has no episode {index} in {room} (it has {len(episodes)})")
        return Game(player, split, index, RecordedEpisode.of(episodes[index]))


@dataclass
class Game:
    """One person's episode in progress."""

    player: str
    split: str
    index: int
    episode: RecordedEpisode
    aids: set[str] | None = None  # the aids shown at any time during the episode

    def press(self, key: str) -> StepResult:
        """The action of `key` (KeyError: not a key of the game)."""
        return self.episode.step(ACTIONS.index(KEYS[key]))

    def show(self, aid: str) -> None:
        if aid not in AIDS:
            raise ValueError(f"unknown aid {aid!r}; allowed: {', '.join(AIDS)}")
        self.aids = (self.aids or set()) | {aid}

    def record(self) -> dict:
        return {
            **episode_record(self.episode, self.split, "done", self.index),
            "player": self.player,
            "time": time.time(),
            "aids": sorted(self.aids or ()),
        }


class HumanLog:
    """The play folder: `episodes.jsonl` (one line per finished episode) and `recording.json`, which
    makes it a recording the viewer lists."""

    def __init__(self, folder: str | Path, experiment: ExperimentConfig, config: PlayConfig = PlayConfig()) -> None:
        self.folder = Path(folder)
        self.experiment = experiment
        self.config = config
        self._lock = threading.Lock()  # two games ending at once: one appends after the other

    @property
    def path(self) -> Path:
        return self.folder / EPISODES_FILE

    def records(self) -> list[dict]:
        return read_records(self.path)

    def played(self, player: str, split: str, room: str) -> set[int]:
        return {
            r["index"]
            for r in self.records()
            if (r["player"], r["split"], r["room_type"]) == (player, split, room)
        }  # fmt: skip

    def add(self, game: Game) -> dict:
        """Append the finished `game` (atomically) and return its line."""
        if game.episode.outcome is None:
            raise ValueError("the episode is not over")
        record = game.record()
        with self._lock:
            if not (self.folder / RECORDING_FILE).exists():
                meta = recording_meta(self.experiment, self.config.eval_config(game.split), HUMAN.lower())
                meta["eval"]["splits"] = list(PLAYABLE_SPLITS)
                write_json(self.folder / RECORDING_FILE, meta)
            append_line(self.path, json.dumps(record))
        return record


def read_records(path: str | Path) -> list[dict]:
    """The episode lines of a play folder's episodes.jsonl (none if it does not exist yet)."""
    path = Path(path)
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def human_results(records: list[dict], player: str | None = None) -> tuple[dict, dict[str, dict[str, list]]]:
    """({split: {"done": summary}}, {split: {"done": [EpisodeStats]}}) of the episodes played
    without aids (by `player` alone, if given)."""
    played: dict[str, dict[str, list[EpisodeStats]]] = {}
    for r in records:
        if r.get("aids") or (player is not None and r["player"] != player):
            continue
        played.setdefault(r["split"], {}).setdefault("done", []).append(stats_of(r))
    order = {s: k for k, s in enumerate(SPLITS)}
    played = dict(sorted(played.items(), key=lambda kv: order.get(kv[0], len(order))))
    return {split: {"done": summarize(modes["done"])} for split, modes in played.items()}, played


def failure_table(results: dict) -> str:
    """Per split and room type: episodes, success, SPL, each failure type (%) and the mean steps."""
    lines = ["| Eval. set | Room | Episodes | Success | SPL | Done failures | Lost failures | Steps |"]
    lines.append("|" + " --- |" * 8)
    for split, modes in results.items():
        for room, m in modes["done"]["rooms"].items():
            shares = " | ".join(f"{100 * m[o]:.1f}" for o in OUTCOMES[1:])
            lines.append(
                f"| {split.replace('_', ' ')} | {room} | {m['episodes']} | {100 * m['success']:.1f}"
                f" | {100 * m['spl']:.1f} | {shares} | {m['episode_length']:.1f} |"
            )
    return "\n".join(lines)


def human_report(records: list[dict], player: str | None = None) -> str:
    """The Human row as the paper's Table I, then its failure types per room type."""
    results, _ = human_results(records, player)
    if not results:
        return "no episodes played without aids yet"
    return markdown_table(results, HUMAN) + "\n\n" + failure_table(results)


def write_human_row(folder: str | Path, records: list[dict], config: PlayConfig, command: str) -> Path:
    """The Human row as a reproduction result (`ctxnav reproduce --report` reads it)."""
    results, played = human_results(records)
    if not results:
        raise ValueError("no episodes played without aids: there is no Human row to write")
    players = sorted({r["player"] for r in records if not r.get("aids")})
    record = {
        "label": HUMAN,
        "results": results,
        "seed": 0,
        "episodes_per_pair": config.episodes_per_pair,
        "players": players,
        "command": command,
        "machine": machine(),
        "episodes": sum(len(m["done"]) for m in played.values()),
    }
    return write_result(folder, record, played)
