"""The one configuration object of a closed loop (a :class:`~ikap_drake.configs.Config`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from ikap_drake._validation import check_choice, check_positive
from ikap_drake.configs import Config
from ikap_drake.kinematics import DubinsCar, KinematicBicycle, VehicleModel
from ikap_drake.profile import DEFAULT_PROFILE, RobotProfile
from ikap_drake.systems import (DepthCameraConfig, MonitorConfig, MpcTracker, MpcTrackerConfig,
                                PidTracker, PidTrackerConfig, RecoveryConfig, VehiclePlant)

__all__ = ["CONTROLLERS", "ClosedLoopConfig", "PLANTS", "PlantConfig"]

PLANTS = ("dubins", "bicycle")
CONTROLLERS = ("pid", "mpc")
COLLISION_CHECKS = ("esdf", "scene_graph", "both", "none")


@dataclass(frozen=True)
class PlantConfig(Config):
    """Which vehicle the loop drives.

    Args:
        kind: ``"dubins"`` (input: speed, turn rate) or ``"bicycle"``
            (input: speed, steering angle).
        turning_radius: R_min in meters; for the bicycle it sets
            ``max_steering = atan(wheelbase / R_min)``; None (Dubins only):
            no limit.
        wheelbase: the bicycle's L, meters.
        max_speed: optional speed limit, m/s.

    The defaults are :data:`~ikap_drake.profile.DEFAULT_PROFILE`'s numbers on
    the bicycle; :meth:`from_profile` takes a planner's.
    """

    kind: str = "bicycle"
    turning_radius: float | None = DEFAULT_PROFILE.turning_radius
    wheelbase: float = DEFAULT_PROFILE.wheelbase
    max_speed: float | None = DEFAULT_PROFILE.max_speed

    @classmethod
    def from_profile(cls, profile: RobotProfile, kind: str | None = None,
                     **changes) -> "PlantConfig":
        """The plant of ``profile`` (its model, or ``kind``), with ``changes``."""
        values = dict(kind=profile.model if kind is None else kind,
                      turning_radius=profile.turning_radius, wheelbase=profile.wheelbase,
                      max_speed=profile.max_speed)
        return cls(**{**values, **changes})

    def differences(self, profile: RobotProfile) -> dict:
        """{field: (plant's value, profile's)} where this plant is not the
        robot ``profile`` describes (model, R_min, wheelbase for the
        bicycle, speed limit)."""
        mine = {"model": self.kind, "turning_radius": self.turning_radius,
                "max_speed": self.max_speed}
        theirs = {"model": profile.model, "turning_radius": profile.turning_radius,
                  "max_speed": profile.max_speed}
        if self.kind == "bicycle" and profile.model == "bicycle":
            mine["wheelbase"], theirs["wheelbase"] = self.wheelbase, profile.wheelbase
        return {k: (mine[k], theirs[k]) for k in mine if mine[k] != theirs[k]}

    def __post_init__(self):
        check_choice("PlantConfig", "kind", self.kind, PLANTS)
        if self.kind == "bicycle" and self.turning_radius is None:
            raise ValueError("PlantConfig: the bicycle needs a turning_radius (meters)")
        self.make_model()  # the models validate the numbers

    def make_model(self) -> VehicleModel:
        if self.kind == "dubins":
            return DubinsCar(self.turning_radius, self.max_speed)
        return KinematicBicycle.from_turning_radius(self.turning_radius, self.wheelbase,
                                                    self.max_speed)

    def make_plant(self) -> VehiclePlant:
        return VehiclePlant(self.make_model())


@dataclass(frozen=True)
class ClosedLoopConfig(Config):
    """Everything that fixes a closed loop except the world and the planner.

    Args:
        controller: ``"pid"`` or ``"mpc"``.
        plant: the vehicle; None: the planner's robot profile
            (:meth:`PlantConfig.from_profile`; the default profile without
            a network planner).
        pid, mpc: the controllers' settings (only the chosen one is used).
        planner_period: planning period, seconds (10 Hz); None plans once.
        reference_dt: time between reference poses, seconds; None: the
            planner profile's ``dt``.
        recovery: the planners' collision-aware recovery
            (:class:`~ikap_drake.systems.RecoveryConfig`), None: off.
        camera: the depth camera.
        monitor: the episode's end conditions.
        collision_check: ``"esdf"`` (the world's signed distance field),
            ``"scene_graph"`` (penetration of the vehicle body), ``"both"``
            or ``"none"`` (e.g. for timing runs).
        log_period: sampling period of the executed path, seconds.
    """

    controller: str = "mpc"
    plant: PlantConfig | None = None
    pid: PidTrackerConfig = field(default_factory=PidTrackerConfig)
    mpc: MpcTrackerConfig = field(default_factory=MpcTrackerConfig)
    planner_period: float | None = 0.1
    reference_dt: float | None = None
    recovery: RecoveryConfig | None = field(default_factory=RecoveryConfig)
    camera: DepthCameraConfig = field(default_factory=DepthCameraConfig)
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    collision_check: str = "esdf"
    log_period: float = 0.02

    def __post_init__(self):
        owner = "ClosedLoopConfig"
        check_choice(owner, "controller", self.controller, CONTROLLERS)
        check_choice(owner, "collision_check", self.collision_check, COLLISION_CHECKS)
        check_positive(owner, log_period=self.log_period)
        check_positive(owner, optional=True, reference_dt=self.reference_dt,
                       planner_period=self.planner_period)

    def make_controller(self, model: VehicleModel):
        """The configured tracker for the plant ``model``."""
        if self.controller == "pid":
            return PidTracker(model, self.pid)
        return MpcTracker(model, self.mpc)

    @property
    def control_period(self) -> float:
        return self.pid.period if self.controller == "pid" else self.mpc.period

    def with_controller(self, controller: str) -> "ClosedLoopConfig":
        """This config with another controller (everything else unchanged)."""
        return replace(self, controller=controller)

    def plant_for(self, profile: RobotProfile) -> PlantConfig:
        """The plant this loop drives for a planner of ``profile``."""
        return PlantConfig.from_profile(profile) if self.plant is None else self.plant
