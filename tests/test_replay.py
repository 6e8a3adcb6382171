"""Recorded evaluation episodes: the same episodes `ctxnav eval` scores, watched in the browser and
exported as videos (`ctxnav replay`, the /watch page). The policy is the random one: it needs no
training, and its episodes are short (it says Done by chance)."""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import cv2
import imageio.v3 as iio
import pytest

from ctxnav.config import from_dict, load_config_file, to_dict
from ctxnav.evaluation import EvalConfig, EvaluationSuite, RunStore, evaluation_key
from ctxnav.experiment import ExperimentConfig, make_model
from ctxnav.learning.checkpoint import Checkpoint, read_checkpoint, write_checkpoint
from ctxnav.models.policies import ModelConfig
from ctxnav.replay import RecordedEpisode, Recording, record_checkpoint
from ctxnav.world.task import DONE_FAILURE
from tests.test_play import UNSEEN, Pages, browser, ctxnav, small_config

UNSEEN_TARGETS = "unseen_scenes_unseen_targets"

__all__ = ["browser"]  # the fixture, shared with tests/test_play.py


def frame_count(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.read()[0]:
        count += 1
    capture.release()
    return count


def random_checkpoint(config: Path, path: Path, version: int) -> Path:
    """A checkpoint of the random policy for the runs of `config` (an ExperimentConfig file)."""
    experiment = replace(load_config_file(ExperimentConfig, config), model=ModelConfig(name="random"))
    checkpoint = Checkpoint(to_dict(experiment), make_model(experiment).state_dict(), version, 100 * version)
    return write_checkpoint(path, checkpoint)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A runs folder with a run's checkpoint and a recording of its episodes on the unseen scenes."""
    folder = tmp_path_factory.mktemp("replay")
    config = small_config(folder)
    checkpoint = random_checkpoint(config, folder / "runs" / "r1" / "checkpoints" / "checkpoint-0000000001.pt", 1)
    recording = folder / "runs" / "replays" / "r1"
    out = ctxnav(
        "replay", "--checkpoint", str(checkpoint), "--out-dir", str(recording), "--splits", UNSEEN,
        "--done-modes", "done", "--episodes", "2", "--cache-dir", "none", "--list",
    )  # fmt: skip
    assert len(out.stdout.splitlines()) == 16  # 2 scenes x 4 targets x 2 episodes
    return folder, config, checkpoint, recording


def test_two_evaluation_workers_play_the_episodes_that_one_plays(run, tmp_path, monkeypatch):
    """The reproduction's final evaluation plays its split-and-mode runs on every core: the figures, the
    episodes (in the order they ended) and the pictures must be those of one process."""
    _, _, path, _ = run
    checkpoint = read_checkpoint(path)
    experiment = from_dict(ExperimentConfig, checkpoint.config)
    model = make_model(experiment)
    model.load_state_dict(checkpoint.model)
    runs = {}
    for workers in (1, 2):
        config = EvalConfig(episodes_per_pair=2, splits=(UNSEEN, UNSEEN_TARGETS), workers=workers, pictures=1)
        played = {}
        parts = RunStore(tmp_path / f"runs{workers}", evaluation_key(model, experiment, config))
        results = EvaluationSuite(experiment, config).evaluate(
            model, tmp_path / f"w{workers}", played=played, parts=parts
        )
        runs[workers] = results, played
    assert runs[1][0] == runs[2][0]
    assert runs[1][1] == runs[2][1] and len(runs[2][1][UNSEEN_TARGETS]["no_done"]) > 0
    pictures = {w: {p.name: p.read_bytes() for p in (tmp_path / f"w{w}").iterdir()} for w in (1, 2)}
    assert pictures[1] == pictures[2] and len(pictures[2]) >= 4  # a trajectory map per split and mode at least
    # the workers' runs were saved as each came back: evaluated again, nothing is played
    saved = sorted(p.name for p in (tmp_path / "runs2").iterdir())
    assert saved == sorted(p.name for p in (tmp_path / "runs1").iterdir()) and len(saved) == 4
    monkeypatch.setattr(EvaluationSuite, "_in_workers", lambda *a: pytest.fail("played again"))
    assert EvaluationSuite(experiment, config).evaluate(model, parts=parts) == runs[2][0]


def test_a_killed_evaluation_goes_on_from_its_finished_runs(run, tmp_path, monkeypatch, caplog):
    """The reproduction's final evaluation keeps each finished split and mode: killed in its second run,
    started again it plays only the other three, to the figures of an uninterrupted evaluation; a run
    saved for other settings, or unreadable, is played again."""
    _, _, path, _ = run
    checkpoint = read_checkpoint(path)
    experiment = from_dict(ExperimentConfig, checkpoint.config)
    model = make_model(experiment)
    config = EvalConfig(episodes_per_pair=2, splits=(UNSEEN, UNSEEN_TARGETS))
    whole_played = {}
    whole = EvaluationSuite(experiment, config).evaluate(model, played=whole_played)
    folder = tmp_path / "runs"

    def store(settings: EvalConfig) -> RunStore:
        return RunStore(folder, evaluation_key(model, experiment, settings))

    original = EvaluationSuite._play
    plays = []

    def killed_in_the_second(self, *args, **kwargs):
        plays.append(args[1:3])
        if len(plays) == 2:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(EvaluationSuite, "_play", killed_in_the_second)
    with pytest.raises(KeyboardInterrupt):
        EvaluationSuite(experiment, config).evaluate(model, parts=store(config))
    assert len(list(folder.glob("*.json"))) == 1
    monkeypatch.setattr(EvaluationSuite, "_play", lambda self, *a, **k: plays.append(a[1:3]) or original(self, *a, **k))
    plays.clear()
    parts = store(config)
    played = {}
    assert EvaluationSuite(experiment, config).evaluate(model, played=played, parts=parts) == whole
    assert played == whole_played and len(plays) == 3 and parts.loaded == 1
    plays.clear()
    assert EvaluationSuite(experiment, config).evaluate(model, parts=parts) == whole and plays == []  # all saved

    other = replace(config, seed=1)  # other episodes: nothing saved may stand in for them
    plays.clear()
    with caplog.at_level("WARNING"):
        EvaluationSuite(experiment, other).evaluate(model, parts=store(other))
    assert len(plays) == 4 and "saved for other weights or settings" in caplog.text
    next(folder.glob("*.json")).write_text("{not json")
    plays.clear()
    with caplog.at_level("WARNING"):
        EvaluationSuite(experiment, other).evaluate(model, parts=store(other))
    assert len(plays) == 1 and "ignoring saved evaluation run" in caplog.text


def test_a_recording_holds_the_episodes_that_ctxnav_eval_scores(run):
    folder, _, path, _ = run
    checkpoint = read_checkpoint(path)
    eval_config = EvalConfig(episodes_per_pair=2, splits=(UNSEEN,), done_modes=(True, False))
    recording = Recording(record_checkpoint(checkpoint, str(path), folder / "both-modes", eval_config))
    experiment = from_dict(ExperimentConfig, checkpoint.config)
    model = make_model(experiment)
    model.load_state_dict(checkpoint.model)
    played = {}
    EvaluationSuite(experiment, eval_config).evaluate(model, played=played)
    key = ("scene", "target", "outcome", "steps", "shortest", "spl")
    for mode in ("done", "no_done"):
        recorded = [tuple(r[k] for k in key) for r in recording.episodes if r["mode"] == mode]
        evaluated = [tuple(getattr(e, k) for k in key) for e in played[UNSEEN][mode]]  # in the order they ended
        assert sorted(recorded) == sorted(evaluated)
        assert len(recorded) == 16 and len({r[2] for r in recorded}) > 1  # outcomes of more than one kind
    for number in (0, len(recording.episodes) - 1):  # the actions replay to the recorded states and outcome
        replayed = recording.replayed(number)
        record = replayed.record
        task = replace(experiment.task, max_steps=eval_config.max_steps, done_signal=record["mode"] == "done")
        episode = RecordedEpisode(replayed.scene, replayed.target_map, record["start"], task)
        for action in record["actions"]:
            episode.step(action)
        assert episode.states == record["states"] and episode.outcome == record["outcome"]
        assert len(record["states"]) == record["steps"] + 1


def test_the_command_line_exports_an_episode_as_mp4_and_gif(run, tmp_path):
    _, _, _, recording = run
    video = tmp_path / "episode.mp4"
    out = ctxnav("replay", "--recording", str(recording), "--outcome", DONE_FAILURE, "--video", str(video))
    number = int(out.stdout.split("episode ")[1].split()[0])
    steps = Recording(recording).episode(number)["steps"]
    assert Recording(recording).episode(number)["outcome"] == DONE_FAILURE
    assert frame_count(video) == steps + 1 and f"{steps + 1} frames" in out.stdout
    gif = tmp_path / "episode.gif"
    ctxnav("replay", "--recording", str(recording), "--outcome", DONE_FAILURE, "--video", str(gif))
    assert len(iio.imread(gif, index=None)) == steps + 1


@pytest.fixture(scope="module")
def watch(run):
    folder, config, _, _ = run
    pages = Pages(folder, config, folder / "runs", folder / "runs" / "human")
    yield pages
    pages.stop()


def test_the_viewer_steps_through_an_episode_and_exports_its_video(browser, run, watch, tmp_path):
    _, _, _, recording = run
    episodes = Recording(recording).episodes
    number = max(range(len(episodes)), key=lambda n: episodes[n]["steps"])  # the longest, to step through
    steps = episodes[number]["steps"]
    page = browser.new_page()
    page.set_default_timeout(120_000)  # a busy 2-core CI machine renders slowly
    page.goto(watch.url + "/watch")
    page.wait_for_selector("#recording option[value='replays/r1']", state="attached")
    page.select_option("#recording", "replays/r1")
    page.wait_for_selector(f"#episodes option[value='{number}']", state="attached")
    page.select_option("#room", "bathroom")
    page.select_option("#episodes", str(number))
    assert page.text_content("#step-label") == f"step 0 / {steps}"
    sources = []
    for t in range(1, min(steps, 4) + 1):
        page.click("#next")
        assert page.text_content("#step-label") == f"step {t} / {steps}"
        page.wait_for_function("document.querySelector('#frame').complete")
        assert page.evaluate("document.querySelector('#frame').naturalWidth") > 300
        sources.append(page.get_attribute("#frame", "src"))
    assert len(set(sources)) == len(sources) and sources[-1].endswith(f"step={min(steps, 4)}")
    page.click("#last")
    assert page.text_content("#step-label") == f"step {steps} / {steps}"
    with page.expect_download() as download:
        page.click("#export-mp4")
    video = tmp_path / "export.mp4"
    download.value.save_as(video)
    assert frame_count(video) == steps + 1
    page.close()


def test_the_viewer_records_a_checkpoint_and_follows_a_run_live(run, watch):
    folder, config, checkpoint, _ = run

    def until_ready(request) -> dict:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            status, state = request()
            assert status == 200 and state["state"] in ("running", "busy", "ready"), state
            if state["state"] == "ready":
                return state
            time.sleep(0.5)
        raise AssertionError("the recording did not finish")

    body = {"checkpoint": "r1/checkpoints/checkpoint-0000000001.pt", "split": UNSEEN, "mode": "no_done"}
    made = until_ready(lambda: watch.post("/api/watch/record", body))
    status, listing = watch.get(f"/api/watch/episodes?rec={made['recording']}")
    assert status == 200 and {e["mode"] for e in json.loads(listing)["episodes"]} == {"no_done"}
    assert (
        watch.post("/api/watch/record", {**body, "checkpoint": "../r1/checkpoints/checkpoint-0000000001.pt"})[0] == 404
    )

    def live():
        status, text = watch.get(f"/api/watch/live?run=r1/checkpoints&split={UNSEEN}")
        return status, json.loads(text)

    first = until_ready(live)
    random_checkpoint(config, checkpoint.parent / "checkpoint-0000000002.pt", 2)  # the learner saved newer weights
    second = until_ready(live)
    assert second["checkpoint"] == "checkpoint-0000000002.pt" and second["recording"] != first["recording"]
    status, listing = watch.get(f"/api/watch/episodes?rec={second['recording']}")
    assert json.loads(listing)["version"] == 2
    assert watch.get("/api/watch/live?run=../../")[0] == 404
