"""The map-knowing planner with the robot's own kinematics
(:class:`KinematicOraclePlanner`), the oracle control of the navigation
experiments."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value

from ikap_drake.paths import project_onto_path
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.systems._planner_system import _PathPlanner
from ikap_drake.worlds import KinematicPlanner

__all__ = ["KinematicOraclePlanner"]


@dataclass(frozen=True, eq=False)
class _Route:
    """The path in force: ``points`` (K, 2) from the pose it was planned
    from to ``goal`` (2,), meters, with their cumulative ``arc_lengths``
    (K,); ``hold`` (3,): the pose to hold where the goal is unreachable
    (then ``points`` is that position alone), else None."""

    points: np.ndarray
    arc_lengths: np.ndarray
    goal: np.ndarray
    hold: np.ndarray | None = None

    def __deepcopy__(self, memo):
        return self  # immutable: Drake copies abstract state at every update


_NO_ROUTE = _Route(np.zeros((0, 2)), np.zeros(0), np.full(2, math.nan))


class KinematicOraclePlanner(_PathPlanner):
    """A planner that knows the map and the robot's kinematics: it follows
    the shortest forward path of curvature at most 1/R_min that keeps
    ``planner.clearance`` from every obstacle
    (:class:`~ikap_drake.worlds.KinematicPlanner`), at a fixed speed.

    Its ports are those of :class:`PlannerSystem`; ``depth_image`` is never
    evaluated and ``collision_probability`` is 0. It plans once from the
    vehicle's pose when the goal changes (a memo per pose and goal, so a
    reused loop repeats an episode); each update lays ``num_poses`` poses
    ``speed * reference_dt`` apart along the path in force from the
    vehicle's nearest point on it, ending at the goal, and plans again from
    the vehicle's pose once the vehicle is more than ``replan_distance``
    from the path. Where no path exists (the goal is unreachable for the
    kinematics) it holds the pose it planned from, until the vehicle moves
    ``replan_distance`` away. With a ``fallback`` planner (e.g. of a smaller
    margin), that one plans where ``planner`` finds no path. The path in
    force lives in the Context.

    Args:
        planner: the world's :class:`~ikap_drake.worlds.KinematicPlanner`.
        speed: speed along the path, m/s.
        num_poses: poses of each reference (T + 1).
        period: planning period, seconds; None plans once.
        reference_dt: time between poses, seconds.
        replan_distance: how far the vehicle may stray from the path before
            it plans again, meters.
        fallback: a :class:`~ikap_drake.worlds.KinematicPlanner` tried where
            ``planner`` finds no path, or None.
    """

    def __init__(self, planner: KinematicPlanner, speed: float = 1.0,
                 num_poses: int = DEFAULT_PROFILE.num_poses, period: float | None = 0.1,
                 reference_dt: float = DEFAULT_PROFILE.dt, replan_distance: float = 0.3,
                 fallback: KinematicPlanner | None = None):
        super().__init__(speed, num_poses, period, reference_dt)
        if not isinstance(planner, KinematicPlanner) or not (
                fallback is None or isinstance(fallback, KinematicPlanner)):
            raise ValueError(f"KinematicOraclePlanner: planner and fallback must be "
                             f"KinematicPlanners (KinematicPlanner.for_world; fallback may be "
                             f"None), got {type(planner).__name__} and "
                             f"{type(fallback).__name__}")
        if isinstance(replan_distance, bool) or not isinstance(replan_distance, (int, float)) \
                or not (math.isfinite(replan_distance) and replan_distance > 0):
            raise ValueError(f"KinematicOraclePlanner: replan_distance must be a finite number "
                             f"> 0 meters, got {replan_distance!r}")
        self.planner, self.fallback = planner, fallback
        self.replan_distance = float(replan_distance)
        self._route_index = self.DeclareAbstractState(Value(_NO_ROUTE))
        self._routes: dict = {}  # (pose, goal) bytes -> _Route: a memo

    def _planned(self, X_WB: np.ndarray, p_WG: np.ndarray) -> _Route:
        X_WB, p_WG = np.asarray(X_WB, dtype=np.float64), np.asarray(p_WG, dtype=np.float64)
        key = (X_WB.tobytes(), p_WG.tobytes())
        if key not in self._routes:
            path = self.planner.plan(X_WB, p_WG)
            if path is None and self.fallback is not None:
                path = self.fallback.plan(X_WB, p_WG)
            if path is None:
                route = _Route(X_WB[None, :2].copy(), np.zeros(1), p_WG.copy(), X_WB.copy())
            else:
                points = path.X_WP[:, :2]
                steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
                route = _Route(points, np.concatenate(([0.0], np.cumsum(steps))), p_WG.copy())
            if len(self._routes) >= 64:
                self._routes.pop(next(iter(self._routes)))
            self._routes[key] = route
        return self._routes[key]

    def _route(self, context, X_WB: np.ndarray, p_WG: np.ndarray):
        """(the route in force after this update, the vehicle's arc length on it)."""
        route = context.get_abstract_state(self._route_index).get_value()
        if np.array_equal(route.goal, p_WG):
            near = project_onto_path(route.points, X_WB[:2], route.arc_lengths)
            if np.linalg.norm(X_WB[:2] - near.point) <= self.replan_distance:
                return route, near.arc_length
        route = self._planned(X_WB, p_WG)
        return route, project_onto_path(route.points, X_WB[:2], route.arc_lengths).arc_length

    def _update(self, context, state):
        route, _ = self._route(context, self.get_state_input_port().Eval(context),
                               self.get_goal_input_port().Eval(context))
        state.get_mutable_abstract_state(self._route_index).set_value(route)
        super()._update(context, state)  # its _plan finds the same route

    def _plan(self, context, X_WB, p_WG):
        route, start = self._route(context, X_WB, p_WG)
        if route.hold is not None:
            return np.repeat(route.hold[None], self.num_poses, axis=0), 0.0
        if len(route.points) < 2:  # planned at the goal: hold it
            return np.repeat(np.append(route.points[0], X_WB[2])[None], self.num_poses, 0), 0.0
        return self._poses_along(route.points, route.arc_lengths, start, X_WB), 0.0
