"""Measures registered by name, and the evaluation reports they feed (gauges, JSON lines, tables, pictures)."""

from __future__ import annotations

import json

import cv2
import pytest
import torch

from ctxnav.evaluation import SPLIT_COLOURS, SPLITS, BestWeights, markdown_table, write_reports
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.measures import MEASURES, Measure, register_measure, summarize, summary_text
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.metrics import EvaluatorMetrics, LearnerMetrics
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS
from tests.helpers import scrape

EPISODES = [  # scene, room, target, outcome, steps, shortest, spl, reward
    EpisodeStats("kitchen_000", "kitchen", "Toaster", SUCCESS, 10, 5, 0.5, 5.2),
    EpisodeStats("kitchen_001", "kitchen", "Toaster", LOST_FAILURE, 300, 8, 0.0, -3.0),
    EpisodeStats("bathroom_001", "bathroom", "Sink", DONE_FAILURE, 4, 3, 0.0, -0.03),
    EpisodeStats("bathroom_001", "bathroom", "Sink", SUCCESS, 6, 6, 1.0, 5.0),
]


def test_the_built_in_measures_by_hand():
    overall = summarize(EPISODES)["overall"]
    assert overall == {
        "episodes": 4,
        "spl": 0.375,
        "success": 0.5,
        "lost_failure": 0.25,
        "done_failure": 0.25,
        "episode_length": 80.0,
        "reward": pytest.approx((5.2 - 3.0 - 0.03 + 5.0) / 4),
    }
    rooms = summarize(EPISODES)["rooms"]
    assert set(rooms) == {"bathroom", "kitchen"} and rooms["bathroom"]["success"] == 0.5
    assert rooms["kitchen"]["episode_length"] == 155.0
    assert summarize([]) == {"overall": {"episodes": 0}, "rooms": {}}
    assert summary_text(overall).startswith("SPL 0.375, success 50.0%, lost 25.0%, done failures 25.0%")


@pytest.fixture()
def short_walks():
    """A measure added the way a later feature adds one: one class, registered by name."""

    class ShortWalks(Measure):
        name, label, description = "short_walks", "short walks", "Share of episodes of at most 6 steps"

        def __call__(self, episodes):
            return sum(e.steps <= 6 for e in episodes) / len(episodes)

    register_measure(ShortWalks)
    yield MEASURES["short_walks"]
    del MEASURES["short_walks"]


def test_a_registered_measure_reaches_every_report(short_walks, tmp_path):
    results = {"unseen_scenes_known_targets": {"done": summarize(EPISODES)}}
    assert results["unseen_scenes_known_targets"]["done"]["overall"]["short_walks"] == 0.5
    assert "short walks 50.0%" in summary_text(results["unseen_scenes_known_targets"]["done"]["overall"])
    with pytest.raises(ValueError, match="already registered"):
        register_measure(type(short_walks))

    evaluator, learner = EvaluatorMetrics(), LearnerMetrics()  # built after registering, as in a service
    evaluator.report(results)
    learner.report_evaluation(12, "unseen_scenes_known_targets", results["unseen_scenes_known_targets"])
    labels = (("done_signal", "true"), ("room_type", "bathroom"), ("split", "unseen_scenes_known_targets"))
    got = scrape(evaluator.serve(0))
    assert got[("ctxnav_eval_short_walks", labels)] == 1.0  # both bathroom episodes took at most 6 steps
    got = scrape(learner.serve(0))
    assert got[("ctxnav_run_evaluation", tuple(sorted((*labels, ("measure", "short_walks")))))] == 1.0
    assert got[("ctxnav_run_evaluated_version", ())] == 12

    write_reports(tmp_path, 12, 3400, results, "ours_grid")
    record = json.loads((tmp_path / "results.jsonl").read_text())
    assert record["method"] == "ours_grid"
    assert record["results"]["unseen_scenes_known_targets"]["done"]["rooms"]["kitchen"]["short_walks"] == 0.0


def test_the_table_names_the_model_and_takes_its_columns_from_the_measures():
    results = {"unseen_scenes_known_targets": {"done": summarize(EPISODES)}}
    table = markdown_table(results, "baseline")
    head, rule, row = table.splitlines()
    assert head == (
        "| Eval. set | Method | bathroom SPL | bathroom Success | kitchen SPL | kitchen Success"
        " | Average SPL | Average Success |"
    )
    assert row == "| unseen scenes known targets | baseline | 50.0 | 50.0 | 25.0 | 50.0 | 37.5 | 50.0 |"
    assert markdown_table(results, "baseline", mode="no_done").count("\n") == 1  # no rows without that mode


def test_reports_add_a_history_picture_from_the_second_evaluation_on(tmp_path):
    def results(success: float) -> dict:
        out = {}
        for k, split in enumerate(SPLITS):  # apart, so that no curve hides another
            s = success + 0.15 * k
            m = {"episodes": 10, "success": s, "spl": s / 2, "lost_failure": 0.0, "done_failure": 0.0}
            out[split] = {"done": {"overall": m, "rooms": {"kitchen": m}}}
        return out

    write_reports(tmp_path, 10, 1000, results(0.1), "ours_grid")
    assert (tmp_path / "table.md").exists() and not (tmp_path / "history.png").exists()
    assert "| known scenes known targets | ours_grid |" in (tmp_path / "table.md").read_text()
    write_reports(tmp_path, 20, 2000, results(0.6), "ours_grid")
    image = cv2.imread(str(tmp_path / "history.png"))
    assert image is not None and image.shape == (420, 900, 3)
    for split, colour in SPLIT_COLOURS.items():  # each split's curve, not only its legend entry (~60 pixels)
        assert (image == colour).all(axis=2).sum() > 300, split
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 2


def test_best_weights_keep_the_highest_validation_spl_across_restarts(tmp_path):
    model = torch.nn.Linear(2, 1)
    best = BestWeights(tmp_path / "best.pt")
    assert best.offer(0.2, model, ExperimentConfig(), 7, 700)
    assert not best.offer(0.1, model, ExperimentConfig(), 8, 800)
    assert best.offer(0.3, model, ExperimentConfig(), 9, 900)
    saved = torch.load(tmp_path / "best.pt", weights_only=True)
    assert (saved["version"], saved["validation_spl"]) == (9, 0.3) and set(saved["model"]) == {"weight", "bias"}
    again = BestWeights(tmp_path / "best.pt")  # an evaluator restart keeps the bar
    assert again.score == 0.3 and not again.offer(0.25, model, ExperimentConfig(), 7, 700)
    (tmp_path / "best.pt").write_bytes(b"not a checkpoint")
    assert BestWeights(tmp_path / "best.pt").score == -1.0  # unreadable: replaced by the next evaluation


def test_a_stop_while_the_scenes_are_observed_ends_the_evaluation_before_rendering(tmp_path):
    """The evaluator observes its scenes on its first evaluation (seconds each, cold): a SIGTERM then
    must not wait for all of them."""
    import threading
    from dataclasses import replace

    from ctxnav.evaluation import EvalConfig, EvaluationSuite
    from ctxnav.experiment import make_model
    from ctxnav.learning.evaluate import Stopped
    from tests.helpers import SMALL_RUN

    experiment = replace(SMALL_RUN, world=replace(SMALL_RUN.world, cache_dir=str(tmp_path)))
    suite = EvaluationSuite(experiment, EvalConfig(episodes_per_pair=1))
    stop = threading.Event()
    stop.set()
    with pytest.raises(Stopped):
        suite.evaluate(make_model(experiment), stop=stop)
    assert not list(tmp_path.glob("*.npz"))  # no scene was rendered
