"""The robot profile: validation, local goals, models, and who takes it."""

import math

import numpy as np
import pytest
import torch

from ikap_drake.diagrams import ClosedLoopConfig, PlantConfig, build_closed_loop
from ikap_drake.evaluation import default_configs, parse_planner_specs
from ikap_drake.evaluation._experiments import plant_mismatches
from ikap_drake.kinematics import PARAMETER_RANGE, DubinsCar, KinematicBicycle
from ikap_drake.planning import Planner, PlannerNetwork, preset, save_planner
from ikap_drake.profile import DEFAULT_PROFILE, MAX_HORIZON, RobotProfile
from ikap_drake.training import TrainConfig, UpperLevelObjective
from ikap_drake.training._cli import config_from_args
from ikap_drake.worlds import DEFAULT_ROBOT_RADIUS, World


def test_defaults_and_reach():
    p = DEFAULT_PROFILE
    assert (p.model, p.turning_radius, p.max_speed, p.radius, p.horizon, p.dt) == \
        ("dubins", 1.46, 1.5, 0.3, 25, 0.1)
    assert p.reach == pytest.approx(3.75) and p.num_poses == 26
    assert DEFAULT_ROBOT_RADIUS == p.radius
    assert math.isinf(p.replace(max_speed=None).reach)


@pytest.mark.parametrize("changes, message", [
    ({"model": "tank"}, "model must be one of dubins, bicycle"),
    ({"turning_radius": 0.0}, "turning_radius must be a positive number"),
    ({"max_speed": float("nan")}, "max_speed must be a positive number or None"),
    ({"radius": "0.3"}, "radius must be a positive"),
    ({"horizon": 2.5}, "horizon must be an integer >= 1"),
    ({"dt": -0.1}, "dt must be a positive"),
    ({"turning_radius": 1e-7}, r"turning_radius must lie in \[1e-06, 1e\+06\] meters"),
    ({"wheelbase": 2e6}, r"wheelbase must lie in \[1e-06, 1e\+06\] meters"),
    ({"max_speed": 1e7}, r"max_speed must lie in \[1e-06, 1e\+06\] m/s"),
    ({"radius": 1e-9}, r"radius must lie in \[1e-06, 1e\+06\] meters"),
    ({"dt": 1e-300}, r"dt must lie in \[1e-06, 1e\+06\] seconds, got 1e-300"),
    ({"horizon": 10**9}, r"horizon must be an integer in \[1, 10000\] steps, got 1000000000"),
])
def test_invalid_profiles_are_refused(changes, message):
    with pytest.raises(ValueError, match=message):
        DEFAULT_PROFILE.replace(**changes)


def test_range_limits_are_accepted_and_the_longest_horizon_plans():
    low, high = PARAMETER_RANGE
    for name in ("turning_radius", "wheelbase", "max_speed", "radius", "dt"):
        for value in (low, high):  # the models take the profile's range
            profile = DEFAULT_PROFILE.replace(**{name: value})
            assert getattr(profile, name) == value
            profile.make_model("dubins"), profile.make_model("bicycle")
    longest = DEFAULT_PROFILE.replace(horizon=MAX_HORIZON)
    result = Planner(PlannerNetwork(preset("cpu")), profile=longest).plan(
        torch.full((1, 90, 160), 4.0), torch.tensor([[2.0, 0.0]]))
    assert result.reference.shape == (1, MAX_HORIZON + 1, 3)


def test_training_refuses_a_profile_out_of_range(capsys):
    with pytest.raises(ValueError, match=r"RobotProfile: dt must lie in \[1e-06"):
        TrainConfig.from_dict({"dt": 1e-300})
    with pytest.raises(SystemExit) as exit_:
        config_from_args(["--set", "dt=1e-300"])
    message = capsys.readouterr().err.strip().splitlines()[-1]
    assert exit_.value.code == 2 and "dt must lie in [1e-06, 1e+06] seconds" in message


def test_dict_round_trip_and_unknown_fields():
    profile = DEFAULT_PROFILE.replace(model="bicycle", max_speed=None)
    assert RobotProfile.from_dict(profile.to_dict()) == profile
    with pytest.raises(ValueError, match="unknown field.*wings"):
        RobotProfile.from_dict({**profile.to_dict(), "wings": 2})


def test_local_goal_torch_and_numpy_agree_and_stay_in_reach():
    goals = np.array([[10.0, 0.0], [0.0, -1.0], [-6.0, 8.0], [0.0, 0.0]])
    local = DEFAULT_PROFILE.local_goal(goals)
    assert np.allclose(local, DEFAULT_PROFILE.local_goal(torch.tensor(goals)).numpy())
    assert np.allclose(local[0], [3.75, 0.0]) and np.allclose(local[1], [0.0, -1.0])
    assert np.allclose(local[2], [-2.25, 3.0]) and np.allclose(local[3], 0.0)
    goal = torch.tensor([[6.0, 8.0]], requires_grad=True)
    DEFAULT_PROFILE.local_goal(goal).sum().backward()
    assert torch.isfinite(goal.grad).all()


def test_models_carry_the_speed_limit():
    dubins, bicycle = DEFAULT_PROFILE.make_model(), DEFAULT_PROFILE.make_model("bicycle")
    assert isinstance(dubins, DubinsCar) and isinstance(bicycle, KinematicBicycle)
    assert bicycle.min_turning_radius == pytest.approx(1.46)
    for model in (dubins, bicycle):
        v, _ = model.twist(torch.tensor([[100.0, 0.3], [-100.0, 0.0]], dtype=torch.float64))
        assert (v.abs() <= 1.5).all() and v[0] > 1.49


def test_training_config_is_the_profile_and_the_objective_uses_it():
    profile = DEFAULT_PROFILE.replace(turning_radius=2.0, max_speed=1.0, horizon=20)
    config = TrainConfig(profile=profile)
    assert config.planner_config.num_poses == 21
    mpc_model = UpperLevelObjective(config).mpc.model
    assert mpc_model.turning_radius == 2.0 and mpc_model.max_speed == 1.0
    assert TrainConfig().profile == DEFAULT_PROFILE
    with pytest.raises(ValueError, match="max_speed must be a positive"):
        TrainConfig.from_dict({"max_speed": -1.0})
    with pytest.raises(ValueError, match="TrainConfig: profile must be a RobotProfile"):
        TrainConfig(profile={"model": "bicycle"})


def test_loop_drives_the_planners_profile_unless_told_otherwise():
    profile = DEFAULT_PROFILE.replace(model="bicycle", turning_radius=2.5, max_speed=1.2)
    planner = Planner(PlannerNetwork(preset("cpu")), profile=profile)
    world = World("empty", 0, (-5.0, -5.0, 5.0, 5.0))
    loop = build_closed_loop(world=world, planner=planner, config=ClosedLoopConfig())
    model = loop.plant.model
    assert isinstance(model, KinematicBicycle) and model.max_speed == 1.2
    assert model.min_turning_radius == pytest.approx(2.5)
    assert loop.profile == profile and loop.planner.reference_dt == profile.dt
    assert loop.controller.mpc.model == model
    given = ClosedLoopConfig(plant=PlantConfig.from_profile(
        DEFAULT_PROFILE, "dubins", turning_radius=1.0, max_speed=None))
    assert build_closed_loop(world=world, planner=planner, config=given).plant.model == \
        DubinsCar(1.0)
    config = ClosedLoopConfig.from_dict(ClosedLoopConfig().to_dict())
    assert config == ClosedLoopConfig() and config.plant is None


def test_plant_profile_mismatch_is_reported(tmp_path):
    path = save_planner(tmp_path / "p.pt", Planner(PlannerNetwork(preset("cpu"))), "ikap")
    spec = parse_planner_specs([f"mine={path}"])[0]
    assert spec.robot_profile == DEFAULT_PROFILE
    configs = default_configs(quick=True, profile=spec.robot_profile)
    tracking = configs["tracking"]
    loops = {"dubins": tracking.loop("mpc", plant="dubins"),
             "bicycle": tracking.loop("mpc"),
             "bicycle@3": tracking.loop("mpc", turning_radius=3.0)}
    rows = {row["loop"]: row["differences"] for row in plant_mismatches([spec], loops)}
    assert "dubins" not in rows
    assert rows["bicycle"] == {"model": ["bicycle", "dubins"]}
    assert rows["bicycle@3"] == {"model": ["bicycle", "dubins"], "turning_radius": [3.0, 1.46]}
