r"""Planner blocks: a trained network (:class:`PlannerSystem`), a scripted
path (:class:`ScriptedPlanner`) or the map's cheapest path
(:class:`OraclePlanner`), with the same ports so they swap.

A planner samples its inputs at a fixed rate (or once, at initialization)
and holds its output in abstract state: ``reference_path`` is a
:class:`~ikap_drake.systems.ReferencePath` of world poses
:math:`X_{WP_i} = X_{WB}(t_0)\,X_{BP_i}` whose pose i belongs to time
:math:`t_0 + i\,dt`, :math:`t_0` the planning instant.

Being state, the outputs do not depend on the inputs at the same instant,
so the loop camera -> planner -> controller -> plant -> camera has no
algebraic loop. Drake applies unrestricted updates (planners) before
discrete ones (controllers) at the same instant, so a controller that
updates at a planning instant already tracks the new plan. (Event times are
``k * period`` in floating point: ``3 * 0.1 != 15 * 0.02``, so at some
planning instants the 50 Hz controller runs 4e-17 s earlier and sees the
new plan one control period, 20 ms, later.)

**Collision-aware recovery** (:class:`RecoveryConfig`, the same for every
planner): while the predicted collision probability stays above
``threshold``, the plan in force is played at ``slow_factor`` of its speed
(its pose times are stretched); once it has stayed above for
``trigger_duration`` seconds, the planner stops planning and backs away:
``reverse_distance`` meters in reverse at ``reverse_speed`` along an arc of
the profile's minimum turning radius that swings the front toward the side
whose depth is larger (the freer half of the image). Then it replans. The
bookkeeping lives in the Context (discrete state): a reused loop repeats an
episode exactly. A robot that stays blocked goes on trying; the episode
monitor's deadlock window decides when it counts as a deadlock.

**Detours** (``RecoveryConfig.detour_angles_deg``, learned planners only):
when the plan to the goal has a collision probability above
``detour_threshold``, the network also plans, from the same image, to the
goal turned about the robot by each detour angle, the freer image half's
side first at each angle, and the first of those plans at or below the
threshold replaces it (none: the plan to the goal stays, and the recovery
above acts on it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage
from scipy.sparse import csgraph
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F

from ikap_drake.configs import Config
from ikap_drake.paths import ReferencePath, point_at_arc_length, project_onto_path
from ikap_drake.planning import Planner
from ikap_drake.poses import compose, relative
from ikap_drake.profile import DEFAULT_PROFILE
from ikap_drake.worlds import PlanningGrid
from ikap_drake.systems._timing import WallTimer

__all__ = ["OraclePlanner", "PlannerSystem", "RecoveryConfig", "ScriptedPlanner", "poses_along",
           "reverse_arc"]


@dataclass(frozen=True)
class RecoveryConfig(Config):
    """What a planner does while it predicts a collision (module docstring).

    The threshold was chosen on dev worlds (Table II pairs, 5 per env) with
    the planners shipped then (trained on 4 worlds per env): with 0.7 iKap
    reached 15/20 goals, with 0.9 and with no recovery 17/20 (iPlanner 4/20
    either way). The detours were chosen on dev worlds (protocol v2, 25
    pairs per env) with the shipped seed-0 planners, by a rule fixed before
    the runs: with angles 30, 60, 90 and threshold 0.5 iKap reached 94/100
    (indoor 20/25) against 89/100 (15/25) without detours, 93/100 with six
    angles 20-120 or with threshold 0.3; iPlanner 37/100 against 28/100.

    Args:
        threshold: collision probability above which the robot slows down.
        slow_factor: share of the plan's speed while above, in (0, 1].
        trigger_duration: seconds above the threshold before backing away.
        reverse_distance: how far to back away, meters.
        reverse_speed: backing speed, m/s.
        detour_angles_deg: angles (degrees, increasing, in (0, 180)) by which
            a blocked goal is turned to either side to look for a detour;
            empty: no detours.
        detour_threshold: collision probability above which a plan counts
            as blocked for detours, in (0, 1).
    """

    threshold: float = 0.9
    slow_factor: float = 0.5
    trigger_duration: float = 1.0
    reverse_distance: float = 1.0
    reverse_speed: float = 0.5
    detour_angles_deg: tuple[float, ...] = (30.0, 60.0, 90.0)
    detour_threshold: float = 0.5

    def __post_init__(self):
        owner = type(self).__name__
        angles = self.detour_angles_deg
        if not isinstance(angles, (tuple, list)) or not all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and 0 < a < 180
                for a in angles) or any(b <= a for a, b in zip(angles, angles[1:])):
            raise ValueError(f"{owner}: detour_angles_deg must be increasing angles in "
                             f"(0, 180) degrees (empty: no detours), got {angles!r}")
        object.__setattr__(self, "detour_angles_deg", tuple(float(a) for a in angles))
        if isinstance(self.detour_threshold, bool) or not isinstance(
                self.detour_threshold, (int, float)) or not 0 < self.detour_threshold < 1:
            raise ValueError(f"{owner}: detour_threshold must be a number in (0, 1), "
                             f"got {self.detour_threshold!r}")
        checks = {"threshold": 0 < self.threshold < 1, "slow_factor": 0 < self.slow_factor <= 1,
                  "trigger_duration": self.trigger_duration >= 0,
                  "reverse_distance": self.reverse_distance > 0,
                  "reverse_speed": self.reverse_speed > 0}
        valid = {"threshold": "in (0, 1)", "slow_factor": "in (0, 1]",
                 "trigger_duration": ">= 0 seconds", "reverse_distance": "> 0 meters",
                 "reverse_speed": "> 0 m/s"}
        for name, ok in checks.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or not ok:
                raise ValueError(f"{owner}: {name} must be a number {valid[name]}, "
                                 f"got {value!r}")


def reverse_arc(num_poses: int, dt: float, distance: float, speed: float,
                turning_radius: float, turn_left: bool) -> np.ndarray:
    """Poses X_BP (num_poses, 3) backing ``distance`` meters at ``speed``
    along an arc of ``turning_radius`` that turns the heading left (or
    right), then holding; pose i belongs to ``i * dt`` seconds."""
    s = -np.minimum(speed * dt * np.arange(num_poses), distance)  # signed arc length
    kappa = (-1.0 if turn_left else 1.0) / turning_radius  # reversing: yaw' = kappa s'
    return np.column_stack((np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa,
                            kappa * s))


class _PlannerBase(LeafSystem):
    """Ports, state, the update schedule and the recovery behaviour shared by
    the planners; a subclass implements ``_plan(context, X_WB, p_WG) ->
    (X_WP, probability)`` and may override ``_free_side_is_left(context)``."""

    def __init__(self, period: float | None, reference_dt: float,
                 recovery: RecoveryConfig | None = None, num_poses: int = 2,
                 turning_radius: float = DEFAULT_PROFILE.turning_radius):
        super().__init__()
        if period is not None and not (math.isfinite(period) and period > 0):
            raise ValueError(f"{type(self).__name__}: period must be positive seconds or "
                             f"None (plan once), got {period!r}")
        if not (math.isfinite(reference_dt) and reference_dt > 0):
            raise ValueError(f"{type(self).__name__}: reference_dt must be positive "
                             f"seconds, got {reference_dt!r}")
        if recovery is not None and not isinstance(recovery, RecoveryConfig):
            raise ValueError(f"{type(self).__name__}: recovery must be a RecoveryConfig or "
                             f"None, got {type(recovery).__name__}")
        self.period, self.reference_dt = period, float(reference_dt)
        self.recovery = recovery
        self._recovery_poses, self._turning_radius = num_poses, float(turning_radius)
        self._depth_image_port = self.DeclareAbstractInputPort(
            "depth_image", Value(ImageDepth32F()))
        self._state_port = self.DeclareVectorInputPort("state", 3)
        self._goal_port = self.DeclareVectorInputPort("goal", 2)
        self._path_index = self.DeclareAbstractState(Value(ReferencePath.empty()))
        self._probability_index = self.DeclareDiscreteState(1)
        # (time the probability rose above the threshold or NaN, end of the
        # manoeuvre in progress or -inf, manoeuvres so far)
        self._recovery_index = self.DeclareDiscreteState(np.array([math.nan, -math.inf, 0.0]))
        self._reference_path_port = self.DeclareStateOutputPort("reference_path",
                                                                self._path_index)
        self._collision_probability_port = self.DeclareStateOutputPort(
            "collision_probability", self._probability_index)
        if period is None:
            self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        else:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

    def get_depth_image_input_port(self):
        return self._depth_image_port

    def get_state_input_port(self):
        return self._state_port

    def get_goal_input_port(self):
        return self._goal_port

    def get_reference_path_output_port(self):
        return self._reference_path_port

    def get_collision_probability_output_port(self):
        return self._collision_probability_port

    def recoveries(self, context) -> int:
        """How many times this episode backed away so far."""
        return int(context.get_discrete_state(self._recovery_index).value()[2])

    def _free_side_is_left(self, context) -> bool:
        return True

    def _update(self, context, state):
        time = context.get_time()
        above_since, manoeuvre_end, count = context.get_discrete_state(
            self._recovery_index).value()
        if time < manoeuvre_end - 1e-9:
            return  # backing away: hold the manoeuvre's plan
        X_WB = self._state_port.Eval(context)
        X_WP, probability = self._plan(context, X_WB, self._goal_port.Eval(context))
        dt, r = self.reference_dt, self.recovery
        if r is None or probability <= r.threshold:
            above_since = math.nan
        else:
            above_since = time if math.isnan(above_since) else above_since
            if time - above_since >= r.trigger_duration - 1e-9:
                X_WP = compose(X_WB, reverse_arc(
                    self._recovery_poses, dt, r.reverse_distance, r.reverse_speed,
                    self._turning_radius, self._free_side_is_left(context)))
                above_since, manoeuvre_end = math.nan, time + r.reverse_distance / r.reverse_speed
                count += 1
            else:
                dt = dt / r.slow_factor
        state.get_mutable_abstract_state(self._path_index).set_value(
            ReferencePath(X_WP, time, dt))
        state.get_mutable_discrete_state(self._probability_index).SetFromVector([probability])
        state.get_mutable_discrete_state(self._recovery_index).SetFromVector(
            [above_since, manoeuvre_end, count])


class PlannerSystem(_PlannerBase):
    """A trained depth-to-path planner (iKap or iPlanner) at a fixed rate.

    .. pydrake_system::

        name: PlannerSystem
        input_ports:
        - depth_image
        - state
        - goal
        output_ports:
        - reference_path
        - collision_probability

    ``depth_image`` is an ``ImageDepth32F`` in meters (connect RgbdSensor's
    ``depth_image_32f``); ``state`` is X_WB = (x, y, yaw); ``goal`` is the
    goal position p_WG = (x, y) in W, meters. Each update evaluates the
    camera (so a plain ``RgbdSensor`` renders only at the planner's rate),
    expresses the goal in the vehicle frame, runs :meth:`Planner.plan` and
    stores the reference in world poses (module docstring).
    ``collision_probability`` (1) is the network's predicted probability that
    the path meets an obstacle; it drives the recovery behaviour (module
    docstring), whose free side is the image half with the larger mean depth
    (no return counts as ``max_depth``).

    Args:
        planner: the :class:`~ikap_drake.planning.Planner` (e.g. from
            ``load_planner``); run under ``torch.inference_mode``.
        period: planning period, seconds (default 10 Hz); None plans once,
            at initialization.
        reference_dt: time between reference poses, seconds; None: the
            planner profile's ``dt`` (the MPC step it was trained with).
        recovery: the recovery behaviour, or None for none.
        depth_override: a fixed (H, W) depth image, meters, fed to the
            network instead of the ``depth_image`` input (then never
            evaluated), e.g. an empty world's image for a planner "without
            its input"; None: the rendered image.

    Attributes:
        render_timer, network_timer: wall time spent rendering the depth
            image and running the network: profiling on the system, not
            simulation state (cumulative; ``run_episode`` zeroes them).
    """

    def __init__(self, planner: Planner, period: float | None = 0.1,
                 reference_dt: float | None = None, recovery: RecoveryConfig | None = None,
                 depth_override: np.ndarray | None = None):
        if not isinstance(planner, Planner):
            raise ValueError(f"PlannerSystem needs a Planner (see load_planner), got "
                             f"{type(planner).__name__}")
        if depth_override is not None:
            depth_override = np.asarray(depth_override, dtype=np.float32)
            if depth_override.ndim != 2 or min(depth_override.shape) < 1 \
                    or np.isnan(depth_override).any():
                raise ValueError(f"PlannerSystem: depth_override must be an (H, W) depth "
                                 f"image without NaN, got shape {depth_override.shape}")
        profile = planner.profile
        super().__init__(period, profile.dt if reference_dt is None else reference_dt,
                         recovery, planner.num_poses, profile.turning_radius)
        self.planner = planner.eval()
        self.depth_override = depth_override
        self.render_timer, self.network_timer = WallTimer(), WallTimer()

    def reset_profiling(self) -> None:
        """Zeroes the render and network timers (the profiling hook of ``_contracts``)."""
        self.render_timer.reset()
        self.network_timer.reset()

    def _depth(self, context) -> np.ndarray:
        """The (H, W) float32 depth the network sees (a view: copy to keep)."""
        if self.depth_override is not None:
            return self.depth_override
        return self._depth_image_port.Eval(context).data[:, :, 0]

    def _plan(self, context, X_WB, p_WG):
        with self.render_timer:
            depth = torch.tensor(self._depth(context))  # a copy: the cache is reused
        p_BG = torch.tensor(relative(X_WB, np.append(p_WG, 0.0))[None, :2])  # the goal in B, m
        r = self.recovery
        with self.network_timer:
            features = self.planner.encode(depth)  # the detours reuse them
            result = self.planner.plan_encoded(features, p_BG)
            reference, probability = result.reference[0], float(result.collision_probability[0])
            if r is not None and r.detour_angles_deg and probability > r.detour_threshold:
                reference, probability = self._detour(
                    context, features, p_BG[0], r, reference, probability)
        return compose(X_WB, reference.to("cpu", torch.float64).numpy()), probability

    def _detour(self, context, features, p_BG, r: RecoveryConfig, reference, probability):
        """The first plan at or below ``r.detour_threshold`` from the image's
        ``features`` to the goal p_BG (2,) turned by the detour angles
        (module docstring), else the given ``reference`` and ``probability``."""
        side = 1.0 if self._free_side_is_left(context) else -1.0  # + turns left
        angles = torch.tensor([sign * side * a for a in r.detour_angles_deg for sign in (1, -1)],
                              dtype=torch.float64).deg2rad()
        c, s = torch.cos(angles), torch.sin(angles)
        x, y = p_BG.to(torch.float64)
        detours = self.planner.plan_encoded(features,
                                            torch.stack((c * x - s * y, s * x + c * y), -1))
        clear = (detours.collision_probability <= r.detour_threshold).nonzero()
        if len(clear) == 0:
            return reference, probability
        k = int(clear[0, 0])
        return detours.reference[k], float(detours.collision_probability[k])

    def _free_side_is_left(self, context) -> bool:
        depth = np.array(self._depth(context), dtype=np.float64)
        max_depth = self.planner.network.config.max_depth
        depth = np.where(np.isfinite(depth), np.clip(depth, 0.0, max_depth), max_depth)
        half = depth.shape[1] // 2  # image columns run to the robot's right
        return bool(depth[:, :half].mean() >= depth[:, half:].mean())


class _PathPlanner(_PlannerBase):
    """A network-free planner that lays ``num_poses`` poses ``speed *
    reference_dt`` meters apart along a polyline of its choice."""

    def __init__(self, speed: float, num_poses: int, period: float | None,
                 reference_dt: float):
        super().__init__(period, reference_dt)
        owner = type(self).__name__
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) \
                or not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"{owner}: speed must be a finite number > 0 m/s, got {speed!r}")
        if isinstance(num_poses, bool) or not isinstance(num_poses, int) or num_poses < 2:
            raise ValueError(f"{owner}: num_poses must be an int >= 2, got {num_poses!r}")
        self.speed, self.num_poses = float(speed), num_poses

    def _poses_along(self, points, arc_lengths, start: float, X_WB) -> np.ndarray:
        return poses_along(points, arc_lengths, start, self.speed * self.reference_dt,
                           self.num_poses, X_WB[2])


class ScriptedPlanner(_PathPlanner):
    """A network-free planner: a straight line to the goal, or a given path.

    Its ports are those of :class:`PlannerSystem` (``depth_image``,
    ``state``, ``goal`` in; ``reference_path``, ``collision_probability``
    out); ``depth_image`` is never evaluated (it may stay unconnected) and
    ``collision_probability`` is 0. Each update lays ``num_poses`` poses
    ``speed * reference_dt`` meters apart (stopping at the end) along

    - without ``path_W``: the segment from the vehicle's position to the goal;
    - with ``path_W``: the polyline, starting from the vehicle's closest point
      on it (the ``goal`` input is then ignored).

    Headings follow the path's segments.

    Args:
        path_W: optional (K, 2) polyline in W, meters.
        speed: speed along the path, m/s.
        num_poses: poses of each reference (T + 1).
        period: planning period, seconds; None plans once, at initialization.
        reference_dt: time between poses, seconds.
    """

    def __init__(self, path_W=None, speed: float = 1.0,
                 num_poses: int = DEFAULT_PROFILE.num_poses, period: float | None = 0.1,
                 reference_dt: float = DEFAULT_PROFILE.dt):
        super().__init__(speed, num_poses, period, reference_dt)
        if path_W is not None:
            path_W = np.asarray(path_W, dtype=np.float64)
            if path_W.ndim != 2 or path_W.shape[1] != 2 or len(path_W) < 2 \
                    or not np.isfinite(path_W).all():
                raise ValueError(f"ScriptedPlanner: path_W must be a finite (K, 2) array "
                                 f"with K >= 2, got shape {path_W.shape}")
        self.path_W = path_W
        if path_W is not None:
            steps = np.linalg.norm(np.diff(path_W, axis=0), axis=1)
            self._arc_lengths = np.concatenate(([0.0], np.cumsum(steps)))

    def _plan(self, context, X_WB, p_WG):
        if self.path_W is None:
            points = np.stack((X_WB[:2], np.asarray(p_WG, dtype=np.float64)))
            arc_lengths = np.array([0.0, np.linalg.norm(points[1] - points[0])])
            start = 0.0
        else:
            points, arc_lengths = self.path_W, self._arc_lengths
            start = project_onto_path(points, X_WB[:2], arc_lengths).arc_length
        return self._poses_along(points, arc_lengths, start, X_WB), 0.0


def poses_along(points: np.ndarray, arc_lengths: np.ndarray, start: float, spacing: float,
                num_poses: int, yaw_near: float) -> np.ndarray:
    """``num_poses`` poses X_WP (num_poses, 3) ``spacing`` meters apart along
    the polyline ``points`` (K, 2) from arc length ``start`` (stopping at its
    end), headed along its segments, the first heading within pi of
    ``yaw_near`` (as a network's would be); ``arc_lengths`` (K,) cumulative."""
    s = np.minimum(start + spacing * np.arange(num_poses), arc_lengths[-1])
    positions = np.stack([point_at_arc_length(points, arc_lengths, value) for value in s])
    segment = np.clip(np.searchsorted(arc_lengths, s, side="right") - 1, 0, len(points) - 2)
    step = points[segment + 1] - points[segment]
    yaw = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    yaw += 2 * math.pi * np.round((yaw_near - yaw[0]) / (2 * math.pi))
    return np.column_stack((positions, yaw))


class OraclePlanner(_PathPlanner):
    """A planner that knows the map: it follows the cheapest collision-free
    grid path to the goal, at a fixed speed (the oracle control of the
    navigation experiments).

    Its ports are those of :class:`PlannerSystem`; ``depth_image`` is never evaluated and
    ``collision_probability`` is 0. For each goal it computes
    once the cost to go of every cell of ``grid`` (scipy's Dijkstra on
    :attr:`~ikap_drake.worlds.PlanningGrid.graph`, reversed); each update
    walks the cheapest path from the vehicle's cell (the nearest cell that
    reaches the goal when its own does not) toward the goal's cell (the
    nearest reachable one to a goal in an obstacle), smooths it with a
    moving average over ``smoothing`` meters and lays ``num_poses`` poses
    ``speed * reference_dt`` apart along it, ending at the goal.

    Args:
        grid: the world's planning grid (``ikap_drake.worlds.make_planning_grid``).
        speed: speed along the path, m/s.
        num_poses: poses of each reference (T + 1).
        period: planning period, seconds; None plans once.
        reference_dt: time between poses, seconds.
        smoothing: width of the moving average, meters (0: the raw
            8-connected path).
    """

    def __init__(self, grid: PlanningGrid, speed: float = 1.0,
                 num_poses: int = DEFAULT_PROFILE.num_poses, period: float | None = 0.1,
                 reference_dt: float = DEFAULT_PROFILE.dt, smoothing: float = 0.6):
        super().__init__(speed, num_poses, period, reference_dt)
        if not isinstance(grid, PlanningGrid):
            raise ValueError(f"OraclePlanner: grid must be a PlanningGrid "
                             f"(make_planning_grid), got {type(grid).__name__}")
        if not grid.free.any():
            raise ValueError("OraclePlanner: the planning grid has no free cell")
        if isinstance(smoothing, bool) or not isinstance(smoothing, (int, float)) \
                or not math.isfinite(smoothing) or smoothing < 0:
            raise ValueError(f"OraclePlanner: smoothing must be a finite number >= 0 meters, "
                             f"got {smoothing!r}")
        self.grid = grid
        self._window = 1 + 2 * int(round(smoothing / grid.resolution / 2))
        self._fields: dict = {}  # goal cell -> (next cell, nearest reaching cell): a memo
        self._reverse_graph = None
        self._nearest_free = None  # (2, h, w) nearest free cell, computed once if needed

    def _cell(self, p_W) -> tuple[int, int]:
        h, w = self.grid.free.shape
        i, j = self.grid.to_cell(p_W)
        return min(max(i, 0), h - 1), min(max(j, 0), w - 1)

    def _field(self, goal: tuple[int, int]):
        """(next (h*w,) cell index toward the goal or -9999, nearest reaching
        cell (2, h, w)), for the goal cell ``goal`` (free)."""
        if goal not in self._fields:
            h, w = self.grid.free.shape
            if self._reverse_graph is None:
                self._reverse_graph = self.grid.graph.T.tocsr()
            cost, next_cell = csgraph.dijkstra(self._reverse_graph,
                                               indices=goal[0] * w + goal[1],
                                               return_predecessors=True)
            reaches = np.isfinite(cost).reshape(h, w)
            _, nearest = ndimage.distance_transform_edt(~reaches, return_indices=True)
            if len(self._fields) >= 16:
                self._fields.pop(next(iter(self._fields)))
            self._fields[goal] = (next_cell, nearest)
        return self._fields[goal]

    def path(self, p_WB, p_WG) -> np.ndarray:
        """The smoothed grid path (K, 2) from ``p_WB`` to ``p_WG``, meters,
        starting at ``p_WB`` and ending at ``p_WG`` (or at the reachable
        cell nearest to a goal that lies in an obstacle)."""
        h, w = self.grid.free.shape
        p_WB, p_WG = np.asarray(p_WB, dtype=np.float64), np.asarray(p_WG, dtype=np.float64)
        goal = self._cell(p_WG)
        if not self.grid.free[goal]:
            if self._nearest_free is None:
                _, self._nearest_free = ndimage.distance_transform_edt(
                    ~self.grid.free, return_indices=True)
            goal = (int(self._nearest_free[0][goal]), int(self._nearest_free[1][goal]))
        next_cell, nearest = self._field(goal)
        cell = self._cell(p_WB)
        index = int(nearest[0][cell]) * w + int(nearest[1][cell])
        cells = [index]
        while next_cell[cells[-1]] >= 0:
            cells.append(int(next_cell[cells[-1]]))
        points = self.grid.to_point(np.array([divmod(c, w) for c in cells]))
        end = p_WG if self._cell(p_WG) == goal else points[-1]
        points = np.vstack((p_WB, points[1:-1], end)) if len(points) > 1 \
            else np.vstack((p_WB, end))
        if self._window > 1 and len(points) > 2:
            pad = self._window // 2
            padded = np.vstack((np.repeat(points[:1], pad, 0), points,
                                np.repeat(points[-1:], pad, 0)))
            kernel = np.ones(self._window) / self._window
            smooth = np.column_stack([np.convolve(padded[:, k], kernel, "valid")
                                      for k in range(2)])
            points = np.vstack((p_WB, smooth[1:-1], end))
        keep = np.concatenate(([True], np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-9))
        points = points[keep]
        if len(points) < 2:  # at the goal: hold it
            points = np.vstack((points, points))
        return points

    def _plan(self, context, X_WB, p_WG):
        points = self.path(X_WB[:2], p_WG)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        arc_lengths = np.concatenate(([0.0], np.cumsum(steps)))
        return self._poses_along(points, arc_lengths, 0.0, X_WB), 0.0
