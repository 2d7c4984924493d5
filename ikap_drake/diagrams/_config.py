"""The one configuration object of a closed loop (a :class:`~ikap_drake.configs.Config`)."""

from __future__ import annotations

import importlib
import re
from dataclasses import dataclass, field, replace

from ikap_drake._validation import check_choice, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.kinematics import DubinsCar, VehicleModel
from ikap_drake.profile import (DEFAULT_PROFILE, MODELS, RobotProfile, check_profile,
                                fold_profile_fields)
from ikap_drake.systems import (TRACKER, DepthCameraConfig, DepthNoiseConfig, LatencyConfig,
                                MonitorConfig, MpcTracker, MpcTrackerConfig, OdometryDriftConfig,
                                PeopleConfig, PidTracker, PidTrackerConfig, RecoveryConfig,
                                VehiclePlant, sensor_model)

__all__ = ["CONTROLLERS", "ClosedLoopConfig", "PLANTS", "PlantConfig", "build_tracker",
           "controller_factory", "controller_label", "is_controller_name"]

PLANTS = MODELS
"""The plants' vehicle models."""
CONTROLLERS = ("pid", "mpc")
"""The built-in controllers; any other is named by its factory's import path."""
_IMPORT_PATH = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
COLLISION_CHECKS = ("esdf", "scene_graph", "both", "none")


@dataclass(frozen=True)
class PlantConfig(Config):
    """Which vehicle the loop drives: the vehicle model of a robot profile.

    Args:
        profile: the robot; its ``model`` (``"dubins"``: input speed and
            turn rate; ``"bicycle"``: speed and steering angle, with
            ``max_steering = atan(wheelbase / R_min)``), ``turning_radius``,
            ``wheelbase`` and ``max_speed`` make the plant (its radius,
            horizon and ``dt`` are the monitor's and the planner's concern).
        turning_limit: False (the Dubins car only): no turning limit, a
            plant that turns as fast as it is told.

    The default is :data:`~ikap_drake.profile.DEFAULT_PROFILE` on the
    bicycle; :meth:`from_profile` takes a planner's. Older files' ``kind``,
    ``turning_radius`` (null: no limit), ``wheelbase`` and ``max_speed``
    read into ``profile`` (:meth:`upgrade`).
    """

    profile: RobotProfile = DEFAULT_PROFILE.replace(model="bicycle")
    turning_limit: bool = True

    @classmethod
    def from_profile(cls, profile: RobotProfile, kind: str | None = None,
                     **changes) -> "PlantConfig":
        """The plant of ``profile`` (on its model, or on ``kind``), with
        ``changes`` to the profile's fields."""
        return cls(profile.replace(model=profile.model if kind is None else kind, **changes))

    @classmethod
    def upgrade(cls, data: dict, where: str) -> dict:
        """Reads older files' ``kind``, ``turning_radius``, ``wheelbase`` and
        ``max_speed`` into ``profile`` (the default profile's other fields)."""
        if "turning_radius" in data and data["turning_radius"] is None:
            data = {**{k: v for k, v in data.items() if k != "turning_radius"},
                    "turning_limit": False}
        return fold_profile_fields(data, _PLANT_FIELDS, cls.profile)

    def differences(self, profile: RobotProfile) -> dict:
        """{field: (plant's value, profile's)} where this plant is not the
        robot ``profile`` describes (model, R_min, wheelbase for the
        bicycle, speed limit)."""
        mine, theirs = self.profile, profile
        fields = ["model", "turning_radius", "max_speed"]
        if mine.model == "bicycle" and theirs.model == "bicycle":
            fields.append("wheelbase")
        values = {name: (getattr(mine, name), getattr(theirs, name)) for name in fields}
        if not self.turning_limit:
            values["turning_radius"] = (None, theirs.turning_radius)
        return {name: pair for name, pair in values.items() if pair[0] != pair[1]}

    def __post_init__(self):
        owner = "PlantConfig"
        check_profile(owner, self.profile)
        if not isinstance(self.turning_limit, bool):
            fail(owner, f"turning_limit must be true or false, got {self.turning_limit!r}")
        if not self.turning_limit and self.profile.model != "dubins":
            fail(owner, f"turning_limit=false is for the Dubins car; the "
                        f"{self.profile.model} needs its turning radius")
        self.make_model()  # the models validate the numbers

    @property
    def kind(self) -> str:
        """The vehicle model, ``"dubins"`` or ``"bicycle"``."""
        return self.profile.model

    def make_model(self) -> VehicleModel:
        if not self.turning_limit:
            return DubinsCar(None, self.profile.max_speed)
        return self.profile.make_model()

    def make_plant(self) -> VehiclePlant:
        return VehiclePlant(self.make_model())


_PLANT_FIELDS = {"kind": "model", "turning_radius": "turning_radius", "wheelbase": "wheelbase",
                 "max_speed": "max_speed"}
"""Older PlantConfig fields -> the profile fields they now are."""


_SENSOR_FIELDS = ("depth_noise", "latency", "odometry_drift")


@dataclass(frozen=True)
class ClosedLoopConfig(Config):
    """Everything that fixes a closed loop except the world and the planner.

    Args:
        controller: ``"pid"``, ``"mpc"`` or the import path
            ``"package.module:name"`` of a factory ``model -> tracker``
            (e.g. a LeafSystem class whose constructor takes the plant's
            :class:`~ikap_drake.kinematics.VehicleModel`) whose block has the
            ports of :data:`~ikap_drake.systems.TRACKER`.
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
        depth_noise: the camera's depth errors
            (:class:`~ikap_drake.systems.DepthNoiseConfig`), None: perfect
            depth.
        latency: the planner's input and output delays
            (:class:`~ikap_drake.systems.LatencyConfig`), None: none.
        odometry_drift: the drift of the pose the planner and the
            controller see (:class:`~ikap_drake.systems.OdometryDriftConfig`),
            None: the true pose.
        people: walking people (:class:`~ikap_drake.systems.PeopleConfig`),
            None: a static world; left out of :meth:`to_dict` when None.

    Each sensor model may also be given by the name of a preset of
    :data:`~ikap_drake.systems.SENSOR_PRESETS` (``"realsense_d435i"``,
    ``"latency_100ms"``, ``"vio_drift"``), in code and in files.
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
    depth_noise: DepthNoiseConfig | None = None
    latency: LatencyConfig | None = None
    odometry_drift: OdometryDriftConfig | None = None
    people: PeopleConfig | None = None

    def __post_init__(self):
        owner = "ClosedLoopConfig"
        for name, kind in zip(_SENSOR_FIELDS, (DepthNoiseConfig, LatencyConfig,
                                               OdometryDriftConfig)):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, sensor_model(f"{owner}.{name}",
                                                            getattr(self, name), kind))
        if not is_controller_name(self.controller):
            fail(owner, f"controller must be one of {', '.join(CONTROLLERS)} or the import path "
                        f"of a tracker factory, e.g. mypkg.trackers:PurePursuit; got "
                        f"{self.controller!r}")
        check_choice(owner, "collision_check", self.collision_check, COLLISION_CHECKS)
        check_positive(owner, log_period=self.log_period)
        check_positive(owner, optional=True, reference_dt=self.reference_dt,
                       planner_period=self.planner_period)

    def to_dict(self) -> dict:
        """Plain data, without the sensor models that are off (None) nor
        ``people`` when None, so a loop without them has the data, files
        and episode keys it had before they existed."""
        return {name: value for name, value in super().to_dict().items()
                if name not in (*_SENSOR_FIELDS, "people") or value is not None}

    def make_controller(self, model: VehicleModel):
        """The configured tracker for the plant ``model``, its ports checked.

        Raises:
            ValueError: the factory cannot be imported, fails, or makes a
                block without the tracker's ports.
        """
        if self.controller == "pid":
            return PidTracker(model, self.pid)
        if self.controller == "mpc":
            return MpcTracker(model, self.mpc)
        return build_tracker(controller_factory(self.controller), model, self.controller)

    def with_controller(self, controller: str) -> "ClosedLoopConfig":
        """This config with another controller (everything else unchanged)."""
        return replace(self, controller=controller)

    def plant_for(self, profile: RobotProfile) -> PlantConfig:
        """The plant this loop drives for a planner of ``profile``."""
        return PlantConfig.from_profile(profile) if self.plant is None else self.plant


def is_controller_name(name) -> bool:
    """``name`` is a built-in controller or a ``module:name`` import path."""
    return isinstance(name, str) and (name in CONTROLLERS or bool(_IMPORT_PATH.fullmatch(name)))


def controller_label(name: str) -> str:
    """How tables and plots name a controller: ``PID``, ``MPC``, or the
    factory's name of an import path (``mypkg.trackers:PurePursuit`` ->
    ``PurePursuit``)."""
    return name.upper() if name in CONTROLLERS else name.rpartition(":")[2].rpartition(".")[2]


def controller_factory(path: str):
    """The object at the import path ``"package.module:name"`` (a tracker
    factory); ValueError naming what could not be imported."""
    module_name, _, attribute = path.partition(":")
    try:
        target = importlib.import_module(module_name)
    except Exception as error:  # noqa: BLE001 - the user's module: one line, not a traceback
        raise ValueError(f"controller {path!r}: cannot import {module_name}: "
                         f"{type(error).__name__}: {error}") from None
    for part in attribute.split("."):
        if not hasattr(target, part):
            raise ValueError(f"controller {path!r}: {module_name} has no {attribute}")
        target = getattr(target, part)
    if not callable(target):
        raise ValueError(f"controller {path!r} is not callable: a tracker factory takes the "
                         f"plant's VehicleModel and returns the block")
    return target


def build_tracker(factory, model: VehicleModel, name: str | None = None):
    """``factory(model)``, checked for the ports of
    :data:`~ikap_drake.systems.TRACKER`; ValueError naming the factory
    (``name``) where it fails or its block lacks a port."""
    name = name or getattr(factory, "__qualname__", type(factory).__name__)
    try:
        block = factory(model)
    except Exception as error:  # noqa: BLE001 - the user's code: one line, not a traceback
        raise ValueError(f"controller {name!r} failed to build for the "
                         f"{type(model).__name__}: {type(error).__name__}: {error}") from None
    return TRACKER.check(block, name)
