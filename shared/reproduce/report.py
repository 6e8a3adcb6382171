"""The reproduction report (docs/results.md): the paper's Table I and II with our cells beside the
paper's figures, intervals, failure types, learning curves, how each cell was run, and the paper's
orderings checked against ours.

Everything is computed from the row results under the run folder (`results.find_results`), whoever
wrote them, so the report renders with any subset of cells: a row not run shows the paper's figure
alone, a room type not run shows a dash.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ctxnav.experiment import LEARNED
from ctxnav.learning.plots import Line, curve_image
from ctxnav.reproduce.paper import KNOWN, PAPER, PAPER_ORDER, ROOMS, UNSEEN, UNSEEN_TARGETS
from ctxnav.reproduce.results import OUTCOMES, bootstrap_average, find_results, read_episodes, validation_points

MODES = {"done": "Table I: with the Done signal", "no_done": "Table II: without the Done signal"}
SPLIT_TITLES = {
    KNOWN: "Known scenes & known objects",
    UNSEEN: "Unknown scenes & known objects",
    UNSEEN_TARGETS: "Unknown scenes & unknown objects",
}
PALETTE = (  # BGR, one per row in the curves; rows past its length draw dashed (`row_look`)
    (40, 40, 200), (200, 90, 40), (60, 160, 60), (160, 60, 160), (40, 160, 220), (120, 120, 30),
    (30, 120, 240), (140, 140, 140), (0, 0, 0), (200, 160, 0), (90, 30, 120), (20, 200, 140),
)  # fmt: skip


@dataclass
class Row:
    """One label's results, pooled over its seeds."""

    label: str
    paper: bool  # the paper has a row of this label
    records: list[dict] = field(default_factory=list)
    folders: list[Path] = field(default_factory=list)
    figures: dict = field(default_factory=dict, repr=False)  # (split, mode) -> Figures | None, once computed

    @property
    def seeds(self) -> list[int]:
        return sorted(int(r.get("seed", 0)) for r in self.records)

    def restricted(self, seeds: tuple[int, ...]) -> Row:
        """The same row with only the results of `seeds` (to set rows side by side seed for seed)."""
        kept = [k for k, r in enumerate(self.records) if int(r.get("seed", 0)) in seeds]
        return Row(self.label, self.paper, [self.records[k] for k in kept], [self.folders[k] for k in kept])


@dataclass(frozen=True)
class Figures:
    """One row on one split and mode: per room type and Average, in %, with intervals."""

    rooms: dict[str, tuple[float, float]]  # room -> (SPL %, success %), mean over seeds
    average: tuple[float, float]  # mean over the room types run
    success_ci: tuple[float, float] | None  # 95% bootstrap interval of the Average success (%)
    spl_ci: tuple[float, float] | None
    seed_range: tuple[float, float] | None  # min and max over seeds of the Average success (%)
    failures: dict[str, float]  # outcome -> share of episodes (%), Average over room types
    episodes: int
    seeds: tuple[int, ...]  # the seeds pooled


def evaluated_with(record: dict) -> str:
    """The boxes a result was evaluated with: "gt" or "learned:PATH" (results older than `eval_detector`
    name it only as their experiment's detector, which for them was the same)."""
    return record.get("eval_detector") or record.get("experiment", {}).get("detector", "gt")


def report_detector(records: list[dict], named: str | None) -> str | None:
    """The learned detector whose results fill the paper's rows: `named`, or the only one the results
    were evaluated with. Several and none named is an error, not a guess: which detector Table I shows
    is the reader's first question."""
    learned = sorted({d for d in map(evaluated_with, records) if d.startswith(LEARNED)})
    if named is not None:
        if learned and named not in learned:
            raise ValueError(
                f"reproduce --detector {named}: no result here was evaluated with it (they name {', '.join(learned)})"
            )
        return named
    if len(learned) > 1:
        raise ValueError(
            f"the results were evaluated with {len(learned)} learned detectors ({', '.join(learned)}): name the"
            " one for the paper's rows with --detector learned:PATH (the others' rows are shown apart, labelled"
            " with their detector)"
        )
    return learned[0] if learned else None


def collect(run_dir: str | Path, detector: str | None = None) -> list[Row]:
    """The rows found under `run_dir`, in the paper's order, then ours. Results evaluated with a learned
    detector other than the report's (`report_detector`) are rows of their own, labelled with it."""
    rows: dict[str, Row] = {}
    place: dict[str, tuple] = {}  # label -> sort key: the primary rows, then each other detector's alike
    order = {label: k for k, label in enumerate(PAPER_ORDER)}
    found = find_results(run_dir)
    primary = report_detector([record for _, record in found], detector)
    for folder, record in found:
        base, boxes = record["label"], evaluated_with(record)
        other = boxes if boxes.startswith(LEARNED) and boxes != primary else ""
        label = f"{base} [{other.removeprefix(LEARNED)}]" if other else base
        place.setdefault(label, (other, order.get(base, len(order)), base))
        row = rows.setdefault(label, Row(label, label in PAPER_ORDER))
        row.records.append(record)
        row.folders.append(folder)
    return sorted(rows.values(), key=lambda r: place[r.label])


def figures(row: Row, split: str, mode: str) -> Figures | None:
    """The row's figures on one split and mode (None: not evaluated there), computed once per row:
    every table, claim and failure line reads them, and each carries a bootstrap over episodes."""
    if (split, mode) not in row.figures:
        row.figures[split, mode] = _figures(row, split, mode)
    return row.figures[split, mode]


def _figures(row: Row, split: str, mode: str) -> Figures | None:
    summaries = [r["results"].get(split, {}).get(mode) for r in row.records]
    summaries = [s for s in summaries if s and s.get("rooms")]
    if not summaries:
        return None
    rooms = [room for room in ROOMS if all(room in s["rooms"] for s in summaries)]
    if not rooms:
        return None

    def mean(name: str, room: str) -> float:
        return 100 * float(np.mean([s["rooms"][room][name] for s in summaries]))

    per_room = {room: (mean("spl", room), mean("success", room)) for room in rooms}
    average = (float(np.mean([v[0] for v in per_room.values()])), float(np.mean([v[1] for v in per_room.values()])))
    seed_averages = [100 * float(np.mean([s["rooms"][r]["success"] for r in rooms])) for s in summaries]
    failures = {o: float(np.mean([mean(o, room) for room in rooms])) for o in OUTCOMES}
    episodes = [read_episodes(folder, split, mode) for folder in row.folders]
    episodes = [e for e in episodes if e is not None and len(e.rooms)]
    success_ci = spl_ci = None
    if episodes:
        room_of = np.concatenate([e.rooms for e in episodes])
        keep = np.isin(room_of, rooms)
        success = np.concatenate([e.success for e in episodes])[keep]
        spl = np.concatenate([e.spl for e in episodes])[keep]
        success_ci = tuple(100 * v for v in bootstrap_average(room_of[keep], success))
        spl_ci = tuple(100 * v for v in bootstrap_average(room_of[keep], spl))
    return Figures(
        per_room,
        average,
        success_ci,
        spl_ci,
        (min(seed_averages), max(seed_averages)) if len(seed_averages) > 1 else None,
        failures,
        int(sum(s["overall"].get("episodes", 0) for s in summaries)),
        tuple(sorted(int(r.get("seed", 0)) for r in row.records if r["results"].get(split, {}).get(mode))),
    )


def _pair(ours: float | None, paper: float | None) -> str:
    left = "–" if ours is None else f"{ours:.1f}"
    return f"{left} ({paper:.1f})" if paper is not None else left


def _interval(ci: tuple[float, float] | None) -> str:
    return "" if ci is None else f"{ci[0]:.1f}–{ci[1]:.1f}"


def table(rows: list[Row], split: str, mode: str) -> list[str]:
    """The paper's layout for one split: per room type SPL and success, then the Average, our
    figure first and the paper's in parentheses; intervals and seeds in the last columns."""
    paper = PAPER.get(mode, {}).get(split, {})
    shown = [r for r in rows if figures(r, split, mode) is not None or r.label in paper]
    shown += [Row(label, True) for label in PAPER_ORDER if label in paper and label not in {r.label for r in rows}]
    order = {label: k for k, label in enumerate(PAPER_ORDER)}
    place = {r.label: k for k, r in enumerate(rows)}  # `collect`'s order past the paper's rows
    shown.sort(key=lambda r: (order.get(r.label, len(order)), place.get(r.label, -1)))
    if not shown:
        return []
    head = [f"{room.replace('_', ' ')} {m}" for room in ROOMS for m in ("SPL", "Success")]
    lines = [
        "| Method | " + " | ".join(head) + " | Average SPL | Average Success | 95% CI Success | 95% CI SPL | seeds |",
        "|" + " --- |" * (len(head) + 7),
    ]
    for row in shown:
        f = figures(row, split, mode)
        theirs = paper.get(row.label)
        cells = []
        for room in ROOMS:
            for k in (0, 1):
                cells.append(
                    _pair(f.rooms[room][k] if f and room in f.rooms else None, theirs[room][k] if theirs else None)
                )
        for k in (0, 1):
            cells.append(_pair(f.average[k] if f else None, theirs["average"][k] if theirs else None))
        ci = [_interval(f.success_ci if f else None), _interval(f.spl_ci if f else None)]
        seeds = ""
        if f:
            seeds = f"{len(row.seeds)}" + (
                f" (success {f.seed_range[0]:.1f}–{f.seed_range[1]:.1f})" if f.seed_range else ""
            )
            if len(f.rooms) < len(ROOMS):
                seeds += f"; Average over {len(f.rooms)} room type(s)"
        elif row.label in paper:
            seeds = "not run"
        lines.append(f"| {row.label} | " + " | ".join(cells + ci + [seeds]) + " |")
    return lines


def failure_table(rows: list[Row]) -> list[str]:
    """Success, lost and done failures per row on unseen scenes with known targets, with Done (the
    paper: about half of the failures lost, half done; its LSTM cut lost failures from ~40% to ~20%)."""
    lines = [
        "| Method | success % | lost failures % | done failures % | lost share of failures | episodes |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        f = figures(row, UNSEEN, "done")
        if f is None:
            continue
        lost, done = f.failures["lost_failure"], f.failures["done_failure"]
        share = f"{100 * lost / (lost + done):.0f}%" if lost + done > 0 else "–"
        lines.append(
            f"| {row.label} | {f.failures['success']:.1f} | {lost:.1f} | {done:.1f} | {share} | {f.episodes} |"
        )
    return lines if len(lines) > 2 else []


def cells_table(rows: list[Row]) -> list[str]:
    """How each cell was run: the exact command, budget, seed, machine, wall times and frames/s."""
    lines = [
        "| Method | seed | frames trained / budget | weights chosen at | train wall | eval wall | frames/s"
        " | episodes per pair | machine | command |",
        "|" + " --- |" * 10,
    ]
    for row in rows:
        for record in sorted(row.records, key=lambda r: r.get("seed", 0)):
            frames, budget, chosen = (record.get(k, 0) for k in ("frames", "budget_frames", "weights_frames"))
            lines.append(
                f"| {row.label} | {record.get('seed', 0)} | {frames:,} / {budget:,} | {chosen:,}"
                f" | {record.get('train_seconds', 0):.0f} s | {record.get('eval_seconds', 0):.0f} s"
                f" | {record.get('frames_per_second', 0):.0f} | {record.get('episodes_per_pair', '–')}"
                f" | {record.get('machine', '–')} | `{record.get('command', '–')}` |"
            )
    return lines if len(lines) > 2 else []


AGREEMENT_Z = 4.0  # |sampled - exact| within this many standard errors counts as agreeing


def random_check(rows: list[Row]) -> list[str]:
    """The sampled Random row against the uniform policy's exact expectation over the same episodes:
    the gap in standard errors of the Average success (from the exact per-room rates), so a small
    evaluation is judged by its own noise."""
    lines = []
    for row in rows:
        for folder, record in zip(row.folders, row.records, strict=True):
            for split, modes in record.get("expected", {}).items():
                for mode, expected in modes.items():
                    f = figures(Row(row.label, row.paper, [record], [folder]), split, mode)
                    if f is None:
                        continue
                    rooms = list(f.rooms)
                    rates = np.array([expected["rooms"][r]["success"] for r in rooms])
                    counts = np.array([record["results"][split][mode]["rooms"][r]["episodes"] for r in rooms])
                    exp_success, exp_spl = (
                        100 * rates.mean(),
                        100 * np.mean([expected["rooms"][r]["spl"] for r in rooms]),
                    )
                    se = 100 * np.sqrt(np.sum(rates * (1 - rates) / counts)) / len(rooms)
                    z = (f.average[1] - exp_success) / se if se > 0 else 0.0
                    lines.append(
                        f"| {SPLIT_TITLES[split]} | {mode} | {f.average[1]:.2f} | {exp_success:.2f} | {z:+.1f}"
                        f" | {f.average[0]:.2f} | {exp_spl:.2f} | {'yes' if abs(z) <= AGREEMENT_Z else 'NO'} |"
                    )
    if not lines:
        return []
    return [
        "| Eval. set | mode | sampled success % | exact success % | gap (standard errors) | sampled SPL"
        f" | exact SPL | agrees (within {AGREEMENT_Z:g} SE) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        *lines,
    ]


def row_look(k: int) -> tuple[tuple[int, int, int], bool]:
    """The k-th row's curve (colour, dashed): solid through the palette, then dashed, so that up to
    twice the palette's length of rows all look different."""
    return PALETTE[k % len(PALETTE)], (k // len(PALETTE)) % 2 == 1


def curves_image(rows: list[Row]) -> np.ndarray | None:
    """Validation success (top) and SPL (bottom) against frames for every trained row (seed 0),
    from the evaluator's records in each cell's eval/results.jsonl and its final weights' score."""
    points: list[dict] = []
    lines: list[Line] = []
    for k, row in enumerate(rows):
        for folder, record in zip(row.folders, row.records, strict=True):
            if record.get("seed", 0) != 0 or not (folder / "eval" / "results.jsonl").exists():
                continue
            for frames, overall in validation_points(folder):
                points.append({"frames": frames, row.label: overall["success"], f"{row.label}/spl": overall["spl"]})
            colour, dashed = row_look(k)
            lines.append(Line(row.label, row.label, colour, dashed=dashed))
    if not points:
        return None
    points.sort(key=lambda p: p["frames"])
    success = curve_image(points, "validation success vs frames (seed 0)", tuple(lines), x_key="frames",
                          x_unit=(1e6, "million frames"), width=1000, height=440)  # fmt: skip
    spl_lines = tuple(replace(line, key=f"{line.key}/spl") for line in lines)
    spl = curve_image(points, "validation SPL vs frames (seed 0)", spl_lines, x_key="frames",
                      x_unit=(1e6, "million frames"), width=1000, height=440)  # fmt: skip
    return np.vstack([success, spl])


@dataclass(frozen=True)
class Claim:
    """One of the paper's orderings, checked on our figures."""

    text: str  # what the paper reports
    # (get) -> (ours, holds), None if not run; holds None: partly run, no verdict yet. `get(label, split, mode,
    # seeds=None)` gives a row's figures, of only `seeds` where given.
    check: Callable[..., tuple[str, bool | None] | None]


VERDICTS = {True: "holds", False: "does not hold", None: "partly run"}  # a claim's (ours, holds) -> its verdict


def _gap(a: str, b: str, points: float, split: str = UNSEEN, mode: str = "done") -> Callable:
    def check(get):
        fa, fb = get(a, split, mode), get(b, split, mode)
        if fa is None or fb is None:
            return None
        gap = fa.average[1] - fb.average[1]
        return f"{a} {fa.average[1]:.1f}% vs {b} {fb.average[1]:.1f}% ({gap:+.1f} points)", gap >= points

    return check


def _broad_rooms(a: str, b: str) -> Callable:
    """Row a above row b in success on unseen scenes in each broad room type (living room, bedroom)."""

    def check(get):
        fa, fb = get(a, UNSEEN, "done"), get(b, UNSEEN, "done")
        if fa is None or fb is None:
            return None
        rooms = [r for r in ("living_room", "bedroom") if r in fa.rooms and r in fb.rooms]
        if not rooms:
            return None
        text = ", ".join(f"{r.replace('_', ' ')} {fa.rooms[r][1]:.1f}% vs {fb.rooms[r][1]:.1f}%" for r in rooms)
        return text, all(fa.rooms[r][1] > fb.rooms[r][1] for r in rooms)

    return check


def _discretisation(get):
    """Ours (GT)'s weights at 0.5 m against the same weights at 0.25 m and 0.1 m: Ours (GT) is taken over
    the seeds whose weights the finer rows evaluated, so each step compares the same policies."""
    steps = [(step, f) for step, label in (("0.25 m", "Ours (GT) @ 0.25m"), ("0.1 m", "Ours (GT) @ 0.1m"))
             if (f := get(label, UNSEEN, "done")) is not None]  # fmt: skip
    if not steps:
        return None
    seeds = tuple(sorted(set.intersection(*(set(f.seeds) for _, f in steps))))
    base = get("Ours (GT)", UNSEEN, "done", seeds) if seeds else None
    if base is None:
        return None
    values = [base.average[1], *(f.average[1] for _, f in steps)]
    text = ", ".join(f"{v:.1f}% at {step}" for v, step in zip(values, ["0.5 m", *(s for s, _ in steps)]))
    text += f" (the same weights: seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})"
    if len(steps) < 2:
        return text + f"; {'0.1 m' if steps[0][0] == '0.25 m' else '0.25 m'} not run", None
    return text, values[0] >= values[1] >= values[2]


def _goal(get):
    f = get("Ours (GT)", UNSEEN, "done")
    if f is None:
        return None
    return f"success {f.average[1]:.1f}%, SPL {f.average[0]:.1f}", f.average[1] >= 60 and f.average[0] >= 25


def _no_done_easier(get):
    fa, fb = get("Ours (GT)", UNSEEN, "no_done"), get("Ours (GT)", UNSEEN, "done")
    if fa is None or fb is None:
        return None
    return f"{fa.average[1]:.1f}% without Done vs {fb.average[1]:.1f}% with", fa.average[1] > fb.average[1]


def _depth(with_depth: str, without: str) -> Callable:
    def check(get):
        fa, fb = get(with_depth, UNSEEN, "done"), get(without, UNSEEN, "done")
        if fa is None or fb is None:
            return None
        a, b = fa.failures["done_failure"], fb.failures["done_failure"]
        return f"done failures {a:.1f}% with depth vs {b:.1f}% without", a < b

    return check


def _detector_cost(get):
    parts, holds = [], []
    for split, name in ((UNSEEN, "unseen scenes"), (UNSEEN_TARGETS, "unseen targets")):
        fa, fb = get("Ours (GT)", split, "done"), get("Ours", split, "done")
        if fa is not None and fb is not None:
            cost = fa.average[1] - fb.average[1]
            parts.append(f"{name}: {fa.average[1]:.1f}% with ground truth vs {fb.average[1]:.1f}% ({cost:+.1f} points)")
            holds.append(cost >= 0)
    return ("; ".join(parts), all(holds)) if parts else None


def _noise_training(get):
    """Noise-model training against the real detector: above ground-truth training, near real-detector training."""
    noise = get("Ours (noise-model training; ours)", UNSEEN, "done")
    on_gt = get("Ours (GT) tested with the learned detector (ours)", UNSEEN, "done")
    if noise is None or on_gt is None:
        return None
    learned = get("Ours", UNSEEN, "done")
    text = (
        f"{noise.average[1]:.1f}% trained on the noise model vs {on_gt.average[1]:.1f}% trained on ground truth,"
        f" both tested with the learned detector"
    )
    if learned is not None:
        text += f"; trained with the learned detector {learned.average[1]:.1f}%"
    return text, noise.average[1] > on_gt.average[1]


CLAIMS = (
    Claim("Ours (GT) above Baseline by >= 20 points of success on unseen scenes (paper 55.9 vs 17.2)",
          _gap("Ours (GT)", "Baseline", 20)),
    Claim("Ours (GT) above GCN by >= 20 points of success on unseen scenes (paper 55.9 vs 17.4)",
          _gap("Ours (GT)", "GCN", 20)),
    Claim("Ours (GT) above Ours (GT & w/o context) in the broad rooms, living room and bedroom (paper 49.9 vs"
          " 39.7, 49.0 vs 38.3)", _broad_rooms("Ours (GT)", "Ours (GT & w/o context)")),
    Claim("The same for grid-only models (ours): ours_grid above ours_grid w/o context in the broad rooms",
          _broad_rooms("ours_grid (ours, not the paper's)", "ours_grid w/o context (ours)")),
    Claim("The same with the semantic embedding (ours): ours_grid, semantic embedding above ours_grid w/o context in"
          " the broad rooms", _broad_rooms("ours_grid, semantic embedding (ours)", "ours_grid w/o context (ours)")),
    Claim("Known scenes far easier than unseen ones for Ours (GT) (paper 95.7 vs 55.9)",
          lambda get: _gap_splits(get)),
    Claim("Without the Done signal success rises (paper Ours (GT) 71.8 vs 55.9)", _no_done_easier),
    Claim("The frame stack above three LSTM layers: Ours (GT) above Ours (LSTM_3layers) on unseen scenes (paper"
          " 55.9 vs 45.3)", _gap("Ours (GT)", "Ours (LSTM_3layers)", 0)),
    Claim("Trained at 0.5 m, success falls at finer steps (paper 55.9 > 45.4 > 39.9)", _discretisation),
    Claim("Ours (GT & spatial) about Ours (GT) (paper 58.5 vs 55.9)",
          _gap("Ours (GT & spatial)", "Ours (GT)", -5)),
    Claim("Depth cuts done failures (the paper's future work): Ours (GT + depth) against Ours (GT)",
          _depth("Ours (GT + depth; ours)", "Ours (GT)")),
    Claim("Depth cuts done failures, grid-only models: ours_grid + depth against ours_grid",
          _depth("ours_grid + depth (ours)", "ours_grid (ours, not the paper's)")),
    Claim("A learned detector costs success: Ours (GT) above Ours (the authors' logs: 56.3 vs 48.2 on unseen"
          " scenes, 47.1 vs 34.8 on unseen objects: 8 and 12 points)", _detector_cost),
    Claim("Training on the detector's noise model beats training on ground truth, tested with the learned"
          " detector (ours: issue 11's noise model)", _noise_training),
    Claim("Goal of the issue (our world): Ours (GT) success >= 60% and SPL >= 25 (paper 55.9 / 18.9)", _goal),
)  # fmt: skip


def _gap_splits(get):
    fa, fb = get("Ours (GT)", KNOWN, "done"), get("Ours (GT)", UNSEEN, "done")
    if fa is None or fb is None:
        return None
    return f"{fa.average[1]:.1f}% known vs {fb.average[1]:.1f}% unseen", fa.average[1] > fb.average[1] + 10


def render_report(run_dir: str | Path, out: str | Path, notes: str | None = None, detector: str | None = None) -> str:
    """docs/results.md's text from the results under `run_dir`; the curves go beside `out` as PNG.
    `notes` (markdown written by hand: what the figures mean) go after the orderings; `detector`
    ("learned:PATH") picks the learned detector of the paper's rows where results name several."""
    from ctxnav.storage import write_image

    rows = collect(run_dir, detector)
    primary = report_detector([r for row in rows for r in row.records], detector)
    by_label = {r.label: r for r in rows}

    restricted: dict[tuple[str, tuple[int, ...]], Row] = {}

    def get(label: str, split: str, mode: str, seeds: tuple[int, ...] | None = None) -> Figures | None:
        if label not in by_label:
            return None
        row = by_label[label]
        if seeds is not None and tuple(row.seeds) != seeds:
            if (label, seeds) not in restricted:  # built once, so its figures are computed once
                restricted[label, seeds] = row.restricted(seeds)
            row = restricted[label, seeds]
        return figures(row, split, mode) if row.records else None

    out = Path(out)
    parts = [
        "# Reproduction of the paper's Tables I and II",
        "",
        f"Generated by `ctxnav reproduce --report` from the results under `{run_dir}` ({len(rows)} rows). Each cell"
        " is our figure with the paper's in parentheses (SPL and success in %; Average = mean over room"
        " types, as the paper's). Our world is procedural PyBullet rooms, not AI2-THOR: compare orderings and"
        " gaps, not the figures themselves. `(ours)` rows are this reproduction's own. The 95% intervals are"
        " percentile bootstraps over episodes (resampled within each room type); seeds shows the spread of the"
        " Average success over seeds. A row run below the paper's 25 M frames says so in the table of cells.",
        "",
    ]
    if primary is not None:
        parts[-1:] = [
            f"The rows that read a learned detector's boxes used `{primary.removeprefix(LEARNED)}`; results of"
            " another detector are rows of their own, its weights file in brackets.",
            "",
        ]
    for mode, title in MODES.items():
        parts += [f"## {title}", ""]
        for split, split_title in SPLIT_TITLES.items():
            lines = table(rows, split, mode)
            if lines:
                parts += [f"### {split_title}", "", *lines, ""]
    claims = []
    for claim in CLAIMS:
        result = claim.check(get)
        verdict = "not run" if result is None else VERDICTS[result[1]]
        claims.append(f"| {claim.text} | {'–' if result is None else result[0]} | {verdict} |")
    covered = sorted({room for r in rows for rec in r.records for modes in rec["results"].values()
                      for summary in modes.values() for room in summary.get("rooms", {})})  # fmt: skip
    parts += ["## What reproduces (orderings first)", "",
              f"Checked on the room types these results cover: {', '.join(covered) or 'none'} (the paper's: all four).",
              "", "| The paper | ours | verdict |", "| --- | --- | --- |", *claims, ""]  # fmt: skip
    if notes:
        parts += [notes.strip(), ""]
    failures = failure_table(rows)
    if failures:
        parts += ["## Failure types (unknown scenes, known objects, with Done)", "", *failures, ""]
    check = random_check(rows)
    if check:
        parts += ["## Random against its exact expectation", "",
                  "The uniform policy's expected success and SPL over the same episode list, computed exactly"
                  " (`ctxnav.learning.chance`).", "", *check, ""]  # fmt: skip
    image = curves_image(rows)
    if image is not None:
        picture = out.with_name(out.stem + "-curves.png")
        write_image(picture, image)
        parts += ["## Learning curves", "", f"![validation curves]({picture.name})", ""]
    cells = cells_table(rows)
    if cells:
        parts += ["## How each cell was run", "", *cells, ""]
    return "\n".join(parts)
