"""The bi-level objective: planner output -> (MPC) -> upper-level cost terms."""

from __future__ import annotations

import time

import torch

from ikap_drake._threads import torch_threads
from ikap_drake.costs import (collision_labels, environment_cost, fear_cost, goal_cost,
                              straight_path_cost, tracking_cost)
from ikap_drake.kinematics import transform_points
from ikap_drake.mpc import TrackingMPC
from ikap_drake.planning import PlanResult
from ikap_drake.training._config import TrainConfig
from ikap_drake.worlds import sample_esdf

__all__ = ["TERMS", "UpperLevelObjective", "VALIDATION_METRICS"]

TERMS = ("total", "fear", "environment", "goal", "straight", "tracking")
VALIDATION_METRICS = ("reference_collision_rate", "tracked_collision_rate",
                      "reference_goal_distance", "tracked_goal_distance",
                      "tracking_residual", "mpc_converged", "goal_blocked")


class UpperLevelObjective:
    """Per-sample upper-level cost U (paper Eq. 6-9) of a batch of plans.

    For ``ikap`` the lower level runs: the differentiable MPC (Dubins car,
    x0 = 0) tracks the planned reference, and the fear label, environment and
    straight-path terms are evaluated on the feasible trajectory, plus the
    tracking term between reference and trajectory. For ``iplanner`` they are
    evaluated on the reference itself and there is no tracking term and no MPC.
    The goal is the local goal the planner saw (``plan.goal``, within the
    profile's reach). With ``goal_term="blocked"`` the goal term of a sample
    whose straight segment to that goal is blocked (ESDF below the robot
    radius somewhere on it) is scaled by ``blocked_goal_scale``.

    Args:
        config: the run's :class:`TrainConfig`.
    """

    def __init__(self, config: TrainConfig):
        self.config = config
        self.mpc = TrackingMPC(config.profile.make_model(), config.profile.dt,
                               Q=config.mpc_state_weight, R=config.mpc_input_weight,
                               max_iterations=config.mpc_iterations,
                               tolerance=config.mpc_tolerance, hessian=config.mpc_hessian,
                               solver=config.mpc_solver, line_search=config.mpc_line_search,
                               warm_start=config.mpc_warm_start, compile=config.mpc_compile)
        self.mpc_seconds = 0.0
        """Wall time of the MPC solves in :meth:`__call__` (the caller resets it), s."""

    def _solve(self, reference: torch.Tensor):
        """The MPC's solution for ``reference`` (B, T+1, 3), on
        ``config.mpc_threads`` torch threads."""
        with torch_threads(self.config.mpc_threads):
            return self.mpc(reference)

    def to(self, device) -> "UpperLevelObjective":
        self.mpc.to(device)
        return self

    def esdf_distance(self, batch: dict, p_B: torch.Tensor) -> torch.Tensor:
        """ESDF distances (B, N) of robot-frame points p_B (B, N, 2)."""
        return sample_esdf(batch["esdf"], batch["esdf_origin_W"], batch["esdf_resolution"],
                           transform_points(batch["X_WB"], p_B))

    def goal_blocked(self, batch: dict, goal_B: torch.Tensor, samples: int = 32) -> torch.Tensor:
        """(B,) 1.0 where the segment from the robot to ``goal_B`` (B, 2)
        comes closer than the robot radius to an obstacle, else 0.0."""
        fractions = torch.linspace(0.0, 1.0, samples, dtype=goal_B.dtype,
                                   device=goal_B.device)
        points = fractions[None, :, None] * goal_B.detach()[:, None, :]
        return collision_labels(self.esdf_distance(batch, points), self.config.profile.radius)

    def __call__(self, plan: PlanResult, batch: dict) -> dict[str, torch.Tensor]:
        """Returns the cost terms, each (B,), and ``total`` = U."""
        c = self.config
        keypoints, reference = plan.keypoints, plan.reference
        if c.planner == "ikap":
            started = time.perf_counter()
            path = self._solve(reference).states
            self.mpc_seconds += time.perf_counter() - started
            tracking = tracking_cost(path, reference)
        else:
            path = reference
            tracking = torch.zeros_like(plan.collision_logit)
        path_distance = self.esdf_distance(batch, path[..., 1:, :2])
        fear = fear_cost(plan.collision_logit, collision_labels(path_distance, c.profile.radius))
        environment = environment_cost(self.esdf_distance(batch, keypoints), path_distance,
                                       c.safety_distance)
        goal = goal_cost(keypoints[:, -1], plan.goal)
        if c.goal_term == "blocked":
            goal = goal * (1 - (1 - c.blocked_goal_scale) * self.goal_blocked(batch, plan.goal))
        straight = straight_path_cost(path[..., :2], keypoints[:, -1])
        trajectory = c.gamma_goal * goal + c.gamma_straight * straight
        if c.planner == "ikap":
            trajectory = trajectory + c.gamma_tracking * tracking
        total = c.alpha * fear + c.beta * environment + c.gamma * trajectory
        return {"total": total, "fear": fear, "environment": environment, "goal": goal,
                "straight": straight, "tracking": tracking}

    @torch.no_grad()
    def metrics(self, plan: PlanResult, batch: dict) -> dict[str, torch.Tensor]:
        """Validation metrics (B,) from the ESDF, the same for both planners:
        whether the reference and its MPC-tracked trajectory collide, their
        final distances to the goal, the mean tracking residual and whether
        the MPC converged."""
        solution = self._solve(plan.reference)
        collides = [collision_labels(self.esdf_distance(batch, p[..., 1:, :2]),
                                     self.config.profile.radius)
                    for p in (plan.reference, solution.states)]
        goal = plan.goal
        return {
            "reference_collision_rate": collides[0],
            "tracked_collision_rate": collides[1],
            "reference_goal_distance": (plan.reference[:, -1, :2] - goal).norm(dim=-1),
            "tracked_goal_distance": (solution.states[:, -1, :2] - goal).norm(dim=-1),
            "tracking_residual": tracking_cost(solution.states, plan.reference),
            "mpc_converged": solution.converged.to(goal.dtype),
            "goal_blocked": self.goal_blocked(batch, goal),
        }
