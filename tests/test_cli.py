import json
import subprocess
import sys

import cv2


def ctxnav(*args, check=True):
    return subprocess.run(
        [sys.executable, "-m", "ctxnav.services.cli", *args], capture_output=True, text=True, check=check, timeout=300
    )


def test_classes_json_lists_the_table():
    rows = json.loads(ctxnav("classes", "--json").stdout)
    assert len(rows) >= 100
    toaster = next(r for r in rows if r["name"] == "Toaster")
    assert "CounterTop" in toaster["support"] and "kitchen" in toaster["rooms"]


def test_scene_preview_image_and_summary(tmp_path):
    image = tmp_path / "out.png"
    out = ctxnav(
        "scene",
        "--room",
        "bathroom",
        "--index",
        "3",
        "--image",
        str(image),
        "--json",
        "--width",
        "160",
        "--height",
        "120",
        "--cache-dir",
        str(tmp_path / "cache"),
    )
    summary = json.loads(out.stdout)
    assert summary["scene"] == "bathroom_003" and summary["states"] == summary["reachable_positions"] * 24
    assert "Toilet" in summary["classes_present"] and len(summary["objects"]) >= 10
    assert set(summary["targets"]) == {"known", "unseen"}
    assert summary["targets"]["known"]["available"]
    picture = cv2.imread(str(image))
    assert picture is not None and picture.shape[1] > picture.shape[0]
    # the picture is not blank: the map and the views have many colours
    assert len({tuple(px) for px in picture.reshape(-1, 3)[::37]}) > 50


def test_bad_values_are_named():
    out = ctxnav("scene", "--room", "garage", "--index", "1", check=False)
    assert out.returncode == 2 and "invalid choice: 'garage'" in out.stderr and "kitchen" in out.stderr
    out = ctxnav("scene", "--room", "kitchen", "--index", "-4", check=False)
    assert out.returncode == 2 and "scene index must be >= 0, got -4" in out.stderr
    out = ctxnav("scene", "--room", "kitchen", "--index", "1", "--width", "3", "--cache-dir", "none", check=False)
    assert out.returncode == 2 and "render.width/height" in out.stderr


def test_precompute_fills_the_cache_with_boxes_and_features(tmp_path):
    out = ctxnav(
        "precompute",
        "--features",
        "--rooms",
        "bathroom",
        "--indices",
        "5",
        "--workers",
        "1",
        "--width",
        "96",
        "--height",
        "72",
        "--cache-dir",
        str(tmp_path),
    )
    assert "1 scenes" in out.stdout and "1 rendered" in out.stdout
    assert "precompute:" in out.stderr and "features:" in out.stderr and "ETA" in out.stderr  # progress lines
    assert "CNN features of 1 scenes: 1 computed" in out.stdout
    assert len(list(tmp_path.glob("bathroom_005-features-*.npz"))) == 1
    assert len(list(tmp_path.glob("bathroom_005-*.npz"))) == 2


def _train(tmp_path, model, frames, *extra):
    run = tmp_path / model
    out = ctxnav(
        "train",
        "--local",
        "--model",
        model,
        "--rooms",
        "bathroom",
        "--indices",
        "1",
        "--targets",
        "Sink,LightSwitch",
        "--frames",
        str(frames),
        "--width",
        "96",
        "--height",
        "72",
        "--cache-dir",
        str(tmp_path / "cache"),
        "--run-dir",
        str(run),
        "--eval-episodes",
        "3",
        "--log-interval",
        "0",
        *extra,
    )
    return run, out


def test_train_local_writes_curve_model_and_evaluation(tmp_path):
    from ctxnav.learning.checkpoint import CheckpointDir

    run, out = _train(tmp_path, "ours_grid", 4000)
    assert "frames " in out.stderr and " fps | episodes " in out.stderr  # the progress line
    assert "final evaluation (6 episodes" in out.stdout
    curve = [json.loads(line) for line in (run / "curve.jsonl").read_text().splitlines()]
    assert curve[-1]["frames"] >= 4000 and {"success", "spl", "fps", "loss", "entropy"} <= set(curve[-1])
    final = json.loads((run / "final_eval.json").read_text())
    assert final["overall"]["episodes"] == 6 and set(final["rooms"]) == {"bathroom"}
    checkpoint, path = CheckpointDir(run / "checkpoints").latest(resumable=True)  # the one checkpoint format
    state = checkpoint.model
    assert "policy.weight" in state and json.loads((run / "config.json").read_text())["model"]["name"] == "ours_grid"
    assert checkpoint.frames == curve[-1]["frames"] and f"weights in {path}" in out.stdout

    # what `ctxnav train` wrote, `ctxnav eval` evaluates (here by the run's checkpoint folder; a file as well:
    # tests/test_checkpoint.py)
    evaluated = ctxnav(
        "eval",
        "--checkpoint",
        str(run / "checkpoints"),
        "--episodes",
        "1",
        "--out-dir",
        str(run / "eval"),
        "--splits",
        "known_scenes_known_targets",  # the train scene only: no test scene to render here
    )
    assert f"ours_grid, weights version {checkpoint.version} ({checkpoint.frames} frames)" in evaluated.stdout
    assert "| known scenes known targets | ours_grid |" in evaluated.stdout


def test_eval_refuses_what_is_not_a_checkpoint_by_name(tmp_path):
    import torch

    bare = tmp_path / "model.pt"
    torch.save(torch.nn.Linear(2, 1).state_dict(), bare)  # what `train --local` once wrote
    out = ctxnav("eval", "--checkpoint", str(bare), check=False)
    assert (
        out.returncode != 0 and f"{bare} is not a ctxnav checkpoint" in out.stderr and "bare state dict" in out.stderr
    )
    out = ctxnav("eval", "--checkpoint", str(tmp_path), check=False)
    assert out.returncode != 0 and "no readable checkpoint" in out.stderr


def test_train_local_with_the_visual_branch_uses_cnn_features(tmp_path):
    run, out = _train(tmp_path, "ours", 400, "--feature-size", "64")  # a 64x64 input: a tenth of the time of 224
    assert "features bathroom_001" in out.stderr  # features computed once per state, with progress
    assert list((tmp_path / "cache").glob("bathroom_001-features-*.npz"))
    assert json.loads((run / "final_eval.json").read_text())["overall"]["episodes"] == 6


def test_train_rejects_unknown_names():
    out = ctxnav("train", "--local", "--model", "resnet", "--cache-dir", "none", check=False)
    assert out.returncode == 2 and "unknown model 'resnet'" in out.stderr
    out = ctxnav("train", "--local", "--targets", "Spaceship", "--cache-dir", "none", check=False)
    assert out.returncode == 2 and "unknown object class 'Spaceship'" in out.stderr


def test_the_main_job_trains_160_scenes_per_room_type_unless_told():
    from ctxnav.services.cli import _experiment, build_parser, main_job_experiment

    def experiment(*flags: str):
        return _experiment(build_parser("cluster").parse_args(["cluster", *flags]), main_job_experiment())

    assert experiment().splits.train_scenes == 160 and len(experiment().scene_ids()) == 640
    assert experiment("--train-scenes", "10").scene_ids()[:10] == [("kitchen", i) for i in range(10)]
    assert experiment("--train-scenes", "25").scene_ids()[20:25] == [("kitchen", i) for i in range(30, 35)]
