"""The robot profile: the one kinematic contract that the planner, the MPC,
the plants and the controllers share.

A :class:`RobotProfile` fixes the motion model (Dubins car or kinematic
bicycle), its minimum turning radius and wheelbase, the speed limit, the
robot's radius and the plan's horizon (T steps of ``dt`` seconds). A planner
file records the profile it was trained with; the training objective, the
closed loop and the evaluation take their numbers from it.

The default describes the paper's robot class, a legged or wheeled ground
robot with R_min = 1.46 m, driving at most 1.5 m/s (a walking robot's top
speed and half a small wheeled platform's, so that the 10 Hz planner and a
0.5 m goal tolerance stay well resolved): a plan of T = 25 steps of 0.1 s
then reaches at most ``max_speed * T * dt`` = 3.75 m ahead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ikap_drake._validation import check_choice, check_count, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.kinematics import PARAMETER_RANGE, DubinsCar, KinematicBicycle, VehicleModel

__all__ = ["DEFAULT_PROFILE", "LEGACY_PROFILE", "MAX_HORIZON", "MODELS", "RobotProfile",
           "check_profile", "fold_profile_fields"]

MODELS = ("dubins", "bicycle")
MAX_HORIZON = 10_000
"""The longest plan a profile allows, steps: 400 times the default 25 (1,000 s
at 0.1 s), far beyond any receding-horizon use, and short enough that
planning's allocations stay small: a reference of T + 1 poses is 120 kB per
plan at this cap, and the MPC's storage grows linearly in T."""
_UNITS = {"turning_radius": "meters", "wheelbase": "meters", "max_speed": "m/s",
          "radius": "meters", "dt": "seconds"}


@dataclass(frozen=True)
class RobotProfile(Config):
    """What defines the robot for planning, control and simulation.

    Args:
        model: ``"dubins"`` (input: speed, turn rate) or ``"bicycle"``
            (input: speed, steering angle).
        turning_radius: minimum turning radius R_min, meters.
        wheelbase: the bicycle's L, meters (``max_steering = atan(L / R_min)``).
        max_speed: speed limit v_max, m/s; None: unlimited (version-1
            planner files).
        radius: the robot's footprint radius, meters: closer to an
            obstacle than this is a collision.
        horizon: T, plan and MPC steps (a plan has T + 1 poses), at most
            :data:`MAX_HORIZON`.
        dt: time between plan poses, seconds.

    Lengths, the speed limit and ``dt`` lie in [1e-6, 1e6], the range the
    vehicle models (:mod:`ikap_drake.kinematics`) accept.
    """

    model: str = "dubins"
    turning_radius: float = 1.46
    wheelbase: float = 0.5
    max_speed: float | None = 1.5
    radius: float = 0.3
    horizon: int = 25
    dt: float = 0.1

    def __post_init__(self):
        owner = "RobotProfile"
        check_choice(owner, "model", self.model, MODELS)
        check_positive(owner, turning_radius=self.turning_radius, wheelbase=self.wheelbase,
                       radius=self.radius, dt=self.dt)
        check_positive(owner, optional=True, max_speed=self.max_speed)
        check_count(owner, horizon=self.horizon)
        if self.horizon > MAX_HORIZON:
            fail(owner, f"horizon must be an integer in [1, {MAX_HORIZON}] steps, "
                        f"got {self.horizon!r}")
        low, high = PARAMETER_RANGE
        for name, unit in _UNITS.items():
            value = getattr(self, name)
            if value is None:
                continue
            if not low <= value <= high:
                fail(owner, f"{name} must lie in [{low:g}, {high:g}] {unit}, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def reach(self) -> float:
        """How far a plan can go, ``max_speed * horizon * dt`` meters (inf
        without a speed limit)."""
        return math.inf if self.max_speed is None else self.max_speed * self.horizon * self.dt

    @property
    def num_poses(self) -> int:
        return self.horizon + 1

    def make_model(self, model: str | None = None) -> VehicleModel:
        """The vehicle model of this profile (or of ``model`` with this
        profile's numbers), speed limit included."""
        model = self.model if model is None else model
        if model == "dubins":
            return DubinsCar(self.turning_radius, self.max_speed)
        if model == "bicycle":
            return KinematicBicycle.from_turning_radius(self.turning_radius, self.wheelbase,
                                                        self.max_speed)
        raise ValueError(f"RobotProfile.make_model: model must be one of "
                         f"{', '.join(MODELS)}, got {model!r}")

    def local_goal(self, goal_B):
        """The goal within reach: ``goal_B`` (..., 2) (robot frame, meters)
        projected onto the circle of radius :attr:`reach` when farther.
        Works on torch tensors (differentiable) and numpy arrays."""
        if math.isinf(self.reach):
            return goal_B
        if isinstance(goal_B, torch.Tensor):
            distance = torch.linalg.vector_norm(goal_B, dim=-1, keepdim=True)
            return goal_B * torch.clamp(self.reach / distance.clamp_min(1e-12), max=1.0)
        goal_B = np.asarray(goal_B, dtype=np.float64)
        distance = np.linalg.norm(goal_B, axis=-1, keepdims=True)
        return goal_B * np.minimum(1.0, self.reach / np.maximum(distance, 1e-12))

    def describe(self) -> str:
        speed = "unlimited" if self.max_speed is None else f"{self.max_speed:g} m/s"
        return (f"{self.model}, R_min {self.turning_radius:g} m, wheelbase "
                f"{self.wheelbase:g} m, v_max {speed}, radius {self.radius:g} m, "
                f"T {self.horizon} x {self.dt:g} s")


DEFAULT_PROFILE = RobotProfile()
"""The shipped planners' robot."""

LEGACY_PROFILE = DEFAULT_PROFILE.replace(max_speed=None)
"""What a version-1 planner file implies: the default robot without a speed
limit (its horizon is the file's ``num_poses - 1``)."""


def check_profile(owner: str, profile) -> None:
    """ValueError naming ``owner`` unless ``profile`` is a :class:`RobotProfile`."""
    if not isinstance(profile, RobotProfile):
        fail(owner, f"profile must be a RobotProfile (a mapping of its fields), got {profile!r}")


def fold_profile_fields(data: dict, names: dict[str, str], default: RobotProfile) -> dict:
    """A config's plain ``data`` with the older fields ``names`` (old name ->
    RobotProfile field) moved into ``data["profile"]``, over its given
    fields or ``default``'s; ``data`` itself where it has none of them (or
    a ``profile`` that is not a mapping, for the config's check to name)."""
    moved = {names[name]: value for name, value in data.items() if name in names}
    profile = data.get("profile", default)
    profile = profile.to_dict() if isinstance(profile, RobotProfile) else profile
    if not moved or not isinstance(profile, dict):
        return data
    rest = {name: value for name, value in data.items() if name not in names}
    return {**rest, "profile": {**profile, **moved}}
