"""The reproduction plan: which rows of the paper's Tables I and II are run, and how each is trained
and evaluated.

A *row* is one method as the paper labels it (or, for rows only ctxnav has, a label saying so). A
*cell* is one row with one seed: a training run of the real cluster on the paper's split (10 train
scenes per room type, known targets, weights chosen on the validation scenes), then a full
evaluation (`ReproduceConfig.episodes` fixed episodes per scene and target, 300-step limit,
stochastic policy) on the paper's splits with and without the Done signal. Rows that are
evaluations of another row's weights (the paper's 0.25 m and 0.1 m rows) train nothing; Random
trains nothing and is checked against its exact expectation (`ctxnav.learning.chance`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ctxnav.context.embeddings import EmbeddingConfig
from ctxnav.evaluation import PAPER_SPLITS
from ctxnav.experiment import LEARNED, NOISY, ExperimentConfig
from ctxnav.models.policies import ModelConfig
from ctxnav.reproduce.paper import UNSEEN, UNSEEN_TARGETS
from ctxnav.world.classes import ROOM_TYPES, check_room_type
from ctxnav.world.rooms import Splits

UNSEEN_SPLITS = (UNSEEN, UNSEEN_TARGETS)  # the splits the paper reports its discretisation rows on


@dataclass(frozen=True)
class Row:
    """One method of the tables and how to make its figures."""

    name: str  # the row's id: cell folders and --only use it
    label: str  # as the paper labels it; rows of ours alone say so
    model: str  # the policy (ctxnav.models.policies.MODELS)
    embedding: str = "semantic"  # the word embedding (the paper's default was a language model's)
    paper: bool = True  # the paper has this row (False: ctxnav's own, never compared as the paper's)
    main: bool = False  # a row the paper's claims rest on: it runs at least `main_seeds` seeds
    trains: bool = True  # False: Random, or an evaluation of `weights_from`'s weights
    weights_from: str | None = None  # the row whose chosen weights this row evaluates
    eval_grid_step: float | None = None  # evaluate at this lattice step (metres) instead of the training one
    splits: tuple[str, ...] = PAPER_SPLITS  # the splits evaluated (the paper's three, or fewer)
    learned_detector: bool = False  # evaluated with the plan's learned detector (`ReproduceConfig.detector`), and
    # trained with it unless it trains on the noise model or evaluates another row's weights
    noise_trained: bool = False  # trained on the detector's noise model (`ReproduceConfig.noise_model`) instead,
    # at ground-truth speed


ROWS: tuple[Row, ...] = (
    Row("random", "Random", "random", trains=False),
    Row("baseline", "Baseline", "baseline", main=True),
    Row("gcn", "GCN", "gcn", main=True),
    # The paper's Ours rows: the grid from a learned detector (its YOLOv3; ours `ctxnav detector train`).
    Row("ours", "Ours", "ours", learned_detector=True),
    Row("ours_spatial", "Ours (spatial)", "ours", embedding="spatial", learned_detector=True),
    Row("ours_no_context", "Ours (w/o context)", "ours_no_context", learned_detector=True),
    # Issue 11's question: does training on a model of the detector's errors, at ground-truth speed, do as
    # well against the real detector as training with it, and better than training on ground truth
    # (`ours_gt_on_learned`, below)?
    Row(
        "ours_noise_trained",
        "Ours (noise-model training; ours)",
        "ours",
        paper=False,
        learned_detector=True,
        noise_trained=True,
    ),
    Row("ours_gt", "Ours (GT)", "ours", main=True),
    Row("ours_gt_spatial", "Ours (GT & spatial)", "ours", embedding="spatial"),
    Row(
        "ours_gt_spatial_table",
        "Ours (GT & spatial, class-table captions; ours)",
        "ours",
        embedding="spatial_table",
        paper=False,
    ),
    Row("ours_gt_no_context", "Ours (GT & w/o context)", "ours_no_context", main=True),
    Row("ours_gt_lstm", "Ours (LSTM_3layers)", "ours_lstm"),
    Row("ours_grid", "ours_grid (ours, not the paper's)", "ours_grid", embedding="spatial", paper=False),
    # The paper's named future work for done failures (the target in view but too far): a depth channel.
    Row("ours_gt_depth", "Ours (GT + depth; ours)", "ours_depth", paper=False),
    Row("ours_grid_depth", "ours_grid + depth (ours)", "ours_grid_depth", embedding="spatial", paper=False),
    # Context against none where it is cheapest to train far: grid-only models learn at about 5,000 frames/s
    Row(
        "ours_grid_no_context",
        "ours_grid w/o context (ours)",
        "ours_grid_no_context",
        embedding="spatial",
        paper=False,
    ),
    # The same grid-only model with the semantic embedding Ours (GT) reads: does the embedding, not the model,
    # decide whether context beats the target-only grid?
    Row("ours_grid_semantic", "ours_grid, semantic embedding (ours)", "ours_grid", paper=False),
    Row(
        "ours_gt_025",
        "Ours (GT) @ 0.25m",
        "ours",
        trains=False,
        weights_from="ours_gt",
        eval_grid_step=0.25,
        splits=UNSEEN_SPLITS,
    ),
    Row(
        "ours_gt_01",
        "Ours (GT) @ 0.1m",
        "ours",
        trains=False,
        weights_from="ours_gt",
        eval_grid_step=0.1,
        splits=UNSEEN_SPLITS,
    ),
    Row(
        "ours_gt_on_learned",
        "Ours (GT) tested with the learned detector (ours)",
        "ours",
        paper=False,
        trains=False,
        weights_from="ours_gt",
        learned_detector=True,
    ),
)
ROW_NAMES = tuple(r.name for r in ROWS)


def get_row(name: str) -> Row:
    for row in ROWS:
        if row.name == name:
            return row
    raise ValueError(f"unknown row {name!r}; rows: {', '.join(ROW_NAMES)}")


@dataclass(frozen=True)
class ReproduceConfig:
    """What `ctxnav reproduce` runs. Defaults: the paper's budget and evaluation."""

    budget_frames: int = 25_000_000  # frames per training cell (paper: 25 M); the learning rate decays over it
    seeds: int = 1  # seeds per row (seed 0, 1, ...)
    main_seeds: int = 2  # rows marked main (Baseline, GCN, Ours (GT), w/o context) run at least this many
    only: tuple[str, ...] = ()  # rows to run (empty: all); a row evaluating another's weights brings it in
    run_dir: str = "runs/reproduce"  # cells/<row>/seed<k>/: the cluster's run folder, the final evaluation
    episodes: int = 250  # final evaluation: fixed episodes per scene and target (paper V-B)
    evaluations: int = 10  # evaluations (and chances to choose weights on validation) per training cell
    rooms: tuple[str, ...] = ROOM_TYPES  # room types (the paper's four; fewer for a quick plan)
    actors: int | None = None  # actor processes per cell (None: one per CPU beyond the learner's)
    zenoh_port: int = 7447  # the cells' learner endpoint on 127.0.0.1
    metrics_port: int = 9100  # the cells' learner /metrics (evaluator +2, actors +10): move it beside another cluster
    eval_nice: int = 0  # the cells' evaluator niceness (0-19): an equal share, since its validation points choose
    # the reported weights and draw the curves (the cluster's default 10 leaves it a tenth of a core beside busy ones)
    detector: str | None = None  # "learned:PATH": the detector of the Ours rows (without it they are left out);
    # with --report, the one whose results fill the paper's rows where results of several are under --run-dir
    noise_model: str | None = None  # "noisy:PATH": a `ctxnav detector fit-noise` model of that detector, for the
    # noise-trained row (without it that row is left out)

    def __post_init__(self) -> None:
        for name in ("budget_frames", "seeds", "main_seeds", "episodes", "evaluations"):
            if getattr(self, name) < 1:
                raise ValueError(f"reproduce.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.eval_nice <= 19:
            raise ValueError(f"reproduce.eval_nice must be in 0..19, got {self.eval_nice}")
        for name in self.only:
            get_row(name)
        for room in self.rooms:
            check_room_type(room)
        if not self.rooms:
            raise ValueError("reproduce.rooms must name at least one room type")
        if self.detector is not None and not self.detector.startswith(LEARNED):
            raise ValueError(f"reproduce.detector must be learned:PATH, got {self.detector!r}")
        if self.noise_model is not None and not self.noise_model.startswith(NOISY):
            raise ValueError(f"reproduce.noise_model must be noisy:PATH, got {self.noise_model!r}")
        needing = [name for name in self.only if get_row(name).learned_detector]
        if needing and self.detector is None:
            raise ValueError(f"reproduce.detector: rows {', '.join(needing)} need a learned detector (learned:PATH)")
        needing = [name for name in self.only if get_row(name).noise_trained]
        if needing and self.noise_model is None:
            raise ValueError(f"reproduce.noise_model: rows {', '.join(needing)} need a noise model (noisy:PATH)")

    @property
    def eval_every_frames(self) -> int:
        return max(1, self.budget_frames // self.evaluations)


@dataclass(frozen=True)
class Cell:
    """One row with one seed."""

    row: Row
    seed: int
    experiment: ExperimentConfig = field(repr=False)  # what is trained (or, for Random, evaluated)

    @property
    def name(self) -> str:
        return f"{self.row.name}/seed{self.seed}"

    @property
    def frames(self) -> int:
        """Frames this cell trains."""
        return self.experiment.learner.total_frames if self.row.trains else 0


def cell_experiment(
    row: Row, seed: int, config: ReproduceConfig, base: ExperimentConfig | None = None
) -> ExperimentConfig:
    """The paper's split (10 train scenes per room type, known targets) with the row's model and
    embedding, the plan's budget and the cell's seed; `base` supplies everything else (world, cache)."""
    base = base or ExperimentConfig()
    return replace(
        base,
        room_types=tuple(config.rooms),
        scene_indices=None,
        targets="known",
        splits=Splits(),
        model=ModelConfig(name=row.model),
        embedding=replace(EmbeddingConfig(), name=row.embedding, cache_dir=base.embedding.cache_dir),
        learner=replace(base.learner, total_frames=config.budget_frames),
        seed=seed,
        detector=config.noise_model if row.noise_trained else config.detector if row.learned_detector else "gt",
    )


def has_detectors(row: Row, config: ReproduceConfig) -> bool:
    """Whether the plan names the detector (and noise model) the row needs."""
    missing_detector = row.learned_detector and config.detector is None
    return not (missing_detector or (row.noise_trained and config.noise_model is None))


def evaluated_detector(cell: Cell, config: ReproduceConfig) -> str:
    """The detector a cell is evaluated with: the plan's learned one for the rows that need it (whatever
    their weights trained on), else the one it trained with."""
    return config.detector if cell.row.learned_detector else cell.experiment.detector


def plan_cells(config: ReproduceConfig, base: ExperimentConfig | None = None) -> list[Cell]:
    """The cells to run, in table order; a row that evaluates another row's weights comes after it."""
    wanted = set(config.only or ROW_NAMES)
    for name in tuple(wanted):
        source = get_row(name).weights_from
        if source is not None:
            wanted.add(source)
    cells = []
    for row in ROWS:
        if row.name not in wanted or not has_detectors(row, config):
            continue  # rows of a learned detector need one (`__post_init__` refuses naming them without it)
        source = get_row(row.weights_from) if row.weights_from else row  # whose weights (and seeds)
        seeds = 1 if row.model == "random" else max(config.seeds, config.main_seeds if source.main else 1)
        for seed in range(seeds):
            cells.append(Cell(row, seed, cell_experiment(source, seed, config, base)))
    return cells
