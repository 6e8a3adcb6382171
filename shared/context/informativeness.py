"""How much the context grid says about where the target is, in this world's scenes (no policy).

The paper's premise is that related objects stand near each other, so a view of a sink's
neighbours says the sink is close and which way to turn. Whether that holds in our procedural
rooms bounds what any policy can learn from the grid beyond the target's own box (the "w/o
context" grid). Measured with ground-truth boxes over the *search states* of each (scene, target):
the level-camera states from which the target is reachable but not yet visible, where episodes
start (`TargetMap.start_states`):

- `layout_rho`: the premise itself, read off the layout: over the scene's instances of other
  classes, the Spearman correlation between their class's cosine to the target and their 3-D gap to
  the nearest target instance. Negative: the more similar the class, the nearer it stands.
- `target_in_view`: the share of search states whose view holds a box of the target (too far or
  too small to count as visible). There the w/o-context grid already shows something.
- `distance_rho`: over the search states with no target box in view (only context can help there),
  the Spearman correlation between the grid's largest value and the steps to the target. Negative:
  the more target-like what is in view, the nearer the target.
- `peak_value`: over those states, the mean of the grid's largest value. The target's own box
  reads 1; the nearer the peak comes to 1 with the target absent, the more the grid looks as if
  the target were there (a reading for done failures, which the rank measures cannot see).
- `turn_score`: over those states with some positive value in view, (better - worse) / states, where
  "better" means that turning towards the box of highest value (in the left half: rotate left)
  leaves fewer steps to the target than turning away, "worse" more. 0: the grid points nowhere.
- `turn_score_target`: the same for the states with a target box in view, steering by the target's
  largest box: how well the w/o-context grid points, for scale.

Two references frame the figures. `oracle`, a table that knows the room: the target's row holds each
class's nearness to the target in this very scene, 1 / (1 + the gap in metres of its nearest
instance), what a perfectly informed embedding would give (no embedding can, since it is one table
for all scenes). And a cosine table with its classes shuffled (`permuted`: the same permutation of rows and columns,
the target's own value still 1) keeps how many boxes a view holds and the spread of the values
but breaks which class is which. The real table's figure minus the shuffled tables' mean is what
the embedding's content adds; the shuffled figure alone is what a grid of arbitrary values gets
from where objects stand (views into the room hold more boxes and are nearer to most things).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass

import numpy as np

from ctxnav.context.captions import box_gaps
from ctxnav.context.grid import target_similarity
from ctxnav.world.boxes import CLASS_ID, X1, X2
from ctxnav.world.navigation import ROTATE_LEFT, ROTATE_RIGHT
from ctxnav.world.rooms import Splits, targets_for
from ctxnav.world.scene import Scene, WorldConfig
from ctxnav.world.task import TargetMap, TaskConfig

MEASURES = ("layout_rho", "target_in_view", "distance_rho", "peak_value", "turn_score", "turn_score_target")


@dataclass(frozen=True)
class PairMeasures:
    """The measures of one (scene, target) pair for one cosine table (NaN where no state qualifies)."""

    scene: str
    room_type: str
    target: str
    search_states: int  # level camera, target reachable, not visible
    layout_rho: float
    target_in_view: float
    distance_rho: float
    peak_value: float
    turn_score: float
    turn_score_target: float


def permuted(cosine: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The cosine table with its classes shuffled: one permutation applied to rows and columns."""
    order = rng.permutation(len(cosine))
    return cosine[np.ix_(order, order)]


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (ties ranked by their mean); NaN if either side is constant."""
    from scipy.stats import spearmanr

    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(spearmanr(x, y).statistic)


def turn_score(scene: Scene, distance: np.ndarray, states: np.ndarray, centre_x: np.ndarray) -> float:
    """(better - worse) / len(states): turning towards `centre_x` (image pixels, one per state of
    `states`) against turning away, by the steps to the target (`distance`) left after the turn."""
    if len(states) == 0:
        return float("nan")
    left = centre_x < scene.config.render.width / 2  # things on the left come to the centre by rotating left
    turns = scene.graph.transitions[states]
    toward = np.where(left, turns[:, ROTATE_LEFT], turns[:, ROTATE_RIGHT])
    away = np.where(left, turns[:, ROTATE_RIGHT], turns[:, ROTATE_LEFT])
    return float(np.mean(np.sign(distance[away] - distance[toward])))


def _strongest_x(boxes: np.ndarray, rows: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Per state: the highest value of its boxes (0 without any) and that box's centre x (the first,
    so the largest, where several share it: a state's rows come largest first)."""
    best = np.zeros(n, dtype=np.float64)
    x = np.zeros(n, dtype=np.float64)
    if len(boxes) == 0:
        return best, x
    order = np.lexsort((np.arange(len(rows)), -values, rows))  # by state, then value down, then row order
    first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
    best[rows[first]] = values[first]
    x[rows[first]] = (boxes[first, X1] + boxes[first, X2]) / 2.0
    return best, x


def _gaps_to_target(scene: Scene, class_id: int) -> tuple[list[int], np.ndarray]:
    """The class ids of the layout's other instances and each one's 3-D gap (metres) to the nearest
    instance of the target class."""
    instances = scene.layout.instances
    targets = [inst.aabb for inst in instances if inst.class_id == class_id]
    others = [inst for inst in instances if inst.class_id != class_id]
    if not targets or not others:
        return [], np.zeros(0)
    boxes = np.array([inst.aabb for inst in others])
    return [inst.class_id for inst in others], np.min([box_gaps(t, boxes) for t in targets], axis=0)


@dataclass(frozen=True)
class PairContext:
    """What one (scene, target) pair's measures share whatever the cosine table: the search states,
    where the target's own boxes are, the layout's gaps. Computed once per pair (`pair_context`), as
    a run measures each pair with dozens of tables (the real ones, their shuffles, the oracle)."""

    scene: Scene
    target_map: TargetMap
    other_boxes: np.ndarray  # every state's boxes of other classes than the target
    other_rows: np.ndarray  # the state of each of them
    search: np.ndarray  # search states: level camera, target reachable, not visible
    blind: np.ndarray  # the search states with no target box in view: only context can help there
    gap_ids: list[int]  # the layout's instances of other classes (class ids) ...
    gaps: np.ndarray  # ... and each one's 3-D gap to the nearest target instance
    target_in_view: float
    turn_score_target: float


def pair_context(
    scene: Scene, target_map: TargetMap, all_boxes: tuple[np.ndarray, np.ndarray] | None = None
) -> PairContext:
    """The table-independent part of a pair's measures; `all_boxes` is `scene.all_boxes()` when the
    caller has it already (it is the same for every target)."""
    n = scene.num_states
    boxes, rows = scene.all_boxes() if all_boxes is None else all_boxes
    mine = boxes[:, CLASS_ID] == target_map.class_id
    seen_target = np.zeros(n, dtype=bool)
    seen_target[rows[mine]] = True
    _, target_x = _strongest_x(boxes[mine], rows[mine], np.ones(int(mine.sum())), n)
    search = target_map.start_states(scene.graph.level_states())
    with_target = search[seen_target[search]]
    gap_ids, gaps = _gaps_to_target(scene, target_map.class_id)
    return PairContext(
        scene=scene,
        target_map=target_map,
        other_boxes=boxes[~mine],
        other_rows=rows[~mine],
        search=search,
        blind=search[~seen_target[search]],
        gap_ids=gap_ids,
        gaps=gaps,
        target_in_view=float(seen_target[search].mean()) if len(search) else float("nan"),
        turn_score_target=turn_score(scene, target_map.distance, with_target, target_x[with_target]),
    )


def pair_measures(
    scene: Scene, target_map: TargetMap, cosine: np.ndarray, context: PairContext | None = None
) -> PairMeasures:
    """The measures of one (scene, target) with one (C, C) cosine table; `context` is the pair's
    `pair_context` when the caller measures it with several tables."""
    c = pair_context(scene, target_map) if context is None else context
    values = target_similarity(cosine, target_map.class_id)[c.other_boxes[:, CLASS_ID]]
    best_other, other_x = _strongest_x(c.other_boxes, c.other_rows, values, scene.num_states)
    steered = c.blind[best_other[c.blind] > 0]
    distance = target_map.distance
    return PairMeasures(
        scene=scene.name,
        room_type=scene.layout.room_type,
        target=target_map.target,
        search_states=len(c.search),
        layout_rho=spearman(cosine[target_map.class_id, c.gap_ids], c.gaps),
        target_in_view=c.target_in_view,
        distance_rho=spearman(best_other[c.blind], distance[c.blind]),
        peak_value=float(best_other[c.blind].mean()) if len(c.blind) else float("nan"),
        turn_score=turn_score(scene, distance, steered, other_x[steered]),
        turn_score_target=c.turn_score_target,
    )


def finite_mean(values: Iterable[float]) -> float:
    """The mean of the finite values; NaN, quietly, when there are none (a measure no state qualifies for)."""
    a = np.asarray(list(values), dtype=float)
    finite = a[np.isfinite(a)]
    return float(finite.mean()) if len(finite) else float("nan")


@dataclass(frozen=True)
class TableMeasures:
    """One cosine table's measures on one pair, and the shuffled tables' mean of each."""

    embedding: str
    real: PairMeasures
    shuffled: dict[str, float]  # measure -> mean over the permutations


def oracle_table(scene: Scene, class_id: int, num_classes: int) -> np.ndarray:
    """The `oracle` reference: zeros but for the target's row (and column), each class's nearness
    1 / (1 + gap) to the target's nearest instance in this scene's layout; diagonal 1."""
    ids, gaps = _gaps_to_target(scene, class_id)
    table = np.zeros((num_classes, num_classes), dtype=np.float32)
    np.maximum.at(table[class_id], ids, 1.0 / (1.0 + gaps))
    table[:, class_id] = table[class_id]
    np.fill_diagonal(table, 1.0)
    return table


def measure_scene(
    scene: Scene,
    targets: Iterable[str],
    tables: dict[str, np.ndarray],
    permutations: int,
    config: TaskConfig = TaskConfig(),
    seed: int = 0,
    oracle: bool = True,
) -> Iterator[TableMeasures]:
    """Every (target, table) of one scene, then the `oracle` reference (its shuffled figures NaN: a
    table read off the scene itself has no class identity to shuffle); a target absent or never
    visible there is skipped, as the episode sampler drops it. The shuffles are drawn from `seed`
    alone, the same for every pair."""
    present = set(scene.layout.classes_present())
    all_boxes = scene.all_boxes()
    for target in targets:
        if target not in present:
            continue
        tmap = TargetMap(scene, target, config)
        if not tmap.visible.any() or len(tmap.start_states(scene.graph.level_states())) == 0:
            continue
        context = pair_context(scene, tmap, all_boxes)
        for name, cosine in tables.items():
            rng = np.random.default_rng(seed)
            nulls = [asdict(pair_measures(scene, tmap, permuted(cosine, rng), context)) for _ in range(permutations)]
            shuffled = {m: finite_mean(x[m] for x in nulls) for m in MEASURES}
            yield TableMeasures(name, pair_measures(scene, tmap, cosine, context), shuffled)
        if oracle and tables:
            table = oracle_table(scene, tmap.class_id, len(next(iter(tables.values()))))
            none = {m: float("nan") for m in MEASURES}
            yield TableMeasures("oracle", pair_measures(scene, tmap, table, context), none)


def summarise(results: list[TableMeasures]) -> list[dict]:
    """A row per (embedding, room type) and per embedding over all rooms ("all"): the mean of each
    measure over the pairs, real and shuffled (None where no pair has it: JSON's null), and how many
    pairs and search states it covers."""
    groups: dict[tuple[str, str], list[TableMeasures]] = {}
    for r in results:
        groups.setdefault((r.embedding, r.real.room_type), []).append(r)
        groups.setdefault((r.embedding, "all"), []).append(r)
    rows = []
    for (embedding, room), members in groups.items():
        row: dict = {"embedding": embedding, "room_type": room, "pairs": len(members)}
        row["search_states"] = sum(m.real.search_states for m in members)
        for m in MEASURES:
            real = np.array([getattr(x.real, m) for x in members], dtype=float)
            null = np.array([x.shuffled[m] for x in members], dtype=float)
            row[m] = finite_mean(real) if np.isfinite(real).any() else None
            row[f"{m}_shuffled"] = finite_mean(null) if np.isfinite(null).any() else None
        rows.append(row)
    return rows


def measure_splits(
    splits: dict[str, tuple[str, str]],
    rooms: Iterable[str],
    world: WorldConfig,
    tables: dict[str, np.ndarray],
    permutations: int,
    scene_splits: Splits = Splits(),
) -> list[dict]:
    """`summarise` rows for each split, named by its label, of (scene split, target set) (the evaluation's
    `ctxnav.evaluation.SPLITS`), each row labelled with it; a status line per scene (boxes come from the
    scene cache, or are rendered)."""
    from ctxnav.progress import Progress

    jobs = [
        (label, room, index, target_set)
        for label, (scene_set, target_set) in splits.items()
        for room in rooms
        for index in scene_splits.indices(scene_set)
    ]
    progress = Progress(len(jobs), "context informativeness", unit="scenes")
    results: dict[str, list[TableMeasures]] = {}
    for label, room, index, target_set in jobs:
        scene = Scene(room, index, world)
        scene.ensure_observed()
        results.setdefault(label, []).extend(measure_scene(scene, targets_for(room, target_set), tables, permutations))
        progress.update()
    return [{"split": label, **row} for label, found in results.items() for row in summarise(found)]


def table(rows: list[dict]) -> str:
    """Markdown: one line per (split, embedding, room type), each measure as real / shuffled."""
    head = "| split | embedding | room type | pairs | target in view | " + " | ".join(
        f"{m} (shuffled)" for m in MEASURES if m != "target_in_view"
    )
    lines = [head + " |", "|" + " --- |" * 3 + " ---: |" * (len(MEASURES) + 1)]
    for r in rows:
        cells = [f"{_signed(r[m])} ({_signed(r[m + '_shuffled'])})" for m in MEASURES if m != "target_in_view"]
        lines.append(
            f"| {r['split']} | {r['embedding']} | {r['room_type']} | {r['pairs']} | {r['target_in_view']:.2f} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines)


def _signed(value: float | None) -> str:
    return "n/a" if value is None else f"{value:+.3f}"
