r"""The batched solve of ``TrackingMPC(solver="compiled")`` in compiled float64
loops (numba, cached on disk after the first call).

The torch solver (:meth:`ikap_drake.mpc.TrackingMPC._newton`) pays a fixed
cost per tensor operation, about a thousand per Newton iteration, which
dominates at the batch sizes and horizons of training. This is the same
algorithm, sample by sample: each Newton (or Gauss-Newton) step is the
Riccati recursion over time of ``newton_solve="riccati"`` (the costates, the
stage Hessians of the Lagrangian with the dynamics curvature in closed form,
the LQR backward pass, here block by block, and its forward pass), with
the same Levenberg-Marquardt damping, Gauss-Newton fallback where a
:math:`\mathbf{Q}_{uu,t}` is not positive definite, open-loop line search,
rounding rule, convergence and stall tests. ``tests/test_compiled_mpc.py``
holds its iterates, iteration counts and solutions to the torch solver's.

Models: :class:`~ikap_drake.kinematics.DubinsCar` (``kind`` 0, parameters
turning radius and speed limit) and
:class:`~ikap_drake.kinematics.KinematicBicycle` (``kind`` 1, wheelbase,
steering limit, speed limit); 0 stands for a None parameter.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ikap_drake._compiled_kinematics import _saturate_derivatives, compiled, wrap
from ikap_drake.kinematics import _EPSILON_SPEED, _SERIES_THRESHOLD

__all__ = ["BICYCLE", "DUBINS", "solve"]

DUBINS, BICYCLE = 0, 1


@compiled
def _arc_terms(phi: float):
    """S = sin(phi)/phi, C = (1 - cos(phi))/phi, their first and second
    derivatives in phi (by their Taylor series for small |phi|, as
    :mod:`ikap_drake.kinematics`), cos(phi) and sin(phi), from one sine and
    one cosine of phi/2."""
    half = 0.5 * phi
    sin_half, cos_half = math.sin(half), math.cos(half)
    sinc_half = 1.0 if half == 0 else sin_half / half
    sin, cos = 2 * sin_half * cos_half, 1 - 2 * sin_half * sin_half
    p2 = phi * phi
    if abs(phi) < _SERIES_THRESHOLD:
        dS = phi * (-1 / 3 + p2 * (1 / 30 - p2 / 840))
        dC = 0.5 + p2 * (-1 / 8 + p2 * (1 / 144 - p2 / 5760))
        d2S = -1 / 3 + p2 * (1 / 10 - p2 * (1 / 168 - p2 / 6480))
        d2C = phi * (-1 / 4 + p2 * (1 / 36 - p2 * (1 / 960 - p2 / 50400)))
    else:
        dS, dC = (phi * cos - sin) / p2, (phi * sin + cos - 1) / p2
        d2S = ((2 - p2) * sin - 2 * phi * cos) / (p2 * phi)
        d2C = ((p2 - 2) * cos - 2 * phi * sin + 2) / (p2 * phi)
    return sinc_half * cos_half, sin_half * sinc_half, dS, dC, d2S, d2C, cos, sin


@compiled
def _twist(kind: int, parameters: np.ndarray, u0: float, u1: float, J: np.ndarray,
           H_v: np.ndarray, H_omega: np.ndarray):
    """The body twist (v, omega) of the input (u0, u1); writes its Jacobian J
    and the Hessians H_v, H_omega (2, 2) of v and omega in the input."""
    H_v[:] = 0.0
    H_omega[:] = 0.0
    J[0, 1] = 0.0
    if kind == DUBINS:
        radius, max_speed = parameters[0], parameters[1]
        v, dv, d2v = _saturate_derivatives(u0, max_speed)
        J[0, 0], H_v[0, 0] = dv, d2v
        if radius == 0:
            J[1, 0], J[1, 1] = 0.0, 1.0
            return v, u1
        norm = math.sqrt(v * v + _EPSILON_SPEED ** 2)
        w, dw = norm / radius, v / (norm * radius)
        d2w = _EPSILON_SPEED ** 2 / (norm ** 3 * radius)
        t = math.tanh(u1 / w)
        sech2 = 1 - t * t
        z = u1 / w if sech2 > 0 else 0.0
        F_w, F_wu = t - z * sech2, 2 * t * z * sech2 / w
        dw_du = dw * dv
        J[1, 0], J[1, 1] = F_w * dw_du, sech2
        H_omega[0, 0] = -2 * t * z * z * sech2 / w * dw_du * dw_du \
            + F_w * (d2w * dv * dv + dw * d2v)
        H_omega[0, 1] = H_omega[1, 0] = F_wu * dw_du
        H_omega[1, 1] = -2 * t * sech2 / w
        return v, w * t
    wheelbase, max_steering, max_speed = parameters[0], parameters[1], parameters[2]
    v, dv, d2v = _saturate_derivatives(u0, max_speed)
    delta, ddelta, d2delta = _saturate_derivatives(u1, max_steering)
    tan = math.tan(delta)
    sec2 = 1 + tan * tan
    J[0, 0], J[1, 0], J[1, 1] = dv, tan / wheelbase * dv, v * sec2 / wheelbase * ddelta
    H_v[0, 0] = d2v
    H_omega[0, 0] = tan / wheelbase * d2v
    H_omega[0, 1] = H_omega[1, 0] = sec2 / wheelbase * dv * ddelta
    H_omega[1, 1] = v / wheelbase * sec2 * (2 * tan * ddelta * ddelta + d2delta)
    return v, v * tan / wheelbase


@compiled
def _twist_only(kind: int, parameters: np.ndarray, u0: float, u1: float):
    """The body twist (v, omega) of the input (u0, u1), as :func:`_twist`."""
    if kind == DUBINS:
        radius, max_speed = parameters[0], parameters[1]
        v = _saturate_derivatives(u0, max_speed)[0]
        if radius == 0:
            return v, u1
        w = math.sqrt(v * v + _EPSILON_SPEED ** 2) / radius
        return v, w * math.tanh(u1 / w)
    wheelbase, max_steering, max_speed = parameters[0], parameters[1], parameters[2]
    v = _saturate_derivatives(u0, max_speed)[0]
    return v, v * math.tan(_saturate_derivatives(u1, max_steering)[0]) / wheelbase


@compiled
def _rollout(kind: int, parameters: np.ndarray, x_init: np.ndarray, u: np.ndarray,
             dt: float, X: np.ndarray):
    """Writes the rollout X (T+1, 3) of inputs u (T, 2) from x_init (3,); the
    heading's cosine and sine turn by each step's angle (a rotation, not two
    more transcendental calls per step: the line search's hot loop)."""
    X[0] = x_init
    cos, sin = math.cos(x_init[2]), math.sin(x_init[2])
    for t in range(u.shape[0]):
        v, omega = _twist_only(kind, parameters, u[t, 0], u[t, 1])
        phi = omega * dt
        half = 0.5 * phi
        sin_half, cos_half = math.sin(half), math.cos(half)
        sinc_half = 1.0 if half == 0 else sin_half / half
        a, b = v * dt * sinc_half * cos_half, v * dt * sin_half * sinc_half
        X[t + 1, 0] = X[t, 0] + (cos * a - sin * b)
        X[t + 1, 1] = X[t, 1] + (sin * a + cos * b)
        X[t + 1, 2] = X[t, 2] + phi
        # (cos, sin) of the heading turned by phi = 2 half
        cos_phi, sin_phi = 1 - 2 * sin_half * sin_half, 2 * sin_half * cos_half
        cos, sin = cos * cos_phi - sin * sin_phi, sin * cos_phi + cos * sin_phi


@compiled
def _error(X: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """X - reference (T+1, 3), the heading wrapped."""
    e = X - reference
    for t in range(e.shape[0]):
        e[t, 2] = wrap(e[t, 2])
    return e


@compiled
def _cost(X: np.ndarray, u: np.ndarray, reference: np.ndarray, Q: np.ndarray,
          R: np.ndarray) -> float:
    """TrackingMPC's cost of the rollout X (T+1, 3) of inputs u (T, 2), with
    the state weights Q (T+1, 3, 3) of each time (Q_T the last): the sum of
    each time's e_t^T Q_t e_t and u_t^T R u_t, indexed in place (the line
    search's hot loop)."""
    total = 0.0
    e = np.empty(3)  # one time's error, as a row of _error
    for t in range(X.shape[0]):
        e[0], e[1] = X[t, 0] - reference[t, 0], X[t, 1] - reference[t, 1]
        e[2] = wrap(X[t, 2] - reference[t, 2])
        quadratic = 0.0
        for i in range(3):
            for j in range(3):
                quadratic += e[i] * Q[t, i, j] * e[j]
        total += quadratic
    for t in range(u.shape[0]):
        quadratic = 0.0
        for i in range(2):
            for j in range(2):
                quadratic += u[t, i] * R[i, j] * u[t, j]
        total += quadratic
    return total


@compiled
def _backward(A: np.ndarray, B: np.ndarray, g: np.ndarray, Q: np.ndarray, R: np.ndarray,
              damping: float, curvature, gains: np.ndarray, inverses: np.ndarray) -> bool:
    """The LQR backward pass of a step: stage Hessians Q_t (x_t, t >= 1; Q is
    (T+1, 3, 3)) and R + damping (u_t), the linear terms g_t (T, 2) on the inputs only, the
    dynamics dx_{t+1} = A_t dx_t + B_t du_t; with ``curvature`` = (xx (T,),
    ux (T, 2), uu (T, 2, 2)) the dynamics curvature of Newton's Lagrangian
    added to the heading-heading, input-heading and input-input blocks.
    Writes the gains [K_t | k_t] (T, 2, 4) (du_t = K_t dx_t + k_t) and the
    Q_uu,t inverses (T, 2, 2); False where some Q_uu,t is not positive
    definite. (The homogeneous-coordinates recursion of
    ``ikap_drake.mpc._riccati_backward``, block by block.)"""
    T = g.shape[0]
    xx, ux, uu = curvature
    newton = xx.shape[0] > 0
    V, v = Q[T].copy(), np.zeros(3)  # value Hessian and gradient at x_{t+1}
    VA, VB = np.empty((3, 3)), np.empty((3, 2))
    Q_xx, Q_ux, Q_uu = np.empty((3, 3)), np.empty((2, 3)), np.empty((2, 2))
    q_x, q_u = np.empty(3), np.empty(2)
    definite = True
    for t in range(T - 1, -1, -1):
        for i in range(3):
            for j in range(3):
                VA[i, j] = V[i, 0] * A[t, 0, j] + V[i, 1] * A[t, 1, j] + V[i, 2] * A[t, 2, j]
            for j in range(2):
                VB[i, j] = V[i, 0] * B[t, 0, j] + V[i, 1] * B[t, 1, j] + V[i, 2] * B[t, 2, j]
        for i in range(3):
            q_x[i] = A[t, 0, i] * v[0] + A[t, 1, i] * v[1] + A[t, 2, i] * v[2]
            for j in range(3):
                Q_xx[i, j] = (Q[t, i, j] if t > 0 else 0.0) + A[t, 0, i] * VA[0, j] \
                    + A[t, 1, i] * VA[1, j] + A[t, 2, i] * VA[2, j]
        for i in range(2):
            q_u[i] = g[t, i] + B[t, 0, i] * v[0] + B[t, 1, i] * v[1] + B[t, 2, i] * v[2]
            for j in range(3):
                Q_ux[i, j] = B[t, 0, i] * VA[0, j] + B[t, 1, i] * VA[1, j] \
                    + B[t, 2, i] * VA[2, j]
            for j in range(2):
                Q_uu[i, j] = R[i, j] + (damping if i == j else 0.0) + B[t, 0, i] * VB[0, j] \
                    + B[t, 1, i] * VB[1, j] + B[t, 2, i] * VB[2, j]
        if newton:
            Q_xx[2, 2] += xx[t]
            for i in range(2):
                Q_ux[i, 2] += ux[t, i]
                for j in range(2):
                    Q_uu[i, j] += uu[t, i, j]
        a, b, c, d = Q_uu[0, 0], Q_uu[0, 1], Q_uu[1, 0], Q_uu[1, 1]
        if not (a > 0 and d - c * c / a > 0):
            definite = False
        det = a * d - b * c
        inverses[t, 0, 0], inverses[t, 0, 1] = d / det, -b / det
        inverses[t, 1, 0], inverses[t, 1, 1] = -c / det, a / det
        for i in range(2):
            for j in range(3):
                gains[t, i, j] = -(inverses[t, i, 0] * Q_ux[0, j]
                                   + inverses[t, i, 1] * Q_ux[1, j])
            gains[t, i, 3] = -(inverses[t, i, 0] * q_u[0] + inverses[t, i, 1] * q_u[1])
        # V = Q_xx + Q_ux^T K, v = q_x + Q_ux^T k
        for i in range(3):
            v[i] = q_x[i] + Q_ux[0, i] * gains[t, 0, 3] + Q_ux[1, i] * gains[t, 1, 3]
            for j in range(3):
                V[i, j] = Q_xx[i, j] + Q_ux[0, i] * gains[t, 0, j] + Q_ux[1, i] * gains[t, 1, j]
    return definite


@compiled
def _step(kind: int, parameters: np.ndarray, reference: np.ndarray, x_init: np.ndarray,
          u: np.ndarray, damping: float, Q: np.ndarray, R: np.ndarray, dt: float, newton: bool, X: np.ndarray, du: np.ndarray, A: np.ndarray,
          B: np.ndarray, gains: np.ndarray, inverses: np.ndarray) -> float:
    """The damped Newton (Gauss-Newton without ``newton``) step about inputs u
    (T, 2): writes the rollout X (T+1, 3), the step du (T, 2) and what the
    gradient needs of it: the step Jacobians A (T, 3, 3) and B (T, 3, 2), the
    gains (T, 2, 4) and the Q_uu,t inverses (T, 2, 2); returns the
    first-order decrease -g.du (g the halved gradient)."""
    T = u.shape[0]
    J, H_v, H_omega = np.empty((T, 2, 2)), np.empty((T, 2, 2)), np.empty((T, 2, 2))
    v, omega = np.empty(T), np.empty(T)
    arcs = np.empty((T, 6))  # S, C and their derivatives, per step
    headings = np.empty((T, 2))  # cos and sin of the heading before each step
    A[:] = 0.0
    X[0] = x_init
    cos, sin = math.cos(x_init[2]), math.sin(x_init[2])
    for t in range(T):
        v[t], omega[t] = _twist(kind, parameters, u[t, 0], u[t, 1], J[t], H_v[t], H_omega[t])
        phi = omega[t] * dt
        S, C, dS, dC, d2S, d2C, cos_phi, sin_phi = _arc_terms(phi)
        arcs[t, 0], arcs[t, 1], arcs[t, 2], arcs[t, 3], arcs[t, 4], arcs[t, 5] = \
            S, C, dS, dC, d2S, d2C
        headings[t, 0], headings[t, 1] = cos, sin
        a, b = v[t] * dt * S, v[t] * dt * C
        step_x, step_y = cos * a - sin * b, sin * a + cos * b
        X[t + 1, 0], X[t + 1, 1] = X[t, 0] + step_x, X[t, 1] + step_y
        X[t + 1, 2] = X[t, 2] + phi
        A[t, 0, 0] = A[t, 1, 1] = A[t, 2, 2] = 1.0
        A[t, 0, 2], A[t, 1, 2] = -step_y, step_x
        # d(step)/d(v, omega), then through J to d(step)/du
        G_xv, G_xw = dt * (cos * S - sin * C), v[t] * dt * dt * (cos * dS - sin * dC)
        G_yv, G_yw = dt * (sin * S + cos * C), v[t] * dt * dt * (sin * dS + cos * dC)
        for j in range(2):
            B[t, 0, j] = G_xv * J[t, 0, j] + G_xw * J[t, 1, j]
            B[t, 1, j] = G_yv * J[t, 0, j] + G_yw * J[t, 1, j]
            B[t, 2, j] = dt * J[t, 1, j]
        cos, sin = cos * cos_phi - sin * sin_phi, sin * cos_phi + cos * sin_phi
    # costates lambda_{t+1}, t = 0..T-1: Q_{t+1} e_{t+1} + A_{t+1}^T lambda_{t+2}
    costates = np.zeros((T, 3))
    e = _error(X, reference)
    for t in range(T - 1, -1, -1):
        W, e_next = Q[t + 1], e[t + 1]
        for i in range(3):
            costates[t, i] = W[i, 0] * e_next[0] + W[i, 1] * e_next[1] + W[i, 2] * e_next[2]
        if t < T - 1:
            for i in range(3):
                for k in range(3):
                    costates[t, i] += A[t + 1, k, i] * costates[t + 1, k]
    g = np.empty((T, 2))
    for t in range(T):
        for i in range(2):
            g[t, i] = R[i, 0] * u[t, 0] + R[i, 1] * u[t, 1]
            for k in range(3):
                g[t, i] += B[t, k, i] * costates[t, k]
    flat = (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2)))
    if newton:
        xx, ux, uu = np.empty(T), np.empty((T, 2)), np.empty((T, 2, 2))
        for t in range(T):
            cos, sin = headings[t, 0], headings[t, 1]
            mu_a = cos * costates[t, 0] + sin * costates[t, 1]
            mu_b = -sin * costates[t, 0] + cos * costates[t, 1]
            S, C, dS, dC, d2S, d2C = arcs[t]
            weighted_dS = mu_a * dS + mu_b * dC
            W_v = dt * (mu_a * S + mu_b * C)
            W_w = v[t] * dt * dt * weighted_dS + dt * costates[t, 2]
            W_vw = dt * dt * weighted_dS
            W_ww = v[t] * dt ** 3 * (mu_a * d2S + mu_b * d2C)
            W_yaw = (dt * (mu_b * S - mu_a * C), v[t] * dt * dt * (mu_b * dS - mu_a * dC))
            xx[t] = -v[t] * dt * (mu_a * S + mu_b * C)
            for i in range(2):
                ux[t, i] = J[t, 0, i] * W_yaw[0] + J[t, 1, i] * W_yaw[1]
                for j in range(2):
                    uu[t, i, j] = W_vw * (J[t, 0, i] * J[t, 1, j] + J[t, 1, i] * J[t, 0, j]) \
                        + W_ww * J[t, 1, i] * J[t, 1, j] \
                        + W_v * H_v[t, i, j] + W_w * H_omega[t, i, j]
        if not _backward(A, B, g, Q, R, damping, (xx, ux, uu), gains, inverses):
            _backward(A, B, g, Q, R, damping, flat, gains, inverses)
    else:
        _backward(A, B, g, Q, R, damping, flat, gains, inverses)
    if not np.isfinite(gains).all():  # steepest descent scaled by (R + damping)^-1
        for t in range(T):
            a, b = R[0, 0] + damping, R[0, 1]
            c, d = R[1, 0], R[1, 1] + damping
            det = a * d - b * c
            inverses[t, 0, 0], inverses[t, 0, 1] = d / det, -b / det
            inverses[t, 1, 0], inverses[t, 1, 1] = -c / det, a / det
            gains[t, :, :3] = 0.0
            for i in range(2):
                gains[t, i, 3] = -(inverses[t, i, 0] * g[t, 0] + inverses[t, i, 1] * g[t, 1])
    state = np.zeros(3)
    decrease = 0.0
    for t in range(T):
        for i in range(2):
            du[t, i] = gains[t, i, 0] * state[0] + gains[t, i, 1] * state[1] \
                + gains[t, i, 2] * state[2] + gains[t, i, 3]
            decrease -= g[t, i] * du[t, i]
        following = np.empty(3)
        for i in range(3):
            following[i] = A[t, i, 0] * state[0] + A[t, i, 1] * state[1] \
                + A[t, i, 2] * state[2] + B[t, i, 0] * du[t, 0] + B[t, i, 1] * du[t, 1]
        state = following
    return decrease


@compiled
def _solve_sample(kind: int, parameters: np.ndarray, reference: np.ndarray,
                  x_init: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float, newton: bool, max_iterations: int,
                  tolerance: float, rounding: float, damping_converged: float,
                  damping_max: float, steps: np.ndarray, need_gradient: bool, X: np.ndarray,
                  A: np.ndarray, B: np.ndarray, gains: np.ndarray, inverses: np.ndarray):
    """One sample of :func:`solve`: overwrites u (T, 2) with the solution,
    writes its rollout X (T+1, 3) and, with ``need_gradient``, the undamped
    step's A, B, gains and inverses there; returns (cost, converged,
    iterations)."""
    T = u.shape[0]
    du, candidate, best_u = np.empty((T, 2)), np.empty((T, 2)), np.empty((T, 2))
    candidate_X = np.empty((T + 1, 3))
    _rollout(kind, parameters, x_init, u, dt, X)
    cost = _cost(X, u, reference, Q, R)
    if not math.isfinite(cost):  # a warm start that overflows: start from rest
        u[:] = 0.0
        _rollout(kind, parameters, x_init, u, dt, X)
        cost = _cost(X, u, reference, Q, R)
    damping, stalled, iterations = 0.0, False, 0
    for iteration in range(max_iterations + 1):
        if iteration == max_iterations and not need_gradient:
            _rollout(kind, parameters, x_init, u, dt, X)
            return cost, False, iterations
        decrease = _step(kind, parameters, reference, x_init, u, damping, Q, R, dt, newton, X, du, A, B, gains, inverses)
        small = np.abs(du).max() <= tolerance and damping <= damping_converged
        if small or stalled or iteration == max_iterations:
            if need_gradient and damping > 0:  # the gradient needs the undamped step
                _step(kind, parameters, reference, x_init, u, 0.0, Q, R, dt, newton, X, du, A, B, gains, inverses)
            return cost, small, iterations
        best, best_cost, first_cost = 0, math.inf, math.inf
        for k in range(steps.shape[0]):
            for t in range(T):
                candidate[t, 0] = u[t, 0] + steps[k] * du[t, 0]
                candidate[t, 1] = u[t, 1] + steps[k] * du[t, 1]
            _rollout(kind, parameters, x_init, candidate, dt, candidate_X)
            value = _cost(candidate_X, candidate, reference, Q, R)
            if k == 0:
                first_cost = value
            if value < best_cost:
                best, best_cost = k, value
                best_u[:] = candidate
        scale = rounding * abs(cost)
        unresolved = decrease <= scale and first_cost <= cost + scale
        improved = best_cost < cost
        if unresolved and not improved:
            best, best_cost = 0, first_cost
            for t in range(T):
                best_u[t, 0] = u[t, 0] + steps[0] * du[t, 0]
                best_u[t, 1] = u[t, 1] + steps[0] * du[t, 1]
        improved = improved or unresolved
        if improved:
            u[:] = best_u
            cost = best_cost
            iterations += 1
        # Long steps relax the damping; short or failed ones stiffen it,
        # and a sample that fails even when fully damped has stalled.
        if improved and steps[best] >= 0.5:
            damping /= 10
        else:
            damping = max(10 * damping, 1e-3)
        stalled = not improved and damping > damping_max
        if damping < 1e-6:
            damping = 0.0
    return cost, False, iterations


@compiled
def _solve_samples(kind: int, parameters: np.ndarray, reference: np.ndarray,
                   x_init: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float, newton: bool, max_iterations: int,
                   tolerance: float, rounding: float, damping_converged: float,
                   damping_max: float, steps: np.ndarray, need_gradient: bool,
                   outputs, start: int, stop: int):
    """:func:`_solve_sample` for the samples start..stop-1, into ``outputs``."""
    states, costs, converged, iterations, A, B, gains, inverses = outputs
    for n in range(start, stop):
        costs[n], converged[n], iterations[n] = _solve_sample(
            kind, parameters, reference[n], x_init[n], u[n], Q, R, dt, newton,
            max_iterations, tolerance, rounding, damping_converged, damping_max, steps,
            need_gradient, states[n], A[n], B[n], gains[n], inverses[n])


_pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, workers, pool)


def _threads(workers: int) -> ThreadPoolExecutor:
    """A pool of ``workers`` threads, made again in a forked child."""
    global _pool
    if _pool is None or _pool[:2] != (os.getpid(), workers):
        _pool = os.getpid(), workers, ThreadPoolExecutor(workers, "ikap_drake-mpc")
    return _pool[2]


def solve(kind: int, parameters: np.ndarray, reference: np.ndarray, x_init: np.ndarray,
          u: np.ndarray, Q: np.ndarray, Q_terminal: np.ndarray, R: np.ndarray, dt: float,
          newton: bool, max_iterations: int, tolerance: float, rounding: float,
          damping_converged: float, damping_max: float, steps: np.ndarray,
          need_gradient: bool, threads: int = 1):
    """Solves each sample (float64 arrays); ``u`` (B, T, 2) holds the initial
    inputs and is overwritten with the solution. With ``threads`` > 1 the
    batch is cut into that many contiguous parts, solved on as many threads
    (the compiled loops release the GIL; contiguous parts measured 1.2x
    faster than samples dealt round-robin, whose neighbours share cache
    lines).

    Args:
        rounding: the relative rounding of a cost (the reference dtype's
            machine epsilon times the rounding factor of the torch solver).
        need_gradient: as the torch solver's: without it a sample at the
            iteration cap is not linearised again and counts as not
            converged.

    Returns:
        ``(states (B, T+1, 3), cost (B,), converged (B,), iterations (B,),
        A (B, T, 3, 3), B (B, T, 3, 2), gains (B, T, 2, 4), inverses
        (B, T, 2, 2))``: the last four of the undamped step at the solution
        (the record of ``TrackingMPC._riccati_step``), written with
        ``need_gradient`` only.
    """
    batch, T = u.shape[:2]
    outputs = (np.empty((batch, T + 1, 3)), np.empty(batch), np.zeros(batch, dtype=np.bool_),
               np.zeros(batch, dtype=np.int64), np.empty((batch, T, 3, 3)),
               np.empty((batch, T, 3, 2)), np.empty((batch, T, 2, 4)),
               np.empty((batch, T, 2, 2)))
    weights = np.ascontiguousarray(np.concatenate((np.broadcast_to(Q, (T, 3, 3)),
                                                   Q_terminal[None])))  # Q_t, t = 0..T
    arguments = (kind, parameters, reference, x_init, u, weights, R, dt, newton,
                 max_iterations, tolerance, rounding, damping_converged, damping_max, steps,
                 need_gradient, outputs)
    workers = max(1, min(threads, batch))
    if workers == 1:
        _solve_samples(*arguments, 0, batch)
    else:
        bounds = [batch * part // workers for part in range(workers + 1)]
        for job in [_threads(workers).submit(_solve_samples, *arguments, start, stop)
                    for start, stop in zip(bounds[:-1], bounds[1:])]:
            job.result()
    return outputs
