"""The one config mechanism: every configuration dataclass saves and loads
the same way, driven by its type hints."""

import dataclasses
import importlib
import inspect
import json
import math
import pkgutil

import numpy as np
import pytest

import ikap_drake
from ikap_drake.configs import Config
from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig
from ikap_drake.evaluation import NavigationConfig, TrackingConfig, default_configs
from ikap_drake.evaluation._config import experiment_profile
from ikap_drake.planning import preset
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems import DepthCameraConfig, MpcTrackerConfig
from ikap_drake.training import TrainConfig


def _config_classes() -> list[type]:
    classes = set()
    for module in pkgutil.walk_packages(ikap_drake.__path__, "ikap_drake."):
        for _, cls in inspect.getmembers(importlib.import_module(module.name), inspect.isclass):
            if cls.__module__.startswith("ikap_drake") and dataclasses.is_dataclass(cls) \
                    and cls.__name__.endswith(("Config", "Settings", "Profile")):
                classes.add(cls)
    return sorted(classes, key=lambda cls: cls.__name__)


CONFIG_CLASSES = _config_classes()


def test_the_settings_classes_are_found():
    names = {cls.__name__ for cls in CONFIG_CLASSES}
    assert {"TrainConfig", "PlannerConfig", "ClosedLoopConfig", "NavigationConfig",
            "RobotProfile", "GenerationSettings", "DepthCameraConfig"} <= names


@pytest.mark.parametrize("cls", CONFIG_CLASSES, ids=lambda cls: cls.__name__)
def test_every_config_round_trips_through_json_and_yaml_files(cls, tmp_path):
    assert issubclass(cls, Config)
    config = cls()
    data = config.to_dict()
    assert json.loads(json.dumps(data)) == data  # plain data only
    assert cls.from_dict(json.loads(json.dumps(data))) == config
    for name in ("config.json", "config.yaml"):
        assert cls.load(config.save(tmp_path / name)) == config


@pytest.mark.parametrize("name", ["tracking", "radius", "navigation", "navigation-v2",
                                  "transfer", "qualitative"])
def test_the_experiment_configs_round_trip_with_their_nested_configs(name, tmp_path):
    config = default_configs(quick=True)[name]
    again = type(config).load(config.save(tmp_path / f"{name}.yaml"))
    assert again == config


def test_nested_configs_tuples_and_optionals_come_back_typed():
    config = ClosedLoopConfig.from_dict({"plant": {"kind": "dubins", "turning_radius": None},
                                         "mpc": {"Q": [2, 2, 1]}, "recovery": None})
    assert config.plant == PlantConfig(DEFAULT_PROFILE.replace(model="dubins"),
                                       turning_limit=False)
    assert config.mpc.Q == (2.0, 2.0, 1.0) and config.recovery is None
    train = TrainConfig.from_dict({"mpc_state_weight": [1, 1, 0.5],
                                   "network": {"stage_channels": [8, 16, 32, 64]}})
    assert train.mpc_state_weight == (1, 1, 0.5)
    assert train.planner_config.stage_channels == (8, 16, 32, 64)
    assert isinstance(preset("cpu").to_dict()["stage_channels"], list)


def test_errors_name_the_nested_field_and_the_valid_ones():
    with pytest.raises(ValueError, match=r"ClosedLoopConfig\.mpc: unknown field\(s\) gains; "
                                         r"valid fields: period, dt, horizon"):
        ClosedLoopConfig.from_dict({"mpc": {"gains": 1}})
    with pytest.raises(ValueError, match=r"ClosedLoopConfig\.pid: expected a mapping of "
                                         r"fields, got list"):
        ClosedLoopConfig.from_dict({"pid": [1, 2]})
    with pytest.raises(ValueError, match="MpcTrackerConfig: horizon must be an integer >= 1"):
        MpcTrackerConfig.from_dict({"horizon": 0})


def test_numpy_scalars_save_as_plain_numbers(tmp_path):
    config = MpcTrackerConfig(horizon=int(np.int64(12)), period=np.float64(0.05))
    assert type(config.to_dict()["period"]) is float
    assert MpcTrackerConfig.load(config.save(tmp_path / "mpc.yaml")) == config


def test_files_read_numbers_as_json_does(tmp_path):
    (tmp_path / "train.yaml").write_text("lr: 3e-4\nmpc_state_weight: [1, 1, 0.5]\n")
    (tmp_path / "train.json").write_text('{"lr": 1e-05, "max_speed": null}')
    assert TrainConfig.load(tmp_path / "train.yaml").lr == 3e-4
    loaded = TrainConfig.load(tmp_path / "train.json")
    assert loaded.lr == 1e-5 and loaded.profile.max_speed is None
    (tmp_path / "bad.yaml").write_text("lr: [1\n")
    with pytest.raises(ValueError, match="bad.yaml is not valid YAML"):
        TrainConfig.load(tmp_path / "bad.yaml")
    with pytest.raises(ValueError, match=r"TrainConfig in .*train.yaml: unknown field"):
        (tmp_path / "train.yaml").write_text("learning_rate: 1\n")
        TrainConfig.load(tmp_path / "train.yaml")


def test_save_replaces_the_file_whole(tmp_path):
    path = tmp_path / "camera.yaml"
    DepthCameraConfig(width=320, height=180).save(path)
    DepthCameraConfig().save(path)
    assert DepthCameraConfig.load(path) == DepthCameraConfig()
    assert [p.name for p in tmp_path.iterdir()] == ["camera.yaml"]


def test_the_camera_reads_its_described_form():
    camera = DepthCameraConfig(width=320, height=180)
    assert DepthCameraConfig.from_dict(camera.describe()) == camera


def test_navigation_pairs_save_as_a_mapping():
    config = default_configs(quick=True)["navigation"]
    data = config.to_dict()
    assert data["pairs_per_env"] == {"forest": 1, "garage": 1, "indoor": 1, "campus": 1}
    assert NavigationConfig.from_dict(data) == config


def test_the_closed_loop_experiments_build_their_loops():
    configs = default_configs(quick=True)
    for name in ("navigation", "qualitative"):
        loop = configs[name].loop("pid")
        assert loop.controller == "pid" and loop.plant.kind == "bicycle"
        assert loop.recovery == configs[name].recovery
    assert configs["navigation"].loop("mpc", plant="dubins").plant.kind == "dubins"


def test_older_plant_and_experiment_files_read_their_robot_into_the_profile():
    plant = PlantConfig.from_dict({"kind": "bicycle", "turning_radius": 0.73, "wheelbase": 0.4,
                                   "max_speed": 1.0})
    assert plant == PlantConfig(DEFAULT_PROFILE.replace(model="bicycle", turning_radius=0.73,
                                                        wheelbase=0.4, max_speed=1.0))
    assert plant.make_model().max_steering == pytest.approx(math.atan(0.4 / 0.73))
    assert PlantConfig.from_dict(plant.to_dict()) == plant
    tracking = TrackingConfig.from_dict({"turning_radius": 2.0, "max_speed": None})
    assert tracking.profile == DEFAULT_PROFILE.replace(turning_radius=2.0, max_speed=None)
    assert tracking.plant("dubins", turning_radius=3.0).profile.turning_radius == 3.0
    navigation = NavigationConfig.from_dict({"wheelbase": 0.4, "protocol": "v2"})
    assert navigation.profile.wheelbase == 0.4 and navigation.plant().kind == "bicycle"
    assert experiment_profile({"turning_radius": 2.0, "wheelbase": 0.5, "max_speed": 1.5}) \
        == experiment_profile(tracking.replace(profile=DEFAULT_PROFILE.replace(
            turning_radius=2.0)).to_dict())
    with pytest.raises(ValueError, match="protocol v2 scales the time limit by max_speed"):
        NavigationConfig.from_dict({"max_speed": None, "protocol": "v2"})
