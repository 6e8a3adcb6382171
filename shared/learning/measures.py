"""Episode measures, registered by name (Habitat-lab's `register_measure` is the model).

`MEASURES` is the one list of what an evaluation reports, in the paper's order (SPL, then
success): `summarize` computes each of them over a group of finished episodes, and everything
downstream reads the names from here: the evaluator's `ctxnav_eval_<name>` gauges, the learner's
`ctxnav_run_evaluation{measure}` gauge, results.jsonl, the paper's Table I/II markdown (the
measures with a `column`), the evaluator's history.png (those with a `thickness`) and `ctxnav
train`'s status line and final report. Adding a measure is one class here, decorated with
`@register_measure`, and a test.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from ctxnav.learning.rollout import EpisodeStats
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS


class Measure:
    """A number computed over a group of finished episodes (all of a split, or one room type's)."""

    name: ClassVar[str]  # the key in summaries and results.jsonl; the gauge is ctxnav_eval_<name>
    label: ClassVar[str]  # how reports and status lines name it
    description: ClassVar[str]  # the gauge's help text
    rate: ClassVar[bool] = True  # a fraction in [0, 1]: shown as a percentage
    column: ClassVar[str | None] = None  # its column in the paper's Table I/II (None: not in the table)
    thickness: ClassVar[int] = 0  # its line in history.png per split (0: not drawn)
    digits: ClassVar[int] = 1  # decimals of a value that is not a rate, in status lines

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        raise NotImplementedError

    def text(self, value: float) -> str:
        """The value in a status line: `success 45.2%`, `length 120.3`."""
        return f"{self.label} {100 * value:.1f}%" if self.rate else f"{self.label} {value:.{self.digits}f}"


MEASURES: dict[str, Measure] = {}


def register_measure(cls: type[Measure]) -> type[Measure]:
    """Add a measure to `MEASURES` under its name (a name is registered once)."""
    if cls.name in MEASURES:
        raise ValueError(f"a measure named {cls.name!r} is already registered")
    MEASURES[cls.name] = cls()
    return cls


def _share(episodes: Sequence[EpisodeStats], outcome: str) -> float:
    return float(np.mean([e.outcome == outcome for e in episodes]))


@register_measure
class SPL(Measure):
    """Success weighted by path length (Anderson et al. 2018): S * l / max(p, l), l counting the Done."""

    name, label, description = "spl", "SPL", "Success weighted by (shortest / taken) path length"
    column, thickness = "SPL", 1

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return float(np.mean([e.spl for e in episodes]))

    def text(self, value: float) -> str:
        return f"{self.label} {value:.3f}"  # as SPL is usually printed (the tables show it x100, as the paper)


@register_measure
class Success(Measure):
    name, label, description = "success", "success", "Share of episodes ended by Done while the target was visible"
    column, thickness = "Success", 2

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return _share(episodes, SUCCESS)


@register_measure
class LostFailure(Measure):
    name, label, description = "lost_failure", "lost", "Share of episodes that ran out of steps (lost failures)"

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return _share(episodes, LOST_FAILURE)


@register_measure
class DoneFailure(Measure):
    name, label = "done_failure", "done failures"
    description = "Share of episodes ended by Done with the target not visible (done failures)"

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return _share(episodes, DONE_FAILURE)


@register_measure
class EpisodeLength(Measure):
    name, label, description = "episode_length", "length", "Mean episode length in steps"
    rate = False

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return float(np.mean([e.steps for e in episodes]))


@register_measure
class Reward(Measure):
    name, label, description = "reward", "reward", "Mean total reward of an episode (the paper's Eq. 1)"
    rate, digits = False, 2

    def __call__(self, episodes: Sequence[EpisodeStats]) -> float:
        return float(np.mean([e.total_reward for e in episodes]))


def measure_all(episodes: Sequence[EpisodeStats]) -> dict[str, float]:
    """Every registered measure over `episodes` (not empty), with their number as `episodes`."""
    return {"episodes": len(episodes), **{name: m(episodes) for name, m in MEASURES.items()}}


def summarize(episodes: Sequence[EpisodeStats]) -> dict:
    """{"overall": measures, "rooms": {room type: measures}}; no episodes: {"episodes": 0} overall."""
    by_room: dict[str, list[EpisodeStats]] = {}
    for e in episodes:
        by_room.setdefault(e.room_type, []).append(e)
    return {
        "overall": measure_all(episodes) if episodes else {"episodes": 0},
        "rooms": {room: measure_all(group) for room, group in sorted(by_room.items())},
    }


def summary_text(measures: dict[str, float]) -> str:
    """`success 45.2%, SPL 0.162, ...`: every registered measure in a summary, for status lines."""
    return ", ".join(m.text(measures[name]) for name, m in MEASURES.items() if name in measures)
