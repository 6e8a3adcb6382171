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


def test_precompute_fills_the_cache(tmp_path):
    out = ctxnav(
        "precompute",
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
    assert "precompute:" in out.stderr and "ETA" in out.stderr  # progress line
    assert len(list(tmp_path.glob("bathroom_005-*.npz"))) == 1
