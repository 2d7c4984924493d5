r"""The upper-level cost of iKap (paper Sec. III-D, Eq. 6-9), one term each.

.. math::

    \mathcal{U} = \alpha\,\mathcal{C}^F + \beta\,\mathcal{C}^E + \gamma\,\mathcal{C}^T

All functions take batched tensors and return per-sample costs (B,), so the
caller chooses the reduction; positions are in meters, in the robot frame B
unless their name says W.

Choices where the paper is silent or ambiguous (stated here once):

* Fear label (Eq. 7): the label is 1 when the trajectory meets an obstacle
  (the ESDF falls below the robot radius at any of its points) and 0 otherwise,
  so that the network's output is a *collision* probability as Sec. III-A
  says; Eq. 7 as printed has the two labels swapped.
* Environment cost (Eq. 8): the raw ESDF distance cannot be the cost (it would
  pull paths *into* obstacles), so each distance d goes through the hinge
  :func:`obstacle_cost`, :math:`c(d) = (\max(0, d_s - d)/d_s)^2`: zero beyond the
  safety distance :math:`d_s`, 1 on an obstacle's surface, growing inside.
* Trajectory cost (Eq. 9), with the path :math:`\mathbf{p}_{0:T}`
  (:math:`\mathbf{p}_0` the robot) and the last key point :math:`\boldsymbol{\mu}_k`:
  the straight-path term compares :math:`\mathbf{p}_t` with
  :math:`(t/T)\,\boldsymbol{\mu}_k` for t = 1..T, and the tracking term is the
  mean over t = 1..T of :math:`\|\mathbf{x}_t - \mathbf{x}^{\text{ref}}_t\|_2`
  on (x, y, yaw) with the heading error wrapped.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ikap_drake.kinematics import wrap_angle

__all__ = [
    "collision_labels",
    "environment_cost",
    "fear_cost",
    "goal_cost",
    "obstacle_cost",
    "straight_path_cost",
    "tracking_cost",
]


def obstacle_cost(distance: torch.Tensor, safety_distance: float) -> torch.Tensor:
    """Hinge cost of ESDF distances (meters): ``(relu(d_s - d) / d_s)**2``."""
    if not safety_distance > 0:
        raise ValueError(f"safety_distance must be positive meters, got {safety_distance!r}")
    return (F.relu(safety_distance - distance) / safety_distance) ** 2


def collision_labels(path_distance: torch.Tensor, robot_radius: float) -> torch.Tensor:
    """1.0 where any point of a path (B, N) of ESDF distances is closer than
    ``robot_radius`` to an obstacle, else 0.0: (B,), no gradient."""
    return (path_distance.detach() < robot_radius).any(dim=-1).to(path_distance.dtype)


def fear_cost(collision_logit: torch.Tensor, collided: torch.Tensor) -> torch.Tensor:
    """Eq. 7: binary cross-entropy (B,) of the predicted collision
    probability ``sigmoid(collision_logit)`` (B,) against labels (B,)."""
    return F.binary_cross_entropy_with_logits(collision_logit, collided, reduction="none")


def environment_cost(keypoint_distance: torch.Tensor, path_distance: torch.Tensor,
                     safety_distance: float) -> torch.Tensor:
    """Eq. 8: mean :func:`obstacle_cost` over the k key points plus the mean over
    the T path points, from their ESDF distances (B, k) and (B, T): (B,)."""
    return (obstacle_cost(keypoint_distance, safety_distance).mean(-1)
            + obstacle_cost(path_distance, safety_distance).mean(-1))


def goal_cost(last_keypoint: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Eq. 9, first term: ``log(||mu_k - p_goal|| + 1)`` for (B, 2) each: (B,)."""
    return torch.log1p(torch.linalg.vector_norm(last_keypoint - goal, dim=-1))


def straight_path_cost(path: torch.Tensor, last_keypoint: torch.Tensor) -> torch.Tensor:
    """Eq. 9, second term: mean over t = 1..T of ``||(t/T) mu_k - p_t||`` for a
    path (B, T+1, 2) whose point 0 is the robot, and mu_k (B, 2): (B,)."""
    T = path.shape[-2] - 1
    fraction = torch.arange(1, T + 1, dtype=path.dtype, device=path.device) / T
    straight = fraction[:, None] * last_keypoint[..., None, :]
    return torch.linalg.vector_norm(straight - path[..., 1:, :], dim=-1).mean(-1)


def tracking_cost(states: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Eq. 9, third term: mean over t = 1..T of ``||x_t - x_ref_t||`` for poses
    (B, T+1, 3), heading error wrapped: (B,)."""
    error = states[..., 1:, :] - reference[..., 1:, :]
    error = torch.cat((error[..., :2], wrap_angle(error[..., 2:])), dim=-1)
    return torch.linalg.vector_norm(error, dim=-1).mean(-1)
