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
:math:`\mathbf{Q}_{uu,t}` is not positive definite, open- or closed-loop
line search (the latter with the Gauss-Newton LQR's feedback gains and the
early acceptance of a full step), the ``reference-lqr`` first iterate (the
LQR backward pass with the dynamics gaps as affine terms), rounding rule,
convergence and stall tests. ``tests/test_compiled_mpc.py``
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

import numba
import numpy as np

from ikap_drake._compiled_kinematics import BICYCLE, DUBINS, _saturate_derivatives, wrap
from ikap_drake.kinematics import _EPSILON_SPEED, _SERIES_THRESHOLD

__all__ = ["BICYCLE", "DUBINS", "solve"]

compiled = numba.njit(cache=True, nogil=True, error_model="numpy")
"""numba's ``njit``, cached on disk, dividing as numpy and torch do: by zero
to inf or NaN, which the solver's fallbacks (a singular Q_uu, gains that are
not finite) then catch, rather than raising ZeroDivisionError."""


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


# inlined: as a call per step the open-loop solve measured 1.1x slower
@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _advance(kind: int, parameters: np.ndarray, u0: float, u1: float, dt: float,
             X: np.ndarray, t: int, cos: float, sin: float):
    """Writes X[t + 1] (3,), the step of the input (u0, u1) from X[t], whose
    heading has the cosine ``cos`` and sine ``sin``; returns those of
    X[t + 1], the heading turned by the step's angle (a rotation, not two
    more transcendental calls per step: the line search's hot loop)."""
    v, omega = _twist_only(kind, parameters, u0, u1)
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
    return cos * cos_phi - sin * sin_phi, sin * cos_phi + cos * sin_phi


@compiled
def _rollout(kind: int, parameters: np.ndarray, x_init: np.ndarray, u: np.ndarray,
             dt: float, X: np.ndarray):
    """Writes the rollout X (T+1, 3) of inputs u (T, 2) from x_init (3,)."""
    X[0] = x_init
    cos, sin = math.cos(x_init[2]), math.sin(x_init[2])
    for t in range(u.shape[0]):
        cos, sin = _advance(kind, parameters, u[t, 0], u[t, 1], dt, X, t, cos, sin)


@compiled
def _linearised_step(kind: int, parameters: np.ndarray, cos: float, sin: float, u0: float,
                     u1: float, dt: float, J: np.ndarray, H_v: np.ndarray, H_omega: np.ndarray,
                     arcs: np.ndarray, A: np.ndarray, B: np.ndarray):
    """One step with the input (u0, u1) from a heading of cosine ``cos`` and
    sine ``sin``: writes the twist's Jacobian J and Hessians H_v, H_omega
    (2, 2), the arc terms S, C and their first and second derivatives (6,),
    and the step's Jacobians A (3, 3) and B (3, 2); returns the speed v, the
    position change (m), the heading change phi (rad) and its cosine and
    sine."""
    v, omega = _twist(kind, parameters, u0, u1, J, H_v, H_omega)
    phi = omega * dt
    S, C, dS, dC, d2S, d2C, cos_phi, sin_phi = _arc_terms(phi)
    arcs[0], arcs[1], arcs[2], arcs[3], arcs[4], arcs[5] = S, C, dS, dC, d2S, d2C
    a, b = v * dt * S, v * dt * C
    step_x, step_y = cos * a - sin * b, sin * a + cos * b
    A[:] = 0.0
    A[0, 0] = A[1, 1] = A[2, 2] = 1.0
    A[0, 2], A[1, 2] = -step_y, step_x
    # d(step)/d(v, omega), then through J to d(step)/du
    G_xv, G_xw = dt * (cos * S - sin * C), v * dt * dt * (cos * dS - sin * dC)
    G_yv, G_yw = dt * (sin * S + cos * C), v * dt * dt * (sin * dS + cos * dC)
    for j in range(2):
        B[0, j] = G_xv * J[0, j] + G_xw * J[1, j]
        B[1, j] = G_yv * J[0, j] + G_yw * J[1, j]
        B[2, j] = dt * J[1, j]
    return v, step_x, step_y, phi, cos_phi, sin_phi


@compiled
def _closed_loop_rollout(kind: int, parameters: np.ndarray, x_init: np.ndarray,
                         u: np.ndarray, du: np.ndarray, X: np.ndarray, dX: np.ndarray,
                         gains: np.ndarray, a: float, wrap_deviation: bool, dt: float,
                         candidate: np.ndarray, candidate_X: np.ndarray):
    """Writes the inputs u_t + a du_t + K_t (x'_t - X_t - a dX_t) (T, 2) and
    their rollout x' (T+1, 3) from x_init in closed loop, K_t the first
    three columns of ``gains`` (T, 2, >= 3); with ``wrap_deviation`` the
    deviation's heading is wrapped."""
    candidate_X[0] = x_init
    cos, sin = math.cos(x_init[2]), math.sin(x_init[2])
    for t in range(u.shape[0]):
        d_x = candidate_X[t, 0] - X[t, 0] - a * dX[t, 0]
        d_y = candidate_X[t, 1] - X[t, 1] - a * dX[t, 1]
        d_yaw = candidate_X[t, 2] - X[t, 2] - a * dX[t, 2]
        if wrap_deviation:
            d_yaw = wrap(d_yaw)
        for i in range(2):
            candidate[t, i] = u[t, i] + a * du[t, i] + gains[t, i, 0] * d_x \
                + gains[t, i, 1] * d_y + gains[t, i, 2] * d_yaw
        cos, sin = _advance(kind, parameters, candidate[t, 0], candidate[t, 1], dt,
                            candidate_X, t, cos, sin)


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
              damping: float, curvature, gains: np.ndarray, inverses: np.ndarray,
              gaps: np.ndarray) -> bool:
    """The LQR backward pass of a step: stage Hessians Q_t (x_t, t >= 1; Q is
    (T+1, 3, 3)) and R + damping (u_t), the linear terms g_t (T, 2) on the inputs only, the
    dynamics dx_{t+1} = A_t dx_t + B_t du_t; with ``curvature`` = (xx (T,),
    ux (T, 2), uu (T, 2, 2)) the dynamics curvature of Newton's Lagrangian
    added to the heading-heading, input-heading and input-input blocks.
    Writes the gains [K_t | k_t] (T, 2, 4) (du_t = K_t dx_t + k_t) and the
    Q_uu,t inverses (T, 2, 2); False where some Q_uu,t is not positive
    definite. ``gaps`` (T, 3), or (0, 3) for none, are affine terms c_t of
    the dynamics, dx_{t+1} = A_t dx_t + B_t du_t + c_t. (The
    homogeneous-coordinates recursion of ``ikap_drake.mpc._riccati_backward``,
    block by block.)"""
    T = g.shape[0]
    xx, ux, uu = curvature
    newton = xx.shape[0] > 0
    V, v = Q[T].copy(), np.zeros(3)  # value Hessian and gradient at x_{t+1}
    VA, VB = np.empty((3, 3)), np.empty((3, 2))
    Q_xx, Q_ux, Q_uu = np.empty((3, 3)), np.empty((2, 3)), np.empty((2, 2))
    q_x, q_u = np.empty(3), np.empty(2)
    gapped = gaps.shape[0] > 0
    definite = True
    for t in range(T - 1, -1, -1):
        if gapped:  # the value's gradient at A_t dx_t + B_t du_t + c_t
            for i in range(3):
                v[i] += V[i, 0] * gaps[t, 0] + V[i, 1] * gaps[t, 1] + V[i, 2] * gaps[t, 2]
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
          u: np.ndarray, damping: float, Q: np.ndarray, R: np.ndarray, dt: float,
          newton: bool, X: np.ndarray, du: np.ndarray, dX: np.ndarray, A: np.ndarray,
          B: np.ndarray, gains: np.ndarray, inverses: np.ndarray) -> float:
    """The damped Newton (Gauss-Newton without ``newton``) step about inputs u
    (T, 2): writes the rollout X (T+1, 3), the step du (T, 2), its
    linearised state change dX (T+1, 3) and what the
    gradient needs of it: the step Jacobians A (T, 3, 3) and B (T, 3, 2), the
    gains (T, 2, 4) and the Q_uu,t inverses (T, 2, 2); returns the
    first-order decrease -g.du (g the halved gradient)."""
    T = u.shape[0]
    J, H_v, H_omega = np.empty((T, 2, 2)), np.empty((T, 2, 2)), np.empty((T, 2, 2))
    v = np.empty(T)
    arcs = np.empty((T, 6))  # S, C and their derivatives, per step
    headings = np.empty((T, 2))  # cos and sin of the heading before each step
    X[0] = x_init
    cos, sin = math.cos(x_init[2]), math.sin(x_init[2])
    for t in range(T):
        v[t], step_x, step_y, phi, cos_phi, sin_phi = _linearised_step(
            kind, parameters, cos, sin, u[t, 0], u[t, 1], dt, J[t], H_v[t], H_omega[t],
            arcs[t], A[t], B[t])
        headings[t, 0], headings[t, 1] = cos, sin
        X[t + 1, 0], X[t + 1, 1] = X[t, 0] + step_x, X[t, 1] + step_y
        X[t + 1, 2] = X[t, 2] + phi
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
    flat, gapless = (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2))), np.empty((0, 3))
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
        if not _backward(A, B, g, Q, R, damping, (xx, ux, uu), gains, inverses, gapless):
            _backward(A, B, g, Q, R, damping, flat, gains, inverses, gapless)
    else:
        _backward(A, B, g, Q, R, damping, flat, gains, inverses, gapless)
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
    dX[0] = state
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
        dX[t + 1] = state
    return decrease


@compiled
def _feedback_gains(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                    gains: np.ndarray):
    """The feedback gains K_t of the Gauss-Newton LQR with the dynamics
    Jacobians A (T, 3, 3), B (T, 3, 2) and the weights Q (T+1, 3, 3), R,
    into gains[:, :, :3] (``TrackingMPC._gains``)."""
    T = A.shape[0]
    P, PB, H_ux, PA = Q[T].copy(), np.empty((3, 2)), np.empty((2, 3)), np.empty((3, 3))
    for t in range(T - 1, -1, -1):
        for i in range(3):
            for j in range(2):
                PB[i, j] = P[i, 0] * B[t, 0, j] + P[i, 1] * B[t, 1, j] + P[i, 2] * B[t, 2, j]
        a, b, c, d = R[0, 0], R[0, 1], R[1, 0], R[1, 1]
        a += B[t, 0, 0] * PB[0, 0] + B[t, 1, 0] * PB[1, 0] + B[t, 2, 0] * PB[2, 0]
        b += B[t, 0, 0] * PB[0, 1] + B[t, 1, 0] * PB[1, 1] + B[t, 2, 0] * PB[2, 1]
        c += B[t, 0, 1] * PB[0, 0] + B[t, 1, 1] * PB[1, 0] + B[t, 2, 1] * PB[2, 0]
        d += B[t, 0, 1] * PB[0, 1] + B[t, 1, 1] * PB[1, 1] + B[t, 2, 1] * PB[2, 1]
        det = a * d - b * c
        for j in range(3):
            H_ux[0, j] = PB[0, 0] * A[t, 0, j] + PB[1, 0] * A[t, 1, j] + PB[2, 0] * A[t, 2, j]
            H_ux[1, j] = PB[0, 1] * A[t, 0, j] + PB[1, 1] * A[t, 1, j] + PB[2, 1] * A[t, 2, j]
        for j in range(3):
            gains[t, 0, j] = -(d * H_ux[0, j] - b * H_ux[1, j]) / det
            gains[t, 1, j] = -(-c * H_ux[0, j] + a * H_ux[1, j]) / det
        # P = Q_t + A^T P A + H_ux^T K
        for i in range(3):
            for j in range(3):
                PA[i, j] = P[i, 0] * A[t, 0, j] + P[i, 1] * A[t, 1, j] + P[i, 2] * A[t, 2, j]
        for i in range(3):
            for j in range(3):
                P[i, j] = Q[t, i, j] + H_ux[0, i] * gains[t, 0, j] + H_ux[1, i] * gains[t, 1, j] \
                    + A[t, 0, i] * PA[0, j] + A[t, 1, i] * PA[1, j] + A[t, 2, i] * PA[2, j]


@compiled
def _reference_start(kind: int, parameters: np.ndarray, reference: np.ndarray,
                     x_init: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray,
                     dt: float, steps: np.ndarray):
    """``TrackingMPC._reference_start`` for one sample: overwrites u (T, 2)
    with the cheapest of its closed-loop candidates (one per step length in
    ``steps``) and u itself."""
    T = u.shape[0]
    nominal = np.empty((T + 1, 3))
    nominal[0], nominal[1:] = x_init, reference[1:]
    A, B, gaps = np.empty((T, 3, 3)), np.empty((T, 3, 2)), np.empty((T, 3))
    J, H_v, H_omega, arcs = np.empty((2, 2)), np.empty((2, 2)), np.empty((2, 2)), np.empty(6)
    g = np.empty((T, 2))
    for t in range(T):
        cos, sin = math.cos(nominal[t, 2]), math.sin(nominal[t, 2])
        step_x, step_y, phi = _linearised_step(kind, parameters, cos, sin, u[t, 0], u[t, 1],
                                               dt, J, H_v, H_omega, arcs, A[t], B[t])[1:4]
        gaps[t, 0] = nominal[t, 0] + step_x - nominal[t + 1, 0]
        gaps[t, 1] = nominal[t, 1] + step_y - nominal[t + 1, 1]
        gaps[t, 2] = wrap(nominal[t, 2] + phi - nominal[t + 1, 2])
        for i in range(2):
            g[t, i] = R[i, 0] * u[t, 0] + R[i, 1] * u[t, 1]
    gains, inverses = np.empty((T, 2, 4)), np.empty((T, 2, 2))
    _backward(A, B, g, Q, R, 0.0, (np.empty(0), np.empty((0, 2)), np.empty((0, 2, 2))),
              gains, inverses, gaps)
    feedforward, still = np.ascontiguousarray(gains[:, :, 3]), np.zeros((T + 1, 3))
    candidate, candidate_X, best_u = np.empty((T, 2)), np.empty((T + 1, 3)), u.copy()
    best_cost = math.inf
    for k in range(steps.shape[0]):
        _closed_loop_rollout(kind, parameters, x_init, u, feedforward, nominal, still, gains,
                             steps[k], True, dt, candidate, candidate_X)
        value = _cost(candidate_X, candidate, reference, Q, R)
        if value < best_cost:
            best_cost = value
            best_u[:] = candidate
    _rollout(kind, parameters, x_init, u, dt, candidate_X)
    if not _cost(candidate_X, u, reference, Q, R) < best_cost:
        u[:] = best_u


@compiled
def _solve_sample(kind: int, parameters: np.ndarray, reference: np.ndarray,
                  x_init: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float,
                  settings, X: np.ndarray, A: np.ndarray, B: np.ndarray, gains: np.ndarray,
                  inverses: np.ndarray):
    """One sample of :func:`solve` (``settings``: its solver arguments from
    ``newton`` to ``need_gradient``, in order): overwrites u (T, 2) with the
    solution, writes its rollout X (T+1, 3) and, with ``need_gradient``, the
    undamped step's A, B, gains and inverses there; returns (cost,
    converged, iterations)."""
    newton, max_iterations, tolerance, rounding, damping_converged, damping_max, steps, \
        closed_loop, accept, start_steps, need_gradient = settings
    T = u.shape[0]
    du, candidate, best_u = np.empty((T, 2)), np.empty((T, 2)), np.empty((T, 2))
    full_u, feedback = np.empty((T, 2)), np.empty((T, 2, 3))
    candidate_X, dX = np.empty((T + 1, 3)), np.empty((T + 1, 3))
    full = 0  # the index of the full step
    while steps[full] != 1.0:
        full += 1
    if start_steps.shape[0] > 0:
        _reference_start(kind, parameters, reference, x_init, u, Q, R, dt, start_steps)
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
        decrease = _step(kind, parameters, reference, x_init, u, damping, Q, R, dt, newton, X,
                         du, dX, A, B, gains, inverses)
        small = np.abs(du).max() <= tolerance and damping <= damping_converged
        if small or stalled or iteration == max_iterations:
            if need_gradient and damping > 0:  # the gradient needs the undamped step
                _step(kind, parameters, reference, x_init, u, 0.0, Q, R, dt, newton, X, du, dX,
                      A, B, gains, inverses)
            return cost, small, iterations
        if closed_loop:
            _feedback_gains(A, B, Q, R, feedback)
        best, best_cost, full_cost = 0, math.inf, math.inf
        for order in range(steps.shape[0]):  # the full step first
            k = full if order == 0 else order - 1 if order <= full else order
            if closed_loop:
                _closed_loop_rollout(kind, parameters, x_init, u, du, X, dX, feedback, steps[k],
                                     False, dt, candidate, candidate_X)
            else:
                for t in range(T):
                    candidate[t, 0] = u[t, 0] + steps[k] * du[t, 0]
                    candidate[t, 1] = u[t, 1] + steps[k] * du[t, 1]
                _rollout(kind, parameters, x_init, candidate, dt, candidate_X)
            value = _cost(candidate_X, candidate, reference, Q, R)
            if k == full:
                full_cost = value
                full_u[:] = candidate
            if value < best_cost or (value == best_cost and k < best):
                best, best_cost = k, value
                best_u[:] = candidate
            if k == full and value < cost and cost - value >= accept * 0.5 * decrease:
                break
        scale = rounding * abs(cost)
        unresolved = decrease <= scale and full_cost <= cost + scale
        improved = best_cost < cost
        if unresolved and not improved:
            best, best_cost = full, full_cost
            best_u[:] = full_u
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
                   x_init: np.ndarray, u: np.ndarray, Q: np.ndarray, R: np.ndarray, dt: float,
                   settings, outputs, start: int, stop: int):
    """:func:`_solve_sample` for the samples start..stop-1, into ``outputs``."""
    states, costs, converged, iterations, A, B, gains, inverses = outputs
    for n in range(start, stop):
        costs[n], converged[n], iterations[n] = _solve_sample(
            kind, parameters, reference[n], x_init[n], u[n], Q, R, dt, settings, states[n],
            A[n], B[n], gains[n], inverses[n])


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
          closed_loop: bool, accept: float, start_steps: np.ndarray, need_gradient: bool,
          threads: int = 1):
    """Solves each sample (float64 arrays); ``u`` (B, T, 2) holds the initial
    inputs and is overwritten with the solution. With ``threads`` > 1 the
    batch is cut into that many contiguous parts, solved on as many threads
    (the compiled loops release the GIL; contiguous parts measured 1.2x
    faster than samples dealt round-robin, whose neighbours share cache
    lines).

    Args:
        rounding: the relative rounding of a cost (the reference dtype's
            machine epsilon times the rounding factor of the torch solver).
        steps: the line search's step lengths, 1.0 among them.
        closed_loop: the closed-loop line search (with the Gauss-Newton
            LQR's feedback), else the open-loop one.
        accept: the full step is taken, the others not tried, where its
            cost falls by at least this share of half the first-order
            decrease; inf: every step is tried.
        start_steps: the step lengths of ``warm_start="reference-lqr"``'s
            first iterate, which improves the initial ``u``; empty: none.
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
    settings = (newton, max_iterations, tolerance, rounding, damping_converged, damping_max,
                steps, closed_loop, accept, start_steps, need_gradient)
    arguments = (kind, parameters, reference, x_init, u, weights, R, dt, settings, outputs)
    workers = max(1, min(threads, batch))
    if workers == 1:
        _solve_samples(*arguments, 0, batch)
    else:
        bounds = [batch * part // workers for part in range(workers + 1)]
        for job in [_threads(workers).submit(_solve_samples, *arguments, start, stop)
                    for start, stop in zip(bounds[:-1], bounds[1:])]:
            job.result()
    return outputs
