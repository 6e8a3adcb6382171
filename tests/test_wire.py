"""The wire: round trips of every message kind, every rejection reason, and real Zenoh on loopback."""

from __future__ import annotations

import logging
import queue
import time

import msgpack
import numpy as np
import pytest
import torch
import zenoh

from ctxnav import wire
from ctxnav.config import to_dict
from ctxnav.context.grid import GridConfig
from ctxnav.context.relations import NUM_CLASSES
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.collect import RolloutCollector
from ctxnav.learning.learner import LearnerConfig
from ctxnav.learning.rollout import EpisodeStats, Rollout
from ctxnav.learning.vec_env import VecSearch
from ctxnav.models.policies import FEATURES, GRID, TARGET_ID, ModelConfig, build_model
from ctxnav.wire import Keys, WireError
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import WorldConfig
from ctxnav.world.task import SUCCESS, EpisodeSampler, TaskConfig
from tests.helpers import free_port

LSTM = ModelConfig(name="ours_lstm", feature_dim=8, hidden=16, lstm_layers=2)
EPISODES = [
    EpisodeStats("kitchen_3", "kitchen", "Toaster", SUCCESS, 12, 9, 0.75, 4.89),
    EpisodeStats("bathroom_1", "bathroom", "Mug", "lost_failure", 300, 14, 0.0, -3.0),
]


def make_rollout(t: int = 5, b: int = 4, features: int = 8, lstm: bool = True, seed: int = 0) -> Rollout:
    rng = np.random.default_rng(seed)
    state = None
    if lstm:
        state = tuple(rng.standard_normal((LSTM.lstm_layers, b, LSTM.hidden)).astype(np.float32) for _ in range(2))
    return Rollout(
        observations={
            TARGET_ID: rng.integers(0, 108, (t + 1, b)),
            GRID: rng.random((t + 1, b, 1, 16, 16)).astype(np.float32),
            FEATURES: rng.random((t + 1, b, 1, features)).astype(np.float16),
        },
        actions=rng.integers(0, 9, (t, b)),
        rewards=rng.standard_normal((t, b)).astype(np.float32),
        dones=rng.random((t, b)) < 0.2,
        behaviour_logp=-rng.random((t, b)).astype(np.float32),
        starts=rng.random((t + 1, b)) < 0.2,
        policy_version=7,
        initial_state=state,
    )


def assert_same_rollout(a: Rollout, b: Rollout) -> None:
    assert a.observations.keys() == b.observations.keys()
    pairs = [(a.observations[k], b.observations[k]) for k in a.observations]
    pairs += [(getattr(a, n), getattr(b, n)) for n in ("actions", "rewards", "dones", "behaviour_logp", "starts")]
    if a.initial_state is not None:
        pairs += list(zip(a.initial_state, b.initial_state))
    else:
        assert b.initial_state is None
    for x, y in pairs:
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y)
    assert a.policy_version == b.policy_version


DELETE = object()


def as_wire(arr: np.ndarray) -> dict:
    """An array as the wire spells it, written out here rather than by the module under test."""
    return {"dtype": arr.dtype.name, "shape": list(arr.shape), "data": arr.tobytes()}


def tamper(data: bytes, path: tuple, value) -> bytes:
    """The message with the field at `path` (keys/indices) replaced, or deleted when value is DELETE."""
    message = msgpack.unpackb(data)
    node = message
    for step in path[:-1]:
        node = node[step]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgpack.packb(message)


def reason_of(decode, data: bytes, **kw) -> str:
    with pytest.raises(WireError) as info:
        decode(data, **kw)
    return info.value.reason


# ---- round trips --------------------------------------------------------------------------


def test_rollout_round_trip_with_lstm_state_and_episodes():
    rollout = make_rollout()
    message = wire.decode_rollout(wire.encode_rollout("actor-1", rollout, EPISODES))
    assert message.actor_id == "actor-1"
    assert_same_rollout(rollout, message.rollout)
    assert message.episodes == EPISODES
    assert message.rollout.rewards.flags.writeable  # torch.from_numpy takes it without a warning


def test_rollout_round_trip_without_state_or_episodes_takes_numpy_scalars():
    rollout = make_rollout(lstm=False)
    episode = EpisodeStats("k", "kitchen", "Mug", SUCCESS, np.int64(3), np.int32(3), np.float64(1.0), np.float32(5))
    message = wire.decode_rollout(wire.encode_rollout("a", rollout, [episode]))
    assert_same_rollout(rollout, message.rollout)
    assert message.episodes == [EpisodeStats("k", "kitchen", "Mug", SUCCESS, 3, 3, 1.0, 5.0)]


def test_weights_round_trip_gives_identical_tensors_that_load():
    torch.manual_seed(0)
    model = build_model(LSTM, GridConfig(history=1))
    version, model_dict, state = wire.decode_weights(wire.encode_weights(12, LSTM, model.state_dict()))
    assert version == 12 and model_dict == to_dict(LSTM)
    assert state.keys() == model.state_dict().keys()
    for name, tensor in model.state_dict().items():
        assert state[name].dtype == tensor.dtype and torch.equal(state[name], tensor)
    fresh = build_model(ModelConfig(**model_dict), GridConfig(history=1))
    fresh.load_state_dict(state)  # strict: every name and shape fits
    assert all(torch.equal(a, b) for a, b in zip(fresh.parameters(), model.parameters()))


def test_config_round_trip():
    config = ExperimentConfig(
        targets=("Toaster", "Mug"),
        scene_indices=(0, 1),
        model=ModelConfig(name="ours"),
        world=WorldConfig(render=RenderConfig(width=200, height=150)),
        learner=LearnerConfig(gamma=0.7, reward_clip=1.0),
    )
    assert wire.decode_config(wire.encode_config(config)) == config
    assert wire.decode_config(wire.encode_config(ExperimentConfig())) == ExperimentConfig()


def test_evaluation_round_trip():
    results = {"success": 0.5, "spl": 0.25, "episodes": 40, "by_room": {"kitchen": {"success": 1.0}}, "model": "ours"}
    message = wire.decode_evaluation(wire.encode_evaluation(3, 1000, "validation", results))
    assert (message.version, message.frames, message.split, message.results) == (3, 1000, "validation", results)


# ---- rejections ---------------------------------------------------------------------------


def test_oversized_is_refused_before_unpacking(monkeypatch):
    def no_unpack(*args, **kw):
        raise AssertionError("unpacked an oversized message")

    monkeypatch.setattr(wire.msgpack, "unpackb", no_unpack)
    huge = bytes(wire.DEFAULT_LIMITS[wire.ROLLOUT] + 1)
    assert reason_of(wire.decode_rollout, huge) == "oversized"
    assert reason_of(wire.decode_rollout, memoryview(huge)) == "oversized"
    assert reason_of(wire.decode_evaluation, bytes(wire.MiB + 1)) == "oversized"


def test_size_limit_is_configurable_and_zbytes_are_measured_first():
    data = wire.encode_config(ExperimentConfig())
    assert reason_of(wire.decode_config, data, max_bytes=len(data) - 1) == "oversized"
    assert wire.decode_config(data, max_bytes=len(data)) == ExperimentConfig()
    assert reason_of(wire.decode_config, zenoh.ZBytes(data), max_bytes=len(data) - 1) == "oversized"
    assert wire.decode_config(zenoh.ZBytes(data)) == ExperimentConfig()


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xc1",  # never used in msgpack
        b"\x92\x01",  # a list of two with one item
        msgpack.packb({"kind": "rollout"}) + b"\x00",  # extra data
        msgpack.packb({1: "int keys"}),
        msgpack.packb({"kind": msgpack.ExtType(5, b"code")}),
        msgpack.packb(["kind", "rollout"]),  # not a map
        msgpack.packb("rollout"),
        bytes(np.random.default_rng(0).integers(0, 256, 1000, dtype=np.uint8)),
    ],
)
def test_malformed_bytes_are_refused(data):
    assert reason_of(wire.decode_rollout, data) == "malformed"


def test_wrong_kind_and_wrong_schema_are_their_own_reasons():
    evaluation = wire.encode_evaluation(1, 2, "test", {})
    assert reason_of(wire.decode_rollout, evaluation) == "wrong_kind"
    assert reason_of(wire.decode_evaluation, tamper(evaluation, ("kind",), DELETE)) == "wrong_kind"
    for schema in (wire.SCHEMA + 1, 0, True, "1", None):
        assert reason_of(wire.decode_evaluation, tamper(evaluation, ("schema",), schema)) == "wrong_schema"


@pytest.mark.parametrize(
    ("path", "value", "match"),
    [
        (("actions",), DELETE, "rollout.actions is missing"),
        (("policy_version",), "3", "rollout.policy_version must be an integer"),
        (("policy_version",), -1, "rollout.policy_version must be an integer >= 0"),
        (("policy_version",), True, "rollout.policy_version"),
        (("actor_id",), "a/b", "rollout.actor_id"),
        (("frames",), 21, r"rollout.frames must be T \* B = 20"),
        (("observations",), [1, 2], "rollout.observations must be a map"),
        (("rewards",), [0.0] * 20, "rollout.rewards must be an array map"),
        (("rewards", "dtype"), "object", "rollout.rewards.dtype must be one of"),
        (("rewards", "dtype"), "O", "rollout.rewards.dtype"),
        (("rewards", "dtype"), "<f4", "rollout.rewards.dtype"),
        (("rewards", "shape"), [5, -4], "rollout.rewards.shape"),
        (("rewards", "shape"), [5, 4.0], "rollout.rewards.shape"),
        (("rewards", "shape"), [1] * 9, "rollout.rewards.shape"),
        (("rewards", "data"), b"\x00" * 79, "rollout.rewards.data must be 80 bytes"),
        (("rewards", "data"), "text", "rollout.rewards.data"),
        (("dones", "data"), b"\x02" * 20, "bool bytes other than 0 and 1"),
        (("initial_state",), [1], "rollout.initial_state must be null or a list of two arrays"),
        (("episodes",), {"a": 1}, "rollout.episodes must be a list"),
        (("episodes", 0), "episode", r"rollout.episodes\[0\] must be a map"),
        (("episodes", 1, "steps"), 1.5, r"rollout.episodes\[1\].steps must be an integer"),
        (("episodes", 0, "outcome"), "won", r"rollout.episodes\[0\].outcome must be one of"),
        (("episodes", 0, "spl"), 1.5, r"rollout.episodes\[0\].spl must be in \[0, 1\]"),
        (("episodes", 0, "target"), DELETE, r"rollout.episodes\[0\].target is missing"),
    ],
)
def test_bad_rollout_fields_name_the_field(path, value, match):
    data = tamper(wire.encode_rollout("actor-1", make_rollout(), EPISODES), path, value)
    with pytest.raises(WireError, match=match) as info:
        wire.decode_rollout(data)
    assert info.value.reason == "bad_field"


def nan_array(shape: tuple[int, ...]) -> dict:
    arr = np.zeros(shape, np.float32)
    arr.flat[1] = np.nan
    return as_wire(arr)


def test_non_finite_values_are_refused():
    data = wire.encode_rollout("actor-1", make_rollout(), EPISODES)
    assert reason_of(wire.decode_rollout, tamper(data, ("rewards",), nan_array((5, 4)))) == "non_finite"
    assert reason_of(wire.decode_rollout, tamper(data, ("observations", GRID), nan_array((6, 4, 1, 16, 16)))) == (
        "non_finite"
    )
    assert reason_of(wire.decode_rollout, tamper(data, ("episodes", 0, "total_reward"), float("inf"))) == "non_finite"
    weights = wire.encode_weight_arrays(1, to_dict(LSTM), {"w": np.ones((3, 3), np.float32)})
    assert reason_of(wire.decode_weight_arrays, tamper(weights, ("state", "w"), nan_array((3, 3)))) == "non_finite"
    evaluation = wire.encode_evaluation(1, 2, "test", {"rooms": {"kitchen": 0.5}})
    assert reason_of(wire.decode_evaluation, tamper(evaluation, ("results", "rooms", "kitchen"), float("nan"))) == (
        "non_finite"
    )


@pytest.fixture(scope="module")
def collected(bathroom) -> list[Rollout]:
    """Rollouts of the actors' own collector: stacks of 4 grids and 4 (made-up, float16) feature
    vectors, episodes of at most 3 steps so that several start inside each rollout."""
    sampler = EpisodeSampler([bathroom], {"bathroom": ("LightSwitch", "Sink")}, TaskConfig(max_steps=3), seed=0)
    features = {bathroom.name: np.random.default_rng(0).random((bathroom.num_states, 8)).astype(np.float16)}
    config = ModelConfig(name="ours", feature_dim=8)
    vec = VecSearch(sampler.sample, 4, config.spec, GridConfig(), np.eye(NUM_CLASSES, dtype=np.float32), None, features)
    collector = RolloutCollector(vec, build_model(config, GridConfig()), 5, seed=0)
    return [collector.collect(0)[0] for _ in range(3)]


def test_frame_stacks_travel_as_their_newest_frames(collected):
    assert all(r.starts[1:].any() for r in collected)  # the rebuild restarts stacks inside the rollout
    for rollout in collected:
        data = wire.encode_rollout("actor-1", rollout)
        sent = msgpack.unpackb(data)
        assert set(sent["stacks"]) == {GRID, FEATURES} and set(sent["observations"]) == {TARGET_ID}
        assert rollout.observations[FEATURES].dtype == np.float16
        # (T+1) H / (T + H) = 24 / 9 fewer bytes for the stacks, T = 5 steps of H = 4 frames
        assert len(data) < 0.4 * sum(arr.nbytes for arr in rollout.observations.values())
        assert_same_rollout(rollout, wire.decode_rollout(data).rollout)


def test_stacks_that_break_the_stacking_rule_travel_whole(collected):
    rollout = Rollout(**{**vars(collected[0]), "observations": dict(collected[0].observations)})
    rollout.observations[GRID] = rollout.observations[GRID].copy()
    rollout.observations[GRID][2, 0, 0] += 1.0  # no longer a frame its predecessor held
    data = wire.encode_rollout("actor-1", rollout)
    sent = msgpack.unpackb(data)
    assert set(sent["stacks"]) == {FEATURES} and set(sent["observations"]) == {TARGET_ID, GRID}
    assert_same_rollout(rollout, wire.decode_rollout(data).rollout)


@pytest.mark.parametrize(
    ("path", "value", "reason", "match"),
    [
        (("stacks",), DELETE, "bad_field", "rollout.stacks is missing"),
        (("stacks", TARGET_ID), {}, "bad_field", r"rollout.stacks\['target_id'\] must be one of grid"),
        (("observations", GRID), as_wire(np.zeros((6, 4, 4, 16, 16), np.float32)), "bad_field", "not also in"),
        (("stacks", GRID), [1], "bad_field", r"rollout.stacks\['grid'\] must be a map"),
        (("stacks", GRID, "head"), DELETE, "bad_field", r"rollout.stacks\['grid'\].head is missing"),
        (("stacks", GRID, "head"), as_wire(np.zeros((3, 4, 16, 16), np.float32)), "bad_field", "head must be"),
        (("stacks", GRID, "head"), as_wire(np.zeros((4,), np.float32)), "bad_field", "head must be"),
        (("stacks", GRID, "newest"), as_wire(np.zeros((4, 4, 16, 16), np.float32)), "bad_field", "newest must be"),
        (("stacks", FEATURES, "newest"), as_wire(np.zeros((5, 4, 8), np.float32)), "bad_field", "a float16 array"),
        (("stacks", GRID, "newest"), nan_array((5, 4, 16, 16)), "non_finite", "non-finite"),
    ],
)
def test_bad_stacks_are_refused(collected, path, value, reason, match):
    data = tamper(wire.encode_rollout("actor-1", collected[0]), path, value)
    with pytest.raises(WireError, match=match) as info:
        wire.decode_rollout(data)
    assert info.value.reason == reason


def test_stacks_rebuilt_over_the_size_limit_are_refused(collected):
    data = wire.encode_rollout("actor-1", collected[0])
    assert wire.decode_rollout(data, max_bytes=3 * len(data)).rollout.frames == 20
    assert reason_of(wire.decode_rollout, data, max_bytes=len(data) + 100) == "oversized"


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("actions", as_wire(np.full((5, 4), 9)), "actions must be integers in 0..8"),
        ("behaviour_logp", as_wire(np.full((5, 4), 0.5, np.float32)), "behaviour_logp must be <= 0"),
        ("starts", as_wire(np.zeros((5, 4), bool)), "rollout.starts must be"),
        ("actions", as_wire(np.zeros((5, 0), np.int64)), "rollout.actions must be"),
        ("rewards", as_wire(np.zeros((5, 4), np.int32)), "rollout.rewards must be"),
        (
            "initial_state",
            [as_wire(np.zeros((2, 4, 16), np.float32)), as_wire(np.zeros((2, 1, 16), np.float32))],
            "initial_state must be two float32",
        ),
        (
            "initial_state",
            [as_wire(np.zeros((2, 4, 16), np.float64)), as_wire(np.zeros((2, 4, 16), np.float64))],
            "initial_state must be two float32",
        ),
    ],
)
def test_invalid_rollouts_are_refused(field, value, match):
    data = tamper(wire.encode_rollout("actor-1", make_rollout(), EPISODES), (field,), value)
    with pytest.raises(WireError, match=match) as info:
        wire.decode_rollout(data)
    assert info.value.reason == "invalid_rollout"


def test_encoders_refuse_what_decoders_would_drop():
    bad = make_rollout()
    bad.actions[0, 0] = 9
    with pytest.raises(ValueError, match="actions"):
        wire.encode_rollout("actor-1", bad)
    with pytest.raises(ValueError, match="actor id"):
        wire.encode_rollout("actor 1", make_rollout())
    with pytest.raises(WireError, match="float32"):
        wire.encode_weight_arrays(0, to_dict(LSTM), {"steps": np.zeros(1, np.int64)})
    objects = make_rollout()
    objects.observations["names"] = np.array([[None] * 4] * 6, dtype=object)
    with pytest.raises(WireError, match="arrays on the wire"):
        wire.encode_rollout("actor-1", objects)


def test_bad_weights_config_and_evaluation_fields():
    weights = wire.encode_weight_arrays(1, to_dict(LSTM), {"w": np.ones(2, np.float32)})
    assert reason_of(wire.decode_weight_arrays, tamper(weights, ("model", "name"), "nope")) == "bad_field"
    assert reason_of(wire.decode_weight_arrays, tamper(weights, ("model", "hidden"), "16")) == "bad_field"
    with pytest.raises(WireError, match=r"weights.state\['w'\] must be a float32 array"):
        wire.decode_weight_arrays(tamper(weights, ("state", "w"), as_wire(np.zeros(2, np.int64))))
    config = wire.encode_config(ExperimentConfig())
    with pytest.raises(WireError, match="unknown config field 'learner.gama'") as info:
        wire.decode_config(tamper(config, ("config", "learner", "gama"), 0.5))
    assert info.value.reason == "bad_field"
    evaluation = wire.encode_evaluation(1, 2, "test", {})
    for path, value in ((("results", "curve"), [1, 2]), (("results", "ok"), True), (("split",), ""), (("frames",), -1)):
        assert reason_of(wire.decode_evaluation, tamper(evaluation, path, value)) == "bad_field"


def test_error_messages_stay_short_for_huge_fields():
    data = tamper(wire.encode_evaluation(1, 2, "test", {}), ("split",), bytes(10_000_000))
    with pytest.raises(WireError) as info:
        wire.decode_evaluation(data, max_bytes=20_000_000)
    assert len(str(info.value)) < 200 and "10000000 bytes" in str(info.value)


def test_wire_error_reasons_are_a_fixed_set():
    with pytest.raises(ValueError, match="unknown wire error reason"):
        WireError("bad luck", "message")


# ---- drop counting ------------------------------------------------------------------------


def test_drop_counter_counts_and_warns_once_per_kind_and_reason(caplog):
    drops = wire.DropCounter()
    caplog.set_level(logging.DEBUG, logger="ctxnav.wire")
    for data in (b"\xc1", b"\xc1", b"\x92", bytes(wire.MiB + 1)):
        try:
            wire.decode_evaluation(data)
        except WireError as error:
            drops.drop(wire.EVALUATION, error)
    try:
        wire.decode_rollout(b"\xc1")
    except WireError as error:
        drops.drop(wire.ROLLOUT, error)
    assert drops.counts() == {
        ("evaluation", "malformed"): 3,
        ("evaluation", "oversized"): 1,
        ("rollout", "malformed"): 1,
    }
    records = [r for r in caplog.records if r.name == "ctxnav.wire"]
    warn, debug = logging.WARNING, logging.DEBUG
    assert [r.levelno for r in records] == [warn, debug, debug, warn, warn]
    assert all("dropped a" in r.getMessage() for r in records)


# ---- keys ---------------------------------------------------------------------------------


@pytest.mark.parametrize("run", ["", "a/b", "a*", "a b", "run.1", "ünï", "**", None])
def test_run_names_are_key_safe(run):
    with pytest.raises(ValueError, match="run name"):
        Keys(run)


def test_every_key_lives_under_the_run_prefix_and_wildcards_match():
    keys = Keys("exp-1_a")
    names = [keys.rollouts("actor-3"), keys.actor_alive("actor-3")]
    names += [keys.rollouts_wildcard, keys.weights, keys.weights_query, keys.config_query]
    names += [keys.actor_alive_wildcard, keys.evaluation]
    assert len(set(names)) == len(names)
    assert all(name.startswith("ctxnav/exp-1_a/") for name in names)
    assert zenoh.KeyExpr(keys.rollouts_wildcard).includes(zenoh.KeyExpr(keys.rollouts("actor-3")))
    assert zenoh.KeyExpr(keys.actor_alive_wildcard).includes(zenoh.KeyExpr(keys.actor_alive("actor-3")))
    other = Keys("exp-2")
    assert not zenoh.KeyExpr(other.rollouts_wildcard).intersects(zenoh.KeyExpr(keys.rollouts("actor-3")))
    assert not zenoh.KeyExpr(keys.weights).intersects(zenoh.KeyExpr(keys.weights_query))
    with pytest.raises(ValueError, match="actor id"):
        keys.rollouts("a/*")


# ---- real Zenoh ---------------------------------------------------------------------------


@pytest.fixture
def two_sessions():
    """A listening session (the rendezvous point) and one connected to it, over loopback TCP."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = wire.open_session(listen=[endpoint])
    client = wire.open_session(connect=[endpoint])
    yield server, client
    client.close()
    server.close()
    assert server.is_closed() and client.is_closed()


def wait_until(condition, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_session_config_is_peer_without_multicast():
    config = wire.session_config(listen=["tcp/127.0.0.1:7447"])
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("listen/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert config.get_json("connect/endpoints") == "[]"
    with pytest.raises(TypeError, match="list of endpoints"):
        wire.session_config(connect="tcp/127.0.0.1:7447")


def test_a_large_rollout_crosses_a_block_publisher(two_sessions):
    server, client = two_sessions
    keys = Keys("test")
    inbox: queue.Queue[zenoh.Sample] = queue.Queue(maxsize=4)
    subscriber = server.declare_subscriber(keys.rollouts_wildcard, inbox.put_nowait)
    publisher = wire.declare_publisher(client, keys.rollouts("actor-1"))
    assert publisher.congestion_control == zenoh.CongestionControl.BLOCK
    assert publisher.reliability == zenoh.Reliability.RELIABLE
    assert wait_until(lambda: publisher.matching_status.matching), "the subscriber never became visible"
    rollout = make_rollout(b=32, features=1280 * 8, seed=1)
    data = wire.encode_rollout("actor-1", rollout, EPISODES)
    assert len(data) > 4_000_000
    publisher.put(data)
    sample = inbox.get(timeout=20)
    assert sample.congestion_control == zenoh.CongestionControl.BLOCK and str(sample.key_expr) == keys.rollouts(
        "actor-1"
    )
    message = wire.decode_rollout(sample.payload)  # ZBytes: measured before it is copied
    assert message.actor_id == "actor-1" and message.episodes == EPISODES
    assert_same_rollout(rollout, message.rollout)
    subscriber.undeclare()


def test_a_queryable_serves_weights_to_a_late_joiner(two_sessions):
    server, client = two_sessions
    keys = Keys("test")
    model = build_model(LSTM, GridConfig(history=1))
    payload = wire.encode_weights(5, LSTM, model.state_dict())
    queryable = server.declare_queryable(keys.weights_query, lambda query: query.reply(query.key_expr, payload))
    deadline, answer = time.monotonic() + 10.0, None
    while answer is None and time.monotonic() < deadline:  # until the queryable's declaration arrives
        answer = wire.fetch(client, keys.weights_query, timeout=1.0)
        time.sleep(0.02)
    assert answer is not None, "the queryable never answered"
    version, model_dict, state = wire.decode_weights(answer)
    assert version == 5 and model_dict == to_dict(LSTM)
    assert all(torch.equal(state[name], tensor) for name, tensor in model.state_dict().items())
    assert wire.fetch(client, keys.config_query, timeout=0.2) is None  # nobody serves it
    queryable.undeclare()


def test_a_peer_started_before_the_rendezvous_point_connects_later():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    early = wire.open_session(connect=[endpoint])  # nothing listens yet: must not fail
    server = wire.open_session(listen=[endpoint])
    try:
        inbox: queue.Queue[zenoh.Sample] = queue.Queue()
        server.declare_subscriber(Keys("test").evaluation, inbox.put_nowait)
        publisher = wire.declare_publisher(early, Keys("test").evaluation, reliable_block=False)
        assert publisher.congestion_control == zenoh.CongestionControl.DROP
        assert wait_until(lambda: publisher.matching_status.matching, timeout=15.0), "never connected"
        publisher.put(wire.encode_evaluation(1, 10, "test", {"success": 1.0}))
        assert wire.decode_evaluation(inbox.get(timeout=10).payload).results == {"success": 1.0}
    finally:
        early.close()
        server.close()


def test_listening_peers_link_up_directly_through_the_rendezvous_point():
    """Peers do not forward: evaluator -> dashboard works because both listen and gossip introduces them."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    evaluation = Keys("test").evaluation
    server = wire.open_session(listen=[endpoint])
    evaluator = wire.open_session(listen=["tcp/127.0.0.1:0"], connect=[endpoint])
    dashboard = wire.open_session(listen=["tcp/127.0.0.1:0"], connect=[endpoint])
    try:
        inbox: queue.Queue[zenoh.Sample] = queue.Queue()
        dashboard.declare_subscriber(evaluation, inbox.put_nowait)
        publisher = wire.declare_publisher(evaluator, evaluation, reliable_block=False)
        assert wait_until(lambda: publisher.matching_status.matching), "the peers never linked up"
        publisher.put(wire.encode_evaluation(2, 20, "validation", {"spl": 0.5}))
        assert wire.decode_evaluation(inbox.get(timeout=10).payload).results == {"spl": 0.5}
    finally:
        for session in (evaluator, dashboard, server):
            session.close()


def test_liveliness_tokens_tell_the_learner_which_actors_are_alive(two_sessions):
    learner, actor = two_sessions
    keys = Keys("test")
    alive: queue.Queue[zenoh.Sample] = queue.Queue()
    learner.liveliness().declare_subscriber(keys.actor_alive_wildcard, alive.put_nowait, history=True)
    token = actor.liveliness().declare_token(keys.actor_alive("actor-7"))
    sample = alive.get(timeout=10)
    assert (str(sample.key_expr), sample.kind) == (keys.actor_alive("actor-7"), zenoh.SampleKind.PUT)
    token.undeclare()
    sample = alive.get(timeout=10)
    assert (str(sample.key_expr), sample.kind) == (keys.actor_alive("actor-7"), zenoh.SampleKind.DELETE)


def test_deploy_zenoh_configs_load_and_take_our_endpoints():
    """Every committed deploy/zenoh/*.json5 is a valid Zenoh config; endpoints given override it."""
    import json
    from pathlib import Path

    files = sorted((Path(__file__).parent.parent / "deploy" / "zenoh").glob("*.json5"))
    assert len(files) >= 5
    for path in files:
        config = wire.session_config(connect=["tcp/127.0.0.1:7999"], config_file=path)
        assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7999"]
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    bare = wire.session_config()
    assert json.loads(bare.get_json("listen/endpoints")) == [] and json.loads(bare.get_json("mode")) == "peer"
    with pytest.raises(ValueError, match="zenoh config"):
        wire.session_config(config_file=files[0].parent / "missing.json5")


def test_a_client_session_without_its_router_retries_until_stopped():
    """Client mode fails while the router is down: without `stop` that is an error, with it a retry
    (with backoff) that a stop request ends with None."""
    import threading
    from pathlib import Path

    client = Path(__file__).parent.parent / "deploy" / "zenoh" / "client.json5"
    nowhere = [f"tcp/127.0.0.1:{free_port()}"]
    with pytest.raises(zenoh.ZError):
        wire.open_session(connect=nowhere, config_file=client)
    stop = threading.Event()
    threading.Timer(1.5, stop.set).start()
    t0 = time.monotonic()
    assert wire.open_session(connect=nowhere, config_file=client, stop=stop) is None
    assert 1.4 < time.monotonic() - t0 < 5.0  # it kept trying until the stop, then returned at once
