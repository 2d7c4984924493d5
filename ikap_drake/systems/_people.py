r"""Walking people: upright cylinders that walk between random waypoints.

A person is a cylinder of ``radius`` and ``height`` standing on the ground
(default 0.25 m and 1.7 m: an adult's shoulder half-width and height) that
walks along a piecewise-linear path at a constant speed per leg, drawn from
``speed`` (0.5-1.5 m/s: from a stroll to a brisk walk). Waypoints are cells
of the world's planning grid for a disc of the person's radius plus
:data:`PERSON_MARGIN` (:func:`~ikap_drake.worlds.make_planning_grid`), and
each leg keeps that clearance along its length in the ESDF, so people walk
in free space and never through obstacles (they may walk through each
other). Person i draws from ``numpy.random.default_rng([seed, i])``:

- its first waypoint at least :data:`START_KEEP_OUT` meters from the
  robot's start, where it stands at t = 0;
- then, up to ``horizon`` seconds, the next waypoint: the first of up to 64
  free cells drawn whose straight leg from the last waypoint is clear and
  at least 0.5 m long (else it stands for a second and draws again), and
  the leg's speed.

The first ``crossing`` people cross the robot's path on purpose: person k
passes through the point c at the fraction (k + 1) / (crossing + 1) of the
straight segment start -> goal (the nearest free point of the segment)
at t_c = |c - start| / max_speed, when the robot would reach it at its
speed limit. It walks toward c across the segment (the first clear of the
perpendicular and directions 30 and 60 degrees off it, its side drawn), from
v t_c meters before c or as far as the way is clear, where it waits until
it must leave; it walks on 3 m (or as far as is clear) and then at random.

So a person's whole path is a function of the seed, its index, the world
and, for the keep-out and the crossing, the episode's start and goal; the
:class:`People` system computes the paths when a simulation initializes,
from its ``state`` and ``goal`` inputs (unconnected: no keep-out and no
crossing). Its geometry has the perception (label :data:`PERSON_LABEL`) and
illustration roles, not proximity: the cameras see people and a SceneGraph
penetration check sees only the static world, while
:class:`~ikap_drake.systems.EpisodeMonitor` checks people on their true
positions (``p_WP``) as an outcome of its own, ``collision_person``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import (Cylinder, FramePoseVector, GeometryFrame, GeometryInstance,
                              IllustrationProperties, PerceptionProperties, RenderLabel, Rgba,
                              SceneGraph)
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from ikap_drake._validation import check_count, check_positive, fail
from ikap_drake.configs import Config
from ikap_drake.worlds import Esdf, World, make_planning_grid

__all__ = ["PERSON_LABEL", "PERSON_MARGIN", "People", "PeopleConfig", "START_KEEP_OUT", "Walks",
           "add_people", "walk_people"]

PERSON_MARGIN = 0.1
"""Meters a person keeps from obstacles beyond its radius."""
START_KEEP_OUT = 2.0
"""Meters from the robot's start within which no person starts."""
PERSON_LABEL = RenderLabel(3)
"""The render label of people (obstacles are 1, the ground 2)."""
_CANDIDATES, _CHUNK, _MIN_LEG, _WAIT, _EXIT, _STEP = 64, 8, 0.5, 1.0, 3.0, 0.1


@dataclass(frozen=True)
class PeopleConfig(Config):
    """Walking people (module docstring).

    Args:
        count: how many.
        speed: (min, max) walking speed, m/s; each leg draws one uniformly.
        radius, height: the cylinder, meters.
        crossing: how many of them (the first) cross the start -> goal segment.
        seed: person i draws from ``default_rng([seed, i])``.
        horizon: seconds of walking drawn; after it people stand.
    """

    count: int = 3
    speed: tuple[float, float] = (0.5, 1.5)
    radius: float = 0.25
    height: float = 1.7
    crossing: int = 0
    seed: int = 0
    horizon: float = 60.0

    def __post_init__(self):
        owner = "PeopleConfig"
        check_count(owner, count=self.count)
        check_count(owner, minimum=0, crossing=self.crossing, seed=self.seed)
        check_positive(owner, radius=self.radius, height=self.height, horizon=self.horizon)
        speed = tuple(self.speed)
        if len(speed) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) for v in speed) \
                or not 0 < speed[0] <= speed[1]:
            fail(owner, f"speed must be (min, max) m/s with 0 < min <= max, got {self.speed!r}")
        object.__setattr__(self, "speed", tuple(map(float, speed)))
        if self.crossing > self.count:
            fail(owner, f"crossing must be at most count ({self.count}), got {self.crossing}")


@dataclass(frozen=True, eq=False)
class Walks:
    """The people's paths: person i is at ``points[i][k]`` at ``times[i][k]``
    and moves linearly in between (and stands before the first and after
    the last).

    Args:
        times: per person, (K_i,) increasing seconds from 0.
        points: per person, (K_i, 2) positions p_WP, meters.
    """

    times: tuple[np.ndarray, ...]
    points: tuple[np.ndarray, ...]

    def positions(self, t: float) -> np.ndarray:
        """(N, 2) positions at time ``t``, meters."""
        return np.array([(np.interp(t, times, points[:, 0]), np.interp(t, times, points[:, 1]))
                         for times, points in zip(self.times, self.points)])

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


class _FreeSpace:
    """Where a person of ``radius`` may stand and walk in ``world``: the free
    cells of its planning grid (a point is free where its nearest cell is)."""

    def __init__(self, world: World, esdf: Esdf, radius: float):
        self.grid = make_planning_grid(world, esdf, robot_radius=radius, margin=PERSON_MARGIN)
        self.cells = self.grid.to_point(np.argwhere(self.grid.free))
        if not len(self.cells):
            fail("PeopleConfig", f"world {world.family} seed {world.seed} has no free cell for "
                                 f"a person of radius {radius} m")

    def free(self, points: np.ndarray) -> np.ndarray:
        """(M,) whether each of (M, 2) points is free."""
        grid = self.grid
        j, i = np.round((points - grid.origin_W) / grid.resolution).astype(np.int64).T
        h, w = grid.free.shape
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        free = np.zeros(len(points), dtype=bool)
        free[inside] = grid.free[i[inside], j[inside]]
        return free

    def clear(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(M,) whether each straight leg p -> q_m of (M, 2) ends ``q`` is free
        along its length (sampled every :data:`_STEP` meters or closer)."""
        count = max(2, math.ceil(np.linalg.norm(q - p, axis=1).max() / _STEP) + 1)
        s = np.linspace(0.0, 1.0, count)[None, :, None]
        points = p + s * (q - p)[:, None, :]
        return self.free(points.reshape(-1, 2)).reshape(len(q), count).all(axis=1)

    def reach(self, p: np.ndarray, direction: np.ndarray, length: float) -> float:
        """How far (<= ``length``) the way from p along the unit ``direction`` is free."""
        s = np.arange(0.0, length + 1e-9, _STEP)
        free = self.free(p + s[:, None] * direction)
        blocked = np.flatnonzero(~free)
        return length if not len(blocked) else float(s[blocked[0] - 1]) if blocked[0] else 0.0


def _walk_on(space: _FreeSpace, rng, speed, horizon: float, times: list, points: list) -> None:
    """Appends random legs from the last waypoint until ``horizon``."""
    while times[-1] < horizon:
        p = points[-1]
        q = space.cells[rng.integers(len(space.cells), size=_CANDIDATES)]
        q = q[np.linalg.norm(q - p, axis=1) >= _MIN_LEG]
        chosen = next((q[k + np.argmax(clear)] for k in range(0, len(q), _CHUNK)
                       if (clear := space.clear(p, q[k:k + _CHUNK])).any()), None)
        if chosen is None:
            times.append(times[-1] + _WAIT)
            points.append(p)
        else:
            times.append(times[-1] + float(np.linalg.norm(chosen - p)) / rng.uniform(*speed))
            points.append(chosen)


def _crossing_point(space: _FreeSpace, start, goal, fraction: float):
    """The free point of the segment start -> goal nearest its ``fraction``, or None."""
    count = max(2, math.ceil(np.linalg.norm(goal - start) / _STEP) + 1)
    s = np.linspace(0.0, 1.0, count)
    free = np.flatnonzero(space.free(start + s[:, None] * (goal - start)))
    if not len(free):
        return None
    return start + s[free[np.argmin(np.abs(s[free] - fraction))]] * (goal - start)


def _cross(space: _FreeSpace, rng, config: PeopleConfig, start, goal, fraction: float,
           max_speed: float) -> tuple[list, list] | None:
    """The first legs of a crossing person (module docstring), or None
    where no free point of the segment or no way across it is found."""
    c = _crossing_point(space, start, goal, fraction)
    if c is None:
        return None
    along = (goal - start) / max(np.linalg.norm(goal - start), 1e-9)
    side = rng.choice((-1.0, 1.0))
    t_c = float(np.linalg.norm(c - start)) / max_speed
    speed = rng.uniform(*config.speed)
    for angle in (0.0, 30.0, -30.0, 60.0, -60.0):
        a = math.radians(90.0 + angle)
        u = side * (np.cos(a) * along + np.sin(a) * np.array([-along[1], along[0]]))
        before = space.reach(c, -u, speed * t_c)
        after = space.reach(c, u, _EXIT)
        if before > 0 or after > 0:
            break
    else:
        return None
    departure = c - before * u
    times, points = [0.0], [departure]
    leave = t_c - before / speed
    if leave > 0:
        times.append(leave)
        points.append(departure)
    if before > 0:  # else it waited at c itself
        times.append(t_c)
        points.append(c)
    if after > 0:
        times.append(t_c + after / speed)
        points.append(c + after * u)
    return times, points


def walk_people(config: PeopleConfig, world: World, esdf: Esdf, *, start=None, goal=None,
                max_speed: float | None = None) -> Walks:
    """The people's paths in ``world`` (module docstring).

    Args:
        config: the people.
        world, esdf: the world and its ESDF.
        start, goal: the robot's start position and goal (2, meters);
            None: no keep-out and no crossing.
        max_speed: the robot's speed limit, m/s (for the crossing time).
    """
    space = _FreeSpace(world, esdf, config.radius)
    start = None if start is None else np.asarray(start, dtype=np.float64)[:2]
    goal = None if goal is None else np.asarray(goal, dtype=np.float64)[:2]
    crossing = config.crossing if start is not None and goal is not None else 0
    if crossing and not (max_speed and max_speed > 0):
        fail("PeopleConfig", f"crossing people need the robot's speed limit, got {max_speed!r}")
    allowed = space.cells if start is None else space.cells[
        np.linalg.norm(space.cells - start, axis=1) >= START_KEEP_OUT]
    all_times, all_points = [], []
    for index in range(config.count):
        rng = np.random.default_rng([config.seed, index])
        legs = None
        if index < crossing:
            legs = _cross(space, rng, config, start, goal, (index + 1) / (crossing + 1),
                          max_speed)
        if legs is None:
            pool = allowed if len(allowed) else space.cells
            legs = [0.0], [pool[rng.integers(len(pool))]]
        times, points = legs
        _walk_on(space, rng, config.speed, config.horizon, times, points)
        all_times.append(np.array(times))
        all_points.append(np.array(points))
    return Walks(tuple(all_times), tuple(all_points))


class People(LeafSystem):
    """Walking people as SceneGraph frames (module docstring).

    .. pydrake_system::

        name: People
        input_ports:
        - state
        - goal
        output_ports:
        - geometry_pose
        - p_WP

    ``state`` is the robot's pose X_WB (3) and ``goal`` p_WG (2, meters),
    read once, when a simulation initializes, to compute the paths
    (:func:`walk_people`) into the abstract state. ``geometry_pose`` holds
    person i's frame at (x, y, 0) at the context's time, for
    ``scene_graph.get_source_pose_port(source_id)``; ``p_WP`` (2N: x_0, y_0,
    x_1, ...) holds the same positions, meters. Neither depends on the
    inputs (no direct feedthrough). :func:`add_people` registers the
    geometry and adds the system.

    Args:
        config: the people.
        world, esdf: the world they walk in and its ESDF.
        frame_ids: the SceneGraph frames of the people, one each.
        max_speed: the robot's speed limit, m/s (crossing people).
    """

    def __init__(self, config: PeopleConfig, world: World, esdf: Esdf, frame_ids,
                 max_speed: float | None = None):
        super().__init__()
        if len(frame_ids) != config.count:
            fail("People", f"need {config.count} frame ids, got {len(frame_ids)}")
        self.config, self.world, self.esdf = config, world, esdf
        self.frame_ids, self.max_speed = tuple(frame_ids), max_speed
        self._state_port = self.DeclareVectorInputPort("state", 3)
        self._goal_port = self.DeclareVectorInputPort("goal", 2)
        self._walks_index = self.DeclareAbstractState(Value(walk_people(config, world, esdf)))
        needs = {self.time_ticket(), self.all_state_ticket()}
        self._pose_port = self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: Value(FramePoseVector()), self._calc_geometry_pose,
            prerequisites_of_calc=needs)
        self._positions_port = self.DeclareVectorOutputPort(
            "p_WP", 2 * config.count, self._calc_positions, prerequisites_of_calc=needs)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)

    def get_state_input_port(self):
        return self._state_port

    def get_goal_input_port(self):
        return self._goal_port

    def get_geometry_pose_output_port(self):
        return self._pose_port

    def get_positions_output_port(self):
        return self._positions_port

    def walks(self, context) -> Walks:
        """The paths in this system's ``context``."""
        return context.get_abstract_state(self._walks_index).get_value()

    def _initialize(self, context, state):
        start = self._state_port.Eval(context) if self._state_port.HasValue(context) else None
        goal = self._goal_port.Eval(context) if self._goal_port.HasValue(context) else None
        state.get_mutable_abstract_state(self._walks_index).set_value(walk_people(
            self.config, self.world, self.esdf, start=start, goal=goal,
            max_speed=self.max_speed))

    def _calc_geometry_pose(self, context, output):
        poses = output.get_mutable_value()
        poses.clear()
        for frame_id, (x, y) in zip(self.frame_ids, self.walks(context).positions(
                context.get_time())):
            poses.set_value(frame_id, RigidTransform([x, y, 0.0]))

    def _calc_positions(self, context, output):
        output.SetFromVector(self.walks(context).positions(context.get_time()).ravel())


def _perception() -> PerceptionProperties:
    properties = PerceptionProperties()
    properties.AddProperty("phong", "diffuse", Rgba(0.25, 0.3, 0.6, 1.0))
    properties.AddProperty("label", "id", PERSON_LABEL)
    return properties


def add_people(builder: DiagramBuilder, scene_graph: SceneGraph, config: PeopleConfig,
               world: World, esdf: Esdf, *, max_speed: float | None = None,
               name: str = "people") -> People:
    """Registers the people in ``scene_graph`` (a source ``name``, a frame
    and a cylinder each, perception and illustration roles) and adds the
    :class:`People` system that moves them, named ``name``, its
    ``geometry_pose`` connected; its ``state`` and ``goal`` inputs are left
    to connect (for the keep-out and crossing) and its ``p_WP`` output to use.
    """
    source_id = scene_graph.RegisterSource(name)
    frame_ids = []
    for index in range(config.count):
        frame_id = scene_graph.RegisterFrame(source_id, GeometryFrame(f"person_{index}"))
        geometry_id = scene_graph.RegisterGeometry(source_id, frame_id, GeometryInstance(
            RigidTransform([0.0, 0.0, config.height / 2]),
            Cylinder(config.radius, config.height), f"person_{index}"))
        scene_graph.AssignRole(source_id, geometry_id, _perception())
        illustration = IllustrationProperties()
        illustration.AddProperty("phong", "diffuse", Rgba(0.25, 0.3, 0.6, 1.0))
        scene_graph.AssignRole(source_id, geometry_id, illustration)
        frame_ids.append(frame_id)
    people = builder.AddNamedSystem(name, People(config, world, esdf, frame_ids, max_speed))
    builder.Connect(people.get_geometry_pose_output_port(),
                    scene_graph.get_source_pose_port(source_id))
    return people
