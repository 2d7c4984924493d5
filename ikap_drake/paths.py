r"""Planned paths in the world: :class:`ReferencePath` and polyline helpers.

A :class:`ReferencePath` is the value carried by the ``reference_path`` ports
of :mod:`ikap_drake.systems`. A planner turns its robot-frame reference (pose
i at time ``i * dt`` after the planning instant) into world poses
:math:`X_{WP_i} = X_{WB}(t_0)\,X_{BP_i}` and publishes them with the planning
instant :math:`t_0`, so every consumer (controllers, monitors, loggers) reads
the same time-parameterised path:

.. math::

    X_{WP}(t) = \text{interp}\big(X_{WP_i},\ t_i = t_0 + i\,dt\big),

linear in x, y and (unwrapped) yaw between poses and held at the ends.

:func:`project_onto_path` finds the closest point of a polyline and
:func:`point_at_arc_length` the point at a distance along it. Numpy (and
one compiled loop, :func:`sample_poses`), without Drake.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ikap_drake._compiled_kinematics import compiled

__all__ = ["PathProjection", "ReferencePath", "point_at_arc_length", "project_onto_path",
           "sample_poses"]


@compiled
def sample_poses(X_WP: np.ndarray, start_time: float, dt: float,
                 times: np.ndarray) -> np.ndarray:
    """:meth:`ReferencePath.sample` (K, 3) of the poses X_WP (N >= 1, 3) at
    finite times (K,), in one compiled loop."""
    N = X_WP.shape[0]
    X = np.empty((times.shape[0], 3))
    for k in range(times.shape[0]):
        s = min(max((times[k] - start_time) / dt, 0.0), N - 1)
        i = min(int(math.floor(s)), max(N - 2, 0))
        a = s - i
        j = min(i + 1, N - 1)
        for c in range(3):
            X[k, c] = (1 - a) * X_WP[i, c] + a * X_WP[j, c]
    return X


@dataclass(frozen=True, eq=False)
class ReferencePath:
    """A time-parameterised planar path in the world frame W.

    Args:
        X_WP: (T+1, 3) poses (x, y, yaw) in W, meters and radians; yaw is
            continuous (not wrapped). An empty (0, 3) array means "no plan yet".
        start_time: simulation time of pose 0, seconds.
        dt: time between consecutive poses, seconds.
    """

    X_WP: np.ndarray
    start_time: float = 0.0
    dt: float = 0.1

    def __post_init__(self):
        X_WP = np.array(self.X_WP, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(X_WP).all():
            raise ValueError("ReferencePath: X_WP contains NaN or inf")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"ReferencePath: dt must be positive seconds, got {self.dt!r}")
        X_WP.setflags(write=False)
        object.__setattr__(self, "X_WP", X_WP)
        object.__setattr__(self, "start_time", float(self.start_time))
        object.__setattr__(self, "dt", float(self.dt))

    @classmethod
    def empty(cls) -> "ReferencePath":
        """The path of a planner that has not planned yet."""
        return cls(np.zeros((0, 3)))

    @property
    def is_empty(self) -> bool:
        return len(self.X_WP) == 0

    @property
    def num_poses(self) -> int:
        return len(self.X_WP)

    @property
    def end_time(self) -> float:
        """Time of the last pose, seconds."""
        return self.start_time + self.dt * max(self.num_poses - 1, 0)

    def times(self) -> np.ndarray:
        """(T+1,) time of each pose, seconds."""
        return self.start_time + self.dt * np.arange(self.num_poses)

    def sample(self, times) -> np.ndarray:
        """Poses (..., 3) at ``times`` (...) seconds: linear interpolation,
        held before the first and after the last pose."""
        if self.is_empty:
            raise ValueError("ReferencePath.sample: the path is empty")
        times = np.asarray(times, dtype=np.float64)
        if not np.isfinite(times).all():
            raise ValueError(f"ReferencePath.sample: times must be finite seconds, got "
                             f"{times[~np.isfinite(times)].ravel()[0]}")
        return sample_poses(self.X_WP, self.start_time, self.dt,
                            times.ravel()).reshape(times.shape + (3,))

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        # Immutable (frozen, read-only array): Drake copies abstract state
        # at every unrestricted update, and sharing is safe and cheap.
        return self

    def arc_lengths(self) -> np.ndarray:
        """(T+1,) distance travelled along the positions up to each pose, m
        (computed once, read-only)."""
        return self._arc_lengths

    @cached_property
    def _arc_lengths(self) -> np.ndarray:
        steps = np.linalg.norm(np.diff(self.X_WP[:, :2], axis=0), axis=1)
        arc_lengths = np.concatenate(([0.0], np.cumsum(steps)))
        arc_lengths.setflags(write=False)
        return arc_lengths

    def to_dict(self) -> dict:
        """JSON-serialisable form (lists of floats)."""
        return {"start_time": self.start_time, "dt": self.dt, "X_WP": self.X_WP.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> "ReferencePath":
        return cls(np.asarray(data["X_WP"], dtype=np.float64).reshape(-1, 3),
                   float(data["start_time"]), float(data["dt"]))


@dataclass(frozen=True)
class PathProjection:
    """Where a point meets a polyline (see :func:`project_onto_path`).

    Args:
        arc_length: distance along the polyline to the closest point, m.
        segment: index of the segment holding it (points ``segment`` to
            ``segment + 1``).
        point: (2,) the closest point, m.
        tangent: (2,) unit direction of that segment ((1, 0) for a single point).
        lateral_offset: signed distance of the query point from the path,
            positive to the left of the tangent, m.
    """

    arc_length: float
    segment: int
    point: np.ndarray
    tangent: np.ndarray
    lateral_offset: float


def project_onto_path(points: np.ndarray, p: np.ndarray,
                      arc_lengths: np.ndarray | None = None) -> PathProjection:
    """The closest point to ``p`` (2,) on the polyline ``points`` (N, 2).

    Args:
        points: (N, 2) vertices, N >= 1, meters.
        p: (2,) the query point, meters.
        arc_lengths: optional (N,) cumulative lengths of ``points`` (as
            :meth:`ReferencePath.arc_lengths`), to save recomputing them.
    """
    points = np.asarray(points, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    if len(points) == 1:
        d = p - points[0]
        return PathProjection(0.0, 0, points[0].copy(), np.array([1.0, 0.0]), float(d[1]))
    start, step = points[:-1], np.diff(points, axis=0)
    length_sq = np.einsum("ij,ij->i", step, step)
    fraction = np.clip(np.einsum("ij,ij->i", p - start, step)
                       / np.maximum(length_sq, 1e-18), 0.0, 1.0)
    closest = start + fraction[:, None] * step
    gap = p - closest
    k = int(np.argmin(np.einsum("ij,ij->i", gap, gap)))
    if arc_lengths is None:
        arc_lengths = np.concatenate(([0.0], np.cumsum(np.sqrt(length_sq))))
    # A zero-length segment (a vehicle at rest in the plan) borrows the
    # direction of the nearest non-degenerate one.
    moving = np.flatnonzero(length_sq > 1e-18)
    if len(moving) == 0:
        tangent = np.array([1.0, 0.0])
    else:
        m = moving[np.argmin(np.abs(moving - k))]
        tangent = step[m] / math.sqrt(length_sq[m])
    offset = tangent[0] * gap[k, 1] - tangent[1] * gap[k, 0]
    return PathProjection(float(arc_lengths[k] + fraction[k] * math.sqrt(length_sq[k])), k,
                          closest[k], tangent, float(offset))


def point_at_arc_length(points: np.ndarray, arc_lengths: np.ndarray, s: float) -> np.ndarray:
    """(2,) the point at distance ``s`` along the polyline ``points`` (N, 2)
    with cumulative lengths ``arc_lengths`` (N,), clamped to its ends."""
    k = int(np.searchsorted(arc_lengths, s, side="right")) - 1
    if k < 0:
        return points[0].copy()
    if k >= len(points) - 1:
        return points[-1].copy()
    length = arc_lengths[k + 1] - arc_lengths[k]
    a = (s - arc_lengths[k]) / length if length > 0 else 0.0
    return points[k] + a * (points[k + 1] - points[k])
