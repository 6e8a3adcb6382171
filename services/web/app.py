"""The web pages of `ctxnav play`: people play the evaluation episodes (/) and anyone watches recorded
episodes and exports them as videos (/watch).

A Starlette app served by uvicorn; the pages are static files of this package (HTML, JS and CSS, no
build step) that talk to the JSON API below. Frames are rendered on demand from the scene (its boxes
from the scene cache), one request at a time under one lock: the process has one renderer. Requests
name episodes, recordings, checkpoints and runs by index or id, never by a path to open
(`catalogue`); anything unknown is a 404, anything malformed a 400, and the server keeps serving.

Play: POST /api/play/start {player, split, room} -> a game; POST /api/play/{game}/key {key}; GET
/api/play/{game}/frame (the view; ?aid=boxes draws boxes) and /map (an aid). A finished game is
recorded at once (`ctxnav.human`). Watch: GET /api/watch/sources, /episodes?rec=, /frame?rec=&episode=
&step=, /video?rec=&episode=&format=mp4|gif; POST /api/watch/record {checkpoint, split, mode}; GET
/api/watch/live?run=&split=&mode= (the newest checkpoint of a run, recorded when it appears).
"""

from __future__ import annotations

import re
import secrets
import socket
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from ctxnav.context.embeddings import load_embedding
from ctxnav.evaluation import HEADLINE, SPLITS
from ctxnav.experiment import ExperimentConfig
from ctxnav.human import AIDS, KEYS, PLAYABLE_SPLITS, Game, HumanLog, PlayConfig, PlayEpisodes
from ctxnav.replay import Recording, RecordingError
from ctxnav.services.web.catalogue import Catalogue, UnknownId, latest_evaluation, newest_checkpoint
from ctxnav.services.web.jobs import Jobs, JobSpec
from ctxnav.video import draw_agent, episode_frame, episode_frames, write_video
from ctxnav.world.preview import draw_boxes, top_down_map
from ctxnav.world.task import SUCCESS

STATIC = Path(__file__).parent / "static"
MAX_GAMES = 256  # games kept in memory (the oldest unfinished ones are forgotten first)
MAX_BODY = 16 * 1024  # bytes of a request body
PLAYER = re.compile(r"[\w .@-]{1,40}")  # a player's name: letters, digits, space, . @ _ -
MODES = ("done", "no_done")


@dataclass(frozen=True)
class WebConfig:
    """Where the pages are served and what they read and write."""

    host: str = "127.0.0.1"  # the address to serve on: this machine only, as the pages have no login
    port: int = 8765  # 0: any free port (the address is printed)
    out_dir: str = "runs/human"  # people's episodes (episodes.jsonl): the Human row and the viewer read them
    runs_dir: str = "runs"  # the viewer lists recordings, checkpoints and runs under this folder, and opens
    # nothing outside it; the recordings it makes go to <runs_dir>/replays
    episodes_per_pair: int = 5  # fixed episodes per scene and target, played and recorded (`ctxnav eval`'s)
    seed: int = 0  # the episode list's seed (`ctxnav eval`'s)

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        if self.episodes_per_pair < 1:
            raise ValueError(f"episodes_per_pair must be >= 1, got {self.episodes_per_pair}")


class HTTPError(Exception):
    """A request the pages refuse, with its status."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status


def _api(endpoint: Callable[[Request], Awaitable[Response]]) -> Callable[[Request], Awaitable[Response]]:
    """Bad requests as JSON errors: unknown things 404, malformed ones 400."""

    async def wrapped(request: Request) -> Response:
        try:
            return await endpoint(request)
        except HTTPError as e:
            return JSONResponse({"error": str(e)}, status_code=e.status)
        except (UnknownId, IndexError, RecordingError, FileNotFoundError) as e:  # a checkpoint may go meanwhile
            return JSONResponse({"error": str(e).strip("'\"")}, status_code=404)
        except ValueError as e:  # includes a body that is not JSON
            return JSONResponse({"error": str(e)}, status_code=400)

    return wrapped


async def _body(request: Request) -> dict:
    data = await request.json()
    if not isinstance(data, dict):
        raise ValueError("the request body must be a JSON object")
    return data


def _int(request: Request, name: str) -> int:
    try:
        return int(request.query_params[name])
    except (KeyError, ValueError):
        raise HTTPError(400, f"query parameter {name!r} must be an integer") from None


def _image(bgr: np.ndarray, suffix: str = ".jpg") -> Response:
    ok, data = cv2.imencode(suffix, bgr, [cv2.IMWRITE_JPEG_QUALITY, 90] if suffix == ".jpg" else [])
    if not ok:
        raise RuntimeError(f"opencv could not encode a {suffix} image")
    media = "image/jpeg" if suffix == ".jpg" else "image/png"
    return Response(data.tobytes(), media_type=media, headers={"Cache-Control": "no-store"})


class Pages:
    """The state behind the pages: the episode lists, games in progress, the play folder, the runs
    folder's catalogue, loaded recordings, and recording jobs."""

    def __init__(self, config: WebConfig, experiment: ExperimentConfig) -> None:
        self.config = config
        self.experiment = experiment
        self.play_config = PlayConfig(episodes_per_pair=config.episodes_per_pair, seed=config.seed)
        self.episodes = PlayEpisodes(experiment, self.play_config)
        self.log = HumanLog(config.out_dir, experiment, self.play_config)
        self.games: OrderedDict[str, Game] = OrderedDict()
        runs, out = Path(config.runs_dir).resolve(), Path(config.out_dir).resolve()
        self.catalogue = Catalogue(runs, extra=None if out.is_relative_to(runs) else {"human": out})
        self.jobs = Jobs(runs / "replays", experiment.world.cache_dir)
        self.world = threading.Lock()  # one renderer per process: scenes are built and drawn one at a time
        self._recordings: dict[Path, Recording] = {}
        self._cosines: dict[object, np.ndarray] = {}

    # -- play ------------------------------------------------------------------------------------
    def _game(self, request: Request) -> Game:
        game = self.games.get(request.path_params["game"])
        if game is None:
            raise HTTPError(404, "no such game (it ended long ago, or the server restarted)")
        return game

    async def options(self, request: Request) -> Response:
        render = self.experiment.world.render
        return JSONResponse(
            {
                "splits": list(PLAYABLE_SPLITS),
                "default_split": HEADLINE,
                "rooms": list(self.experiment.room_types),
                "keys": KEYS,
                "aids": list(AIDS),
                "max_steps": self.play_config.max_steps,
                "width": render.width,
                "height": render.height,
            }
        )

    async def start(self, request: Request) -> Response:
        body = await _body(request)
        player = str(body.get("player", "")).strip()
        if not PLAYER.fullmatch(player):
            raise HTTPError(400, "a player's name is 1-40 letters, digits, spaces or . @ _ -")
        split, room = str(body.get("split")), str(body.get("room"))
        self.episodes.check(split, room)

        def make() -> tuple[Game, int]:
            with self.world:
                count = len(self.episodes.episodes(split, room))
                played = self.log.played(player, split, room)
                index = next((k for k in range(count) if k not in played), len(played) % count)
                return self.episodes.game(player, split, room, index), count

        game, count = await run_in_threadpool(make)
        key = secrets.token_urlsafe(12)
        self.games[key] = game
        while len(self.games) > MAX_GAMES:
            self.games.popitem(last=False)
        return JSONResponse({"game": key, "index": game.index, "count": count, **self._progress(game)})

    def _progress(self, game: Game) -> dict:
        ep = game.episode
        state = {
            "target": ep.target_map.target,
            "scene": ep.scene.name,
            "split": game.split,
            "steps": ep.steps,
            "max_steps": ep.config.max_steps,
            "outcome": ep.outcome,
        }
        if ep.outcome is not None:
            state |= {"shortest": ep.shortest, "spl": ep.spl}
        return state

    async def key(self, request: Request) -> Response:
        game = self._game(request)
        key = str((await _body(request)).get("key"))
        if key not in KEYS:
            raise HTTPError(400, f"unknown key {key!r}; the keys: {', '.join(repr(k) for k in KEYS)}")
        if game.episode.outcome is not None:
            raise HTTPError(409, "the episode is over")
        result = game.press(key)
        if result.outcome is not None:
            await run_in_threadpool(self.log.add, game)
        return JSONResponse({"action": KEYS[key], "collided": result.collided, **self._progress(game)})

    async def frame(self, request: Request) -> Response:
        game = self._game(request)
        boxes = request.query_params.get("aid") == "boxes"
        if boxes:
            game.show("boxes")

        def draw() -> np.ndarray:
            ep = game.episode
            with self.world:
                rgb = ep.scene.rgb(ep.state)
                return draw_boxes(rgb, ep.scene.boxes(ep.state)) if boxes else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)

        return _image(await run_in_threadpool(draw))

    async def map(self, request: Request) -> Response:
        game = self._game(request)
        game.show("map")
        ep = game.episode
        visits = {int(p): 1 for p in ep.scene.graph.decompose(np.array(ep.states))[0]}
        img = top_down_map(ep.scene, visits=visits)
        return _image(draw_agent(img, ep.scene, ep.state), ".png")

    async def tally(self, request: Request) -> Response:
        player = request.query_params.get("player", "")
        mine = [r for r in self.log.records() if r["player"] == player]
        return JSONResponse(
            {
                "episodes": len(mine),
                "successes": sum(r["outcome"] == SUCCESS for r in mine),
                "spl": float(np.mean([r["spl"] for r in mine])) if mine else 0.0,
            }
        )

    # -- watch -----------------------------------------------------------------------------------
    def _recording(self, key: str) -> Recording:
        folder = self.catalogue.recording(key)
        if folder not in self._recordings:
            self._recordings[folder] = Recording(folder, self.experiment.world.cache_dir)
        return self._recordings[folder]

    def _cosine(self, recording: Recording) -> np.ndarray:
        embedding = recording.experiment.embedding
        if embedding not in self._cosines:
            self._cosines[embedding] = load_embedding(embedding).cosine
        return self._cosines[embedding]

    async def sources(self, request: Request) -> Response:
        listing = self.catalogue.refresh()
        recordings = []
        for key in listing.recordings:
            try:
                rec = self._recording(key)
            except RecordingError:
                continue
            meta = rec.meta
            recordings.append(
                {"id": key, "method": meta.get("method"), "version": meta.get("version"), "frames": meta.get("frames"),
                 "checkpoint": meta.get("checkpoint"), "episodes": len(rec.episodes)}
            )  # fmt: skip
        return JSONResponse(
            {
                "recordings": recordings,
                "checkpoints": list(listing.checkpoints),
                "runs": list(listing.runs),
                "splits": list(SPLITS),
                "modes": list(MODES),
            }
        )

    async def episode_list(self, request: Request) -> Response:
        rec = self._recording(request.query_params.get("rec", ""))
        keep = ("split", "mode", "room_type", "scene", "target", "outcome", "steps", "shortest", "spl", "player")
        return JSONResponse(
            {
                "method": rec.meta.get("method"),
                "version": rec.meta.get("version"),
                "episodes": [{"number": n, **{k: r.get(k) for k in keep}} for n, r in enumerate(rec.episodes)],
            }
        )

    def _replayed(self, request: Request):
        number = _int(request, "episode")
        rec = self._recording(request.query_params.get("rec", ""))
        rec.episode(number)  # IndexError (404) before any work
        return rec, number

    async def watch_frame(self, request: Request) -> Response:
        rec, number = self._replayed(request)
        step = _int(request, "step")

        def draw() -> np.ndarray:
            with self.world:
                episode = rec.replayed(number)
                if not 0 <= step <= episode.steps:
                    raise HTTPError(404, f"episode {number} has steps 0..{episode.steps}, not {step}")
                return episode_frame(episode.at(step), self._cosine(rec), rec.title(episode.record))

        return _image(await run_in_threadpool(draw))

    async def video(self, request: Request) -> Response:
        rec, number = self._replayed(request)
        fmt = request.query_params.get("format", "mp4")
        if fmt not in ("mp4", "gif"):
            raise HTTPError(400, f"format must be mp4 or gif, got {fmt!r}")

        def film() -> bytes:
            with self.world, tempfile.TemporaryDirectory() as tmp:
                episode = rec.replayed(number)
                frames = episode_frames(episode, self._cosine(rec), rec.title(episode.record))
                return write_video(Path(tmp) / f"episode.{fmt}", frames).read_bytes()

        data = await run_in_threadpool(film)
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", f"{request.query_params.get('rec')}-{number}") + f".{fmt}"
        return Response(
            data,
            media_type="video/mp4" if fmt == "mp4" else "image/gif",
            headers={"Content-Disposition": f'attachment; filename="{name}"'},
        )

    def _spec(self, checkpoint: Path, split: str, mode: str) -> JobSpec:
        if split not in SPLITS:
            raise HTTPError(400, f"unknown split {split!r}; allowed: {', '.join(SPLITS)}")
        if mode not in MODES:
            raise HTTPError(400, f"mode must be done or no_done, got {mode!r}")
        return JobSpec(checkpoint, split, mode, self.config.episodes_per_pair, self.config.seed)

    def _job(self, spec: JobSpec) -> dict:
        state, folder, message = self.jobs.state(spec)
        key = self.catalogue.id_of(folder) if state == "ready" else None
        return {"state": state, "recording": key, "message": message}

    async def record(self, request: Request) -> Response:
        body = await _body(request)
        checkpoint = self.catalogue.checkpoint(str(body.get("checkpoint")))
        spec = self._spec(checkpoint, str(body.get("split")), str(body.get("mode", "done")))
        return JSONResponse(self._job(spec))

    async def live(self, request: Request) -> Response:
        run = self.catalogue.run(request.query_params.get("run", ""))
        q = request.query_params
        checkpoint = newest_checkpoint(run)
        if checkpoint is None:
            raise HTTPError(404, "the run has no checkpoint any more")
        job = self._job(self._spec(checkpoint, q.get("split", HEADLINE), q.get("mode", "done")))
        return JSONResponse({**job, "checkpoint": checkpoint.name, "evaluation": latest_evaluation(run)})


def build_app(config: WebConfig, experiment: ExperimentConfig) -> Starlette:
    pages = Pages(config, experiment)

    async def play_page(request: Request) -> Response:
        return FileResponse(STATIC / "play.html")

    async def watch_page(request: Request) -> Response:
        return FileResponse(STATIC / "watch.html")

    routes = [
        Route("/", play_page),
        Route("/watch", watch_page),
        Route("/api/play/options", _api(pages.options)),
        Route("/api/play/start", _api(pages.start), methods=["POST"]),
        Route("/api/play/tally", _api(pages.tally)),
        Route("/api/play/{game}/key", _api(pages.key), methods=["POST"]),
        Route("/api/play/{game}/frame", _api(pages.frame)),
        Route("/api/play/{game}/map", _api(pages.map)),
        Route("/api/watch/sources", _api(pages.sources)),
        Route("/api/watch/episodes", _api(pages.episode_list)),
        Route("/api/watch/frame", _api(pages.watch_frame)),
        Route("/api/watch/video", _api(pages.video)),
        Route("/api/watch/record", _api(pages.record), methods=["POST"]),
        Route("/api/watch/live", _api(pages.live)),
        Mount("/static", StaticFiles(directory=STATIC)),
    ]
    app = Starlette(routes=routes, max_body_size=MAX_BODY)
    app.state.pages = pages
    return app


def serve(config: WebConfig, experiment: ExperimentConfig) -> int:
    """Serve the pages until Ctrl-C or SIGTERM; the address goes to stdout first."""
    import uvicorn

    app = build_app(config, experiment)
    sock = socket.socket(socket.AF_INET6 if ":" in config.host else socket.AF_INET)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((config.host, config.port))
    sock.listen(128)  # before the address is printed: a client that reads it can connect at once
    host, port = sock.getsockname()[:2]
    shown = f"[{host}]" if ":" in host else host
    print(f"ctxnav play: http://{shown}:{port}/ to play, http://{shown}:{port}/watch to watch", flush=True)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    try:
        server.run(sockets=[sock])
    finally:
        app.state.pages.jobs.stop()
    return 0
