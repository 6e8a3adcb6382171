"""The command line's flags come from the config dataclasses: each field a flag, with the field's own
documentation and default, read back into the same config (or from a --service-config file)."""

from __future__ import annotations

import dataclasses

import pytest

from ctxnav.config import field_docs, to_dict
from ctxnav.experiment import ExperimentConfig
from ctxnav.learning.learner import LearnerConfig
from ctxnav.services.actor.service import ActorServiceConfig
from ctxnav.services.cli import EXPERIMENT_FLAGS, _experiment, build_parser
from ctxnav.services.evaluator.service import EvaluatorServiceConfig
from ctxnav.services.flags import config_from_flags
from ctxnav.services.launcher import ClusterConfig
from ctxnav.services.learner.service import LearnerServiceConfig
from ctxnav.services.router import RouterConfig
from ctxnav.storage import write_json

SERVICES = {
    "learner": LearnerServiceConfig,
    "actor": ActorServiceConfig,
    "evaluator": EvaluatorServiceConfig,
    "router": RouterConfig,
    "cluster": ClusterConfig,
}
RENAMED = {("evaluator", "episodes_per_pair"): "--episodes"}


def options(command: str) -> dict:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return {flag: action for action in sub._actions for flag in action.option_strings}


@pytest.mark.parametrize("command", SERVICES)
def test_every_field_is_a_flag_with_its_own_documentation_and_default(command):
    cls, flags = SERVICES[command], options(command)
    docs = field_docs(cls)
    for field in dataclasses.fields(cls):
        flag = RENAMED.get((command, field.name), "--" + field.name.replace("_", "-"))
        assert flag in flags, (command, flag)
        text = flags[flag].help.replace("%%", "%")
        assert docs[field.name] and text.startswith(docs[field.name]), (command, field.name)
        default = getattr(cls(), field.name)
        if default is not None and not isinstance(default, (bool, tuple)):
            assert text.endswith(f"(default: {default})"), (command, field.name, text)


def test_flags_and_a_service_config_file_build_the_config(tmp_path):
    parser = build_parser("evaluator")
    assert config_from_flags(EvaluatorServiceConfig, parser.parse_args(["evaluator"])) == EvaluatorServiceConfig()
    file = write_json(tmp_path / "evaluator.json", to_dict(EvaluatorServiceConfig(run="exp1", every_frames=7)))
    args = parser.parse_args(["evaluator", "--service-config", str(file), "--episodes", "3", "--validation"])
    config = config_from_flags(EvaluatorServiceConfig, args)
    assert (config.run, config.every_frames, config.episodes_per_pair, config.validation) == ("exp1", 7, 3, True)
    args = build_parser("learner").parse_args(["learner", "--connect", "--listen", "tcp/0.0.0.0:7447"])
    assert config_from_flags(LearnerServiceConfig, args).endpoints() == (("tcp/0.0.0.0:7447",), ())
    with pytest.raises(ValueError, match="inbox_size must be > 0"):
        config_from_flags(LearnerServiceConfig, build_parser("learner").parse_args(["learner", "--inbox-size", "0"]))
    with pytest.raises(ValueError, match="cluster eval_episodes must be >= 1, got 0"):
        config_from_flags(ClusterConfig, build_parser("cluster").parse_args(["cluster", "--eval-episodes", "0"]))
    with pytest.raises(ValueError, match="cluster eval_nice must be in 0..19, got 20"):
        config_from_flags(ClusterConfig, build_parser("cluster").parse_args(["cluster", "--eval-nice", "20"]))
    assert config_from_flags(ClusterConfig, build_parser("cluster").parse_args(["cluster"])).eval_nice == 10


def test_experiment_flags_take_the_nested_fields_documentation_and_default():
    flags = options("train")
    gamma = flags["--gamma"].help.replace("%%", "%")
    assert gamma == f"{field_docs(LearnerConfig)['gamma']} (default: {LearnerConfig().gamma})"
    assert flags["--max-steps"].help.endswith(f"(default: {ExperimentConfig().task.max_steps})")  # the run's 200
    assert {f.flag for f in EXPERIMENT_FLAGS} <= set(flags)
    args = build_parser("train").parse_args(
        [
            "train",
            "--gamma",
            "0.7",
            "--rooms",
            "kitchen",
            "--indices",
            "0-2,5",
            "--targets",
            "Mug,Cup",
            "--cache-dir",
            "none",
        ]
    )
    config = _experiment(args)
    assert (config.learner.gamma, config.room_types, config.scene_indices) == (0.7, ("kitchen",), (0, 1, 2, 5))
    assert config.targets == ("Mug", "Cup") and config.world.cache_dir is None
    assert config.learner.total_frames == LearnerConfig().total_frames  # what no flag set keeps its default
