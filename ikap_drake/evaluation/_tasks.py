"""What an episode does (a task) and what it returns (a record).

A task is plain data: track one plan (:class:`TrackTask`), navigate to a
goal (:class:`NavigateTask`) or visit goals in turn (:class:`SequenceTask`).
Its ``run(loop, planner)`` drives a built closed loop and returns its
record (:class:`TrackRecord`, :class:`NavigateRecord`,
:class:`SequenceRecord`). A task's ``to_dict()`` (with ``"kind"``) is part
of the episode's cache key; a record's ``to_dict()`` is its line of the
episode cache, read back by ``from_dict()`` (or :func:`record_from_dict`).
Paths are nested tuples of rounded floats, meters (and radians for yaw).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from ikap_drake.diagrams import run_episode
from ikap_drake.evaluation._metrics import TrackingError, tracking_error
from ikap_drake.systems import Outcome

__all__ = ["Leg", "NavigateRecord", "NavigateTask", "SequenceRecord", "SequenceTask",
           "TrackRecord", "TrackTask", "record_from_dict"]

# Executed paths are kept every this many logged samples (20 ms each).
_PATH_STRIDE = {"navigate": 10, "sequence": 5}
_PLAN_STRIDE = 10  # sequences keep every tenth plan (1 Hz of the 10 Hz), every 2nd pose


def _vector(owner: str, name: str, values, size: int) -> tuple[float, ...]:
    """``values`` as a tuple of ``size`` finite floats."""
    try:
        vector = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        vector = None
    if vector is None or len(vector) != size or not all(map(math.isfinite, vector)):
        raise ValueError(f"{owner}: {name} must be {size} finite numbers, got {values!r}")
    return vector


def _time(owner: str, max_time) -> float:
    try:
        seconds = float(max_time)
    except (TypeError, ValueError):
        seconds = math.nan
    if isinstance(max_time, bool) or not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"{owner}: max_time must be positive seconds, got {max_time!r}")
    return seconds


Rows = tuple[tuple[float, ...], ...]


def _rows(array, decimals: int = 3) -> Rows:
    """(N, K) rounded to ``decimals``, as nested tuples of floats."""
    return _tuples(np.round(np.asarray(array, dtype=np.float64), decimals).tolist())


def _tuples(rows) -> Rows:
    return tuple(tuple(row) for row in rows)


def _lists(rows: Rows) -> list[list[float]]:
    return [list(row) for row in rows]


def _as_dict(record, **changes) -> dict:
    """The fields of ``record`` in order, with ``changes`` (plain data)."""
    return {**{f.name: getattr(record, f.name) for f in fields(record)}, **changes}


def _checked(cls, data: dict, derived: tuple[str, ...] = ()) -> dict:
    """``data`` if it holds exactly the fields of ``cls``'s ``to_dict()``, each
    of the kind ``cls.FIELDS`` names (see :func:`_check_field`)."""
    names = [f.name for f in fields(cls)] + list(derived)
    if not isinstance(data, dict) or set(data) != set(names):
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{cls.__name__}: a record needs the fields {names}, got {found}")
    for name, kind in cls.FIELDS.items():
        _check_field(cls.__name__, name, data[name], kind)
    return data


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


def _is_rows(value, width: int) -> bool:
    return isinstance(value, list) and all(
        isinstance(row, list) and len(row) == width and all(map(_is_number, row))
        for row in value)


_KINDS = {
    "number": ("a finite number", _is_number),
    "length": ("a finite number >= 0", lambda v: _is_number(v) and v >= 0),
    "probability": ("a number in [0, 1]", lambda v: _is_number(v) and 0 <= v <= 1),
    "count": ("an integer >= 0",
              lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0),
    "text": ("a string", lambda v: isinstance(v, str)),
    "outcome": ("an episode outcome", lambda v: v in _OUTCOMES),
    "point": ("2 finite numbers", lambda v: _is_rows([v], 2)),
    "poses": ("rows of 3 finite numbers", lambda v: _is_rows(v, 3)),
    "points": ("rows of 2 finite numbers", lambda v: _is_rows(v, 2)),
    "timings": ("a mapping of names to seconds >= 0", lambda v: isinstance(v, dict) and all(
        isinstance(key, str) and _is_number(t) and t >= 0 for key, t in v.items())),
}
_OUTCOMES = frozenset(outcome.value for outcome in Outcome if outcome is not Outcome.RUNNING)


def _check_field(owner: str, name: str, value, kind: str) -> None:
    """ValueError unless ``value`` is of the record field kind ``kind``."""
    what, valid = _KINDS[kind]
    if not valid(value):
        raise ValueError(f"{owner}: {name} must be {what}, got {str(value)[:80]}")


@dataclass(frozen=True)
class TrackRecord:
    """One plan tracked to its end (:class:`TrackTask`).

    Args:
        error: the plan's tracking error, meters.
        plan: (T+1, 3) planned poses (x, y, yaw), 4 decimals.
        executed: (T+1, 2) executed positions at the plan's instants, 4 decimals.
        plan_length: arc length of the plan, m.
        plan_clearance, executed_clearance: least ESDF distance along each, m.
        collision_probability: the planner's, of this plan.
        peak_speed: m/s; wall_time: of the simulation, s.
    """

    error: TrackingError
    plan: Rows
    executed: Rows
    plan_length: float
    plan_clearance: float
    executed_clearance: float
    collision_probability: float
    peak_speed: float
    wall_time: float
    FIELDS: ClassVar[dict] = {"plan": "poses", "executed": "points", "plan_length": "length",
                              "plan_clearance": "number", "executed_clearance": "number",
                              "collision_probability": "probability", "peak_speed": "length",
                              "wall_time": "length"}

    def to_dict(self) -> dict:
        return {"error": self.error.to_dict(), "plan": _lists(self.plan),
                "executed": _lists(self.executed), "plan_length": self.plan_length,
                "plan_clearance": self.plan_clearance,
                "executed_clearance": self.executed_clearance,
                "collision_probability": self.collision_probability,
                "peak_speed": self.peak_speed, "wall_time": self.wall_time}

    @classmethod
    def from_dict(cls, data: dict) -> "TrackRecord":
        data = _checked(cls, data)
        error = data["error"]
        names = [f.name for f in fields(TrackingError)]
        if not isinstance(error, dict) or sorted(error) != sorted(names):
            raise ValueError(f"TrackRecord: error must hold {names}, got {str(error)[:80]}")
        for name in names:
            _check_field("TrackRecord", f"error.{name}", error[name], "length")
        return cls(**{**data, "error": TrackingError(**error),
                      "plan": _tuples(data["plan"]), "executed": _tuples(data["executed"])})


@dataclass(frozen=True)
class NavigateRecord:
    """One closed-loop episode (:class:`NavigateTask`).

    Args:
        outcome: an :class:`~ikap_drake.systems.Outcome` value; reason: why.
        time: simulated, s; wall_time: of the simulation, s.
        path_length: driven, m; goal_distance: at the end, m.
        num_plans: plans made; recoveries: times the planner backed away.
        peak_speed, mean_speed: m/s.
        timings: wall seconds by part (render, network, controller, other).
        path: (N, 2) executed positions every 0.2 s and the last, 3 decimals.
    """

    outcome: str
    reason: str
    time: float
    wall_time: float
    path_length: float
    goal_distance: float
    num_plans: int
    peak_speed: float
    mean_speed: float
    recoveries: int
    timings: dict
    path: Rows
    FIELDS: ClassVar[dict] = {"outcome": "outcome", "reason": "text", "time": "length",
                              "wall_time": "length", "path_length": "length",
                              "goal_distance": "length", "num_plans": "count",
                              "peak_speed": "length", "mean_speed": "length",
                              "recoveries": "count", "timings": "timings", "path": "points"}

    def to_dict(self) -> dict:
        return _as_dict(self, timings=dict(self.timings), path=_lists(self.path))

    @classmethod
    def from_dict(cls, data: dict) -> "NavigateRecord":
        return cls(**{**_checked(cls, data), "timings": dict(data["timings"]),
                      "path": _tuples(data["path"])})


@dataclass(frozen=True)
class Leg:
    """One leg of a :class:`SequenceRecord`: toward ``goal`` (x, y), m.

    Args:
        outcome, reason, time (s), path_length (m), peak_speed (m/s),
        recoveries: as in :class:`NavigateRecord`.
    """

    goal: tuple[float, float]
    outcome: str
    reason: str
    time: float
    path_length: float
    peak_speed: float
    recoveries: int
    FIELDS: ClassVar[dict] = {"goal": "point", "outcome": "outcome", "reason": "text",
                              "time": "length", "path_length": "length",
                              "peak_speed": "length", "recoveries": "count"}

    def to_dict(self) -> dict:
        return _as_dict(self, goal=list(self.goal))

    @classmethod
    def from_dict(cls, data: dict) -> "Leg":
        return cls(**{**_checked(cls, data), "goal": tuple(data["goal"])})


@dataclass(frozen=True)
class SequenceRecord:
    """Legs to each goal in turn (:class:`SequenceTask`).

    Args:
        legs: one per goal.
        path: (N, 2) executed positions every 0.1 s and the last, 3 decimals.
        plans: every tenth plan's every second position, (M, 2), 2 decimals.
        wall_time: of all legs' simulations, s.
    """

    legs: tuple[Leg, ...]
    path: Rows
    plans: tuple[Rows, ...]
    wall_time: float
    FIELDS: ClassVar[dict] = {"path": "points", "wall_time": "length"}

    @property
    def reached(self) -> int:
        """Legs that reached their goal."""
        return sum(leg.outcome == "reached_goal" for leg in self.legs)

    def to_dict(self) -> dict:
        return {"legs": [leg.to_dict() for leg in self.legs], "path": _lists(self.path),
                "plans": [_lists(plan) for plan in self.plans], "wall_time": self.wall_time,
                "reached": self.reached}

    @classmethod
    def from_dict(cls, data: dict) -> "SequenceRecord":
        data = _checked(cls, data, ("reached",))
        if not (isinstance(data["legs"], list) and data["legs"] and isinstance(data["plans"], list)
                and all(_is_rows(plan, 2) for plan in data["plans"])):
            raise ValueError("SequenceRecord: legs must be a non-empty list of legs and plans "
                             "a list of rows of 2 finite numbers")
        record = cls(tuple(Leg.from_dict(leg) for leg in data["legs"]), _tuples(data["path"]),
                     tuple(_tuples(plan) for plan in data["plans"]), data["wall_time"])
        if record.reached != data["reached"]:
            raise ValueError(f"SequenceRecord: reached is {data['reached']!r}, but "
                             f"{record.reached} legs reached their goal")
        return record


Record = TrackRecord | NavigateRecord | SequenceRecord


def record_from_dict(data: dict) -> Record:
    """The record of a ``to_dict()``, told apart by its ``error``, ``outcome``
    or ``legs`` field.

    Raises:
        ValueError: for a dict that is none of them.
    """
    for name, cls in (("error", TrackRecord), ("outcome", NavigateRecord),
                      ("legs", SequenceRecord)):
        if isinstance(data, dict) and name in data:
            return cls.from_dict(data)
    raise ValueError(f"not an episode record: {str(data)[:80]}")


def _episode(loop, X_WB, p_WG, max_time):
    return run_episode(loop, X_WB_start=X_WB, p_WG=p_WG, max_time=max_time)


@dataclass(frozen=True)
class TrackTask:
    """Plan once at ``X_WB`` (x, y, yaw) toward ``p_WG`` (x, y), meters and
    radians, and track the plan to its end."""

    X_WB: tuple[float, float, float]
    p_WG: tuple[float, float]
    kind: ClassVar[str] = "track"

    def __post_init__(self):
        object.__setattr__(self, "X_WB", _vector("TrackTask", "X_WB", self.X_WB, 3))
        object.__setattr__(self, "p_WG", _vector("TrackTask", "p_WG", self.p_WG, 2))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "X_WB": list(self.X_WB), "p_WG": list(self.p_WG)}

    def run(self, loop, planner) -> TrackRecord:
        num_poses = (planner or loop.planner).num_poses  # a control's block holds its own
        duration = loop.planner.reference_dt * (num_poses - 1)
        result = _episode(loop, self.X_WB, self.p_WG, duration)
        plan = result.plans[0]
        error = tracking_error(plan, result.times, result.path)
        t = plan.times()
        executed = np.stack([np.interp(t, result.times, result.path[:, k]) for k in range(2)],
                            -1)
        return TrackRecord(error, _rows(plan.X_WP, 4), _rows(executed, 4),
                           float(plan.arc_lengths()[-1]),
                           float(loop.esdf.distance(plan.X_WP[:, :2]).min()),
                           float(loop.esdf.distance(executed).min()),
                           float(result.collision_probabilities[0]), result.peak_speed(),
                           result.wall_time)


@dataclass(frozen=True)
class NavigateTask:
    """A closed-loop episode from ``X_WB`` (x, y, yaw) to ``p_WG`` (x, y),
    at most ``max_time`` simulated seconds."""

    X_WB: tuple[float, float, float]
    p_WG: tuple[float, float]
    max_time: float
    kind: ClassVar[str] = "navigate"

    def __post_init__(self):
        object.__setattr__(self, "X_WB", _vector("NavigateTask", "X_WB", self.X_WB, 3))
        object.__setattr__(self, "p_WG", _vector("NavigateTask", "p_WG", self.p_WG, 2))
        object.__setattr__(self, "max_time", _time("NavigateTask", self.max_time))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "X_WB": list(self.X_WB), "p_WG": list(self.p_WG),
                "max_time": self.max_time}

    def run(self, loop, planner) -> NavigateRecord:
        result = _episode(loop, self.X_WB, self.p_WG, self.max_time)
        stride = _PATH_STRIDE["navigate"]
        path = np.vstack((result.path[::stride, :2], result.path[-1:, :2]))
        return NavigateRecord(result.outcome.value, result.reason, result.time,
                              result.wall_time, result.path_length(), result.goal_distance(),
                              len(result.plans), result.peak_speed(), result.mean_speed(),
                              result.recoveries, result.timings, _rows(path))


@dataclass(frozen=True)
class SequenceTask:
    """Closed-loop legs from ``X_WB`` (x, y, yaw) to each of ``goals``
    ((x, y), ...) in turn, each from the last one's end pose and at most
    ``max_time`` simulated seconds."""

    X_WB: tuple[float, float, float]
    goals: tuple[tuple[float, float], ...]
    max_time: float
    kind: ClassVar[str] = "sequence"

    def __post_init__(self):
        object.__setattr__(self, "X_WB", _vector("SequenceTask", "X_WB", self.X_WB, 3))
        goals = tuple(_vector("SequenceTask", "a goal", goal, 2) for goal in self.goals)
        if not goals:
            raise ValueError("SequenceTask: goals must hold at least one (x, y)")
        object.__setattr__(self, "goals", goals)
        object.__setattr__(self, "max_time", _time("SequenceTask", self.max_time))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "X_WB": list(self.X_WB),
                "goals": [list(goal) for goal in self.goals], "max_time": self.max_time}

    def run(self, loop, planner) -> SequenceRecord:
        X_WB = np.asarray(self.X_WB, dtype=np.float64)
        legs, paths, plans, wall_time = [], [], [], 0.0
        for goal in self.goals:
            result = _episode(loop, X_WB, goal, self.max_time)
            legs.append(Leg(goal, result.outcome.value, result.reason, result.time,
                            result.path_length(), result.peak_speed(), result.recoveries))
            paths.append(result.path[::_PATH_STRIDE["sequence"], :2])
            plans += [plan.X_WP[::2, :2] for plan in result.plans[::_PLAN_STRIDE]]
            wall_time += result.wall_time
            X_WB = result.path[-1]
        paths.append(X_WB[None, :2])
        return SequenceRecord(tuple(legs), _rows(np.vstack(paths)),
                              tuple(_rows(plan, 2) for plan in plans), wall_time)
