r"""How an episode ends: collision, goal reached, deadlock or untrackable.

:class:`EpisodeMonitor` checks, every ``period`` seconds at time t, with the
vehicle at :math:`p_{WB}(t)` and the goal at :math:`p_{WG}`, in this order
(the first that holds ends the episode, and the outcome is latched):

- **collision**: the ESDF of the world at :math:`p_{WB}` is below the robot
  radius (the robot's disc overlaps an obstacle footprint), or, with
  ``geometry_query`` connected, SceneGraph reports a penetration between the
  vehicle body and the world.
- **collision_person** (with ``people``): the robot's disc overlaps a
  walking person's, at the people's true positions ``p_WP`` at t.
- **reached_goal**: :math:`\|p_{WB} - p_{WG}\| \le` ``goal_tolerance``.
- **untrackable**: the vehicle has stayed more than ``untrackable_distance``
  meters, for at least ``untrackable_duration`` seconds, from where the plan
  made ``untrackable_lag`` seconds earlier put it at this time, i.e. from
  :math:`X_{WP}^{(k)}(t)` with k the plan in force at
  :math:`t - \text{lag}`. Plans start at the vehicle, so the newest plan is
  always close; a persistent gap to a one-second-old plan means the planner
  keeps asking for motion that the controller and plant do not execute
  (or keeps changing its mind by that much).
- **deadlock**: over the last ``deadlock_window`` seconds (positions
  sampled every 0.5 s) the vehicle went nowhere, i.e. every sample lies
  within ``deadlock_radius`` meters of their centroid, *and* the distance to
  the goal never dropped ``deadlock_progress`` meters below its value at the
  window's start: it is stopped, oscillating, or circling (a circle of
  radius r has every point r from its centre, so circles tighter than
  ``deadlock_radius`` count). A detour that leads away from the goal is not
  a deadlock while the vehicle keeps moving somewhere: driving straight at
  v spreads the samples v W / 2 from their centroid, so the defaults
  (W = 10 s, 2.5 m) never flag a vehicle that drives on at over 0.5 m/s.

An episode that ends none of these ways before its time limit is a
**timeout** (decided by the episode runner). Setting a threshold to None
disables its check.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import QueryObject
from pydrake.systems.framework import EventStatus, LeafSystem

from ikap_drake.configs import Config
from ikap_drake.paths import ReferencePath
from ikap_drake.systems._people import PeopleConfig
from ikap_drake.worlds import DEFAULT_ROBOT_RADIUS, Esdf

__all__ = ["EpisodeMonitor", "MonitorConfig", "Outcome"]


class Outcome(str, enum.Enum):
    """How an episode ended (the string values are used in JSON)."""

    RUNNING = "running"
    REACHED_GOAL = "reached_goal"
    COLLISION = "collision"
    COLLISION_PERSON = "collision_person"
    DEADLOCK = "deadlock"
    UNTRACKABLE = "untrackable"
    TIMEOUT = "timeout"


class _Code(enum.IntEnum):
    """The number that stands for an :class:`Outcome` in the monitor's state
    and on its ``outcome`` port (a timeout has none: the runner decides it)."""

    RUNNING = 0
    REACHED_GOAL = 1
    COLLISION = 2
    DEADLOCK = 3
    UNTRACKABLE = 4
    COLLISION_PERSON = 5

    @property
    def outcome(self) -> Outcome:
        return Outcome[self.name]


# The deadlock test samples the vehicle's position and goal distance this often, s.
_DEADLOCK_SAMPLE_PERIOD = 0.5


@dataclass(frozen=True)
class MonitorConfig(Config):
    """Thresholds of :class:`EpisodeMonitor` (see the module docstring).

    Args:
        period: check period, seconds.
        robot_radius: radius of the robot's disc, meters.
        goal_tolerance: goal distance that counts as reached, m (None: off).
        deadlock_window: seconds going nowhere without progress that make a
            deadlock (None: off).
        deadlock_progress: meters the goal distance must drop within the
            window to count as progress.
        deadlock_radius: meters from the window's centroid within which the
            vehicle counts as going nowhere.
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
    deadlock_radius: float = 2.5
    untrackable_distance: float = 1.0
    untrackable_lag: float = 1.0
    untrackable_duration: float | None = 2.0

    def __post_init__(self):
        for name in ("period", "robot_radius", "deadlock_progress", "deadlock_radius",
                     "untrackable_distance",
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


class _Plans(tuple):
    """An immutable sequence of immutable plans: Drake's state copies share it."""

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


class EpisodeMonitor(LeafSystem):
    """Decides when and why an episode ends (see the module docstring).

    .. pydrake_system::

        name: EpisodeMonitor
        input_ports:
        - state
        - reference_path
        - goal
        - geometry_query (optional)
        - p_WP (with people)
        output_ports:
        - outcome

    ``state`` is X_WB, ``reference_path`` the planner's output, ``goal`` is
    p_WG (2) in meters, ``geometry_query`` SceneGraph's query object and
    ``p_WP`` (2N: x_0, y_0, x_1, ...) the people's positions, meters.
    ``outcome`` (2) holds the outcome code (0 running, 1 reached_goal,
    2 collision, 3 deadlock, 4 untrackable, 5 collision_person) and the
    measure that decided it, in meters: the distance to the nearest
    obstacle (or person's surface), to the goal, the
    deadlock window's spread about its centroid, or the distance from the
    lagged plan. Pass :meth:`simulator_monitor` to ``Simulator.set_monitor``
    to stop the simulation when the outcome is decided.

    Args:
        config: the thresholds.
        esdf: the world's signed distance field for the collision check
            (None: only ``geometry_query``, if connected).
        people: the walking people (their ``count`` and ``radius``), or
            None: no ``p_WP`` input and no person check.
    """

    def __init__(self, config: MonitorConfig = MonitorConfig(), esdf: Esdf | None = None, *,
                 people: PeopleConfig | None = None):
        super().__init__()
        self.config, self.esdf, self.people = config, esdf, people
        self._state_port = self.DeclareVectorInputPort("state", 3)
        self._reference_path_port = self.DeclareAbstractInputPort(
            "reference_path", Value(ReferencePath.empty()))
        self._goal_port = self.DeclareVectorInputPort("goal", 2)
        self._geometry_query_port = self.DeclareAbstractInputPort(
            "geometry_query", Value(QueryObject()))
        self._people_port = None if people is None else self.DeclareVectorInputPort(
            "p_WP", 2 * people.count)
        self._outcome_index = self.DeclareDiscreteState(2)  # code, measure
        self._off_track_index = self.DeclareDiscreteState([math.nan])  # off track since
        # Ring of the last samples: (samples taken, x_0..x_n-1, y_0.., distance_0..).
        window = config.deadlock_window or _DEADLOCK_SAMPLE_PERIOD
        self._num_samples = math.ceil(window / _DEADLOCK_SAMPLE_PERIOD - 1e-9) + 1
        self._samples_index = self.DeclareDiscreteState(1 + 3 * self._num_samples)
        self._plans_index = self.DeclareAbstractState(Value(_Plans()))
        self._outcome_port = self.DeclareVectorOutputPort(
            "outcome", 2, self._calc_outcome,
            prerequisites_of_calc={self.discrete_state_ticket(self._outcome_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period, 0.0, self._update)

    def get_state_input_port(self):
        return self._state_port

    def get_reference_path_input_port(self):
        return self._reference_path_port

    def get_goal_input_port(self):
        return self._goal_port

    def get_geometry_query_input_port(self):
        return self._geometry_query_port

    def get_people_input_port(self):
        """The people's positions p_WP (2N), with ``people``."""
        return self._people_port

    def get_outcome_output_port(self):
        return self._outcome_port

    def _calc_outcome(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._outcome_index).value())

    def outcome(self, context) -> tuple[Outcome, float]:
        """The outcome so far and its measure, from this system's ``context``."""
        code, measure = context.get_discrete_state(self._outcome_index).value()
        return _Code(int(code)).outcome, float(measure)

    def reason(self, context) -> str:
        """A sentence saying why the episode ended (or that it runs)."""
        outcome, measure = self.outcome(context)
        c = self.config
        return {
            Outcome.RUNNING: "running",
            Outcome.REACHED_GOAL: f"reached_goal: {measure:.3f} m from the goal "
                                  f"(tolerance {c.goal_tolerance} m)",
            Outcome.COLLISION: f"collision: {measure:.3f} m from the nearest obstacle, "
                               f"less than the robot radius {c.robot_radius} m",
            Outcome.COLLISION_PERSON: f"collision_person: {measure:.3f} m from the nearest "
                                      f"person, less than the robot radius {c.robot_radius} m",
            Outcome.DEADLOCK: f"deadlock: within {measure:.2f} m of one spot and no "
                              f"{c.deadlock_progress} m progress toward the goal for "
                              f"{c.deadlock_window} s",
            Outcome.UNTRACKABLE: f"untrackable: {measure:.3f} m from the plan made "
                                 f"{c.untrackable_lag} s earlier, for "
                                 f"{c.untrackable_duration} s",
        }[outcome]

    def simulator_monitor(self, root_context) -> EventStatus:
        """For ``Simulator.set_monitor``: terminates once the outcome is decided."""
        context = self.GetMyContextFromRoot(root_context)
        if context.get_discrete_state(self._outcome_index).value()[0] == _Code.RUNNING:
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

    def _person_distance(self, context, p_WB) -> float:
        """Distance from the robot's centre to the nearest person's surface, m
        (+inf without people)."""
        if self._people_port is None:
            return math.inf
        p_WP = self._people_port.Eval(context).reshape(-1, 2)
        return float(np.hypot(*(p_WP - p_WB).T).min()) - self.people.radius

    def _update(self, context, state):
        if context.get_discrete_state(self._outcome_index).value()[0] != _Code.RUNNING:
            return
        c, t = self.config, context.get_time()
        p_WB = self._state_port.Eval(context)[:2]
        distance = float(np.hypot(*(p_WB - self._goal_port.Eval(context))))
        plans = self._remember(context.get_abstract_state(self._plans_index).get_value(),
                               self._reference_path_port.Eval(context), t)
        state.get_mutable_abstract_state(self._plans_index).set_value(plans)
        # Distance from the plan in force untrackable_lag seconds ago.
        deviation = 0.0
        if plans and plans[0].start_time <= t - c.untrackable_lag:
            deviation = float(np.hypot(*(p_WB - plans[0].sample(t)[:2])))
        off_track_since = context.get_discrete_state(self._off_track_index).value()[0]
        if deviation <= c.untrackable_distance:
            off_track_since = math.nan
        elif not off_track_since <= t:  # NaN: just left the track
            off_track_since = t
        state.get_mutable_discrete_state(self._off_track_index).SetFromVector([off_track_since])
        spread = self._sample_for_deadlock(context, state, t, p_WB, distance)

        outcome = (_Code.RUNNING, 0.0)
        clearance = self._clearance(context, p_WB)
        if clearance < 0:
            outcome = (_Code.COLLISION, clearance + c.robot_radius)
        elif (person := self._person_distance(context, p_WB)) < c.robot_radius:
            outcome = (_Code.COLLISION_PERSON, person)
        elif c.goal_tolerance is not None and distance <= c.goal_tolerance:
            outcome = (_Code.REACHED_GOAL, distance)
        elif c.untrackable_duration is not None and t - off_track_since >= c.untrackable_duration:
            outcome = (_Code.UNTRACKABLE, deviation)
        elif spread is not None:
            outcome = (_Code.DEADLOCK, spread)
        state.get_mutable_discrete_state(self._outcome_index).SetFromVector(outcome)

    def _sample_for_deadlock(self, context, state, t, p_WB, distance) -> float | None:
        """Records a sample every 0.5 s; returns the window's spread (m) if the
        vehicle is deadlocked by the module docstring's test, else None."""
        c, n = self.config, self._num_samples
        if c.deadlock_window is None:
            return None
        samples = context.get_discrete_state(self._samples_index).value().copy()
        taken = int(samples[0])
        if t < taken * _DEADLOCK_SAMPLE_PERIOD - 1e-9:
            return None
        x, y, d = samples[1:1 + n], samples[1 + n:1 + 2 * n], samples[1 + 2 * n:]
        x[taken % n], y[taken % n], d[taken % n] = p_WB[0], p_WB[1], distance
        samples[0] = taken = taken + 1
        state.get_mutable_discrete_state(self._samples_index).SetFromVector(samples)
        if taken < n:
            return None
        oldest = d[taken % n]  # the ring's next slot holds the oldest sample
        spread = float(np.hypot(x - x.mean(), y - y.mean()).max())
        if spread <= c.deadlock_radius and d.min() > oldest - c.deadlock_progress:
            return spread
        return None

    def _remember(self, plans: _Plans, reference: ReferencePath, t: float) -> _Plans:
        """The plans still needed: the one in force at t - lag and later ones."""
        if not reference.is_empty and (not plans or reference.start_time > plans[-1].start_time):
            plans = plans + (reference,)
        cutoff = t - self.config.untrackable_lag
        first = 0
        while first + 1 < len(plans) and plans[first + 1].start_time <= cutoff:
            first += 1
        return _Plans(plans[first:])
