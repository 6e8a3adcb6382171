import numpy as np
import pytest

from ctxnav.world.classes import ROOM_TYPES
from ctxnav.world.navigation import ACTIONS, DONE
from ctxnav.world.render import Renderer
from ctxnav.world.rooms import get_room
from ctxnav.world.scene import Scene
from ctxnav.world.task import (
    DONE_FAILURE,
    LOST_FAILURE,
    SUCCESS,
    EpisodeSampler,
    SearchEpisode,
    TargetMap,
    TaskConfig,
)

CFG = TaskConfig()


@pytest.fixture(scope="module")
def sink(bathroom):
    return TargetMap(bathroom, "Sink", CFG)


def _state_where(mask):
    idx = np.flatnonzero(mask)
    assert len(idx), "no such state in the fixture scene"
    return int(idx[0])


def test_done_while_visible_is_success_with_reward_5(bathroom, sink):
    ep = SearchEpisode(bathroom, sink, _state_where(sink.visible), CFG)
    r = ep.step(DONE)
    assert (r.reward, r.terminated, r.truncated, r.outcome) == (5.0, True, False, SUCCESS)
    with pytest.raises(RuntimeError, match="episode is over"):
        ep.step(DONE)


def test_done_elsewhere_is_a_done_failure(bathroom, sink):
    ep = SearchEpisode(bathroom, sink, _state_where(~sink.visible), CFG)
    r = ep.step(DONE)
    assert (r.reward, r.terminated, r.outcome) == (-0.01, True, DONE_FAILURE)
    assert ep.spl == 0.0


def test_box_area_reward_only_when_it_beats_the_episode_maximum(bathroom, sink):
    T = bathroom.graph.transitions
    # find a state and a move that increases the target's box area from a non-zero start
    for s in range(bathroom.num_states):
        for a in range(8):
            t = T[s, a]
            if 0 < sink.area[s] < sink.area[t] and not sink.visible[t]:
                ep = SearchEpisode(bathroom, sink, s, CFG)
                r = ep.step(a)
                assert r.reward == pytest.approx(float(sink.area[t]))
                back = [b for b in range(8) if T[t, b] == s]
                if back:
                    assert ep.step(back[0]).reward == -0.01  # returning to a smaller box earns nothing
                return
    pytest.fail("no area-increasing move in the fixture scene")


def test_step_limit_is_a_lost_failure(bathroom, sink):
    cfg = TaskConfig(max_steps=3)
    ep = SearchEpisode(bathroom, sink, _state_where(~sink.visible), cfg)
    results = [ep.step(4) for _ in range(3)]  # rotate in place
    assert [r.truncated for r in results] == [False, False, True]
    assert results[-1].outcome == LOST_FAILURE and not results[-1].terminated


def test_without_done_signal_visibility_ends_the_episode(bathroom):
    cfg = TaskConfig(done_signal=False)
    tmap = TargetMap(bathroom, "Sink", cfg)
    T = bathroom.graph.transitions
    s = next(
        s for s in range(bathroom.num_states) if not tmap.visible[s] and any(tmap.visible[T[s, a]] for a in range(8))
    )
    a = next(a for a in range(8) if tmap.visible[T[s, a]])
    ep = SearchEpisode(bathroom, tmap, s, cfg)
    r = ep.step(a)
    assert (r.terminated, r.outcome, r.reward) == (True, SUCCESS, 5.0)
    assert tmap.path_length[s] == 1 and ep.spl == 1.0  # no Done counted in this mode


def test_a_perfect_agent_scores_spl_one(bathroom, sink):
    sampler = EpisodeSampler([bathroom], "known", CFG, seed=3)
    T = bathroom.graph.transitions
    for _ in range(20):
        ep = sampler.sample()
        dist = ep.target_map.distance
        assert ep.shortest == dist[ep.start] + 1 and dist[ep.start] > 0
        while ep.outcome is None:
            if ep.target_map.visible[ep.state]:
                ep.step(DONE)
            else:
                ep.step(min(range(8), key=lambda a: dist[T[ep.state, a]] if dist[T[ep.state, a]] >= 0 else 10**9))
        assert ep.outcome == SUCCESS and ep.spl == 1.0 and ep.steps == ep.shortest


def test_invalid_action_names_the_allowed_ones(bathroom, sink):
    ep = SearchEpisode(bathroom, sink, 0, CFG)
    with pytest.raises(ValueError, match=r"invalid action 9; allowed: 0..8 \(MoveAhead"):
        ep.step(9)
    assert len(ACTIONS) == 9


def test_starts_are_level_reachable_and_not_visible(bathroom):
    sampler = EpisodeSampler([bathroom], "known", CFG, seed=0)
    for _ in range(50):
        ep = sampler.sample()
        assert bathroom.graph.decompose(ep.start)[2] == bathroom.graph.level_pitch
        assert not ep.target_map.visible[ep.start] and ep.shortest > 1


def _instance_map(scene: Scene, state: int) -> np.ndarray:
    """The instance map the scene's boxes of `state` were read from: its position's cube pass."""
    renderer = Renderer(scene.config.render)
    renderer.build(scene.layout)
    position, heading, pitch = scene.graph.decompose(state)
    x, y = scene.graph.positions[position]
    pitches = scene.graph.config.pitches
    maps = renderer.render_position(float(x), float(y), scene.graph.yaws, pitches)
    renderer.close()
    return maps[heading * len(pitches) + pitch]


@pytest.mark.parametrize("room", ROOM_TYPES)
def test_targets_listed_for_a_scene_are_visible_and_reachable(room, small_world):
    scene = Scene(room, 0, small_world)
    sampler = EpisodeSampler([scene], "known", CFG, require_tasks=False)
    unseen = EpisodeSampler([scene], "unseen", CFG, require_tasks=False)
    r = get_room(room)
    listed = len(r.known_targets) + len(r.unseen_targets)
    available = len(sampler.tasks) + len(unseen.tasks)
    assert available >= listed - 2, f"too many paper targets dropped: {sampler.dropped + unseen.dropped}"
    positions = scene.graph.decompose(np.arange(scene.num_states))[0]
    for _, tmap, starts in sampler.tasks + unseen.tasks:
        assert tmap.visible.any() and len(starts) > 0
        assert (tmap.distance[starts] > 0).all()
        # check visibility independently from the raw instance map (the box pass's) of one visible state
        s = int(np.flatnonzero(tmap.visible)[0])
        instance = _instance_map(scene, s)
        ok = False
        for inst in scene.layout.instances:
            if inst.cls == tmap.target:
                pixels = int((instance == inst.index).sum())
                ok |= pixels >= CFG.min_target_pixels and scene.distances[positions[s], inst.index] <= 1.0
        assert ok
    for scene_name, _target, reason in sampler.dropped + unseen.dropped:
        assert scene_name == scene.name and reason


def test_sampler_drops_absent_targets_and_says_why(bathroom):
    sampler = EpisodeSampler([bathroom], {"bathroom": ("Sink", "Fridge")}, CFG)
    assert [t.target for _, t, _ in sampler.tasks] == ["Sink"]
    assert sampler.dropped == [(bathroom.name, "Fridge", "not in the scene")]
    with pytest.raises(ValueError, match="no \\(scene, target\\) pair.*Fridge: not in the scene"):
        EpisodeSampler([bathroom], {"bathroom": ("Fridge",)}, CFG)
    with pytest.raises(ValueError, match="unknown object class 'Unicorn'"):
        EpisodeSampler([bathroom], {"bathroom": ("Unicorn",)}, CFG)


def test_bad_task_config_names_the_field():
    with pytest.raises(ValueError, match="task.max_steps"):
        TaskConfig(max_steps=0)
    with pytest.raises(ValueError, match="task.min_target_pixels"):
        TaskConfig(min_target_pixels=0)
