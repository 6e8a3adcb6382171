"""`ctxnav play` in a real browser: a person's episodes played with the keys, recorded, and made the Human row.

The server is a real `ctxnav play` process; the page is driven in Debian's Chromium by Playwright
(deploy/run-tests.sh installs the browser as root). The episodes are small: two bathroom test scenes
rendered at 160x120.
"""

from __future__ import annotations

import json
import subprocess
import sys
import urllib.error
import urllib.request
from dataclasses import replace
from pathlib import Path

import pytest

from ctxnav.config import load_config_file
from ctxnav.evaluation import EvalConfig, EvaluationSuite
from ctxnav.experiment import ExperimentConfig
from ctxnav.human import KEYS, PlayConfig, PlayEpisodes
from ctxnav.reproduce.report import collect, figures
from ctxnav.reproduce.results import read_episodes
from ctxnav.world.navigation import ACTIONS, DONE
from ctxnav.world.rooms import Splits
from ctxnav.world.task import DONE_FAILURE, SUCCESS
from tests.helpers import require_program

UNSEEN = "unseen_scenes_known_targets"
SMALL = {  # an ExperimentConfig file: two bathroom test scenes, small renders, the committed embedding
    "room_types": ["bathroom"],
    "splits": {"test": [25, 27]},
    "embedding": {"name": "semantic"},
    "world": {"render": {"width": 160, "height": 120}},
}
PLAYWRIGHT_KEYS = {" ": "Space"}  # KeyboardEvent.key -> the name Playwright presses


def ctxnav(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ctxnav.services.cli", *args], capture_output=True, text=True, timeout=300, check=True
    )


class Pages:
    """A `ctxnav play` process on a free port of 127.0.0.1."""

    def __init__(self, folder: Path, config: Path, runs: Path, out: Path) -> None:
        command = [
            sys.executable, "-m", "ctxnav.services.cli", "play", "--port", "0", "--config", str(config),
            "--runs-dir", str(runs), "--out-dir", str(out), "--cache-dir", "none",
        ]  # fmt: skip
        self.log = folder / "pages.log"
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL)
        line = self.proc.stdout.readline().decode()
        if "http://" not in line:
            self.stop()
            raise AssertionError(f"ctxnav play did not start: {line!r}\n{self.log.read_text()[-3000:]}")
        self.url = line.split()[2].rstrip("/")

    def get(self, path: str) -> tuple[int, bytes]:
        return self.request(path)

    def post(self, path: str, body: object) -> tuple[int, dict]:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        status, text = self.request(path, data)
        return status, json.loads(text)

    def request(self, path: str, data: bytes | None = None) -> tuple[int, bytes]:
        try:
            with urllib.request.urlopen(urllib.request.Request(self.url + path, data=data), timeout=120) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as e:
            return e.code, e.read()

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=30)
        self.proc.stdout.close()


def small_config(folder: Path) -> Path:
    path = folder / "experiment.json"
    path.write_text(json.dumps(SMALL))
    return path


@pytest.fixture(scope="module")
def browser():
    """Headless Chromium, Debian's, driven by Playwright (which downloads no browser here)."""
    executable = require_program("chromium", "no chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def play_setup(tmp_path_factory):
    folder = tmp_path_factory.mktemp("play")
    config = small_config(folder)
    pages = Pages(folder, config, folder / "runs", folder / "runs" / "human")
    yield pages, folder, config
    pages.stop()


def shortest_actions(episode) -> list[int]:
    """A shortest path to success computed here: down the BFS distances to a visible state, then Done."""
    distance, transitions = episode.target_map.distance, episode.scene.graph.transitions
    state, actions = episode.start, []
    while distance[state] > 0:
        action = min(
            (a for a in range(len(ACTIONS)) if a != DONE and distance[transitions[state, a]] >= 0),
            key=lambda a: distance[transitions[state, a]],
        )
        actions.append(action)
        state = int(transitions[state, action])
    return [*actions, DONE]


def press(page, action: int) -> None:
    key = next(k for k, name in KEYS.items() if name == ACTIONS[action])
    page.keyboard.press(PLAYWRIGHT_KEYS.get(key, key))


def last_record(folder: Path) -> dict:
    return json.loads((folder / "runs" / "human" / "episodes.jsonl").read_text().splitlines()[-1])


def test_a_person_plays_to_success_then_a_done_failure_and_makes_the_human_row(browser, play_setup, tmp_path):
    pages, folder, config = play_setup
    page = browser.new_page()
    page.set_default_timeout(120_000)  # a busy 2-core CI machine renders slowly
    page.goto(pages.url + "/")
    page.fill("#player", "tester")
    page.select_option("#split", UNSEEN)
    page.select_option("#room", "bathroom")
    page.click("#start")
    page.wait_for_function("!document.querySelector('#game').hidden || document.querySelector('#error').textContent")
    assert page.text_content("#error") == "" and page.is_visible("#game")
    assert page.text_content("#steps") == "0" and page.is_hidden("#map")
    index = int(page.get_attribute("#game", "data-index"))
    experiment = load_config_file(ExperimentConfig, config)
    episode = PlayEpisodes(experiment, PlayConfig()).episodes(UNSEEN, "bathroom")[index]
    assert page.get_attribute("#game", "data-scene") == episode.scene.name
    assert page.text_content("#target") == episode.target_map.target
    path = shortest_actions(episode)
    assert len(path) == episode.shortest  # the path counts the Done, as SPL's shortest length does
    for action in path:
        press(page, action)
    page.wait_for_function("document.querySelector('#outcome').textContent === 'success'")
    assert page.text_content("#steps") == str(len(path))
    assert "SPL 1.000" in page.text_content("#summary")
    page.wait_for_function("document.querySelector('#view').complete")
    assert page.evaluate("document.querySelector('#view').naturalWidth") == 160  # the view, at the world's size
    record = last_record(folder)
    assert (record["player"], record["split"], record["index"], record["outcome"]) == ("tester", UNSEEN, index, SUCCESS)
    assert record["steps"] == record["shortest"] == len(path) and record["spl"] == 1.0
    assert record["actions"] == path and record["aids"] == []

    page.click("#next")  # the next episode this player has not played
    page.wait_for_function(f"document.querySelector('#game').dataset.index === '{index + 1}'")
    press(page, DONE)  # at the start the target is never in view: a done failure
    page.wait_for_function("document.querySelector('#outcome').textContent === 'done failure'")
    record = last_record(folder)
    assert (record["index"], record["outcome"], record["steps"], record["spl"]) == (index + 1, DONE_FAILURE, 1, 0.0)
    page.close()

    reproduce = tmp_path / "reproduce"
    out = ctxnav("play", "--report", "--out-dir", str(folder / "runs" / "human"), "--reproduce-dir", str(reproduce))
    assert "| unseen scenes known targets | Human | 50.0 | 50.0 | 50.0 | 50.0 |" in out.stdout, out.stdout
    assert "| unseen scenes known targets | bathroom | 2 | 50.0 | 50.0 | 50.0 | 0.0 |" in out.stdout, out.stdout
    (row,) = collect(reproduce)
    assert row.label == "Human"
    found = figures(row, UNSEEN, "done")
    assert found.rooms["bathroom"] == (50.0, 50.0) and found.failures["done_failure"] == 50.0
    assert len(read_episodes(reproduce / "human", UNSEEN, "done").rooms) == 2


def test_a_name_typed_while_the_options_load_is_kept(browser, play_setup):
    """A slow server must not blank the name: the page once restored the remembered (here: no) name after
    its options arrived, over what had been typed meanwhile, and Start then failed for want of a name."""
    pages, _, _ = play_setup
    page = browser.new_page()
    held = []
    page.route("**/api/play/options", lambda route: held.append(route))  # the request waits until released
    page.goto(pages.url + "/")
    while not held:
        page.wait_for_timeout(50)
    page.fill("#player", "tester")
    held[0].continue_()
    page.wait_for_selector(f"#split option[value='{UNSEEN}']", state="attached")
    assert page.input_value("#player") == "tester"
    page.close()


def test_bad_requests_get_a_4xx_and_the_server_keeps_serving(play_setup):
    pages, _, _ = play_setup
    start = {"player": "probe", "split": UNSEEN, "room": "bathroom"}
    status, game = pages.post("/api/play/start", start)
    assert status == 200
    assert pages.post(f"/api/play/{game['game']}/key", {"key": "x"})[0] == 400  # not a key of the game
    assert pages.post("/api/play/no-such-game/key", {"key": "w"})[0] == 404
    assert pages.post("/api/play/start", {**start, "split": "../../etc"})[0] == 400
    assert pages.post("/api/play/start", {**start, "room": "garage"})[0] == 400
    assert pages.post("/api/play/start", {**start, "player": "<script>"})[0] == 400
    assert pages.post("/api/play/start", b"not json")[0] == 400
    for path in (
        "/api/watch/episodes?rec=../../../etc",
        "/api/watch/frame?rec=/etc&episode=0&step=0",
        "/api/watch/video?rec=human&episode=99",
        "/static/../../pyproject.toml",
        "/static/%2e%2e/app.py",
    ):
        assert 400 <= pages.get(path)[0] < 500, path
    assert pages.get("/api/watch/frame?rec=x&episode=zero&step=0")[0] == 400
    status, body = pages.get("/")
    assert status == 200 and b"play.js" in body
    assert pages.post("/api/play/start", start)[0] == 200


def test_people_play_the_episodes_that_ctxnav_eval_lists(tmp_path):
    """One room type at a time, the same scenes, targets and starts as the evaluation of every room type."""
    experiment = replace(
        load_config_file(ExperimentConfig, small_config(tmp_path)),
        room_types=("bedroom", "bathroom"),
        splits=Splits(test=(25, 26)),
    )
    everything, _ = EvaluationSuite(experiment, EvalConfig(splits=(UNSEEN,))).episodes(UNSEEN, True)
    play = PlayEpisodes(experiment, PlayConfig())
    for room in experiment.room_types:
        mine = [(e.scene.name, e.target_map.target, e.start) for e in play.episodes(UNSEEN, room)]
        theirs = [(e.scene.name, e.target_map.target, e.start) for e in everything if e.scene.layout.room_type == room]
        assert mine == theirs and len(mine) >= 5
        game = play.game("p", UNSEEN, room, 0)
        assert game.episode.config.max_steps == 300 and game.episode.config.done_signal
    with pytest.raises(ValueError):
        play.episodes(UNSEEN, "kitchen")  # not a room type of the run
