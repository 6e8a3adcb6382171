"""The context-informativeness diagnostic: its geometry, its null and its command, on a real scene."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from ctxnav.context.embeddings import EmbeddingConfig, load_embedding
from ctxnav.context.informativeness import (
    MEASURES,
    finite_mean,
    measure_scene,
    oracle_table,
    pair_context,
    pair_measures,
    permuted,
    spearman,
    turn_score,
)
from ctxnav.services.cli import main
from ctxnav.world.boxes import CLASS_ID, X1, X2
from ctxnav.world.scene import Scene
from ctxnav.world.task import TargetMap, TaskConfig

TARGET = "Sink"


@pytest.fixture(scope="module")
def sink_map(bathroom: Scene) -> TargetMap:
    return TargetMap(bathroom, TARGET, TaskConfig())


def test_spearman_known_cases() -> None:
    assert spearman(np.array([1.0, 2, 3, 4]), np.array([10.0, 20, 30, 40])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2, 3, 4]), np.array([4.0, 3, 2, 1])) == pytest.approx(-1.0)
    assert np.isnan(spearman(np.array([1.0, 1, 1]), np.array([1.0, 2, 3])))  # a constant side has no ranks


def test_finite_mean_skips_nan_quietly() -> None:
    assert finite_mean([1.0, float("nan"), 3.0]) == 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # np.nanmean would warn here
        assert np.isnan(finite_mean([float("nan"), float("nan")])) and np.isnan(finite_mean([]))


def test_a_pairs_shared_context_gives_the_same_measures(bathroom: Scene, sink_map: TargetMap) -> None:
    cosine = load_embedding(EmbeddingConfig(name="semantic")).cosine
    context = pair_context(bathroom, sink_map)
    for table in (cosine, permuted(cosine, np.random.default_rng(1))):
        assert pair_measures(bathroom, sink_map, table, context) == pair_measures(bathroom, sink_map, table)


def test_permuted_keeps_the_values_and_the_diagonal() -> None:
    cosine = load_embedding(EmbeddingConfig(name="semantic")).cosine
    shuffled = permuted(cosine, np.random.default_rng(0))
    assert not np.array_equal(shuffled, cosine)
    np.testing.assert_array_equal(np.diag(shuffled), 1.0)
    np.testing.assert_array_equal(np.sort(shuffled, axis=None), np.sort(cosine, axis=None))
    np.testing.assert_array_equal(shuffled, shuffled.T)


def test_turning_towards_the_targets_own_box_shortens_the_path(bathroom: Scene, sink_map: TargetMap) -> None:
    """The geometry the turn measure rests on: a target box left of centre comes closer by rotating
    left. Steering by the target's own box must score well above 0, and mirrored, exactly the opposite."""
    boxes, rows = bathroom.all_boxes()
    mine = boxes[:, CLASS_ID] == sink_map.class_id
    states = np.unique(rows[mine])
    states = states[sink_map.distance[states] > 0]  # in view, not yet visible
    x = np.array([(boxes[mine & (rows == s)][0, X1] + boxes[mine & (rows == s)][0, X2]) / 2 for s in states])
    score = turn_score(bathroom, sink_map.distance, states, x)
    assert len(states) > 20
    assert score > 0.3
    mirrored = turn_score(bathroom, sink_map.distance, states, bathroom.config.render.width - x)
    assert mirrored == pytest.approx(-score)


def test_the_oracle_table_shows_the_premise_and_shuffling_breaks_it(bathroom: Scene, sink_map: TargetMap) -> None:
    """The oracle's target row is each class's nearness to the sink in this very scene: the layout
    correlation must be strongly negative. Put into the semantic table, shuffling must undo it."""
    semantic = load_embedding(EmbeddingConfig(name="semantic")).cosine
    oracle = oracle_table(bathroom, sink_map.class_id, len(semantic))
    real = pair_measures(bathroom, sink_map, oracle)
    assert real.layout_rho < -0.9
    assert real.search_states > 0 and 0 <= real.target_in_view <= 1 and 0 <= real.peak_value <= 1
    assert real.distance_rho < pair_measures(bathroom, sink_map, semantic).distance_rho
    mixed = semantic.copy()
    mixed[sink_map.class_id], mixed[:, sink_map.class_id] = oracle[sink_map.class_id], oracle[sink_map.class_id]
    nulls = [pair_measures(bathroom, sink_map, permuted(mixed, np.random.default_rng(s))).layout_rho for s in range(8)]
    assert np.isfinite(nulls).all()
    assert np.mean(nulls) > real.layout_rho + 0.5


def test_measure_scene_skips_absent_targets_and_keeps_the_null_fixed(bathroom: Scene) -> None:
    tables = {"semantic": load_embedding(EmbeddingConfig(name="semantic")).cosine}
    first = list(measure_scene(bathroom, (TARGET, "Fridge"), tables, permutations=3))
    again = list(measure_scene(bathroom, (TARGET, "Fridge"), tables, permutations=3))
    assert [(m.embedding, m.real.target) for m in first] == [("semantic", TARGET), ("oracle", TARGET)]  # no fridge
    assert first[:1] == again[:1]  # the shuffles are fixed by the seed (the oracle's NaNs never compare equal)
    assert set(first[0].shuffled) == set(MEASURES) and np.isfinite(list(first[0].shuffled.values())).all()


def test_context_command_writes_rows(tmp_path, capsys) -> None:
    out = tmp_path / "context.json"
    argv = ["context", "--rooms", "bathroom", "--splits", "unseen_scenes_unseen_targets", "--embeddings", "semantic"]
    argv += ["--permutations", "2", "--width", "160", "--height", "120", "--cache-dir", "none", "--json", str(out)]
    assert main(argv) == 0
    assert "| unseen_scenes_unseen_targets | semantic | bathroom |" in capsys.readouterr().out
    rows = json.loads(out.read_text())["rows"]
    assert {(r["embedding"], r["room_type"]) for r in rows} == {
        (e, room) for e in ("semantic", "oracle") for room in ("bathroom", "all")
    }
    for row in rows:
        assert row["pairs"] > 0 and row["search_states"] > 0
        assert all(-1 <= row[m] <= 1 for m in MEASURES)
        shuffled = [row[f"{m}_shuffled"] for m in MEASURES]
        assert all(v is None for v in shuffled) if row["embedding"] == "oracle" else all(-1 <= v <= 1 for v in shuffled)
    assert "NaN" not in out.read_text()
    with pytest.raises(SystemExit):
        main([*argv[:-2], "--permutations", "0"])
