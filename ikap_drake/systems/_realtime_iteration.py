r"""One Gauss-Newton step of :class:`~ikap_drake.mpc.TrackingMPC`'s problem
for a single reference, compiled with numba: the steady-state update of the
closed-loop :class:`~ikap_drake.systems.MpcTracker`.

The batched torch solver pays a fixed cost per tensor operation, which
dominates at one sample and horizon 15 (a warm step is a few hundred small
operations), and so do numpy's array operations at this size. This is the
same step in float64 loops: the inputs' body twists, the exact SE(2) arcs
and their closed-form input Jacobian
(:mod:`~ikap_drake._compiled_kinematics`), the condensed
Gauss-Newton system

.. math::

    (\mathbf{S}^\top\mathbf{Q}\mathbf{S} + \mathbf{R})\,\Delta\mathbf{u}
    = -(\mathbf{S}^\top\mathbf{Q}\,\tilde{\mathbf{x}} + \mathbf{R}\mathbf{u}),

its Cholesky solve and the costs of the line search over the same step
fractions are compiled (numba, cached on disk after the first call). For
the Dubins car and the bicycle the whole step is one compiled call, and so
are the tracker's reference in the vehicle frame and its shifted warm start
(:func:`reference_in_body`, :func:`shifted_inputs`): the same floats as the
step in parts (the path of any other model) and the numpy code, bit for
bit, at a quarter of the time per update (39 against 148 us, one bicycle
update of ``MpcTracker``). It reproduces ``TrackingMPC(...,
hessian="gauss-newton", max_iterations=1)`` from the same warm start to
rounding (``tests/test_realtime_iteration.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ikap_drake._compiled_kinematics import (compiled, compiled_model, model_twists, rollout,
                                             rollout_jacobian, twists)
from ikap_drake._compiled_mpc import _cost, _error
from ikap_drake.kinematics import VehicleModel
from ikap_drake.mpc import _LINE_SEARCH_STEPS
from ikap_drake.paths import sample_poses

__all__ = ["GaussNewtonStep", "reference_in_body", "shifted_inputs"]


@compiled
def _normal_equations(X: np.ndarray, v: np.ndarray, omega: np.ndarray, J: np.ndarray,
                      u: np.ndarray, reference: np.ndarray, Q: np.ndarray, R: np.ndarray,
                      dt: float):
    """H (2T, 2T) and g (2T,) of the Gauss-Newton system at inputs u (T, 2)."""
    T = v.shape[0]
    n = 2 * T
    D = rollout_jacobian(X, v, omega, J, dt).reshape(T + 1, 3, n)
    e = _error(X, reference)
    H, g = np.zeros((n, n)), np.zeros(n)
    QD = np.empty((3, n))
    for t in range(1, T + 1):
        columns = 2 * t  # the inputs s < t move X_t
        for a in range(3):
            for i in range(columns):
                QD[a, i] = Q[t, a, 0] * D[t, 0, i] + Q[t, a, 1] * D[t, 1, i] + \
                    Q[t, a, 2] * D[t, 2, i]
        for i in range(columns):
            g[i] += e[t, 0] * QD[0, i] + e[t, 1] * QD[1, i] + e[t, 2] * QD[2, i]
            for j in range(i, columns):
                H[i, j] += D[t, 0, i] * QD[0, j] + D[t, 1, i] * QD[1, j] + \
                    D[t, 2, i] * QD[2, j]
    for s in range(T):
        for i in range(2):
            for j in range(2):
                H[2 * s + i, 2 * s + j] += R[i, j]
                g[2 * s + i] += R[i, j] * u[s, j]
    for i in range(n):
        for j in range(i):
            H[i, j] = H[j, i]
    return H, g


@compiled
def _cholesky_solve(H: np.ndarray, g: np.ndarray):
    """(H^-1 g, True) for a symmetric positive definite H; (g, False) if a
    pivot is not positive."""
    n = g.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        pivot = H[j, j]
        for k in range(j):
            pivot -= L[j, k] * L[j, k]
        if not pivot > 0:
            return g, False
        L[j, j] = math.sqrt(pivot)
        for i in range(j + 1, n):
            total = H[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            L[i, j] = total / L[j, j]
    y = np.empty(n)
    for i in range(n):
        total = g[i]
        for k in range(i):
            total -= L[i, k] * y[k]
        y[i] = total / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        total = y[i]
        for k in range(i + 1, n):
            total -= L[k, i] * x[k]
        x[i] = total / L[i, i]
    return x, True


@compiled
def _costs(v: np.ndarray, omega: np.ndarray, inputs: np.ndarray, reference: np.ndarray,
           Q: np.ndarray, R: np.ndarray, dt: float) -> np.ndarray:
    """Costs (K,) of K input sequences (K, T, 2) with twists v, omega (K, T);
    inf where not finite."""
    costs = np.empty(inputs.shape[0])
    for k in range(inputs.shape[0]):
        cost = _cost(rollout(v[k], omega[k], dt), inputs[k], reference, Q, R)
        costs[k] = cost if math.isfinite(cost) else math.inf
    return costs


@compiled
def reference_in_body(X_WP: np.ndarray, start_time: float, dt: float, times: np.ndarray,
                      X_WB: np.ndarray) -> np.ndarray:
    """``relative(X_WB, ReferencePath(X_WP, start_time, dt).sample(times))``
    (K, 3) for finite times (K,) and the vehicle pose X_WB (3,): the
    reference the tracker follows, in the vehicle frame, in one compiled
    call with the numpy code's operations."""
    X_WR = sample_poses(X_WP, start_time, dt, times)
    cos, sin = math.cos(X_WB[2]), math.sin(X_WB[2])
    X_BR = np.empty_like(X_WR)
    for k in range(X_WR.shape[0]):
        dx, dy = X_WR[k, 0] - X_WB[0], X_WR[k, 1] - X_WB[1]
        X_BR[k, 0] = cos * dx + sin * dy
        X_BR[k, 1] = -sin * dx + cos * dy
        X_BR[k, 2] = X_WR[k, 2] - X_WB[2]
    return X_BR


@compiled
def shifted_inputs(inputs: np.ndarray, shift: float) -> np.ndarray:
    """Inputs (T, 2) of knots 0..T-1 read at knots + shift, as ``np.interp``
    does (linear between knots, the ends held)."""
    knots = np.arange(inputs.shape[0]).astype(np.float64)
    shifted = np.empty_like(inputs)
    for i in range(2):
        shifted[:, i] = np.interp(knots + shift, knots, inputs[:, i])
    return shifted


@compiled
def _step(kind: int, parameters: np.ndarray, reference: np.ndarray, u: np.ndarray,
          Q: np.ndarray, R: np.ndarray, dt: float, steps: np.ndarray, tolerance: float):
    """:meth:`GaussNewtonStep.__call__` in one compiled call for a
    :func:`~ikap_drake._compiled_kinematics.compiled_model`: (inputs, True),
    or (u, False) where H is not positive definite (the caller solves)."""
    T = u.shape[0]
    v, omega, J = model_twists(kind, parameters, u)
    X = rollout(v, omega, dt)
    H, g = _normal_equations(X, v, omega, J, u, reference, Q, R, dt)
    step, positive_definite = _cholesky_solve(H, g)
    if not positive_definite:
        return u, False
    du = -step.reshape(T, 2)
    small = True  # every |du| <= tolerance (False for NaN, as numpy's max)
    for value in du.ravel():
        small = small and abs(value) <= tolerance
    if small:
        return u, True
    candidates = np.empty((steps.shape[0], T, 2))
    for k in range(steps.shape[0]):
        candidates[k] = u + steps[k] * du
    v_c, omega_c, _ = model_twists(kind, parameters, candidates.reshape(-1, 2))
    costs = _costs(v_c.reshape(-1, T), omega_c.reshape(-1, T), candidates, reference, Q, R,
                   dt)
    best = np.argmin(costs)
    if costs[best] < _cost(X, u, reference, Q, R):
        return candidates[best].copy(), True
    return u, True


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
        self._Q = np.ascontiguousarray(np.concatenate(
            (np.broadcast_to(Q, (T, 3, 3)), np.asarray(Q_terminal)[None])), dtype=np.float64)
        self._R = np.ascontiguousarray(R, dtype=np.float64)
        self._steps = np.asarray(_LINE_SEARCH_STEPS, dtype=np.float64)
        self._compiled_model = compiled_model(model)

    def twist(self, u: np.ndarray):
        """Body twists v, omega (...) of inputs u (..., 2) (:func:`twists`)."""
        return twists(self.model, u)[:2]

    def __call__(self, reference: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Improved inputs (T, 2) for the reference (T+1, 3) in the vehicle
        frame, from inputs u (T, 2); u itself if the step is below the
        tolerance or no step fraction lowers the cost."""
        T = self.T
        reference = np.ascontiguousarray(reference, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if self._compiled_model is not None:
            stepped, solved = _step(*self._compiled_model, reference, u, self._Q, self._R,
                                    self.dt, self._steps, self.tolerance)
            if solved:
                return stepped
        v, omega, J = twists(self.model, u)
        X = rollout(v, omega, self.dt)
        H, g = _normal_equations(X, v, omega, J, u, reference, self._Q, self._R, self.dt)
        step, positive_definite = _cholesky_solve(H, g)
        if not positive_definite:
            step = np.linalg.solve(H, g)
        du = -step.reshape(T, 2)
        if np.abs(du).max() <= self.tolerance:
            return u
        candidates = u + self._steps[:, None, None] * du
        costs = _costs(*self.twist(candidates), candidates, reference, self._Q, self._R,
                       self.dt)
        best = int(np.argmin(costs))
        current = _cost(X, u, reference, self._Q, self._R)
        return candidates[best] if costs[best] < current else u
