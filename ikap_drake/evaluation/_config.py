"""The settings of each experiment, one frozen dataclass each, JSON-able.

:func:`default_configs` gives the paper-size defaults or, with
``quick=True``, the small versions CI runs. Which split's results informed
each setting is listed in ``results/evaluation/DECISIONS.md``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from ikap_drake._validation import check_choice, check_count, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.diagrams import (CONTROLLERS, ClosedLoopConfig, PlantConfig, controller_label,
                                 is_controller_name)
from ikap_drake.profile import (DEFAULT_PROFILE, RobotProfile, check_profile,
                                fold_profile_fields)
from ikap_drake.systems import (MonitorConfig, MpcTrackerConfig, PeopleConfig, PidTrackerConfig,
                                RecoveryConfig)
from ikap_drake.worlds import DEFAULT_WORLD_SIZE, WORLD_FAMILIES, World

__all__ = ["CONTROLLERS", "DEV_TUNED_LABEL", "DEV_TUNED_MPC", "ENVS", "NavigationConfig",
           "PROTOCOLS", "PROTOCOL_V2", "QualitativeConfig", "RadiusConfig", "TrackingConfig",
           "TrackingPairsConfig", "TransferConfig", "default_configs", "loop_label"]

ENVS = ("forest", "garage", "indoor", "campus")
"""The paper's four environments, in its column order (campus = Matterport)."""

# Open-loop tracking: no end condition, the plan is tracked to its end.
_OPEN_LOOP_MONITOR = MonitorConfig(goal_tolerance=None, deadlock_window=None,
                                   untrackable_duration=None)

_PAPER_NAVIGATION_PAIRS = (("forest", 17), ("garage", 23), ("indoor", 31), ("campus", 29))

_DEFAULT = object()  # an argument left out (None has a meaning)

PROTOCOLS = ("v1", "v2")
"""How navigation pairs are drawn (:class:`NavigationConfig`)."""

PROTOCOL_V2 = dict(pairs_per_env=25, worlds_per_env=5, distance=(5.0, 15.0), bin_width=1.0,
                   max_detour=1.25, max_time=60.0, time_base=10.0, time_factor=2.0)
"""The navigation protocol v2, set by a rule checked on ``split="dev"``
worlds (``results/evaluation/dev/protocol_v2_rule.md``): straight-line
distances of 5-15 m in 1 m bins as ViPlanner's evaluator draws them, goals
whose grid path is at most 1.25x the straight line (a mapless local planner
cannot know the way around walls), 25 pairs per env over 5 worlds, and a
time limit of 10 s + twice the grid path at the speed limit (at most 60 s)."""


def _check_envs(owner: str, envs, scenes=()) -> tuple[str, ...]:
    """``envs`` as a tuple: distinct world families or names of ``scenes``."""
    envs = tuple(envs)
    unknown = [env for env in envs if env not in (*WORLD_FAMILIES, *scenes)]
    if not envs or unknown or len(set(envs)) != len(envs):
        also = f" or the scenes' {list(scenes)}" if scenes else ""
        fail(owner, f"envs must be distinct names among {sorted(WORLD_FAMILIES)}{also}, got "
                    f"{list(envs)}")
    return envs


def _check_scenes(owner: str, scenes) -> tuple[str, ...]:
    """The names of the scene worlds' JSON texts ``scenes`` (their families),
    checked: valid worlds, distinct names, none a procedural family's."""
    names = []
    for index, text in enumerate(scenes):
        world = World.from_json(text if isinstance(text, str) else "",
                                where=f"{owner}.scenes[{index}]")
        if world.family in WORLD_FAMILIES or world.family in names:
            fail(owner, f"scene names must be distinct and none of {sorted(WORLD_FAMILIES)}, "
                        f"got {world.family!r} for scenes[{index}]")
        names.append(world.family)
    return tuple(names)


def scene_names(scenes) -> tuple[str, ...]:
    """The env names of the scene worlds' JSON texts ``scenes`` (their families)."""
    return tuple(json.loads(text)["family"] for text in scenes)


def _without_scenes(data: dict) -> dict:
    """A config's plain data without ``scenes`` where there are none (the
    files of procedural experiments)."""
    return {name: value for name, value in data.items() if name != "scenes" or value}


_ROBOT_FIELDS = {name: name for name in ("turning_radius", "wheelbase", "max_speed")}
"""Older experiment fields -> the profile fields they now are."""


def _upgrade_robot(data: dict) -> dict:
    """Older experiment files' robot fields, read into ``profile``."""
    return fold_profile_fields(data, _ROBOT_FIELDS, DEFAULT_PROFILE)


def experiment_profile(config: dict) -> RobotProfile:
    """The robot of an experiment's config as a results file stores it
    (``profile``, or an older file's ``turning_radius``, ``wheelbase`` and
    ``max_speed``)."""
    return RobotProfile.from_dict(_upgrade_robot(config).get("profile", DEFAULT_PROFILE.to_dict()))


def _check_controllers(owner: str, controllers) -> tuple[str, ...]:
    controllers = tuple(controllers)
    if not controllers or not all(map(is_controller_name, controllers)) \
            or len(set(controllers)) != len(controllers):
        fail(owner, f"controllers must be distinct names among {list(CONTROLLERS)} or tracker "
                    f"factories' import paths (package.module:name), got {list(controllers)}")
    return controllers


@dataclass(frozen=True)
class TrackingPairsConfig(Config):
    """Where the open-loop depth/goal pairs come from (Table I, radius,
    transfer): poses and goals taken as in the training data.

    In each of ``worlds_per_env`` evaluation worlds per env, a Dubins car
    explores ``frames_per_world`` frames (``ikap_drake.data.plan_frames``:
    a frame every 0.5 m of collision-free, kinematically feasible
    trajectories); pairs are drawn from them without replacement, each with
    either its trajectory goal or its free-space goal (even odds). A scene
    env's worlds are its scene itself, each with its own draws.

    Args:
        envs: environments: world families or names of ``scenes``.
        pairs_per_env: pairs per environment, dealt round-robin to its worlds.
        worlds_per_env: evaluation worlds per environment.
        frames_per_world: exploration frames drawn from (>= pairs per world).
        goal_distance: (min, max) goal distance ahead, meters (the training data's).
        goal_fov_deg: width of the sector ahead of the free-space goals,
            degrees (the default training data's 180).
        world_size: side of each procedural world, meters.
        scenes: worlds of scene files (``World.to_json()``,
            :func:`~ikap_drake.worlds.load_scene`), each an env named by its
            family; left out of :meth:`to_dict` when empty.
    """

    envs: tuple[str, ...] = ENVS
    pairs_per_env: int = 50
    worlds_per_env: int = 5
    frames_per_world: int = 100
    goal_distance: tuple[float, float] = (1.5, 8.0)
    goal_fov_deg: float = 180.0
    world_size: float = DEFAULT_WORLD_SIZE
    scenes: tuple[str, ...] = ()

    def __post_init__(self):
        owner = type(self).__name__
        object.__setattr__(self, "scenes", tuple(self.scenes))
        object.__setattr__(self, "envs", _check_envs(owner, self.envs,
                                                     _check_scenes(owner, self.scenes)))
        object.__setattr__(self, "goal_distance", tuple(map(float, self.goal_distance)))
        check_count(owner, pairs_per_env=self.pairs_per_env,
                    worlds_per_env=self.worlds_per_env, frames_per_world=self.frames_per_world)
        check_positive(owner, goal_fov_deg=self.goal_fov_deg, world_size=self.world_size)
        if math.ceil(self.pairs_per_env / self.worlds_per_env) > self.frames_per_world:
            fail(owner, f"frames_per_world ({self.frames_per_world}) must be at least the "
                        f"pairs per world ({math.ceil(self.pairs_per_env / self.worlds_per_env)})")
        low, high = self.goal_distance
        if not 0 < low <= high:
            fail(owner, f"goal_distance must be (min, max) with 0 < min <= max, got "
                        f"{self.goal_distance}")

    @property
    def num_pairs(self) -> int:
        return self.pairs_per_env * len(self.envs)

    def to_dict(self) -> dict:
        return _without_scenes(super().to_dict())


DEV_TUNED_MPC = MpcTrackerConfig(Q=(1.0, 1.0, 0.1), R=(0.001, 0.001))
"""The MPC of Table I's second tuning: the weights ``python -m
ikap_drake.evaluation.tune_mpc`` chose on dev pairs by the tracking error of
the ``straight`` and grid-oracle references (rule and record in
``results/evaluation/dev/mpc_tuning_rule.md`` and ``mpc_tuning/``); the
rest as the evaluation MPC."""
DEV_TUNED_LABEL = "mpc-dev"


def loop_label(name: str) -> str:
    """How tables and plots name a loop: :func:`~ikap_drake.diagrams.controller_label`,
    and ``"MPC (dev-tuned)"`` for :data:`DEV_TUNED_LABEL`."""
    return "MPC (dev-tuned)" if name == DEV_TUNED_LABEL else controller_label(name)


def _tracking_loop(controller: str, plant: PlantConfig, pid: PidTrackerConfig,
                   mpc: MpcTrackerConfig) -> ClosedLoopConfig:
    """Plan once at t = 0 (open loop) and track that plan to its end."""
    return ClosedLoopConfig(controller=controller, plant=plant, pid=pid, mpc=mpc,
                            planner_period=None, monitor=_OPEN_LOOP_MONITOR,
                            collision_check="none", recovery=None)


@dataclass(frozen=True)
class TrackingConfig(Config):
    """Table I: plan once from each pair's pose, track it open loop.

    Args:
        pairs: the pairs.
        profile: the robot whose R_min, wheelbase and speed limit (and so
            the PID's) the plants take, on the bicycle unless told.
        controllers: trackers compared.
        pid, mpc: their settings (``mpc``: the weights of iKap's training MPC).
        mpc_dev: a second MPC tuning tracked beside the controllers (the loop
            ``"mpc-dev"``) when the MPC is among them; None: none. Its
            default, :data:`DEV_TUNED_MPC`, was chosen on dev worlds from
            references no learned planner made.

    The profile defaults to :data:`~ikap_drake.profile.DEFAULT_PROFILE`
    (the shipped planners'); :func:`default_configs` takes a planner's.
    Older files' ``turning_radius``, ``wheelbase`` and ``max_speed`` read
    into it.
    """

    pairs: TrackingPairsConfig = field(default_factory=TrackingPairsConfig)
    profile: RobotProfile = DEFAULT_PROFILE
    controllers: tuple[str, ...] = CONTROLLERS
    pid: PidTrackerConfig = field(default_factory=PidTrackerConfig)
    mpc: MpcTrackerConfig = field(default_factory=MpcTrackerConfig)
    mpc_dev: MpcTrackerConfig | None = DEV_TUNED_MPC

    def __post_init__(self):
        owner = type(self).__name__
        check_profile(owner, self.profile)
        object.__setattr__(self, "controllers", _check_controllers(owner, self.controllers))

    @classmethod
    def upgrade(cls, data: dict, where: str) -> dict:
        return _upgrade_robot(data)

    def plant(self, kind: str = "bicycle", turning_radius: float | None = None) -> PlantConfig:
        """The profile's plant on ``kind``, with R_min ``turning_radius``
        (None: the profile's), meters."""
        changes = {} if turning_radius is None else {"turning_radius": turning_radius}
        return PlantConfig.from_profile(self.profile, kind, **changes)

    def loop(self, controller: str, plant: str = "bicycle",
             turning_radius: float | None = None) -> ClosedLoopConfig:
        return _tracking_loop(controller, self.plant(plant, turning_radius), self.pid, self.mpc)

    def loops(self) -> dict[str, ClosedLoopConfig]:
        """Table I's loops by label: one per controller, then ``"mpc-dev"``
        (the MPC with ``mpc_dev``'s settings) when the MPC is among them."""
        loops = {controller: self.loop(controller) for controller in self.controllers}
        if "mpc" in self.controllers and self.mpc_dev is not None:
            loops[DEV_TUNED_LABEL] = _tracking_loop("mpc", self.plant(), self.pid, self.mpc_dev)
        return loops


@dataclass(frozen=True)
class RadiusConfig(Config):
    """Tracking error against the bicycle's minimum turning radius: the
    max steering angle ``atan(wheelbase / R_min)`` is swept.

    Args:
        tracking: the pairs, controllers and the rest (its turning_radius
            is replaced by each of ``turning_radii``).
        turning_radii: R_min values, meters.
        pairs_per_env: the first this many of Table I's pairs in each env
            (None: all of them).
    """

    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    turning_radii: tuple[float, ...] = (0.5, 0.75, 1.0, DEFAULT_PROFILE.turning_radius,
                                        2.0, 3.0)
    pairs_per_env: int | None = 25

    def __post_init__(self):
        if self.pairs_per_env is not None:
            check_count(type(self).__name__, pairs_per_env=self.pairs_per_env)
            if self.pairs_per_env > self.tracking.pairs.pairs_per_env:
                fail(type(self).__name__, f"pairs_per_env ({self.pairs_per_env}) exceeds the "
                                          f"tracking pairs per env "
                                          f"({self.tracking.pairs.pairs_per_env})")
        radii = tuple(map(float, self.turning_radii))
        if not radii or len(set(radii)) != len(radii) \
                or not all(math.isfinite(r) and r > 0 for r in radii):
            fail(type(self).__name__, f"turning_radii must be distinct positive meters, "
                                      f"got {list(self.turning_radii)}")
        object.__setattr__(self, "turning_radii", tuple(sorted(radii)))


@dataclass(frozen=True)
class _ClosedLoopExperiment(Config):
    """What the closed-loop experiments share: the bicycle, the replanning
    rate, the trackers and the planners' recovery.

    Args:
        profile: the robot whose R_min, wheelbase and speed limit the
            plants take (older files' ``turning_radius``, ``wheelbase`` and
            ``max_speed`` read into it).
        planner_period: replanning period, seconds (10 Hz).
        pid, mpc: the trackers' settings.
        recovery: the planners' collision-aware recovery (None: off).
    """

    profile: RobotProfile = DEFAULT_PROFILE
    planner_period: float = 0.1
    pid: PidTrackerConfig = field(default_factory=PidTrackerConfig)
    mpc: MpcTrackerConfig = field(default_factory=MpcTrackerConfig)
    recovery: RecoveryConfig | None = field(default_factory=RecoveryConfig)

    @classmethod
    def upgrade(cls, data: dict, where: str) -> dict:
        return _upgrade_robot(data)

    def _check_loop(self, owner: str) -> None:
        check_profile(owner, self.profile)
        check_positive(owner, planner_period=self.planner_period)

    def plant(self, kind: str = "bicycle") -> PlantConfig:
        """The profile's plant on ``kind``."""
        return PlantConfig.from_profile(self.profile, kind)

    def loop(self, controller: str, plant: str = "bicycle") -> ClosedLoopConfig:
        return ClosedLoopConfig(controller=controller, plant=self.plant(plant), pid=self.pid,
                                mpc=self.mpc, planner_period=self.planner_period,
                                recovery=self.recovery)


@dataclass(frozen=True)
class NavigationConfig(_ClosedLoopExperiment):
    """Table II: closed-loop navigation with rendered depth.

    Start/goal pairs are drawn with ``ikap_drake.worlds.sample_start_goal``
    (a free start, a reachable goal ``distance`` meters away in a straight
    line, joined by a collision-free grid path), dealt round-robin to
    ``worlds_per_env`` evaluation worlds per env. The planner replans at
    ``planner_period``; the episode ends as ``EpisodeMonitor`` decides
    (collision, reached_goal, deadlock, untrackable) or times out after
    ``max_time``. A scene env's worlds are its scene itself, each with its
    own draws; its pairs must fit it (:meth:`check_scenes`).

    Args:
        pairs_per_env: ((env, pairs), ...), the paper's 17/23/31/29 by
            default; an env is a world family or a name of ``scenes``.
        worlds_per_env: evaluation worlds per environment.
        distance: (min, max) straight-line start-goal distance, meters.
        max_time: time limit per episode, simulated seconds.
        controllers: trackers (the paper's Table II: MPC).
        world_size: side of each procedural world, meters.
        profile, planner_period, pid, mpc,
            recovery: the robot of the plants, the replanning period
            (seconds, 10 Hz), the trackers and the planners' collision-aware
            recovery (None: off), as in :class:`QualitativeConfig`.
        protocol: how pairs are drawn: ``"v1"`` (above) or ``"v2"``
            (:data:`PROTOCOL_V2`): the straight-line distance stratified
            in ``bin_width`` bins over ``distance``, the detour (grid path
            length / straight line) at most ``max_detour``, a free start
            (ESDF >= robot radius + 0.2 m) and a time limit per pair of
            ``time_base + time_factor * path_length / max_speed`` seconds
            (the profile's speed limit)
            (at most ``max_time``).
        bin_width, max_detour, time_base, time_factor: v2 only.
        scenes: worlds of scene files, as in :class:`TrackingPairsConfig`.
        people: walking people in every episode (the dynamic protocol, on
            the same pairs): ``PeopleConfig(count=people, crossing=1)``, the
            first crossing the start-goal segment; 0: a static world. Left
            out of :meth:`to_dict` when 0.
    """

    pairs_per_env: tuple[tuple[str, int], ...] = _PAPER_NAVIGATION_PAIRS
    worlds_per_env: int = 4
    distance: tuple[float, float] = (6.0, 12.0)
    max_time: float = 40.0
    controllers: tuple[str, ...] = ("mpc",)
    world_size: float = DEFAULT_WORLD_SIZE
    protocol: str = "v1"
    bin_width: float = 1.0
    max_detour: float | None = None
    time_base: float = 10.0
    time_factor: float = 2.0
    scenes: tuple[str, ...] = ()
    people: int = 0

    def __post_init__(self):
        owner = type(self).__name__
        check_choice(owner, "protocol", self.protocol, PROTOCOLS)
        check_count(owner, minimum=0, people=self.people)
        check_positive(owner, bin_width=self.bin_width, time_base=self.time_base,
                       time_factor=self.time_factor)
        if self.max_detour is not None:
            check_positive(owner, max_detour=self.max_detour)
            if self.max_detour < 1:
                fail(owner, f"max_detour must be >= 1 (a path is never shorter than the "
                            f"straight line), got {self.max_detour!r}")
        if self.protocol == "v2" and self.profile.max_speed is None:
            fail(owner, "protocol v2 scales the time limit by max_speed, which is None")
        pairs = tuple((str(env), count) for env, count in dict(self.pairs_per_env).items())
        object.__setattr__(self, "scenes", tuple(self.scenes))
        _check_envs(owner, [env for env, _ in pairs], _check_scenes(owner, self.scenes))
        for env, count in pairs:
            check_count(owner, **{f"pairs for {env}": count})
        object.__setattr__(self, "pairs_per_env", pairs)
        object.__setattr__(self, "distance", tuple(map(float, self.distance)))
        object.__setattr__(self, "controllers", _check_controllers(owner, self.controllers))
        check_count(owner, worlds_per_env=self.worlds_per_env)
        check_positive(owner, max_time=self.max_time, world_size=self.world_size)
        self._check_loop(owner)
        low, high = self.distance
        if not 0 < low <= high:
            fail(owner, f"distance must be (min, max) with 0 < min <= max, got "
                        f"{self.distance}")

    def check_scenes(self) -> None:
        """Raises ValueError naming a scene env whose bounds' diagonal is
        shorter than the distances (v1: their minimum)."""
        farthest = self.distance[1] if self.protocol == "v2" else self.distance[0]
        for text in self.scenes:
            world = World.from_json(text)
            x_min, y_min, x_max, y_max = world.bounds
            diagonal = math.hypot(x_max - x_min, y_max - y_min)
            if world.family in self.envs and farthest > diagonal:
                fail(type(self).__name__, f"scene {world.family} is {x_max - x_min:g} x "
                     f"{y_max - y_min:g} m ({diagonal:.1f} m corner to corner): no pairs "
                     f"{farthest:g} m apart fit; give shorter distances (--distance MIN,MAX)")

    @property
    def envs(self) -> tuple[str, ...]:
        return tuple(env for env, _ in self.pairs_per_env)

    @property
    def distance_bins(self) -> list[tuple[float, float]]:
        """v2: the [low, high) straight-line distance bins, meters."""
        low, high = self.distance
        count = max(1, math.ceil((high - low) / self.bin_width - 1e-9))
        edges = [min(high, low + k * self.bin_width) for k in range(count + 1)]
        return list(zip(edges[:-1], edges[1:]))

    def time_limit(self, path_length: float) -> float:
        """The time limit of a pair whose grid path is ``path_length`` m, s."""
        if self.protocol == "v1":
            return self.max_time
        return min(self.max_time, self.time_base + self.time_factor * path_length
                   / self.profile.max_speed)

    def loop(self, controller: str, plant: str = "bicycle") -> ClosedLoopConfig:
        loop = super().loop(controller, plant)
        if self.people:
            loop = loop.replace(people=PeopleConfig(count=self.people, crossing=1))
        return loop

    def to_dict(self) -> dict:
        """Plain data, with ``pairs_per_env`` as a mapping {env: pairs} and
        without ``scenes`` where there are none nor ``people`` when 0."""
        data = _without_scenes({**super().to_dict(), "pairs_per_env": dict(self.pairs_per_env)})
        return {name: value for name, value in data.items() if name != "people" or value}


@dataclass(frozen=True)
class TransferConfig(Config):
    """Zero-shot transfer: the (Dubins-trained) planners on the Dubins plant
    and on the bicycle, equal R_min, both controllers.

    The pairs are the first ``tracking_pairs_per_env`` of Table I's pairs and
    the first ``navigation_pairs_per_env`` of Table II's in each env (the
    same draws, so their bicycle/MPC episodes are shared).

    Args:
        tracking: Table I's settings (pairs, R_min, controllers).
        navigation: Table II's settings (pairs, time limit).
        tracking_pairs_per_env: open-loop pairs per env.
        navigation_pairs_per_env: closed-loop pairs per env.
        plants: the plants compared.
    """

    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    tracking_pairs_per_env: int = 25
    navigation_pairs_per_env: int = 5
    plants: tuple[str, ...] = ("dubins", "bicycle")

    def __post_init__(self):
        owner = type(self).__name__
        check_count(owner, tracking_pairs_per_env=self.tracking_pairs_per_env)
        check_count(owner, navigation_pairs_per_env=self.navigation_pairs_per_env)
        if self.tracking_pairs_per_env > self.tracking.pairs.pairs_per_env:
            fail(owner, f"tracking_pairs_per_env ({self.tracking_pairs_per_env}) exceeds "
                        f"the tracking pairs per env ({self.tracking.pairs.pairs_per_env})")
        fewest = min(count for _, count in self.navigation.pairs_per_env)
        if self.navigation_pairs_per_env > fewest:
            fail(owner, f"navigation_pairs_per_env ({self.navigation_pairs_per_env}) exceeds "
                        f"the fewest navigation pairs of an env ({fewest})")
        robots = [(c.profile.turning_radius, c.profile.max_speed)
                  for c in (self.tracking, self.navigation)]
        if robots[0] != robots[1]:
            fail(owner, "the tracking and navigation turning radii and speed limits must "
                        "be equal")
        plants = tuple(self.plants)
        if not plants or any(p not in ("dubins", "bicycle") for p in plants):
            fail(owner, f"plants must be among ['dubins', 'bicycle'], got {list(plants)}")
        object.__setattr__(self, "plants", plants)

    @property
    def controllers(self) -> tuple[str, ...]:
        return self.tracking.controllers


@dataclass(frozen=True)
class QualitativeConfig(_ClosedLoopExperiment):
    """The paper's Fig. 5 cases, in hand-made worlds.

    - ``star``: an open field; the goals are the vertices of a regular
      ``star_points``-pointed star of circumradius ``star_radius``, visited in
      star order (every second vertex), starting at vertex 0 facing the centre:
      each leg ends with a turn of 180 - 180 / points degrees (144 for five).
    - ``uturn``: an open field; the goal ``uturn_distance`` meters straight
      behind the robot.
    - ``obstacles``: a 24 m course of staggered trees and boxes; the goal at
      its far end.

    Args:
        star_radius, star_points: the star, meters and vertex count (odd >= 5).
        uturn_distance: meters behind the start.
        max_time: time limit of each leg, simulated seconds.
        controllers: both by default.

    ``profile``, ``planner_period``,
    ``pid``, ``mpc`` and ``recovery`` are those of :class:`NavigationConfig`.
    """

    star_radius: float = 6.0
    star_points: int = 5
    uturn_distance: float = 4.0
    max_time: float = 30.0
    controllers: tuple[str, ...] = CONTROLLERS

    def __post_init__(self):
        owner = type(self).__name__
        check_positive(owner, star_radius=self.star_radius,
                       uturn_distance=self.uturn_distance, max_time=self.max_time)
        self._check_loop(owner)
        check_count(owner, minimum=5, star_points=self.star_points)
        if self.star_points % 2 == 0:
            fail(owner, f"star_points must be odd (a star drawn in one stroke), got "
                        f"{self.star_points}")
        object.__setattr__(self, "controllers", _check_controllers(owner, self.controllers))


def default_configs(*, quick: bool = False, envs=ENVS, tracking_pairs: int | None = None,
                    turning_radii=None, navigation_pairs=None, max_time: float | None = None,
                    navigation_pid: bool = False, recovery: bool = True,
                    profile: RobotProfile = DEFAULT_PROFILE, v2_pairs: int | None = None,
                    max_detour=_DEFAULT, controllers=None, scenes: tuple[World, ...] = (),
                    distance: tuple[float, float] | None = None, people: int = 0) -> dict:
    """The configs of every command (keys ``tracking``, ``radius``,
    ``navigation`` (protocol v1), ``navigation-v2`` (:data:`PROTOCOL_V2`),
    ``transfer``, ``qualitative``).

    Args:
        quick: the small CI versions (seconds each): 1 tracking pair and 1
            navigation pair (2.5-5 m, 6 s) per env, radii R_min and 3 m, a
            small star and U-turn with the PID only, 3 s per leg.
        envs: environments (a subset of :data:`ENVS`).
        tracking_pairs: open-loop pairs in total, dealt equally to the envs
            and scenes (default 50 per env; quick 1).
        turning_radii: the radius sweep (default 0.5, 0.75, 1, R_min, 2, 3 m;
            quick R_min, 3).
        navigation_pairs: {env: pairs} (default the paper's, a scene's 25;
            quick 1 each).
        max_time: navigation time limit, seconds (default 40; quick 6).
        navigation_pid: also run navigation with the PID.
        recovery: the planners' collision-aware recovery in the closed-loop
            experiments (navigation, transfer, qualitative).
        profile: the robot of every experiment's plants (the planners').
        v2_pairs: navigation-v2 pairs per env (default 25; quick 1).
        max_detour: navigation-v2's detour cap (default 1.25; None: no cap).
        controllers: the controllers of every experiment (built-in names or
            tracker factories' import paths); None: both built-ins for
            tracking, radius, transfer and qualitative, the MPC (and the PID
            with ``navigation_pid``) for navigation.
        scenes: worlds of scene files (:func:`~ikap_drake.worlds.load_scene`),
            each an env after ``envs`` (which may then be empty), named by
            its family.
        distance: (min, max) start-goal distance of both navigation
            protocols, meters (default v1 6-12, v2 5-15; quick 2.5-5).
        people: walking people in both navigation protocols
            (:attr:`NavigationConfig.people`; 0: none; transfer stays static).
    """
    closed_loop = dict(profile=profile, recovery=RecoveryConfig() if recovery else None)
    scene_texts = tuple(world.to_json() for world in scenes)
    names = tuple(world.family for world in scenes)
    envs = _check_envs("default_configs", (*envs, *names), names)
    if tracking_pairs is None:
        tracking_pairs = (1 if quick else 50) * len(envs)
    check_count("default_configs", minimum=len(envs), tracking_pairs=tracking_pairs)
    if tracking_pairs % len(envs):
        fail("default_configs", f"tracking_pairs ({tracking_pairs}) must be a multiple of "
                                f"the number of envs ({len(envs)})")
    per_env = tracking_pairs // len(envs)
    pairs = TrackingPairsConfig(envs=envs, pairs_per_env=per_env,
                                worlds_per_env=1 if quick else min(5, per_env),
                                frames_per_world=10 if quick else 100, scenes=scene_texts)
    if controllers is not None:
        controllers = _check_controllers("default_configs", controllers)
    navigating = controllers or (CONTROLLERS if navigation_pid else ("mpc",))
    chosen = {} if controllers is None else {"controllers": controllers}
    tracking = TrackingConfig(pairs=pairs, profile=profile, **chosen)
    if turning_radii is None:
        turning_radii = {profile.turning_radius, 3.0} if quick else \
            {0.5, 0.75, 1.0, profile.turning_radius, 2.0, 3.0}
    radius = RadiusConfig(tracking=tracking, turning_radii=turning_radii,
                          pairs_per_env=min(per_env, 25))
    if navigation_pairs is None:
        paper = dict(_PAPER_NAVIGATION_PAIRS)
        navigation_pairs = {env: 1 if quick else paper.get(env, PROTOCOL_V2["pairs_per_env"])
                            for env in envs}
    short = (2.5, 5.0) if quick else None
    navigation = NavigationConfig(
        pairs_per_env=tuple(dict(navigation_pairs).items()),
        worlds_per_env=1 if quick else NavigationConfig.worlds_per_env,
        distance=distance or short or NavigationConfig.distance,
        max_time=max_time if max_time is not None else (6.0 if quick else 40.0),
        controllers=navigating, **closed_loop, scenes=scene_texts, people=people)
    v2 = PROTOCOL_V2
    if v2_pairs is None:
        v2_pairs = 1 if quick else v2["pairs_per_env"]
    navigation_v2 = NavigationConfig(
        pairs_per_env=tuple((env, v2_pairs) for env in envs),
        worlds_per_env=1 if quick else v2["worlds_per_env"],
        distance=distance or short or v2["distance"], bin_width=v2["bin_width"],
        max_detour=v2["max_detour"] if max_detour is _DEFAULT else max_detour,
        max_time=8.0 if quick else v2["max_time"],
        time_base=2.0 if quick else v2["time_base"], time_factor=v2["time_factor"],
        controllers=navigating, protocol="v2",
        **closed_loop, scenes=scene_texts, people=people)
    transfer = TransferConfig(tracking=tracking, navigation=navigation.replace(people=0),
                              tracking_pairs_per_env=min(per_env, 1 if quick else 25),
                              navigation_pairs_per_env=min(
                                  1 if quick else 5, min(dict(navigation_pairs).values())))
    qualitative = (QualitativeConfig(star_radius=2.5, uturn_distance=3.0, max_time=3.0,
                                     **{"controllers": ("pid",), **chosen}, **closed_loop)
                   if quick else QualitativeConfig(**chosen, **closed_loop))
    return {"tracking": tracking, "radius": radius, "navigation": navigation,
            "navigation-v2": navigation_v2, "transfer": transfer, "qualitative": qualitative}

