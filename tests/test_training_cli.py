"""`python -m ikap_drake.training`: --set, --config, --list-fields and the help."""

import argparse
import dataclasses
import json
import re
import subprocess
import sys
import typing

import math

import pytest

from ikap_drake.kinematics import KinematicBicycle
from ikap_drake.profile import DEFAULT_PROFILE, RobotProfile
from ikap_drake.training import TrainConfig, UpperLevelObjective, default_data_dir
from ikap_drake.cli_types import parse_value
from ikap_drake.training._cli import _FLAG_FIELDS, _parser, config_from_args


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "ikap_drake.training", *args],
                          capture_output=True, text=True, timeout=120)


def test_set_reaches_the_resolved_config():
    config = config_from_args([
        "--threads", "2",
        "--set", "mpc_iterations=3",             # int
        "--set", "profile.turning_radius=2",     # float, in the profile
        "--set", "max_speed=none",               # Optional, an older name of a profile field
        "--set", "threads=null",                 # Optional, over the flag
        "--set", "mpc_state_weight=1,1,0.5",     # tuple
        "--set", "network.normalize_depth=no",   # bool
        "--set", "network.head_channels=64,32",  # tuple of ints, variable length
        "--set", "goal_term=paper",              # str
    ])
    assert config.mpc_iterations == 3
    assert config.profile.turning_radius == 2.0
    assert isinstance(config.profile.turning_radius, float)
    assert config.profile.max_speed is None and config.threads is None
    assert config.mpc_state_weight == (1.0, 1.0, 0.5)
    assert config.network == {"normalize_depth": False, "head_channels": [64, 32]}
    assert config.planner_config.normalize_depth is False
    assert config.planner_config.head_channels == (64, 32)
    assert config.goal_term == "paper"
    assert config == TrainConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    whole = config_from_args(["--set", 'network={"num_keypoints": 4}',
                              "--set", "network.keypoint_prior=none"])
    assert whole.network == {"num_keypoints": 4, "keypoint_prior": "none"}


def test_set_chooses_the_robot_profile_the_mpc_embeds():
    config = config_from_args(["--set", "profile.model=bicycle", "--set", "robot_radius=0.35",
                               "--set", "profile.turning_radius=0.73", "--set", "horizon=20"])
    assert config.profile == DEFAULT_PROFILE.replace(model="bicycle", turning_radius=0.73,
                                                     radius=0.35, horizon=20)
    assert config.planner_config.num_poses == 21
    model = UpperLevelObjective(config).mpc.model
    assert isinstance(model, KinematicBicycle)
    assert model.max_steering == pytest.approx(math.atan(0.5 / 0.73))


def test_the_default_datasets_folder_names_a_robot_radius_other_than_the_default():
    default = default_data_dir(TrainConfig())
    assert default.name == "data-6000x16-fov360-s0"
    wider = default_data_dir(TrainConfig(profile=DEFAULT_PROFILE.replace(radius=0.35)))
    assert wider == default.with_name("data-6000x16-fov360-s0-r0.35")
    bicycle = DEFAULT_PROFILE.replace(model="bicycle", turning_radius=0.73)
    assert default_data_dir(TrainConfig(profile=bicycle)) == default


def test_older_config_files_read_their_robot_fields_into_the_profile():
    old = {"planner": "ikap", "horizon": 30, "dt": 0.05, "turning_radius": 2.0,
           "max_speed": None, "robot_radius": 0.4, "epochs": 2}
    config = TrainConfig.from_dict(old)
    assert config.profile == DEFAULT_PROFILE.replace(horizon=30, dt=0.05, turning_radius=2.0,
                                                     max_speed=None, radius=0.4)
    assert "turning_radius" not in config.to_dict()
    assert TrainConfig.from_dict(config.to_dict()) == config
    mixed = TrainConfig.from_dict({"profile": {"model": "bicycle"}, "turning_radius": 3.0})
    assert (mixed.profile.model, mixed.profile.turning_radius) == ("bicycle", 3.0)
    with pytest.raises(ValueError, match="TrainConfig.profile: unknown field"):
        TrainConfig.from_dict({"profile": {"turn_radius": 3.0}})
    with pytest.raises(ValueError, match="RobotProfile: model must be one of dubins, bicycle"):
        TrainConfig.from_dict({"profile": {"model": "tank"}})


def test_parse_value_by_annotation():
    for text, value in [("true", True), ("Yes", True), ("1", True), ("false", False),
                        ("no", False), ("0", False)]:
        assert parse_value(text, bool) is value
    assert parse_value("none", bool | None) is None
    assert parse_value("NULL", int | None) is None and parse_value("7", int | None) == 7
    assert parse_value("2e-3", float) == 0.002
    assert parse_value("1, 2,3", tuple[int, ...]) == (1, 2, 3)
    assert parse_value("a,b", str) == "a,b"
    for text, annotation in [("maybe", bool), ("2.5", int), ("x", float),
                             ("1,2", tuple[float]), ("", tuple[int, ...]), ("[1]", dict)]:
        with pytest.raises(argparse.ArgumentTypeError, match="expected"):
            parse_value(text, annotation)


def test_precedence_defaults_config_flags_set(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"epochs": 2, "lr": 0.01, "seed": 5}))
    config = config_from_args(["--config", str(path), "--epochs", "3", "--lr", "0.02",
                               "--set", "epochs=4", "--set", "seed=6", "--set", "seed=7"])
    assert (config.epochs, config.lr, config.seed) == (4, 0.02, 7)
    assert config.batch_size == TrainConfig.batch_size
    config = config_from_args(["--config", str(path), "--epochs", "3"])
    assert (config.epochs, config.lr, config.seed) == (3, 0.01, 5)
    assert config_from_args([]) == TrainConfig()


def test_json_configs_load_unchanged_and_yaml_configs_load(tmp_path):
    config = TrainConfig(planner="iplanner", network={"num_keypoints": 4},
                         profile=DEFAULT_PROFILE.replace(max_speed=None), mpc_state_weight=(2.0, 2.0, 0.5), goal_term="paper")
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config.to_dict(), indent=2))
    assert config_from_args(["--config", str(path)]) == config
    assert config_from_args(["--config", json.dumps({"epochs": 2})]).epochs == 2
    path = tmp_path / "config.yaml"  # lr 2e-3: a string to PyYAML's own rules
    path.write_text("planner: iplanner\nnetwork:\n  num_keypoints: 4\nmax_speed: null\n"
                    "mpc_state_weight: [2.0, 2.0, 0.5]\ngoal_term: paper\nlr: 2e-3\n")
    assert config_from_args(["--config", str(path)]) == config


BAD_ARGUMENTS = [
    (["--set", "turning_radus=2"], "did you mean turning_radius"),
    (["--set", "profile.model=tank"], "model must be one of dubins, bicycle"),
    (["--set", "profile.wheelbase=-1"], "wheelbase must be a positive number"),
    (["--set", "bogus=1"], "valid fields: planner, preset"),
    (["--set", "mpc_iterations=2.5"], "mpc_iterations: expected an integer, got '2.5'"),
    (["--set", "max_speed=fast"], "max_speed: expected a number"),
    (["--set", "mpc_state_weight=1,1"], "mpc_state_weight: expected 3 comma-separated"),
    (["--set", "network.normalize_depth=maybe"], "network.normalize_depth: expected true"),
    (["--set", "seed=-1"], "seed: must be a non-negative integer"),
    (["--set", "goal_term=sometimes"], "goal_term must be one of paper, blocked"),
    (["--set", "epochs"], "expected FIELD=VALUE"),
    (["--config", "{tmp}/bad.yaml"], "not valid YAML"),
]


@pytest.mark.parametrize("args, message", BAD_ARGUMENTS,
                         ids=[" ".join(args) for args, _ in BAD_ARGUMENTS])
def test_bad_fields_and_values_exit_2_with_a_one_line_message(tmp_path, args, message):
    (tmp_path / "bad.yaml").write_text("lr: [\n")
    result = run_cli(*(arg.replace("{tmp}", str(tmp_path)) for arg in args))
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert message in result.stderr.strip().splitlines()[-1], result.stderr


def test_list_fields_lists_every_field_with_its_default():
    """Each default as --set takes it: parsing it gives the default back."""
    result = run_cli("--list-fields")
    assert result.returncode == 0, result.stderr
    listed = {name: (kind, shown) for name, kind, shown
              in re.findall(r"^  ([\w.]+): (.+?) = (.*)$", result.stdout, re.M)}
    defaults, hints = TrainConfig(), typing.get_type_hints(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        kind, shown = listed[field.name]
        assert kind == field.type
        assert parse_value(shown, hints[field.name]) == getattr(defaults, field.name), shown
    profile = dataclasses.fields(RobotProfile)
    for field in profile:
        kind, shown = listed[f"profile.{field.name}"]
        assert parse_value(shown, typing.get_type_hints(RobotProfile)[field.name]) == \
            getattr(defaults.profile, field.name), shown
    assert "minimum turning radius R_min, meters" in result.stdout
    assert "the bicycle's L, meters" in result.stdout
    assert listed["network.num_keypoints"] == ("int",
                                               str(defaults.planner_config.num_keypoints))


def test_flag_help_shows_the_dataclass_defaults():
    actions = {action.dest: action for action in _parser()._actions}
    assert set(_FLAG_FIELDS) <= set(actions)
    for name in _FLAG_FIELDS:
        shown = re.fullmatch(r".*\(default: (.*)\)", actions[name].help, re.S)[1]
        default = getattr(TrainConfig, name)
        if default is None:
            assert not re.search(r"\d", shown), (name, shown)  # what None means, no number
        else:
            assert shown == str(default), (name, shown, default)
    assert all("default" not in actions[name].help for name in ("config", "set"))
