"""What an episode does (a task) and what it returns (a record).

A task is plain data: track one plan (:class:`TrackTask`), navigate to a
goal (:class:`NavigateTask`) or visit goals in turn (:class:`SequenceTask`).
Its :meth:`run` drives a built closed loop and returns its record. A task's
``to_dict()`` (with ``"kind"``) is part of the episode's cache key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ikap_drake.diagrams import run_episode
from ikap_drake.evaluation._metrics import tracking_error

__all__ = ["NavigateTask", "SequenceTask", "TrackTask"]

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


def _rounded(array, decimals: int = 3) -> list:
    return np.round(np.asarray(array, dtype=np.float64), decimals).tolist()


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

    def run(self, loop, planner) -> dict:
        duration = loop.planner.reference_dt * (planner.num_poses - 1)
        result = _episode(loop, self.X_WB, self.p_WG, duration)
        plan = result.plans[0]
        error = tracking_error(plan, result.times, result.path)
        t = plan.times()
        executed = np.stack([np.interp(t, result.times, result.path[:, k]) for k in range(2)],
                            -1)
        return {"error": error.to_dict(), "plan": _rounded(plan.X_WP, 4),
                "executed": _rounded(executed, 4),
                "plan_length": float(plan.arc_lengths()[-1]),
                "plan_clearance": float(loop.esdf.distance(plan.X_WP[:, :2]).min()),
                "executed_clearance": float(loop.esdf.distance(executed).min()),
                "collision_probability": float(result.collision_probabilities[0]),
                "peak_speed": result.peak_speed(), "wall_time": result.wall_time}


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

    def run(self, loop, planner) -> dict:
        result = _episode(loop, self.X_WB, self.p_WG, self.max_time)
        stride = _PATH_STRIDE["navigate"]
        path = np.vstack((result.path[::stride, :2], result.path[-1:, :2]))
        return {"outcome": result.outcome.value, "reason": result.reason, "time": result.time,
                "wall_time": result.wall_time, "path_length": result.path_length(),
                "goal_distance": result.goal_distance(), "num_plans": len(result.plans),
                "peak_speed": result.peak_speed(), "mean_speed": result.mean_speed(),
                "recoveries": result.recoveries, "timings": result.timings,
                "path": _rounded(path)}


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

    def run(self, loop, planner) -> dict:
        X_WB = np.asarray(self.X_WB, dtype=np.float64)
        legs, paths, plans, wall_time = [], [], [], 0.0
        for goal in self.goals:
            result = _episode(loop, X_WB, goal, self.max_time)
            legs.append({"goal": list(goal), "outcome": result.outcome.value,
                         "reason": result.reason, "time": result.time,
                         "path_length": result.path_length(),
                         "peak_speed": result.peak_speed(), "recoveries": result.recoveries})
            paths.append(result.path[::_PATH_STRIDE["sequence"], :2])
            plans += [plan.X_WP[::2, :2] for plan in result.plans[::_PLAN_STRIDE]]
            wall_time += result.wall_time
            X_WB = result.path[-1]
        paths.append(X_WB[None, :2])
        return {"legs": legs, "path": _rounded(np.vstack(paths)),
                "plans": [_rounded(plan, 2) for plan in plans], "wall_time": wall_time,
                "reached": sum(leg["outcome"] == "reached_goal" for leg in legs)}
