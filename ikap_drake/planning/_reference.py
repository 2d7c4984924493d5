r"""Key points -> dense reference poses: a cubic Hermite spline through the origin.

With :math:`\mathbf{P}_0 = 0` (the robot) and the key points
:math:`\mathbf{P}_1 \dots \mathbf{P}_n` at unit knot spacing, the tangents are
Catmull-Rom's (the mean of the neighbouring chords; one-sided at the ends),

.. math::

    \mathbf{m}_0 = \mathbf{P}_1 - \mathbf{P}_0, \quad
    \mathbf{m}_k = \tfrac12(\mathbf{P}_{k+1} - \mathbf{P}_{k-1}), \quad
    \mathbf{m}_n = \mathbf{P}_n - \mathbf{P}_{n-1},

and on segment :math:`k` with :math:`t = s - k \in [0, 1]`

.. math::

    \mathbf{p}(s) = h_{00}(t)\mathbf{P}_k + h_{10}(t)\mathbf{m}_k
    + h_{01}(t)\mathbf{P}_{k+1} + h_{11}(t)\mathbf{m}_{k+1},

which is iPlanner's ``CubicSplineTorch`` and PyPose's ``pp.chspline`` (the
tests check against the latter). PyPose's function only takes a sampling
interval, returns no tangents and cannot give an arbitrary number of poses,
so the spline is written here.

Pose j sits at :math:`s_j = j\,n / T` (j = 0..T): uniform in the spline
parameter, so a reference tracked at one pose per time step moves fast where
the key points are far apart and slowly where they are close; the network
sets the speed profile through the key point spacing. The heading is the
tangent direction :math:`\operatorname{atan2}(p'_y, p'_x)`, unwrapped along
the path (continuous, ``yaw[0]`` in :math:`(-\pi, \pi]`).

Positions and derivatives are linear in the key points, so both come from
one matrix product with a cached (2 (T + 1), n) matrix, kept per dtype and
device. Where the tangent vanishes (all key points at the origin, repeated
key points) the heading is held from the previous pose (the next valid one
at the start, 0 if there is none) and ``atan2`` only sees safe arguments, so
values and gradients stay finite.
"""

from __future__ import annotations

import functools

import torch

from ikap_drake.kinematics import wrap_angle

__all__ = ["keypoints_to_reference"]

# Squared tangent length (m^2 per unit parameter) below which a heading is
# taken from a neighbour: 1 um per key point segment.
_MIN_TANGENT_SQUARED = 1e-12


@functools.lru_cache(maxsize=64)
def _spline_matrices(num_keypoints: int, num_poses: int):
    """(T+1, n) float64 matrices mapping key points to positions and dp/ds."""
    n = num_keypoints
    eye = torch.eye(n + 1, dtype=torch.float64)  # rows select P_0 .. P_n
    tangent = torch.zeros(n + 1, n + 1, dtype=torch.float64)  # m = tangent @ P
    tangent[0, :2] = torch.tensor([-1.0, 1.0])
    tangent[n, n - 1:] = torch.tensor([-1.0, 1.0])
    for k in range(1, n):
        tangent[k, k - 1], tangent[k, k + 1] = -0.5, 0.5
    s = torch.arange(num_poses, dtype=torch.float64) * (n / (num_poses - 1))
    k = torch.clamp(torch.floor(s).long(), max=n - 1)
    t = (s - k)[:, None]
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, \
        -2 * t**3 + 3 * t**2, t**3 - t**2
    d00, d10, d01, d11 = 6 * t**2 - 6 * t, 3 * t**2 - 4 * t + 1, \
        -6 * t**2 + 6 * t, 3 * t**2 - 2 * t
    position = h00 * eye[k] + h10 * tangent[k] + h01 * eye[k + 1] + h11 * tangent[k + 1]
    derivative = d00 * eye[k] + d10 * tangent[k] + d01 * eye[k + 1] + d11 * tangent[k + 1]
    return position[:, 1:], derivative[:, 1:]  # P_0 = 0 drops its column


@functools.lru_cache(maxsize=64)
def _spline_operator(num_keypoints: int, num_poses: int, dtype: torch.dtype,
                     device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The (2 (T+1), n) position-then-derivative matrix in ``dtype`` on
    ``device``, and the pose indices 0..T, built once outside inference mode
    (so autograd may save them)."""
    with torch.inference_mode(False):
        position, derivative = _spline_matrices(num_keypoints, num_poses)
        matrix = torch.cat((position, derivative)).to(dtype=dtype, device=device)
        return matrix, torch.arange(num_poses, device=device)


def keypoints_to_reference(keypoints: torch.Tensor, num_poses: int) -> torch.Tensor:
    """Dense reference poses through the origin and the key points.

    Args:
        keypoints: (B, n, 2) key points in the robot frame, meters.
        num_poses: T + 1 >= 2 poses to return, the origin included.

    Returns:
        (B, num_poses, 3) poses (x, y, yaw) in the robot frame (meters,
        radians); pose 0 is at the origin, the last one at the last key
        point. Differentiable in the key points.

    Example:
        >>> keypoints_to_reference(torch.tensor([[[1.0, 0.0], [2.0, 0.0]]]), 5)
        tensor([[[0.0000, 0.0000, 0.0000],
                 [0.5000, 0.0000, 0.0000],
                 [1.0000, 0.0000, 0.0000],
                 [1.5000, 0.0000, 0.0000],
                 [2.0000, 0.0000, 0.0000]]])
    """
    if (not isinstance(keypoints, torch.Tensor) or keypoints.dim() != 3
            or keypoints.shape[-1] != 2 or keypoints.shape[1] < 1
            or not keypoints.is_floating_point()):
        described = (f"{tuple(keypoints.shape)} {keypoints.dtype}"
                     if isinstance(keypoints, torch.Tensor) else type(keypoints).__name__)
        raise ValueError(f"keypoints must be a float tensor of shape (B, n, 2) with "
                         f"n >= 1, got {described}")
    if isinstance(num_poses, bool) or not isinstance(num_poses, int) or num_poses < 2:
        raise ValueError(f"num_poses must be an int >= 2, got {num_poses!r}")
    matrix, index = _spline_operator(keypoints.shape[1], num_poses, keypoints.dtype,
                                     keypoints.device)
    xy, velocity = (matrix @ keypoints).split(num_poses, dim=1)  # (B, T+1, 2) each
    valid = (velocity * velocity).sum(-1) > _MIN_TANGENT_SQUARED  # (B, T+1)
    safe_x = torch.where(valid, velocity[..., 0], 1.0)
    safe_y = torch.where(valid, velocity[..., 1], 0.0)
    yaw = torch.atan2(safe_y, safe_x)  # 0 where not valid
    # Hold the last valid heading; before the first valid one take that one
    # (the first valid index is <= every later valid index, -1 marks none yet).
    # Without any valid pose all yaws are 0, which index 0 gives.
    last_valid = torch.cummax(torch.where(valid, index, -1), dim=1).values
    first_valid = torch.argmax(valid.to(torch.uint8), dim=1, keepdim=True)
    yaw = torch.gather(yaw, 1, torch.maximum(last_valid, first_valid))
    yaw = torch.cat((yaw[:, :1], yaw[:, :1]
                     + torch.cumsum(wrap_angle(torch.diff(yaw, dim=1)), dim=1)), dim=1)
    return torch.cat((xy, yaw.unsqueeze(-1)), dim=-1)
