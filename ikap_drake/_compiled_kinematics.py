"""Single-vehicle kinematics in compiled float64 loops (numba, cached on
disk after the first call) for the closed loop's per-step numpy work and the
compiled MPC solver (:mod:`ikap_drake._compiled_mpc`): the body twists of
the Dubins car and the kinematic bicycle with their input Jacobians, the arc
coefficients, exact SE(2) rollouts from the origin and their input Jacobian.

They are the formulas of :mod:`ikap_drake.kinematics` (whose torch code is
checked against autograd), without the per-operation cost of torch or numpy
at a few dozen numbers; ``tests/test_realtime_iteration.py`` holds them
against it.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch

from ikap_drake.kinematics import (_EPSILON_SPEED, _SERIES_THRESHOLD, DubinsCar,
                                   KinematicBicycle, VehicleModel, _trusted)

__all__ = ["BICYCLE", "DUBINS", "compiled", "compiled_model", "model_twists", "rollout",
           "rollout_jacobian", "twists", "wrap"]

compiled = numba.njit(cache=True, nogil=True)
"""numba's ``njit``, cached on disk."""


@compiled
def _arc(phi: float):
    """S = sin(phi)/phi and C = (1 - cos(phi))/phi, free of cancellation at 0:
    with h = phi/2, S = cos(h) sin(h)/h and C = sin(h) sin(h)/h."""
    half = 0.5 * phi
    sinc_half = 1.0 if half == 0 else math.sin(half) / half
    return sinc_half * math.cos(half), math.sin(half) * sinc_half


@compiled
def _arc_derivative(phi: float):
    """dS/dphi and dC/dphi, by their Taylor series for small |phi|."""
    p2 = phi * phi
    if abs(phi) < _SERIES_THRESHOLD:
        return (phi * (-1 / 3 + p2 * (1 / 30 - p2 / 840)),
                0.5 + p2 * (-1 / 8 + p2 * (1 / 144 - p2 / 5760)))
    sin, cos = math.sin(phi), math.cos(phi)
    return (phi * cos - sin) / p2, (phi * sin + cos - 1) / p2


@compiled
def _saturate_derivatives(z: float, limit: float):
    """limit tanh(z / limit) and its first and second derivatives; z, 1 and 0
    for limit 0 (none), as the models' own saturation."""
    if limit == 0:
        return z, 1.0, 0.0
    t = math.tanh(z / limit)
    return limit * t, 1 - t * t, -2 * t * (1 - t * t) / limit


@compiled
def _dubins_twists(u: np.ndarray, turning_radius: float, max_speed: float):
    """:meth:`DubinsCar.twist_and_jacobian` of inputs u (N, 2): v, omega (N,)
    and J (N, 2, 2); 0 stands for a None parameter."""
    N = u.shape[0]
    v, omega, J = np.empty(N), np.empty(N), np.zeros((N, 2, 2))
    for k in range(N):
        v[k], dv, _ = _saturate_derivatives(u[k, 0], max_speed)
        J[k, 0, 0] = dv
        if turning_radius == 0:
            omega[k], J[k, 1, 1] = u[k, 1], 1.0
            continue
        norm = math.sqrt(v[k] * v[k] + _EPSILON_SPEED ** 2)
        w_max, dwmax_dv = norm / turning_radius, v[k] / (norm * turning_radius)
        z = u[k, 1] / w_max
        t = math.tanh(z)
        omega[k], J[k, 1, 1] = w_max * t, 1 - t * t
        J[k, 1, 0] = dwmax_dv * (t - z * J[k, 1, 1]) * dv
    return v, omega, J


@compiled
def _bicycle_twists(u: np.ndarray, wheelbase: float, max_steering: float, max_speed: float):
    """:meth:`KinematicBicycle.twist_and_jacobian` of inputs u (N, 2): v,
    omega (N,) and J (N, 2, 2); 0 stands for no speed limit."""
    N = u.shape[0]
    v, omega, J = np.empty(N), np.empty(N), np.zeros((N, 2, 2))
    for k in range(N):
        v[k], dv, _ = _saturate_derivatives(u[k, 0], max_speed)
        delta, ddelta, _ = _saturate_derivatives(u[k, 1], max_steering)
        tan = math.tan(delta)
        omega[k] = v[k] * tan / wheelbase
        J[k, 0, 0], J[k, 1, 0] = dv, tan / wheelbase * dv
        J[k, 1, 1] = v[k] * (1 + tan * tan) / wheelbase * ddelta
    return v, omega, J


DUBINS, BICYCLE = 0, 1
"""The ``kind`` of the models the compiled code knows (:func:`compiled_model`)."""


def compiled_model(model: VehicleModel) -> tuple[int, np.ndarray] | None:
    """``(kind, parameters)`` of a model the compiled code knows: DUBINS with
    (turning radius, speed limit, 0) or BICYCLE with (wheelbase, steering
    limit, speed limit), 0 standing for None (float64 (3,)); None for any
    other model (subclasses included: they may change the formulas)."""
    if type(model) is DubinsCar:
        kind, parameters = DUBINS, (model.turning_radius, model.max_speed, 0.0)
    elif type(model) is KinematicBicycle:
        kind, parameters = BICYCLE, (model.wheelbase, model.max_steering, model.max_speed)
    else:
        return None
    return kind, np.array([value or 0.0 for value in parameters], dtype=np.float64)


@compiled
def model_twists(kind: int, parameters: np.ndarray, u: np.ndarray):
    """v, omega (N,) and J (N, 2, 2) of inputs u (N, 2) for a
    :func:`compiled_model` description."""
    if kind == DUBINS:
        return _dubins_twists(u, parameters[0], parameters[1])
    return _bicycle_twists(u, parameters[0], parameters[1], parameters[2])


def twists(model: VehicleModel, u: np.ndarray):
    """Body twists v, omega (...) and their input Jacobians J (..., 2, 2) of
    inputs u (..., 2) (float64), compiled for the Dubins car and the
    bicycle, by the model's torch code otherwise."""
    flat = np.ascontiguousarray(u, dtype=np.float64).reshape(-1, 2)
    description = compiled_model(model)
    if description is not None:
        v, omega, J = model_twists(*description, flat)
    else:
        with _trusted(), torch.inference_mode():
            v, omega, J = (x.numpy() for x in model.twist_and_jacobian(torch.from_numpy(flat)))
    shape = np.shape(u)[:-1]
    return v.reshape(shape), omega.reshape(shape), J.reshape(shape + (2, 2))


@compiled
def wrap(angle: float) -> float:
    """Into [-pi, pi), as :func:`ikap_drake.poses.wrap`."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


@compiled
def rollout(v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """Poses X (T+1, 3) from the origin under body twists v, omega (T,):
    exact SE(2) arcs of ``dt`` seconds."""
    T = v.shape[0]
    X = np.zeros((T + 1, 3))
    for t in range(T):
        phi = omega[t] * dt
        S, C = _arc(phi)
        a, b = v[t] * dt * S, v[t] * dt * C
        cos, sin = math.cos(X[t, 2]), math.sin(X[t, 2])
        X[t + 1, 0] = X[t, 0] + (cos * a - sin * b)
        X[t + 1, 1] = X[t, 1] + (sin * a + cos * b)
        X[t + 1, 2] = X[t, 2] + phi
    return X


@compiled
def rollout_jacobian(X: np.ndarray, v: np.ndarray, omega: np.ndarray, J: np.ndarray,
                     dt: float) -> np.ndarray:
    """dX_t/du_s (T+1, 3, T, 2) of the rollout X (T+1, 3) of twists v, omega
    (T,) with input Jacobians J = d(v, omega)/du (T, 2, 2); zero for t <= s."""
    T = v.shape[0]
    D = np.zeros((T + 1, 3, T, 2))
    for s in range(T):
        phi = omega[s] * dt
        S, C = _arc(phi)
        dS, dC = _arc_derivative(phi)
        cos, sin = math.cos(X[s, 2]), math.sin(X[s, 2])
        # d(step s in W)/d(v_s, omega_s), then through J_s to d/du_s
        g_xv, g_xw = dt * (cos * S - sin * C), v[s] * dt * dt * (cos * dS - sin * dC)
        g_yv, g_yw = dt * (sin * S + cos * C), v[s] * dt * dt * (sin * dS + cos * dC)
        for j in range(2):
            gx = g_xv * J[s, 0, j] + g_xw * J[s, 1, j]
            gy = g_yv * J[s, 0, j] + g_yw * J[s, 1, j]
            gyaw = dt * J[s, 1, j]
            for t in range(s + 1, T + 1):
                D[t, 0, s, j] = gx - (X[t, 1] - X[s + 1, 1]) * gyaw
                D[t, 1, s, j] = gy + (X[t, 0] - X[s + 1, 0]) * gyaw
                D[t, 2, s, j] = gyaw
    return D
