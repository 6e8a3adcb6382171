"""Every Zenoh key expression and message schema of a run, in one module.

Key expressions, all under `ctxnav/<run>/` (`Keys(run)` builds them; eval. is the evaluation message):

| key                                 | written by                    | read by                              | message |
| ----------------------------------- | ----------------------------- | ------------------------------------ | ------- |
| ctxnav/<run>/rollouts/<actor_id>    | each actor (BLOCK publisher)  | learner, subscribed to `*`           | rollout |
| ctxnav/<run>/weights                | learner after updates (BLOCK) | actors, evaluator                    | weights |
| ctxnav/<run>/query/weights          | learner's queryable           | actors, evaluator joining (join_run) | weights |
| ctxnav/<run>/query/config           | learner's queryable           | actors, evaluator joining (join_run) | config  |
| ctxnav/<run>/alive/actor/<actor_id> | each actor's liveliness token | learner, liveliness on `*`           | (none)  |
| ctxnav/<run>/evaluation             | evaluator, per split          | learner: log line, ctxnav_run_*      | eval.   |

Messages are msgpack maps `{"kind": str, "schema": int, ...}`; numpy arrays travel as
`{"dtype": name, "shape": [...], "data": bytes}` (little-endian, C order) with only the dtypes in
`DTYPES`. Nothing is ever unpickled: msgpack is unpacked with `raw=False, strict_map_key=True`
and extension types are refused (msgpack's own Timestamp aside: plain data that fits no field),
so a message is only ever maps, lists, strings, numbers and bytes.

| kind       | fields                                                                                 |
| ---------- | -------------------------------------------------------------------------------------- |
| rollout    | actor_id, policy_version, frames (T*B), observations {name: array}, stacks {name:     |
|            | {head, newest}}, actions, rewards, dones, behaviour_logp, starts, initial_state (null  |
|            | or [h, c]), episodes [EpisodeStats]                                                    |
| weights    | version, frames, model (ModelConfig as plain data), state {name: float32 array}        |
| config     | config (ExperimentConfig as plain data)                                                |
| evaluation | version, frames, split, results (nested map of numbers and strings)                    |

Frame stacks (`STACKED`: grids, depth grids, CNN features; (T+1, B, H, ...) in a rollout) repeat
each frame H times over H steps, so a stack that follows `GridStack`'s rule (an episode's first
step holds its frame H times, every later step drops the oldest and appends one) travels as
`stacks[name]`: `head` (B, H, ...), step 0's stacks, and `newest` (T, B, ...), the frame each later
step appended; the decoder rebuilds the stacks from them and `starts`. That is H(T+1)/(H+T)
times fewer bytes (2.7x for T = 5, H = 4). The encoder checks that the rebuilt stacks equal the
rollout's; any that do not (and every other observation) travel whole in `observations`.

Decoders check the size first (before unpacking, `DEFAULT_LIMITS` or `max_bytes`), then kind,
schema version, every field's type, arrays (dtype, shape, byte length) and that every float is
finite. Anything wrong is a `WireError` whose `reason` is one of `REASONS`: a service catches it
in its receive path, calls `DropCounter.drop(kind, error)` and carries on.

Sessions: no router is needed (`ctxnav router` is there for hosts that cannot reach the learner:
every service then runs in client mode through it, docs/deploy.md). One Python session (the learner's)
listens on a known TCP endpoint and is the rendezvous point; the others connect to it. Peers do
not forward messages for one another: data only flows over a direct link. A service that only
talks to the rendezvous session needs no listener; for any other pair (evaluator -> dashboard,
say) both also listen, on `tcp/<own address>:0` (any free port): gossip through the rendezvous
point spreads those endpoints and the peers link up directly. Multicast scouting is off, so runs
on one network never find each other by accident. Opening a session whose connect endpoint is
not up yet does not fail; it keeps retrying, so services may start in any order.

Zenoh runs callbacks on its own threads: they must not block or do heavy work. Hand the raw
payload to a mailbox and decode on the consumer's thread, as the services do: `Latest` keeps only
the newest message (weights), `Inbox` a bounded queue that drops its oldest (rollouts):

    inbox = Inbox(size=16)
    session.declare_subscriber(keys.rollouts_wildcard, inbox.put)
    for payload in inbox.take(2, timeout=0.2):  # on the service's own thread
        try:
            message = decode_rollout(payload)
        except WireError as error:
            drops.drop(ROLLOUT, error)
"""

from __future__ import annotations

import collections
import json
import logging
import math
import re
import threading
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any, NoReturn

import msgpack
import numpy as np
import torch
import zenoh

from ctxnav.config import from_dict, to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.rollout import EpisodeStats, Rollout, all_finite
from ctxnav.models.policies import STACKED, ModelConfig
from ctxnav.world.task import DONE_FAILURE, LOST_FAILURE, SUCCESS

log = logging.getLogger(__name__)

# Bump SCHEMA when any message layout changes: a peer on another schema is dropped, never guessed at.
SCHEMA = 3  # 2: weights carry the learner's frame count; 3: rollouts send frame stacks as their newest frames
ROLLOUT, WEIGHTS, CONFIG, EVALUATION = "rollout", "weights", "config", "evaluation"
MiB = 1 << 20
DEFAULT_LIMITS: Mapping[str, int] = MappingProxyType(
    {ROLLOUT: 64 * MiB, WEIGHTS: 256 * MiB, CONFIG: MiB, EVALUATION: MiB}
)
DTYPES = frozenset({"bool", "uint8", "int32", "int64", "float16", "float32", "float64"})
MAX_DIMS = 8
REASONS = frozenset(
    {"oversized", "malformed", "wrong_kind", "wrong_schema", "bad_field", "non_finite", "invalid_rollout"}
)
OUTCOMES = (SUCCESS, DONE_FAILURE, LOST_FAILURE)
EPISODE_FIELDS = {  # EpisodeStats field -> its type on the wire
    "scene": str,
    "room_type": str,
    "target": str,
    "outcome": str,
    "steps": int,
    "shortest": int,
    "spl": float,
    "total_reward": float,
}
_NAME = re.compile(r"[A-Za-z0-9_-]+")


class WireError(ValueError):
    """A message that cannot be used; `reason` (one of REASONS) is what services count."""

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown wire error reason {reason!r}; allowed: {', '.join(sorted(REASONS))}")
        super().__init__(message)
        self.reason = reason


def check_name(what: str, name: str) -> str:
    """Run names and ids become key expression chunks: letters, digits, '-' and '_' only."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValueError(f"{what} must be letters, digits, '-' or '_' (at least one), got {name!r}")
    return name


@dataclass(frozen=True)
class Keys:
    """The key expressions of one run (see the table in the module docstring)."""

    run: str

    def __post_init__(self) -> None:
        check_name("run name", self.run)

    @property
    def prefix(self) -> str:
        return f"ctxnav/{self.run}"

    def rollouts(self, actor_id: str) -> str:
        return f"{self.prefix}/rollouts/{check_name('actor id', actor_id)}"

    @property
    def rollouts_wildcard(self) -> str:
        return f"{self.prefix}/rollouts/*"

    @property
    def weights(self) -> str:
        return f"{self.prefix}/weights"

    @property
    def weights_query(self) -> str:
        return f"{self.prefix}/query/weights"

    @property
    def config_query(self) -> str:
        return f"{self.prefix}/query/config"

    def actor_alive(self, actor_id: str) -> str:
        return f"{self.prefix}/alive/actor/{check_name('actor id', actor_id)}"

    @property
    def actor_alive_wildcard(self) -> str:
        return f"{self.prefix}/alive/actor/*"

    @property
    def evaluation(self) -> str:
        return f"{self.prefix}/evaluation"


class DropCounter:
    """Counts dropped messages per (kind, reason), for services to export as metrics.

    The first drop of each (kind, reason) logs a warning, later ones only at debug level, so a
    peer that sends garbage in a loop cannot flood the log. Safe to call from Zenoh threads.
    """

    def __init__(self, logger: logging.Logger = log, on_drop: Callable[[str, str], None] | None = None) -> None:
        self._log = logger
        self._on_drop = on_drop  # e.g. a Prometheus counter's inc, called with (kind, reason)
        self._counts: Counter[tuple[str, str]] = Counter()
        self._lock = threading.Lock()

    def drop(self, kind: str, error: WireError) -> None:
        key = (kind, error.reason)
        with self._lock:
            self._counts[key] += 1
            first = self._counts[key] == 1
        if self._on_drop is not None:
            self._on_drop(kind, error.reason)
        if first:
            self._log.warning("dropped a %s message (%s): %s (more of these: debug log)", kind, error.reason, error)
        else:
            self._log.debug("dropped a %s message (%s): %s", kind, error.reason, error)

    def counts(self) -> dict[tuple[str, str], int]:
        with self._lock:
            return dict(self._counts)


class Latest:
    """A one-message mailbox filled from a Zenoh callback: only the newest payload is kept, since
    weights older than the newest are of no use to anyone."""

    def __init__(self, payload: bytes | None = None) -> None:
        self._payload = payload
        self._lock = threading.Lock()

    def put(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._payload = sample.payload.to_bytes()

    def take(self) -> bytes | None:
        with self._lock:
            payload, self._payload = self._payload, None
        return payload


class Inbox:
    """A bounded queue of payloads filled from a Zenoh callback: when full, the oldest is dropped
    (and counted in `overflow`), since the newest rollouts are the least stale."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.overflow = 0
        self._items: collections.deque[bytes] = collections.deque()
        self._lock = threading.Lock()
        self._ready = threading.Event()

    def put(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._lock:
            if len(self._items) >= self.size:
                self._items.popleft()
                self.overflow += 1
            self._items.append(payload)
            self._ready.set()

    def take(self, n: int, timeout: float) -> list[bytes]:
        """Up to `n` payloads, oldest first, waiting up to `timeout` seconds for the first."""
        self._ready.wait(timeout)
        with self._lock:
            out = [self._items.popleft() for _ in range(min(n, len(self._items)))]
            if not self._items:
                self._ready.clear()
            return out


# ---- messages -------------------------------------------------------------------------------


@dataclass
class RolloutMessage:
    actor_id: str
    rollout: Rollout
    episodes: list[EpisodeStats]


@dataclass
class WeightsMessage:
    version: int
    model: dict  # ModelConfig as plain data (checked to build one)
    state: dict[str, np.ndarray]  # float32, as `model.state_dict()` names them
    frames: int = 0  # frames the learner had learned from when it sent these weights


@dataclass
class EvaluationMessage:
    version: int
    frames: int
    split: str
    results: dict


def encode_rollout(actor_id: str, rollout: Rollout, episodes: Sequence[EpisodeStats] = ()) -> bytes:
    """Validates first, so a broken actor fails where the bug is rather than at the learner."""
    check_name("actor id", actor_id)
    rollout.validate()
    state = rollout.initial_state
    observations, stacks = {}, {}
    for name, arr in rollout.observations.items():
        split = _split_stack(arr, rollout.starts) if name in STACKED else None
        if split is None:
            observations[name] = _encode_array(arr)
        else:
            stacks[name] = {"head": _encode_array(split[0]), "newest": _encode_array(split[1])}
    return _pack(
        ROLLOUT,
        actor_id=actor_id,
        policy_version=int(rollout.policy_version),
        frames=int(rollout.frames),
        observations=observations,
        stacks=stacks,
        actions=_encode_array(rollout.actions),
        rewards=_encode_array(rollout.rewards),
        dones=_encode_array(rollout.dones),
        behaviour_logp=_encode_array(rollout.behaviour_logp),
        starts=_encode_array(rollout.starts),
        initial_state=None if state is None else [_encode_array(state[0]), _encode_array(state[1])],
        episodes=[{name: cast(getattr(ep, name)) for name, cast in EPISODE_FIELDS.items()} for ep in episodes],
    )


def decode_rollout(payload: bytes | zenoh.ZBytes, max_bytes: int | None = None) -> RolloutMessage:
    """The rollout (validated, its frame stacks rebuilt), who sent it and the episodes that ended in it."""
    f = _open(payload, ROLLOUT, max_bytes)
    actor_id = f.text("actor_id")
    if not _NAME.fullmatch(actor_id):
        f.fail("actor_id", "letters, digits, '-' or '_'", actor_id)
    rollout = Rollout(
        observations=f.arrays("observations"),
        actions=f.array("actions"),
        rewards=f.array("rewards"),
        dones=f.array("dones"),
        behaviour_logp=f.array("behaviour_logp"),
        starts=f.array("starts"),
        policy_version=f.integer("policy_version"),
        initial_state=_decode_initial_state(f),
    )
    try:
        rollout.validate()
    except ValueError as error:
        raise WireError("invalid_rollout", f"rollout from {actor_id!r}: {error}") from error
    _check_initial_state(rollout)
    _decode_stacks(f, rollout, DEFAULT_LIMITS[ROLLOUT] if max_bytes is None else max_bytes)
    if f.integer("frames") != rollout.frames:
        f.fail("frames", f"T * B = {rollout.frames}", f.data["frames"])
    episodes = [_decode_episode(f.nested("episodes", i, item)) for i, item in enumerate(f.items("episodes"))]
    return RolloutMessage(actor_id, rollout, episodes)


def encode_weight_arrays(version: int, model: Mapping, state: Mapping[str, np.ndarray], frames: int = 0) -> bytes:
    """The numpy core of `encode_weights`: `model` is plain data, `state` float32 arrays."""
    for name, arr in state.items():
        if arr.dtype != np.float32:
            raise WireError("bad_field", f"weights.state[{name!r}] must be float32, got {arr.dtype}")
    return _pack(
        WEIGHTS,
        version=version,
        frames=int(frames),
        model=dict(model),
        state={k: _encode_array(v) for k, v in state.items()},
    )


def decode_weight_arrays(payload: bytes | zenoh.ZBytes, max_bytes: int | None = None) -> WeightsMessage:
    f = _open(payload, WEIGHTS, max_bytes)
    version = f.integer("version")
    model = f.table("model")
    try:
        model = to_dict(from_dict(ModelConfig, model))
    except ValueError as error:
        raise WireError("bad_field", f"weights.model: {error}") from error
    frames = f.integer("frames")
    state = f.arrays("state")
    for name, arr in state.items():
        if arr.dtype != np.float32:
            f.fail(f"state[{name!r}]", "a float32 array", arr.dtype.name)
    return WeightsMessage(version, model, state, frames)


def encode_weights(
    version: int, model_config: ModelConfig, state_dict: Mapping[str, torch.Tensor], frames: int = 0
) -> bytes:
    """A model's weights (`model.state_dict()`) and the config that builds the model."""
    arrays = {name: tensor.detach().cpu().numpy() for name, tensor in state_dict.items()}
    return encode_weight_arrays(version, to_dict(model_config), arrays, frames)


def decode_weights(
    payload: bytes | zenoh.ZBytes, max_bytes: int | None = None
) -> tuple[int, dict, dict[str, torch.Tensor]]:
    """(version, model config as plain data, state dict ready for `model.load_state_dict`)."""
    message = decode_weight_arrays(payload, max_bytes)
    return message.version, message.model, weights_state_dict(message)


def weights_state_dict(message: WeightsMessage) -> dict[str, torch.Tensor]:
    return {name: torch.from_numpy(arr) for name, arr in message.state.items()}


def encode_config(config: ExperimentConfig) -> bytes:
    return _pack(CONFIG, config=to_dict(config))


def decode_config(payload: bytes | zenoh.ZBytes, max_bytes: int | None = None) -> ExperimentConfig:
    f = _open(payload, CONFIG, max_bytes)
    data = f.table("config")
    try:
        return from_dict(ExperimentConfig, data)
    except ValueError as error:
        raise WireError("bad_field", f"config: {error}") from error


def encode_evaluation(version: int, frames: int, split: str, results: Mapping) -> bytes:
    return _pack(EVALUATION, version=version, frames=frames, split=split, results=dict(results))


def decode_evaluation(payload: bytes | zenoh.ZBytes, max_bytes: int | None = None) -> EvaluationMessage:
    f = _open(payload, EVALUATION, max_bytes)
    message = EvaluationMessage(f.integer("version"), f.integer("frames"), f.text("split"), f.table("results"))
    _check_results(message.results, "evaluation.results")
    return message


# ---- decoding helpers -----------------------------------------------------------------------


def _pack(kind: str, **fields: Any) -> bytes:
    return msgpack.packb({"kind": kind, "schema": SCHEMA, **fields}, use_bin_type=True)


def _refuse_ext(code: int, data: bytes) -> NoReturn:
    raise ValueError(f"msgpack extension type {code} is not used on this wire")


def _open(payload: bytes | zenoh.ZBytes, kind: str, max_bytes: int | None) -> _Fields:
    """Size check, unpack, and the envelope (map, kind, schema) of a `kind` message."""
    limit = DEFAULT_LIMITS[kind] if max_bytes is None else max_bytes
    size = len(payload) if isinstance(payload, zenoh.ZBytes) else memoryview(payload).nbytes
    if size > limit:
        raise WireError("oversized", f"{kind} message of {size} bytes is over the limit of {limit} bytes")
    if isinstance(payload, zenoh.ZBytes):
        payload = payload.to_bytes()
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=True, ext_hook=_refuse_ext)
    except (ValueError, msgpack.UnpackException) as error:
        raise WireError("malformed", f"{kind} message is not valid msgpack: {error}") from error
    if not isinstance(message, dict):
        raise WireError("malformed", f"{kind} message must be a map, got {_brief(message)}")
    if message.get("kind") != kind:
        raise WireError("wrong_kind", f"expected a {kind} message, got kind {_brief(message.get('kind'))}")
    schema = message.get("schema")
    if type(schema) is not int or schema != SCHEMA:
        raise WireError("wrong_schema", f"{kind} message has schema {_brief(schema)}; this side speaks {SCHEMA}")
    return _Fields(kind, message)


class _Fields:
    """Typed reads from one decoded map; each failure is a WireError naming the field's path."""

    def __init__(self, where: str, data: dict) -> None:
        self.where = where
        self.data = data

    def path(self, name: str) -> str:
        return f"{self.where}.{name}"

    def fail(self, name: str, expected: str, value: Any, reason: str = "bad_field") -> NoReturn:
        raise WireError(reason, f"{self.path(name)} must be {expected}, got {_brief(value)}")

    def get(self, name: str) -> Any:
        if name not in self.data:
            raise WireError("bad_field", f"{self.path(name)} is missing")
        return self.data[name]

    def integer(self, name: str, minimum: int = 0) -> int:
        value = self.get(name)
        if type(value) is not int or value < minimum:
            self.fail(name, f"an integer >= {minimum}", value)
        return value

    def number(self, name: str) -> float:
        value = self.get(name)
        if type(value) not in (int, float):
            self.fail(name, "a number", value)
        if not math.isfinite(value):
            self.fail(name, "finite", value, "non_finite")
        return float(value)

    def text(self, name: str) -> str:
        value = self.get(name)
        if not isinstance(value, str) or not value:
            self.fail(name, "a non-empty string", value)
        return value

    def table(self, name: str) -> dict:
        value = self.get(name)
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            self.fail(name, "a map with string keys", value)
        return value

    def items(self, name: str) -> list:
        value = self.get(name)
        if not isinstance(value, list):
            self.fail(name, "a list", value)
        return value

    def nested(self, name: str, index: int, value: Any) -> _Fields:
        where = f"{name}[{index}]"
        if not isinstance(value, dict):
            self.fail(where, "a map", value)
        return _Fields(self.path(where), value)

    def array(self, name: str) -> np.ndarray:
        return _decode_array(self.get(name), self.path(name))

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        return {key: _decode_array(value, self.path(f"{name}[{key!r}]")) for key, value in self.table(name).items()}


def _encode_array(arr: np.ndarray) -> dict:
    arr = np.asarray(arr)
    if arr.dtype.name not in DTYPES:
        raise WireError("bad_field", f"arrays on the wire must be one of {', '.join(sorted(DTYPES))}, got {arr.dtype}")
    data = arr.astype(arr.dtype.newbyteorder("<"), copy=False).tobytes()
    return {"dtype": arr.dtype.name, "shape": list(arr.shape), "data": data}


def _decode_array(value: Any, path: str) -> np.ndarray:
    """A writable native-order copy, so consumers (torch.from_numpy) can use it as is."""
    if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
        raise WireError("bad_field", f"{path} must be an array map {{dtype, shape, data}}, got {_brief(value)}")
    dtype, shape, data = value["dtype"], value["shape"], value["data"]
    if not isinstance(dtype, str) or dtype not in DTYPES:
        raise WireError("bad_field", f"{path}.dtype must be one of {', '.join(sorted(DTYPES))}, got {_brief(dtype)}")
    if not (isinstance(shape, list) and len(shape) <= MAX_DIMS and all(type(n) is int and n >= 0 for n in shape)):
        raise WireError("bad_field", f"{path}.shape must be at most {MAX_DIMS} sizes >= 0, got {_brief(shape)}")
    wire_dtype = np.dtype(dtype).newbyteorder("<")
    expected = math.prod(shape) * wire_dtype.itemsize
    if not isinstance(data, bytes) or len(data) != expected:
        raise WireError("bad_field", f"{path}.data must be {expected} bytes for {dtype} {shape}, got {_brief(data)}")
    if dtype == "bool" and np.frombuffer(data, np.uint8).max(initial=0) > 1:
        raise WireError("bad_field", f"{path} holds bool bytes other than 0 and 1")
    arr = np.frombuffer(data, wire_dtype).reshape(shape).astype(np.dtype(dtype))
    if not all_finite(arr):
        raise WireError("non_finite", f"{path} holds non-finite values")
    return arr


def _decode_initial_state(f: _Fields) -> tuple[np.ndarray, np.ndarray] | None:
    value = f.get("initial_state")
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 2:
        f.fail("initial_state", "null or a list of two arrays [h, c]", value)
    return _decode_array(value[0], f.path("initial_state[0]")), _decode_array(value[1], f.path("initial_state[1]"))


def _check_initial_state(rollout: Rollout) -> None:
    """The LSTM state (layers, B, hidden), which `Rollout.validate` leaves to its producer."""
    if rollout.initial_state is None:
        return
    h, c = rollout.initial_state
    same = h.dtype == c.dtype == np.float32 and h.shape == c.shape
    if not (same and h.ndim == 3 and h.shape[1] == rollout.batch):
        raise WireError(
            "invalid_rollout",
            f"rollout.initial_state must be two float32 (layers, {rollout.batch}, hidden) arrays, "
            f"got {h.dtype} {h.shape} and {c.dtype} {c.shape}",
        )


def restack(head: np.ndarray, newest: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """A rollout's (T+1, B, H, ...) frame stacks from step 0's, `head` (B, H, ...), the frame each
    later step appended, `newest` (T, B, ...), and `starts` (T+1, B): a step that starts an episode
    holds its frame H times, any other its predecessor's last H-1 frames and its own (`GridStack`)."""
    out = np.empty((len(newest) + 1, *head.shape), head.dtype)
    out[0] = head
    for t, frame in enumerate(newest, 1):
        out[t, :, :-1] = out[t - 1, :, 1:]
        out[t, :, -1] = frame
        fresh = starts[t]
        out[t, fresh] = frame[fresh, None]
    return out


def _split_stack(arr: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(head, newest) of (T+1, B, H, ...) frame stacks if `restack` gives them back exactly, else None
    (also for H = 1, where nothing would be saved)."""
    if arr.ndim < 3 or arr.shape[2] < 2:
        return None
    head, newest = arr[0], arr[1:, :, -1]
    return (head, newest) if np.array_equal(restack(head, newest, starts), arr) else None


def _decode_stacks(f: _Fields, rollout: Rollout, limit: int) -> None:
    """The `stacks` field's frame stacks, rebuilt into `rollout.observations` (validated before, so
    `starts` is (T+1, B) bool). Rebuilt, they may not exceed the message size limit, as if sent whole."""
    t, b = rollout.length, rollout.batch
    total = sum(arr.nbytes for arr in rollout.observations.values())
    for name, value in f.table("stacks").items():
        where = f"stacks[{name!r}]"
        if name not in STACKED or name in rollout.observations:
            f.fail(where, f"one of {', '.join(STACKED)}, not also in observations", name)
        s = f.nested("stacks", repr(name), value)
        head, newest = s.array("head"), s.array("newest")
        if not (head.ndim >= 2 and head.shape[:1] == (b,) and head.shape[1] >= 1):
            s.fail("head", f"an array ({b}, history >= 1, ...)", list(head.shape))
        if newest.shape != (t, b, *head.shape[2:]) or newest.dtype != head.dtype:
            s.fail("newest", f"a {head.dtype} array {[t, b, *head.shape[2:]]}", f"{newest.dtype} {list(newest.shape)}")
        total += (t + 1) * head.nbytes
        if total > limit:
            raise WireError("oversized", f"rollout observations rebuilt from {where} are over {limit} bytes")
        rollout.observations[name] = restack(head, newest, rollout.starts)


def _decode_episode(f: _Fields) -> EpisodeStats:
    readers = {str: f.text, int: f.integer, float: f.number}
    values = {name: readers[kind](name) for name, kind in EPISODE_FIELDS.items()}
    if values["outcome"] not in OUTCOMES:
        f.fail("outcome", f"one of {', '.join(OUTCOMES)}", values["outcome"])
    if not 0.0 <= values["spl"] <= 1.0:
        f.fail("spl", "in [0, 1]", values["spl"])
    return EpisodeStats(**values)


def _check_results(value: dict, path: str) -> None:
    """Evaluation results: maps with string keys down to finite numbers and strings."""
    for key, item in value.items():
        where = f"{path}.{key}"
        if not isinstance(key, str):
            raise WireError("bad_field", f"{path} keys must be strings, got {_brief(key)}")
        if isinstance(item, dict):
            _check_results(item, where)
        elif type(item) is float and not math.isfinite(item):
            raise WireError("non_finite", f"{where} must be finite, got {item!r}")
        elif type(item) not in (int, float, str):
            raise WireError("bad_field", f"{where} must be a number, a string or a map, got {_brief(item)}")


def _brief(value: Any) -> str:
    """A short description for error messages: never the repr of a 64 MiB payload."""
    if isinstance(value, (bytes, bytearray)):
        return f"{len(value)} bytes"
    if isinstance(value, (dict, list)):
        return f"a {type(value).__name__} of {len(value)} items"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# ---- Zenoh ------------------------------------------------------------------------------------


def session_config(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    mode: str | None = None,
) -> zenoh.Config:
    """Peer mode, multicast scouting off, exactly the given endpoints (e.g. "tcp/127.0.0.1:7447").

    With `config_file` (a Zenoh json5 config, e.g. deploy/zenoh/tls-peer.json5 for TLS and access
    control) the file is the base: it keeps what it sets, the endpoints given here replace its
    own, and whatever it leaves at Zenoh's default gets ours (peer mode, no multicast scouting,
    no listener: Zenoh's own default would listen on every interface). `mode` ("router" for
    `ctxnav router`) overrides the mode whatever the file says.
    """
    for name, endpoints in (("listen", listen), ("connect", connect)):
        if isinstance(endpoints, str):
            raise TypeError(f"{name} must be a list of endpoints, got the string {endpoints!r}")
    if config_file is None:
        config = zenoh.Config()
    else:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except zenoh.ZError as error:  # not a ValueError: say which file, in the project's error type
            raise ValueError(f"zenoh config {config_file}: {error}") from None
    defaults = zenoh.Config()

    def ours(key: str, given: bool = False) -> bool:
        return config_file is None or given or config.get_json(key) == defaults.get_json(key)

    if ours("mode"):
        config.insert_json5("mode", '"peer"')
    if ours("scouting/multicast/enabled"):
        config.insert_json5("scouting/multicast/enabled", "false")
    if ours("listen/endpoints", bool(listen)):
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if ours("connect/endpoints", bool(connect)):
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    return config


def open_session(
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | Path | None = None,
    stop: threading.Event | None = None,
    max_backoff: float = 10.0,
    mode: str | None = None,
) -> zenoh.Session | None:
    """A peer session. Give the rendezvous service `listen` and the others `connect` (plus
    `listen=["tcp/<own address>:0"]` where they talk to each other, see the module docstring).
    Close it when done: that undeclares everything it declared.

    A peer session opens even if nothing answers yet; a client-mode one (`mode: "client"` in
    `config_file`, e.g. deploy/zenoh/client.json5) fails while its router is down. With `stop`,
    that is retried, waiting 0.5 s, 1 s, 2 s ... (at most `max_backoff`), so services start in any
    order in client mode too; None only if `stop` is set meanwhile. (Zenoh's own infinite connect
    timeout would block in Rust, deaf to SIGTERM.)
    """
    config = session_config(listen, connect, config_file, mode)
    for delay in _backoff(max_backoff):
        try:
            return zenoh.open(config)
        except zenoh.ZError as error:
            if stop is None or config.get_json("mode") != '"client"':
                raise
            log.info("cannot open the Zenoh session yet (%s); retrying in %.1f s", error, delay)
        if stop.wait(delay):
            return None
    raise AssertionError("unreachable: _backoff never ends")


def _backoff(max_backoff: float) -> Iterator[float]:
    """Seconds to wait between retries: 0.5, 1, 2, ..., then `max_backoff` for ever."""
    delay = 0.5
    while True:
        yield delay
        delay = min(2 * delay, max_backoff)


def declare_publisher(session: zenoh.Session, key: str, reliable_block: bool = True) -> zenoh.Publisher:
    """Rollouts and weights need `reliable_block`: Zenoh fragments large messages and, with the
    default congestion control (DROP), one fragment dropped on a full queue loses the whole
    message. BLOCK makes the sender wait instead. Publishers are reliable by default either way."""
    congestion = zenoh.CongestionControl.BLOCK if reliable_block else zenoh.CongestionControl.DROP
    return session.declare_publisher(key, congestion_control=congestion)


def fetch_with_retry(
    session: zenoh.Session,
    key: str,
    stop: threading.Event,
    what: str,
    timeout: float = 5.0,
    max_backoff: float = 10.0,
    decode: Callable[[bytes], Any] | None = None,
    drops: DropCounter | None = None,
    kind: str = "",
) -> Any:
    """`fetch` until it answers, waiting 0.5 s, 1 s, 2 s ... (at most `max_backoff`) in between:
    how late joiners wait for a learner that is not up yet. With `decode`, an answer that does not
    decode is dropped (counted in `drops` under `kind`) and asked for again, and the decoded value
    is returned. None if `stop` is set meanwhile."""
    for delay in _backoff(max_backoff):
        if stop.is_set():
            return None
        payload = fetch(session, key, timeout)
        if payload:
            if decode is None:
                return payload
            try:
                return decode(payload)
            except WireError as error:
                if drops is not None:
                    drops.drop(kind, error)
        log.info("no valid %s on %s yet; retrying in %.1f s", what, key, delay)
        stop.wait(delay)
    raise AssertionError("unreachable: _backoff never ends")


def join_run(
    session: zenoh.Session,
    keys: Keys,
    stop: threading.Event,
    drops: DropCounter,
    timeout: float = 5.0,
    max_backoff: float = 10.0,
) -> tuple[ExperimentConfig, bytes] | None:
    """What a late joiner (actor, evaluator) needs from the learner: the run config, decoded
    (invalid answers dropped and asked for again), and the latest weights payload. Waits with
    backoff while there is no learner; None if `stop` is set meanwhile."""
    experiment = fetch_with_retry(
        session, keys.config_query, stop, "run config", timeout, max_backoff, decode_config, drops, CONFIG
    )
    if experiment is None:
        return None
    weights = fetch_with_retry(session, keys.weights_query, stop, "weights", timeout, max_backoff)
    return None if weights is None else (experiment, weights)


def fetch(session: zenoh.Session, key: str, timeout: float = 5.0) -> bytes | None:
    """The first successful reply to a query on `key`, or None (no queryable yet, or timeout).

    A reply travels with the query's QoS (zenoh ignores `Query.reply(congestion_control=...)`),
    so the query asks for BLOCK: weights are large and fragmented, like rollouts. Queryables
    simply answer `query.reply(query.key_expr, payload)`. Blocks up to `timeout` seconds: call
    it from a service's own thread, never from a callback.
    """
    for answer in session.get(key, timeout=timeout, congestion_control=zenoh.CongestionControl.BLOCK):
        if answer.ok is not None:
            return answer.ok.payload.to_bytes()
    return None
