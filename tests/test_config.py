"""Configs to and from plain data and files: round trips, defaults, and errors that name the field."""

from __future__ import annotations

import json

import pytest

from ctxnav import config as config_module
from ctxnav.config import from_dict, load_config_file, merge, to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.learner import LearnerConfig
from ctxnav.models.policies import ModelConfig
from ctxnav.world.render import RenderConfig
from ctxnav.world.scene import WorldConfig

CUSTOM = ExperimentConfig(
    targets=("Toaster", "Mug"),
    scene_indices=(0, 1),
    model=ModelConfig(name="ours"),
    world=WorldConfig(render=RenderConfig(width=200, height=150)),
    learner=LearnerConfig(gamma=0.7, reward_clip=1.0),
)


@pytest.mark.parametrize("config", [ExperimentConfig(), CUSTOM], ids=["default", "custom"])
def test_round_trip_through_json(config):
    data = json.loads(json.dumps(to_dict(config)))  # proves the plain data is JSON-safe
    assert from_dict(ExperimentConfig, data) == config


def test_to_dict_is_plain_nested_data():
    data = to_dict(CUSTOM)
    assert data["targets"] == ["Toaster", "Mug"] and data["scene_indices"] == [0, 1]
    assert data["world"]["render"]["width"] == 200 and data["world"]["render"]["light_direction"] == [0.4, 0.3, 1.0]
    assert data["learner"]["reward_clip"] == 1.0 and data["embedding"]["vectors_path"] is None
    with pytest.raises(TypeError, match="dataclass instance"):
        to_dict(ExperimentConfig)


def test_lists_become_tuples_and_ints_become_floats():
    config = from_dict(ExperimentConfig, {"scene_indices": [3], "world": {"render": {"light_direction": [0, 1, 2]}}})
    assert config.scene_indices == (3,)
    assert config.world.render.light_direction == (0.0, 1.0, 2.0)
    assert all(type(v) is float for v in config.world.render.light_direction)
    assert from_dict(LearnerConfig, {"gamma": 1}).gamma == 1.0


def test_missing_fields_take_defaults_and_a_partial_table_keeps_the_fields_default():
    config = from_dict(ExperimentConfig, {"num_envs": 4, "task": {"done_signal": False}})
    assert config.num_envs == 4 and config.learner == LearnerConfig()
    # ExperimentConfig's task default trains with a 200-step cap, not TaskConfig's 300.
    assert config.task.max_steps == 200 and config.task.done_signal is False
    assert from_dict(ExperimentConfig, {}) == ExperimentConfig()


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"learner": {"gama": 0.5}}, "unknown config field 'learner.gama'; known: rollout_length, gamma, "),
        ({"world": {"render": {"widht": 1}}}, "unknown config field 'world.render.widht'"),
        ({"seeds": 1}, "unknown config field 'seeds'"),
        ({"learner": {"gamma": "high"}}, "learner.gamma must be a number, got 'high'"),
        ({"learner": {"gamma": True}}, "learner.gamma must be a number, got True"),
        ({"learner": {"reward_clip": "1"}}, "learner.reward_clip must be a number or null, got '1'"),
        ({"num_envs": 2.0}, "num_envs must be an integer, got 2.0"),
        ({"num_envs": False}, "num_envs must be an integer, got False"),
        ({"task": {"done_signal": 1}}, "task.done_signal must be true or false, got 1"),
        ({"model": {"name": 3}}, "model.name must be a string, got 3"),
        ({"learner": 0.7}, "learner must be a table of LearnerConfig fields, got 0.7"),
        ({"targets": 3}, "targets must be a string or a list of strings, got 3"),
        ({"targets": ["Mug", 3]}, r"targets\[1\] must be a string, got 3"),
        ({"scene_indices": "0-1"}, "scene_indices must be a list of integers or null, got '0-1'"),
        ({"splits": {"train_pool": [0, 5, 9]}}, "splits.train_pool must be a list of 2 integers, got"),
        ({"world": {"render": {"light_direction": [1, "x", 2]}}}, r"world.render.light_direction\[1\] must be"),
    ],
)
def test_bad_data_names_the_full_path(data, message):
    with pytest.raises(ValueError, match=message):
        from_dict(ExperimentConfig, data)


def test_the_configs_own_checks_propagate():
    with pytest.raises(ValueError, match="learner.gamma has an invalid value: 1.5"):
        from_dict(ExperimentConfig, {"learner": {"gamma": 1.5}})
    with pytest.raises(ValueError, match="unknown model 'best'"):
        from_dict(ExperimentConfig, {"model": {"name": "best"}})
    with pytest.raises(ValueError, match="unknown room type 'garage'"):
        from_dict(ExperimentConfig, {"room_types": ["garage"]})


def test_merge_replaces_nested_fields_and_keeps_the_rest():
    merged = merge(CUSTOM, {"learner": {"gamma": 0.9}, "num_envs": 8, "scene_indices": [4, 5]})
    assert merged.learner == LearnerConfig(gamma=0.9, reward_clip=1.0)
    assert merged.num_envs == 8 and merged.scene_indices == (4, 5)
    assert merged.world == CUSTOM.world and merged.targets == CUSTOM.targets
    assert merge(CUSTOM, {"model": ModelConfig(name="baseline")}).model.name == "baseline"  # typed values too
    with pytest.raises(ValueError, match="unknown config field 'learner.gama'"):
        merge(CUSTOM, {"learner": {"gama": 0.9}})
    with pytest.raises(ValueError, match="learner.gamma has an invalid value"):
        merge(CUSTOM, {"learner": {"gamma": -1.0}})


def test_load_toml_file(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(
        """
targets = ["Toaster", "Mug"]
scene_indices = [0, 1]
num_envs = 4

[model]
name = "ours"

[world.render]
width = 200
height = 150

[learner]
gamma = 0.7
reward_clip = 1
"""
    )
    assert load_config_file(ExperimentConfig, path) == merge(CUSTOM, {"num_envs": 4})


def test_load_json_file_with_null(tmp_path):
    path = tmp_path / "run.json"
    data = to_dict(CUSTOM) | {"scene_indices": None}
    path.write_text(json.dumps(data))
    assert load_config_file(ExperimentConfig, str(path)) == merge(CUSTOM, {"scene_indices": None})


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("bad.toml", "[learner]\ngama = 0.5\n", r"config file .*bad.toml: unknown config field 'learner.gama'"),
        ("bad.toml", "[learner\n", r"config file .*bad.toml: "),
        ("bad.json", '{"learner": {"gamma": "high"}}', "learner.gamma must be a number, got 'high'"),
        ("bad.json", "[1, 2]", "the config must be a table of ExperimentConfig fields"),
        ("bad.json", "{", r"config file .*bad.json: "),
        ("run.yaml", "learner: {}", "config files must end in .json or .toml, got 'run.yaml'"),
    ],
)
def test_bad_files_name_the_file_and_the_field(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_config_file(ExperimentConfig, path)


def test_toml_without_tomllib_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(config_module, "tomllib", None)
    path = tmp_path / "run.toml"
    path.write_text("num_envs = 4\n")
    with pytest.raises(ValueError, match=r"TOML needs Python 3.11 or newer \(tomllib\); use a .json config"):
        load_config_file(ExperimentConfig, path)
