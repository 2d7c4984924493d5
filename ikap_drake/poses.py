"""Planar poses on SE(2) in numpy: wrap, compose, invert, relate, transform.

The numpy twins of the torch functions in :mod:`ikap_drake.kinematics`, for
the code that works in float64 numpy arrays (the Drake systems, the
evaluation).

Conventions (those of :mod:`ikap_drake.kinematics`):
    A pose ``X_AB`` is an array ``(..., 3)`` holding ``(x, y, yaw)`` of frame
    B in frame A (meters, meters, radians); a point ``p_AQ`` is ``(..., 2)``,
    meters. Leading dimensions broadcast. Yaw is *not* wrapped by the
    operations, so that headings stay continuous; compare headings with
    :func:`wrap`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["compose", "inverse", "relative", "transform_points", "wrap"]


def wrap(angle):
    """Wraps angles (radians, a float or an array) into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def compose(X_AB, X_BC) -> np.ndarray:
    """Returns ``X_AC = X_AB X_BC`` (..., 3) for poses ``X_AB`` and ``X_BC`` (..., 3)."""
    X_AB, X_BC = np.asarray(X_AB), np.asarray(X_BC)
    cos, sin = np.cos(X_AB[..., 2]), np.sin(X_AB[..., 2])
    x, y = X_BC[..., 0], X_BC[..., 1]
    return np.stack((X_AB[..., 0] + cos * x - sin * y, X_AB[..., 1] + sin * x + cos * y,
                     X_AB[..., 2] + X_BC[..., 2]), -1)


def inverse(X_AB) -> np.ndarray:
    """Returns ``X_BA`` (..., 3) for poses ``X_AB`` (..., 3)."""
    X_AB = np.asarray(X_AB)
    cos, sin = np.cos(X_AB[..., 2]), np.sin(X_AB[..., 2])
    x, y = X_AB[..., 0], X_AB[..., 1]
    return np.stack((-cos * x - sin * y, sin * x - cos * y, -X_AB[..., 2]), -1)


def relative(X_WA, X_WB) -> np.ndarray:
    """Returns ``X_AB`` (..., 3), the pose of B seen from A, given ``X_WA`` and
    ``X_WB`` (..., 3) in W: ``inverse(X_WA) X_WB``, computed as the position
    difference rotated into A."""
    X_WA, X_WB = np.asarray(X_WA), np.asarray(X_WB)
    cos, sin = np.cos(X_WA[..., 2]), np.sin(X_WA[..., 2])
    dx, dy = X_WB[..., 0] - X_WA[..., 0], X_WB[..., 1] - X_WA[..., 1]
    return np.stack((cos * dx + sin * dy, -sin * dx + cos * dy, X_WB[..., 2] - X_WA[..., 2]), -1)


def transform_points(X_AB, p_BQ) -> np.ndarray:
    """Returns ``p_AQ`` (..., N, 2) for points ``p_BQ`` (..., N, 2) and poses
    ``X_AB`` (..., 3)."""
    X_AB, p_BQ = np.asarray(X_AB), np.asarray(p_BQ)
    cos, sin = np.cos(X_AB[..., 2])[..., None], np.sin(X_AB[..., 2])[..., None]
    x, y = p_BQ[..., 0], p_BQ[..., 1]
    return np.stack((X_AB[..., 0:1] + cos * x - sin * y,
                     X_AB[..., 1:2] + sin * x + cos * y), -1)
