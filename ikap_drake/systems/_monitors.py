r"""How an episode ends: collision, goal reached, deadlock or untrackable.

:class:`EpisodeMonitor` checks, every ``period`` seconds at time t, with the
vehicle at :math:`p_{WB}(t)` and the goal at :math:`p_{WG}`, in this order
(the first that holds ends the episode, and the outcome is latched):

- **collision**: the ESDF of the world at :math:`p_{WB}` is below the robot
  radius (the robot's disc overlaps an obstacle footprint), or, with
  ``geometry_query`` connected, SceneGraph reports a penetration between the
  vehicle body and the world.
- **reached_goal**: :math:`\|p_{WB} - p_{WG}\| \le` ``goal_tolerance``.
- **untrackable**: the vehicle has stayed more than ``untrackable_distance``
  meters, for at least ``untrackable_duration`` seconds, from where the plan
  made ``untrackable_lag`` seconds earlier put it at this time, i.e. from
  :math:`X_{WP}^{(k)}(t)` with k the plan in force at
  :math:`t - \text{lag}`. Plans start at the vehicle, so the newest plan is
  always close; a persistent gap to a one-second-old plan means the planner
  keeps asking for motion that the controller and plant do not execute
  (or keeps changing its mind by that much).
- **deadlock**: for ``deadlock_window`` seconds the distance to the goal has
  not dropped below its best value so far by ``deadlock_progress`` meters:
  the vehicle is stopped, circling or oscillating.

An episode that ends none of these ways before its time limit is a
**timeout** (decided by the episode runner). Setting a threshold to None
disables its check.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ikap_drake.systems._reference_path import ReferencePath
from ikap_drake.worlds import DEFAULT_ROBOT_RADIUS, Esdf

__all__ = ["EpisodeMonitor", "MonitorConfig", "Outcome"]


class Outcome(str, enum.Enum):
    """How an episode ended (the string values are used in JSON)."""

    RUNNING = "running"
    REACHED_GOAL = "reached_goal"
    COLLISION = "collision"
    DEADLOCK = "deadlock"
    UNTRACKABLE = "untrackable"
    TIMEOUT = "timeout"


_CODES = (Outcome.RUNNING, Outcome.REACHED_GOAL, Outcome.COLLISION, Outcome.DEADLOCK,
          Outcome.UNTRACKABLE)


@dataclass(frozen=True)
class MonitorConfig:
    """Thresholds of :class:`EpisodeMonitor` (see the module docstring).

    Args:
        period: check period, seconds.
        robot_radius: radius of the robot's disc, meters.
        goal_tolerance: goal distance that counts as reached, m (None: off).
        deadlock_window: seconds without progress that make a deadlock
            (None: off).
        deadlock_progress: meters the goal distance must drop below its best
            value to count as progress.
        untrackable_distance: meters from the lagged plan that count as off
            track.
        untrackable_lag: age of the plan compared with, seconds.
        untrackable_duration: seconds off track that make it untrackable
            (None: off).
    """

    period: float = 0.02
    robot_radius: float = DEFAULT_ROBOT_RADIUS
    goal_tolerance: float | None = 0.5
    deadlock_window: float | None = 10.0
    deadlock_progress: float = 0.5
    untrackable_distance: float = 1.0
    untrackable_lag: float = 1.0
    untrackable_duration: float | None = 2.0

    def __post_init__(self):
        for name in ("period", "robot_radius", "deadlock_progress", "untrackable_distance",
                     "untrackable_lag", "goal_tolerance", "deadlock_window",
                     "untrackable_duration"):
            value = getattr(self, name)
            optional = name in ("goal_tolerance", "deadlock_window", "untrackable_duration")
            if value is None and optional:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not (math.isfinite(value) and value > 0):
                raise ValueError(f"MonitorConfig: {name} must be a positive number"
                                 f"{' or None' if optional else ''}, got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class EpisodeMonitor(LeafSystem):
    """Decides when and why an episode ends (see the module docstring).

    .. pydrake_system::

        name: EpisodeMonitor
        input_ports:
        - state
        - reference_path
        - goal
        - geometry_query (optional)
        output_ports:
        - outcome

    ``state`` is X_WB, ``reference_path`` the planner's output, ``goal`` is
    p_WG (2) in meters and ``geometry_query`` SceneGraph's query object.
    ``outcome`` (2) holds the outcome code (index into :class:`Outcome`'s
    RUNNING, REACHED_GOAL, COLLISION, DEADLOCK, UNTRACKABLE) and the measure
    that decided it (clearance, goal distance, seconds without progress or
    distance from the plan, in meters or seconds). Pass
    :meth:`simulator_monitor` to ``Simulator.set_monitor`` to stop the
    simulation when the outcome is decided.

    Args:
        config: the thresholds.
        esdf: the world's signed distance field for the collision check
            (None: only ``geometry_query``, if connected).
    """

    def __init__(self, config: MonitorConfig = MonitorConfig(), esdf: Esdf | None = None):
        super().__init__()
        self.config, self.esdf = config, esdf
        self._state_port = self.DeclareVectorInputPort("state", 3)
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self._goal_port = self.DeclareVectorInputPort("goal", 2)
        self._geometry_query_port = self.DeclareAbstractInputPort(
            "geometry_query", Value(QueryObject()))
        # outcome code, its measure; best goal distance and its time; off-track since
        self._memory_index = self.DeclareDiscreteState(
            np.array([0.0, 0.0, math.nan, math.nan, math.nan]))
        self._plans_index = self.DeclareAbstractState(Value(()))
        self._outcome_port = self.DeclareVectorOutputPort(
            "outcome", 2, self._calc_outcome,
            prerequisites_of_calc={self.discrete_state_ticket(self._memory_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)

    def get_state_input_port(self):
        return self._state_port

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def get_goal_input_port(self):
        return self._goal_port

    def get_geometry_query_input_port(self):
        return self._geometry_query_port

    def get_outcome_output_port(self):
        return self._outcome_port

    def _calc_outcome(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._memory_index).value()[:2])

    def outcome(self, context) -> tuple[Outcome, float]:
        """The outcome so far and its measure, from this system's ``context``."""
        code, measure = context.get_discrete_state(self._memory_index).value()[:2]
        return _CODES[int(code)], float(measure)

    def reason(self, context) -> str:
        """A sentence saying why the episode ended (or that it runs)."""
        outcome, measure = self.outcome(context)
        c = self.config
        return {
            Outcome.RUNNING: "running",
            Outcome.REACHED_GOAL: f"reached_goal: {measure:.3f} m from the goal "
                                  f"(tolerance {c.goal_tolerance} m)",
            Outcome.COLLISION: f"collision: clearance {measure:.3f} m below the robot "
                               f"radius {c.robot_radius} m",
            Outcome.DEADLOCK: f"deadlock: no {c.deadlock_progress} m progress toward the goal "
                              f"for {measure:.2f} s",
            Outcome.UNTRACKABLE: f"untrackable: {measure:.3f} m from the plan made "
                                 f"{c.untrackable_lag} s earlier, for "
                                 f"{c.untrackable_duration} s",
        }[outcome]

    def simulator_monitor(self, root_context) -> EventStatus:
        """For ``Simulator.set_monitor``: terminates once the outcome is decided."""
        context = self.GetMyContextFromRoot(root_context)
        if context.get_discrete_state(self._memory_index).value()[0] == 0:
            return EventStatus.DidNothing()
        return EventStatus.ReachedTermination(self, self.reason(context))

    def _clearance(self, context, p_WB) -> float:
        """Distance of the robot's disc from the obstacles (< 0: overlap), m;
        +inf when nothing is checked."""
        clearance = math.inf
        if self.esdf is not None:
            clearance = float(self.esdf.distance(p_WB)) - self.config.robot_radius
        if self._geometry_query_port.HasValue(context):
            if self._geometry_query_port.Eval(context).HasCollisions():
                clearance = min(clearance, 0.0) - 1e-9
        return clearance

    def _update(self, context, state):
        memory = context.get_discrete_state(self._memory_index).value().copy()
        if memory[0] != 0:
            return
        c, t = self.config, context.get_time()
        p_WB = self._state_port.Eval(context)[:2]
        p_WG = self._goal_port.Eval(context)
        distance = float(np.hypot(*(p_WB - p_WG)))
        plans = self._remember(context.get_abstract_state(self._plans_index).get_value(),
                               self._reference_path_port.Eval(context), t)
        state.get_mutable_abstract_state(self._plans_index).set_value(plans)
        # Progress toward the goal (deadlock).
        if not distance >= memory[2] - c.deadlock_progress:  # also the first update (NaN)
            memory[2], memory[3] = distance, t
        # Distance from the plan in force untrackable_lag seconds ago.
        deviation = 0.0
        if plans and plans[0].start_time <= t - c.untrackable_lag:
            deviation = float(np.hypot(*(p_WB - plans[0].sample(t)[:2])))
        if deviation > c.untrackable_distance:
            memory[4] = memory[4] if memory[4] <= t else t
        else:
            memory[4] = math.nan
        clearance = self._clearance(context, p_WB)
        if clearance < 0:
            memory[:2] = 2, clearance + c.robot_radius
        elif c.goal_tolerance is not None and distance <= c.goal_tolerance:
            memory[:2] = 1, distance
        elif c.untrackable_duration is not None and t - memory[4] >= c.untrackable_duration:
            memory[:2] = 4, deviation
        elif c.deadlock_window is not None and t - memory[3] >= c.deadlock_window:
            memory[:2] = 3, t - memory[3]
        state.get_mutable_discrete_state(self._memory_index).SetFromVector(memory)

    def _remember(self, plans: tuple, reference: ReferencePath, t: float) -> tuple:
        """The plans still needed: the one in force at t - lag and later ones."""
        if not reference.is_empty and (not plans or reference.start_time > plans[-1].start_time):
            plans = plans + (reference,)
        cutoff = t - self.config.untrackable_lag
        first = 0
        while first + 1 < len(plans) and plans[first + 1].start_time <= cutoff:
            first += 1
        return plans[first:]
