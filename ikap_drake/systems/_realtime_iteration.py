r"""One Gauss-Newton step of :class:`~ikap_drake.mpc.TrackingMPC`'s problem
for a single reference, in numpy: the steady-state update of the closed-loop
:class:`~ikap_drake.systems.MpcTracker`.

The batched torch solver pays a fixed cost per tensor operation, which
dominates at one sample and horizon 15 (a warm step is a few hundred small
operations). This is the same step on float64 arrays: the model maps the
inputs to body twists (its own torch code, called once per step and once for
all line-search candidates), and the exact SE(2) arcs, their closed-form
input Jacobian, the condensed Gauss-Newton system

.. math::

    (\mathbf{S}^\top\mathbf{Q}\mathbf{S} + \mathbf{R})\,\Delta\mathbf{u}
    = -(\mathbf{S}^\top\mathbf{Q}\,\tilde{\mathbf{x}} + \mathbf{R}\mathbf{u})

and the line search over the same step fractions are numpy. It reproduces
``TrackingMPC(..., hessian="gauss-newton", max_iterations=1)`` from the same
warm start to rounding (``tests/test_realtime_iteration.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from ikap_drake.kinematics import _SERIES_THRESHOLD, VehicleModel, _trusted
from ikap_drake.mpc import _LINE_SEARCH_STEPS
from ikap_drake.poses import wrap

__all__ = ["GaussNewtonStep"]

def _arc_coefficients(phi: np.ndarray):
    """S = sin(phi)/phi and C = (1 - cos(phi))/phi, free of cancellation at 0:
    with h = phi/2, S = cos(h) sin(h)/h and C = sin(h) sin(h)/h."""
    half = 0.5 * phi
    zero = half == 0
    h = np.where(zero, 1.0, half)
    sin_half = np.sin(half)
    sinc_half = np.where(zero, 1.0, np.sin(h) / h)
    return sinc_half * np.cos(half), sin_half * sinc_half


def _arc_derivatives(phi: np.ndarray):
    """dS/dphi and dC/dphi, by their Taylor series for small |phi|."""
    small = np.abs(phi) < _SERIES_THRESHOLD
    p = np.where(small, 1.0, phi)
    sin, cos, p2 = np.sin(p), np.cos(p), phi * phi
    dS = np.where(small, phi * (-1 / 3 + p2 * (1 / 30 - p2 / 840)), (p * cos - sin) / (p * p))
    dC = np.where(small, 0.5 + p2 * (-1 / 8 + p2 * (1 / 144 - p2 / 5760)),
                  (p * sin + cos - 1) / (p * p))
    return dS, dC


def _solve_positive_definite(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """H^-1 g for a symmetric positive definite H (n, n), by torch's Cholesky:
    it runs on torch's (pinned) threads, where numpy's solve would wake a
    multi-threaded BLAS for a 30 x 30 system (measured 3x slower on 2 cores,
    more under load)."""
    with torch.inference_mode():
        H_t, g_t = torch.from_numpy(H), torch.from_numpy(g)
        factor, info = torch.linalg.cholesky_ex(H_t)
        if info.item() != 0:
            return torch.linalg.solve(H_t, g_t).numpy()
        return torch.cholesky_solve(g_t[:, None], factor)[:, 0].numpy()


class GaussNewtonStep:
    """An undamped Gauss-Newton step with line search, from x_0 = 0.

    Args:
        model: the vehicle model.
        dt: MPC step, seconds.
        Q, R, Q_terminal: (3, 3), (2, 2), (3, 3) weights (float64 arrays).
        horizon: T.
        tolerance: an (undamped) step that changes no input by more than
            this leaves the inputs as they are, input units.
    """

    def __init__(self, model: VehicleModel, dt: float, Q: np.ndarray, R: np.ndarray,
                 Q_terminal: np.ndarray, horizon: int, tolerance: float):
        T = horizon
        self.model, self.dt, self.T, self.tolerance = model, float(dt), T, float(tolerance)
        self._Q = np.concatenate((np.broadcast_to(Q, (T, 3, 3)), Q_terminal[None]))  # t = 0..T
        self._R = np.asarray(R, dtype=np.float64)
        self._R_all = np.kron(np.eye(T), self._R)
        self._later = np.tril(np.ones((T + 1, T)), -1)  # [t > s]
        self._steps = np.asarray(_LINE_SEARCH_STEPS)

    def _twist(self, u: np.ndarray):
        with _trusted(), torch.inference_mode():
            v, omega = self.model.twist(torch.from_numpy(u))
        return v.numpy(), omega.numpy()

    def _rollout(self, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Poses (..., T+1, 3) from the origin under twists (..., T)."""
        phi = omega * self.dt
        S, C = _arc_coefficients(phi)
        a, b = v * self.dt * S, v * self.dt * C
        yaw = np.concatenate((np.zeros(phi.shape[:-1] + (1,)), np.cumsum(phi, -1)), -1)
        cos, sin = np.cos(yaw[..., :-1]), np.sin(yaw[..., :-1])
        X = np.zeros(phi.shape[:-1] + (self.T + 1, 3))
        X[..., 1:, 0] = np.cumsum(cos * a - sin * b, -1)
        X[..., 1:, 1] = np.cumsum(sin * a + cos * b, -1)
        X[..., 2] = yaw
        return X

    def _error(self, X: np.ndarray, reference: np.ndarray) -> np.ndarray:
        e = X - reference
        e[..., 2] = wrap(e[..., 2])
        return e

    def cost(self, X: np.ndarray, u: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """TrackingMPC's cost (...) of rollouts X (..., T+1, 3), inputs u (..., T, 2)."""
        e = self._error(X, reference)
        return np.einsum("...ti,tij,...tj->...", e, self._Q, e) + \
            np.einsum("...ti,ij,...tj->...", u, self._R, u)

    def _jacobian(self, X: np.ndarray, v: np.ndarray, omega: np.ndarray,
                  J: np.ndarray) -> np.ndarray:
        """dX_t/du_s (T+1, 3, T, 2) of the rollout X (T+1, 3), zero for t <= s."""
        dt = self.dt
        phi = omega * dt
        S, C = _arc_coefficients(phi)
        dS, dC = _arc_derivatives(phi)
        cos, sin = np.cos(X[:-1, 2]), np.sin(X[:-1, 2])
        G = np.empty((self.T, 3, 2))  # d(step s)/d(v_s, omega_s)
        G[:, 0, 0], G[:, 0, 1] = dt * (cos * S - sin * C), v * dt * dt * (cos * dS - sin * dC)
        G[:, 1, 0], G[:, 1, 1] = dt * (sin * S + cos * C), v * dt * dt * (sin * dS + cos * dC)
        G[:, 2, 0], G[:, 2, 1] = 0.0, dt
        G = (G @ J).transpose(1, 0, 2)  # (3, T, 2)
        offset = X[:, None, :2] - X[None, 1:, :2]  # p_t - p_{s+1}: (T+1, T, 2)
        later = self._later[..., None]
        heading = G[None, 2] * later  # (T+1, T, 2)
        return np.stack((G[None, 0] * later - offset[..., 1:] * heading,
                         G[None, 1] * later + offset[..., :1] * heading, heading), axis=1)

    def __call__(self, reference: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Improved inputs (T, 2) for the reference (T+1, 3) in the vehicle
        frame, from inputs u (T, 2); u itself if the step is below the
        tolerance or no step fraction lowers the cost."""
        T = self.T
        with _trusted(), torch.inference_mode():
            v, omega, J = (x.numpy() for x in self.model.twist_and_jacobian(torch.from_numpy(u)))
        X = self._rollout(v, omega)
        S = self._jacobian(X, v, omega, J)[1:].reshape(T, 3, 2 * T)
        QS = (self._Q[1:] @ S).reshape(3 * T, 2 * T)
        e = self._error(X, reference)
        H = S.reshape(3 * T, 2 * T).T @ QS + self._R_all
        g = e[1:].reshape(3 * T) @ QS + u.reshape(2 * T) @ self._R_all
        du = -_solve_positive_definite(H, g).reshape(T, 2)
        if np.abs(du).max() <= self.tolerance:
            return u
        candidates = u + self._steps[:, None, None] * du
        costs = self.cost(self._rollout(*self._twist(candidates)), candidates, reference)
        costs = np.where(np.isfinite(costs), costs, np.inf)
        best = int(np.argmin(costs))
        return candidates[best] if costs[best] < self.cost(X, u, reference) else u
