"""`ctxnav reproduce`: the plan, the intervals, the report with missing cells, and a tiny plan run end
to end through the real cluster, killed in the middle of a cell and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ctxnav.evaluation import VALIDATION
from ctxnav.learning.checkpoint import CheckpointDir
from ctxnav.learning.measures import summarize
from ctxnav.learning.plots import Line, curve_image
from ctxnav.learning.rollout import EpisodeStats
from ctxnav.reproduce.plan import ReproduceConfig, evaluated_detector, get_row, plan_cells
from ctxnav.reproduce.report import PALETTE, render_report, row_look
from ctxnav.reproduce.results import (
    EPISODES_FILE,
    OFFERED_FILE,
    RESULT_FILE,
    bootstrap_average,
    find_results,
    read_episodes,
    validation_points,
    write_result,
)
from ctxnav.services.processes import scrape
from ctxnav.services.reproduce import cell_cluster
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS

REPO = Path(__file__).parent.parent


def test_the_plan_follows_the_paper_split_and_brings_in_the_rows_it_needs():
    cells = plan_cells(ReproduceConfig(only=("ours_gt_025", "random"), budget_frames=1000))
    names = [c.name for c in cells]
    # Random first (table order), one seed; Ours (GT) is main: two seeds, and its 0.25 m row follows it.
    assert names == ["random/seed0", "ours_gt/seed0", "ours_gt/seed1", "ours_gt_025/seed0", "ours_gt_025/seed1"]
    ours = cells[1].experiment
    assert ours.splits.train_scenes == 10 and ours.scene_indices is None and ours.targets == "known"
    assert ours.model.name == "ours" and ours.embedding.name == "semantic" and ours.learner.total_frames == 1000
    assert cells[2].experiment.seed == 1 and cells[0].frames == 0 and cells[3].frames == 0
    assert get_row("ours_gt_spatial").embedding == "spatial"
    assert plan_cells(ReproduceConfig(only=("ours_grid",)))[0].experiment.model.name == "ours_grid"
    rows = ("ours_noise_trained", "ours_gt_on_learned")
    detectors = ReproduceConfig(only=rows, main_seeds=1, detector="learned:d.pt", noise_model="noisy:n.json")
    cells = plan_cells(detectors)
    assert [c.name for c in cells] == ["ours_noise_trained/seed0", "ours_gt/seed0", "ours_gt_on_learned/seed0"]
    noise, gt, gt_on_learned = cells  # trained on: the noise model, ground truth, (Ours (GT)'s weights)
    assert (noise.experiment.detector, gt.experiment.detector, gt_on_learned.experiment.detector) == (
        "noisy:n.json", "gt", "gt"
    )  # fmt: skip
    tested = [evaluated_detector(c, detectors) for c in cells]
    assert tested == ["learned:d.pt", "gt", "learned:d.pt"] and gt_on_learned.frames == 0
    assert "ours_noise_trained" not in {c.row.name for c in plan_cells(ReproduceConfig(detector="learned:d.pt"))}
    with pytest.raises(ValueError, match="reproduce.noise_model: rows ours_noise_trained need a noise model"):
        ReproduceConfig(only=("ours_noise_trained",), detector="learned:d.pt")
    with pytest.raises(ValueError, match="reproduce.noise_model must be noisy:PATH"):
        ReproduceConfig(noise_model="n.json")
    with pytest.raises(ValueError, match="unknown row 'ours_best'.*ours_gt"):
        ReproduceConfig(only=("ours_best",))
    with pytest.raises(ValueError, match="reproduce.episodes"):
        ReproduceConfig(episodes=0)


def test_a_cell_trains_on_a_cluster_whose_evaluator_keeps_pace_on_the_validation_scenes(tmp_path):
    config = ReproduceConfig(only=("ours_grid",), run_dir=str(tmp_path), budget_frames=1000, evaluations=4)
    cell = plan_cells(config)[0]
    cluster = cell_cluster(config, cell)
    assert cluster.run_dir == str(tmp_path / "cells/ours_grid/seed0") and cluster.validation
    # the evaluator's validation points choose the reported weights: an equal share, not the cluster's nice 10
    assert (cluster.eval_nice, cluster.eval_every_frames) == (0, 250)
    assert cell_cluster(ReproduceConfig(only=("ours_grid",), eval_nice=5), cell).eval_nice == 5
    with pytest.raises(ValueError, match="reproduce.eval_nice must be in 0..19, got -1"):
        ReproduceConfig(eval_nice=-1)


def test_a_noise_trained_row_labels_with_the_detector_only_the_scenes_it_is_evaluated_on(tmp_path, monkeypatch):
    """It trains on the noise model: its validation scenes (weights chosen there) need no detector pass."""
    from ctxnav.experiment import ExperimentConfig
    from ctxnav.services import reproduce

    labelled = []
    monkeypatch.setattr(reproduce, "precompute_features", lambda scenes, *a, **k: 0)
    monkeypatch.setattr(reproduce, "precompute_detections", lambda scenes, *a, **k: labelled.extend(scenes) or 0)
    config = ReproduceConfig(
        only=("ours_noise_trained",), rooms=("bathroom",), detector="learned:d.pt", noise_model="noisy:n.json",
        run_dir=str(tmp_path),
    )  # fmt: skip
    reproduce.PlanRunner(config, ExperimentConfig(), "test")._precompute_inputs()
    indices = {index for _, index in labelled}
    assert indices == set(range(10)) | set(range(25, 30))  # the known scenes (train) and the test scenes


def test_the_bootstrap_interval_on_known_data():
    rng = np.random.default_rng(1)
    n = 4000
    rooms = np.repeat(np.array(["kitchen", "bedroom"]), n)
    values = np.concatenate([rng.random(n) < 0.3, rng.random(n) < 0.6]).astype(float)
    lo, hi = bootstrap_average(rooms, values, resamples=4000)
    mean = (values[:n].mean() + values[n:].mean()) / 2
    se = np.sqrt(values[:n].var() / n + values[n:].var() / n) / 2  # the Average of two room means
    assert lo < mean < hi and lo < 0.45 < hi
    assert (hi - lo) == pytest.approx(2 * 1.96 * se, rel=0.1)
    assert bootstrap_average(rooms, values, seed=5) == bootstrap_average(rooms, values, seed=5)  # fixed by seed
    assert bootstrap_average(np.array(["a"] * 3), np.ones(3)) == (1.0, 1.0)


def episodes_of(rooms: dict[str, float], n: int, seed: int) -> list[EpisodeStats]:
    """n episodes per room type with the given success rates (SPL 0.5 per success)."""
    rng = np.random.default_rng(seed)
    out = []
    for room, rate in rooms.items():
        for k in range(n):
            ok = rng.random() < rate
            outcome = SUCCESS if ok else (LOST_FAILURE if k % 2 else DONE_FAILURE)
            out.append(EpisodeStats(f"{room}_025", room, "Bowl", outcome, 20, 10, 0.5 if ok else 0.0, 0.0))
    return out


def fake_result(folder: Path, label: str, rooms: dict[str, float], seed: int = 0, detector: str = "gt") -> None:
    played = {split: {"done": episodes_of(rooms, 200, seed + k)} for k, split in enumerate(
        ("known_scenes_known_targets", "unseen_scenes_known_targets"))}  # fmt: skip
    results = {split: {mode: summarize(stats) for mode, stats in modes.items()} for split, modes in played.items()}
    record = {"label": label, "seed": seed, "results": results, "budget_frames": 1000, "eval_detector": detector}
    write_result(folder, record, played)


def test_episodes_keep_their_scene_and_target_and_older_files_still_read(tmp_path):
    fake_result(tmp_path / "new", "Ours (GT)", {"kitchen": 0.5, "bedroom": 0.5})
    episodes = read_episodes(tmp_path / "new", "unseen_scenes_known_targets", "done")
    assert set(episodes.scenes) == {"kitchen_025", "bedroom_025"} and set(episodes.targets) == {"Bowl"}
    assert len(episodes.scenes) == len(episodes.targets) == len(episodes.rooms) == 400
    with np.load(tmp_path / "new" / EPISODES_FILE, allow_pickle=False) as data:  # as results were written before
        older = {k: data[k] for k in data.files if not k.endswith(("__scenes", "__targets"))}
    np.savez_compressed(tmp_path / "new" / EPISODES_FILE, **older)
    episodes = read_episodes(tmp_path / "new", "unseen_scenes_known_targets", "done")
    assert episodes.scenes is None and episodes.targets is None and len(episodes.rooms) == 400


def test_the_report_renders_with_missing_cells_and_checks_the_orderings(tmp_path):
    run = tmp_path / "run"
    fake_result(run / "cells/ours_gt/seed0", "Ours (GT)", {"kitchen": 0.8, "bedroom": 0.6})
    fake_result(run / "cells/ours_gt/seed1", "Ours (GT)", {"kitchen": 0.7, "bedroom": 0.7}, seed=1)
    fake_result(run / "cells/baseline/seed0", "Baseline", {"kitchen": 0.2, "bedroom": 0.1})
    fake_result(run / "cells/ours_gt_lstm/seed0", "Ours (LSTM_3layers)", {"kitchen": 0.75, "bedroom": 0.7})
    fake_result(run / "external/detector", "Ours (learned detector; ours)", {"kitchen": 0.5})  # another command's row
    (run / "cells/gcn/seed0").mkdir(parents=True)
    (run / "cells/gcn/seed0" / RESULT_FILE).write_text("{not json")  # a cell that broke: skipped, not fatal
    assert len(find_results(run)) == 5
    assert read_episodes(run / "cells/baseline/seed0", "unseen_scenes_known_targets", "no_done") is None
    text = render_report(run, tmp_path / "docs" / "results.md")
    table = text.split("### Unknown scenes & known objects")[1].split("###")[0]
    ours = next(line for line in table.splitlines() if line.startswith("| Ours (GT) |"))
    cells = [c.strip() for c in ours.split("|")[1:-1]]
    # kitchen SPL and success (the paper's in parentheses), living room not run here, our Average over 2 rooms
    assert cells[1].endswith("(20.0)") and cells[2].endswith("(58.5)") and cells[3] == "– (17.6)"
    assert 65 < float(cells[10].split()[0]) < 75 and "2 (success" in cells[13] and "over 2 room type(s)" in cells[13]
    assert "| GCN | – (5.4) |" in table and "not run" in table  # the paper's row without ours
    assert "Ours (learned detector; ours)" in table
    assert "| Ours (GT) above Baseline by >= 20 points" in text and "holds" in text and "not run" in text
    baseline_gap = next(line for line in text.splitlines() if "above Baseline" in line)
    assert baseline_gap.endswith("| holds |")
    lstm = next(line for line in text.splitlines() if "above three LSTM layers" in line)
    assert "vs Ours (LSTM_3layers) 7" in lstm and lstm.endswith("| does not hold |")  # drawn at 72.5%, Ours (GT) 70
    assert "## Failure types" in text and "## How each cell was run" in text


def test_the_noise_model_claim_sets_noise_training_against_ground_truth_training(tmp_path):
    run = tmp_path / "run"
    fake_result(run / "cells/ours/seed0", "Ours", {"kitchen": 0.5})
    fake_result(run / "cells/ours_noise_trained/seed0", "Ours (noise-model training; ours)", {"kitchen": 0.45})
    tested = "Ours (GT) tested with the learned detector (ours)"
    fake_result(run / "cells/ours_gt_on_learned/seed0", tested, {"kitchen": 0.3})
    line = next(x for x in render_report(run, tmp_path / "results.md").splitlines() if "noise model beats" in x)
    assert "trained on ground truth, both tested with the learned detector" in line and line.endswith("| holds |")
    assert "trained with the learned detector 5" in line  # Ours, about 50%
    fake_result(run / "cells/ours_gt_on_learned/seed0", tested, {"kitchen": 0.6})
    line = next(x for x in render_report(run, tmp_path / "results.md").splitlines() if "noise model beats" in x)
    assert line.endswith("| does not hold |")


def test_results_of_two_learned_detectors_fill_the_paper_rows_with_the_one_named(tmp_path):
    run, old, new = tmp_path / "run", "learned:runs/old/detector.pt", "learned:runs/new/detector.pt"
    fake_result(run / "old/ours/seed0", "Ours", {"kitchen": 0.3}, detector=old)
    fake_result(run / "new/ours/seed0", "Ours", {"kitchen": 0.6}, detector=new)
    fake_result(run / "old/ours_no_context/seed0", "Ours (w/o context)", {"kitchen": 0.5}, detector=old)
    fake_result(run / "cells/ours_gt/seed0", "Ours (GT)", {"kitchen": 0.7})
    with pytest.raises(ValueError, match="2 learned detectors .*--detector learned:PATH"):
        render_report(run, tmp_path / "results.md")  # which detector Table I shows is never guessed
    with pytest.raises(ValueError, match="no result here was evaluated with it"):
        render_report(run, tmp_path / "results.md", detector="learned:runs/other.pt")
    text = render_report(run, tmp_path / "results.md", detector=new)
    assert "used `runs/new/detector.pt`" in text
    table = text.split("### Unknown scenes & known objects")[1].split("###")[0]
    paper_row = next(line for line in table.splitlines() if line.startswith("| Ours |"))
    other_row = next(line for line in table.splitlines() if line.startswith("| Ours [runs/old/detector.pt] |"))
    assert 55 < float(paper_row.split("|")[3].split()[0]) < 65  # the named detector's 60% (and the paper's figure)
    assert 25 < float(other_row.split("|")[3].split()[0]) < 35 and "(" not in other_row.split("|")[3]
    labels = [line.split(" | ")[0] for line in table.splitlines() if line.startswith("| ")]
    assert labels[-2:] == [  # after every row of the named detector, the other's in the plan's order
        "| Ours [runs/old/detector.pt]", "| Ours (w/o context) [runs/old/detector.pt]",
    ]  # fmt: skip
    cost = next(line for line in text.splitlines() if "A learned detector costs success" in line)
    assert "with ground truth vs 5" in cost  # Ours (GT) against the named detector's Ours (59.5%)


def test_the_discretisation_claim_sets_the_same_weights_side_by_side(tmp_path):
    """Ours (GT) at 0.5 m is taken over the seeds whose weights the finer rows evaluated, not over all
    of its seeds; with one finer row there is no verdict yet."""
    run = tmp_path / "run"
    fake_result(run / "cells/ours_gt/seed0", "Ours (GT)", {"kitchen": 0.8})
    fake_result(run / "cells/ours_gt/seed1", "Ours (GT)", {"kitchen": 0.4}, seed=1)  # the mean of both: 60%
    fake_result(run / "cells/ours_gt_025/seed0", "Ours (GT) @ 0.25m", {"kitchen": 0.7})

    def claim() -> str:
        return next(x for x in render_report(run, tmp_path / "results.md").splitlines() if "at finer steps" in x)

    line = claim()
    assert "(the same weights: seed 0); 0.1 m not run" in line and line.endswith("| partly run |")
    assert float(line.split("% at 0.5 m")[0].split("| ")[-1]) > 75  # seed 0 alone, not the 60% of both seeds
    fake_result(run / "cells/ours_gt_01/seed0", "Ours (GT) @ 0.1m", {"kitchen": 0.6})
    assert claim().endswith("| holds |")
    fake_result(run / "cells/ours_gt_01/seed0", "Ours (GT) @ 0.1m", {"kitchen": 0.9})
    assert claim().endswith("| does not hold |")


BUDGET = 100_000  # frames: long enough to be killed in the middle, short enough to finish after the resume
METRICS = 9300  # the cells' learner /metrics: off the main job's 9100, so a cluster running beside does not matter


def learned_frames() -> float:
    try:
        return scrape(METRICS).get("ctxnav_env_frames_total", 0.0)
    except OSError:
        return 0.0


def test_the_curves_tell_every_row_apart_past_the_palette():
    looks = [row_look(k) for k in range(2 * len(PALETTE))]
    assert len(set(looks)) == len(looks)  # colour alone repeats after len(PALETTE) rows; the dashes do not
    points = [{"frames": 0, "a": 0.0}, {"frames": 1e6, "a": 1.0}]

    def painted(dashed: bool) -> int:
        image = curve_image(points, "", (Line("a", "", (0, 0, 255), 2, dashed),), x_key="frames", x_unit=(1e6, "M"))
        return int(((image[..., 2] > 200) & (image[..., 0] < 80)).sum())

    solid, dashed = painted(False), painted(True)
    assert 0.3 * solid < dashed < 0.7 * solid  # about half the line is drawn


def test_a_cells_validation_curve_ends_on_its_final_weights_score(tmp_path):
    def figures(success: float) -> dict:
        return {"results": {VALIDATION: {"done": {"overall": {"success": success, "spl": success / 2}}}}}

    cell = tmp_path / "cells/ours_gt/seed0"
    (cell / "eval").mkdir(parents=True)
    periodic = [{"frames": 0, **figures(0.1)}, {"frames": 500, "results": {}}, {"frames": 650, **figures(0.4)}]
    (cell / "eval/results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in periodic))
    assert [f for f, _ in validation_points(cell)] == [0, 650]  # an evaluation without validation is no point
    (cell / OFFERED_FILE).write_text(json.dumps({"version": 9, "validation_spl": 0.3}))  # older cells: SPL only
    assert [f for f, _ in validation_points(cell)] == [0, 650]
    final = figures(0.6)["results"][VALIDATION]["done"]["overall"]
    (cell / OFFERED_FILE).write_text(json.dumps({"version": 9, "frames": 1000, "validation": final}))
    assert validation_points(cell)[-1] == (1000, final)
    (cell / OFFERED_FILE).write_text(json.dumps({"frames": 650, "validation": final}))  # the evaluator got there
    assert [f for f, _ in validation_points(cell)] == [0, 650] and validation_points(cell)[-1][1]["success"] == 0.4


@pytest.mark.cluster
def test_a_tiny_plan_runs_is_killed_mid_cell_and_resumes_to_the_same_report(tmp_path):
    run = tmp_path / "run"
    port = 7650
    command = [
        sys.executable, "-m", "ctxnav.services.cli", "reproduce", "--only", "random", "ours_grid",
        "--rooms", "bathroom", "--budget-frames", str(BUDGET), "--episodes", "2", "--evaluations", "2",
        "--run-dir", str(run), "--actors", "1", "--zenoh-port", str(port), "--metrics-port", str(METRICS),
        "--width", "160", "--height", "120", "--cache-dir", str(tmp_path / "cache"),
    ]  # fmt: skip
    cell = run / "cells/ours_grid/seed0"
    first = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 300
        while learned_frames() == 0:
            assert first.poll() is None and time.monotonic() < deadline, "the training cell never started learning"
            time.sleep(0.5)
        os.kill(first.pid, signal.SIGKILL)  # the launcher dies at once; its services get SIGTERM and checkpoint
        first.wait()
    finally:
        if first.poll() is None:
            first.kill()
    random_result = run / "cells/random/seed0" / RESULT_FILE
    assert random_result.exists() and not (cell / RESULT_FILE).exists()
    deadline = time.monotonic() + 60
    while CheckpointDir(cell / "checkpoints").latest(resumable=True) is None:
        assert time.monotonic() < deadline, "the learner left no checkpoint when its launcher was killed"
        time.sleep(0.5)
    frames_at_kill = CheckpointDir(cell / "checkpoints").latest(resumable=True)[0].frames
    assert 0 < frames_at_kill < BUDGET
    random_written = random_result.stat().st_mtime_ns
    second = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    log = second.stderr
    assert "cell 1 of 2 (random/seed0): done already" in log
    resumed = int(log.split("training ours_grid (ours, not the paper's) from ")[1].split(" of")[0].replace(",", ""))
    assert resumed >= frames_at_kill and random_result.stat().st_mtime_ns == random_written
    assert "resumed from" in (cell / "logs/learner.log").read_text()
    assert (cell / RESULT_FILE).exists() and (run / "results.md").exists()
    # its final evaluation kept each split and mode as it finished (a kill there loses at most one)
    assert len(list((cell / "final/runs").glob("*.json"))) == 6
    assert json.loads((cell / RESULT_FILE).read_text())["eval_runs_resumed"] == 0
    offered = json.loads((cell / OFFERED_FILE).read_text())  # the final weights' validation point, for the curves
    assert offered["frames"] >= BUDGET and 0 <= offered["validation"]["success"] <= 1
    report = subprocess.run(
        [*command[:3], "reproduce", "--report", "--run-dir", str(run), "--report-out", str(tmp_path / "results.md"),
         "--notes", str(tmp_path / "no-notes.md")],  # the repository's notes are docs/results.md's
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert report.returncode == 0, report.stderr[-2000:]
    assert (tmp_path / "results.md").read_text() == (run / "results.md").read_text()
    assert "ours_grid (ours, not the paper's)" in (run / "results.md").read_text()
    third = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)  # all done: nothing to run
    assert third.returncode == 0 and "cell 2 of 2 (ours_grid/seed0): done already" in third.stderr


def test_the_broad_rooms_claim_is_checked_for_the_paper_rows_and_for_the_grid_only_pair(tmp_path):
    run = tmp_path / "run"
    rooms = {"living_room": 0.6, "bedroom": 0.5, "kitchen": 0.2}
    fake_result(run / "cells/ours_grid/seed0", "ours_grid (ours, not the paper's)", rooms)
    below = {"living_room": 0.4, "bedroom": 0.3, "kitchen": 0.9}  # below in the broad rooms only
    fake_result(run / "cells/ours_grid_no_context/seed0", "ours_grid w/o context (ours)", below)

    def claims() -> list[str]:
        return [x for x in render_report(run, tmp_path / "results.md").splitlines() if "in the broad rooms" in x]

    paper, grid, semantic = claims()
    assert paper.endswith("| not run |") and "grid-only" in grid and grid.endswith("| holds |")
    assert "semantic embedding" in semantic and semantic.endswith("| not run |")
    fake_result(run / "cells/ours_grid_semantic/seed0", "ours_grid, semantic embedding (ours)", below)
    assert claims()[2].endswith("| does not hold |")
    assert "living room" in grid and "bedroom" in grid and "kitchen" not in grid.split("|")[2]
    fake_result(run / "cells/ours_grid_no_context/seed0", "ours_grid w/o context (ours)", {**below, "living_room": 0.8})
    assert claims()[1].endswith("| does not hold |")
