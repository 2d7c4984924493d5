r"""Planar vehicle kinematics on SE(2): Dubins car and kinematic bicycle.

One source of truth for the robot's motion model: the differentiable MPC
(:mod:`ikap_drake.mpc`) steps and linearises it, and the Drake plants
(:mod:`ikap_drake.systems`) integrate its vector field.

Conventions:
    A pose ``X_WB`` is a tensor ``(..., 3)`` holding ``(x, y, yaw)`` of body B
    in frame W (meters, meters, radians). Yaw is *not* wrapped by the steps so
    that trajectories stay continuous; compare headings with :func:`wrap_angle`.
    An input ``u`` is ``(..., 2)``. Every function broadcasts over leading
    dimensions and works in float32 and float64.

Each model first maps its input to a body twist ``(v, omega)`` (forward speed
in m/s, yaw rate in rad/s). The turning-radius limit lives in this map, as a
smooth saturation, because the LQR solvers used for MPC cannot bound inputs:

.. math::

    \text{Dubins:}\quad \omega = \omega_{\max}\tanh(u_\omega/\omega_{\max}),
    \qquad \omega_{\max} = \sqrt{v^2 + \epsilon^2}/R_{\min}

    \text{bicycle:}\quad \delta = \delta_{\max}\tanh(u_\delta/\delta_{\max}),
    \qquad \omega = v\tan\delta / L, \qquad R_{\min} = L/\tan\delta_{\max}

so the path curvature :math:`|\omega / v|` never exceeds :math:`1/R_{\min}`
(the Dubins form allows a negligible turn in place, :math:`\epsilon/R_{\min}`,
so that the map stays smooth at :math:`v = 0`). An optional speed limit is
:math:`v = v_{\max}\tanh(u_v/v_{\max})`.

The discrete step holds the twist constant over ``dt``, which is exact on
SE(2): the body moves along a circular arc (a line when ``omega = 0``),

.. math::

    \mathbf{X}_{t+1} = \mathbf{X}_t \exp\big(dt\,[v, 0, \omega]^\wedge\big).
"""

from __future__ import annotations

import abc
import contextlib
import functools
import math
import numbers
import threading
from dataclasses import dataclass

import torch

__all__ = [
    "PARAMETER_RANGE",
    "DubinsCar",
    "KinematicBicycle",
    "RolloutLinearization",
    "StepLinearization",
    "VehicleModel",
    "compose",
    "inverse",
    "relative",
    "se2_rollout",
    "se2_rollout_jacobian",
    "se2_step",
    "se2_step_jacobians",
    "transform_points",
    "wrap_angle",
]

# Below this |phi| the derivatives of the arc coefficients use their Taylor
# series: the truncation error there is < 1e-11, and float32 cancellation
# is avoided.
_SERIES_THRESHOLD = 0.1
# The Dubins turn-rate bound at zero speed is _EPSILON_SPEED / R_min.
_EPSILON_SPEED = 1e-3
# The dtypes the models compute in; half precision overflows at 65504 and
# lacks the resolution of the small-angle series.
_DTYPES = (torch.float32, torch.float64)
PARAMETER_RANGE = (1e-6, 1e6)
"""The lengths (m), speeds (m/s) and time steps (s) the models accept: a range
wide enough for any vehicle in which no product of the formulas overflows."""
# The largest |value| of a state (m, rad) or input a model accepts: beyond
# it, products in the formulas below (v * v, v * dt**3) overflow float32.
_MAX_VALUE = 1e9
# Set (per thread) by callers that validate their own inputs and handle
# overflow, e.g. the MPC's inner loop: the checks below are then skipped.
_TRUSTED = threading.local()


@contextlib.contextmanager
def _trusted():
    """Skips the models' input and overflow checks inside the block."""
    previous = getattr(_TRUSTED, "active", False)
    _TRUSTED.active = True
    try:
        yield
    finally:
        _TRUSTED.active = previous


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wraps angles (radians) into [-pi, pi)."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


@functools.lru_cache(maxsize=64)
def _strictly_lower(rows: int, columns: int, dtype: torch.dtype,
                    device: torch.device) -> torch.Tensor:
    """The (rows, columns) mask [i > j], cached: it is rebuilt per call otherwise."""
    return torch.ones(rows, columns, dtype=dtype, device=device).tril(-1)


def _arc_coefficients(phi: torch.Tensor):
    """Returns S = sin(phi)/phi and C = (1-cos(phi))/phi = sin(phi/2) S(phi/2),
    both free of cancellation at phi = 0 (torch.sinc is)."""
    half = 0.5 * phi
    return torch.sinc(phi / math.pi), torch.sin(half) * torch.sinc(half / math.pi)


def _arc_derivatives(phi: torch.Tensor):
    """Returns dS/dphi and dC/dphi, by their Taylor series for small |phi|."""
    small = phi.abs() < _SERIES_THRESHOLD
    p = torch.where(small, torch.ones_like(phi), phi)
    sin, cos = torch.sin(p), torch.cos(p)
    p2 = phi * phi
    dS = torch.where(small, phi * (-1 / 3 + p2 * (1 / 30 - p2 / 840)),
                     (p * cos - sin) / (p * p))
    dC = torch.where(small, 0.5 + p2 * (-1 / 8 + p2 * (1 / 144 - p2 / 5760)),
                     (p * sin + cos - 1) / (p * p))
    return dS, dC


def _arc_second_derivatives(phi: torch.Tensor):
    """Returns d2S/dphi2 and d2C/dphi2, by their Taylor series for small |phi|."""
    small = phi.abs() < _SERIES_THRESHOLD
    p = torch.where(small, torch.ones_like(phi), phi)
    sin, cos = torch.sin(p), torch.cos(p)
    p2 = phi * phi
    d2S = torch.where(small, -1 / 3 + p2 * (1 / 10 - p2 * (1 / 168 - p2 / 6480)),
                      ((2 - p * p) * sin - 2 * p * cos) / (p * p * p))
    d2C = torch.where(small, phi * (-1 / 4 + p2 * (1 / 36 - p2 * (1 / 960 - p2 / 50400))),
                      ((p * p - 2) * cos - 2 * p * sin + 2) / (p * p * p))
    return d2S, d2C


def se2_step(X: torch.Tensor, v: torch.Tensor, omega: torch.Tensor,
             dt: float) -> torch.Tensor:
    """Exact SE(2) motion under a body twist held for ``dt`` seconds.

    Args:
        X: poses (..., 3) as (x, y, yaw).
        v: forward speeds (...), m/s.
        omega: yaw rates (...), rad/s.
        dt: step, seconds.

    Returns:
        next poses (..., 3).
    """
    phi = omega * dt
    S, C = _arc_coefficients(phi)
    a, b = v * dt * S, v * dt * C  # displacement in the body frame
    cos, sin = torch.cos(X[..., 2]), torch.sin(X[..., 2])
    return torch.stack((X[..., 0] + cos * a - sin * b,
                        X[..., 1] + sin * a + cos * b,
                        X[..., 2] + phi), dim=-1)


def se2_step_jacobians(X: torch.Tensor, v: torch.Tensor, omega: torch.Tensor,
                       dt: float):
    """Jacobians of :func:`se2_step`.

    Returns:
        ``(X_next, A, G)``: next poses (..., 3), ``A = dX_next/dX`` (..., 3, 3)
        and ``G = dX_next/d(v, omega)`` (..., 3, 2).
    """
    phi = omega * dt
    S, C = _arc_coefficients(phi)
    dS, dC = _arc_derivatives(phi)
    a, b = v * dt * S, v * dt * C
    cos, sin = torch.cos(X[..., 2]), torch.sin(X[..., 2])
    dx, dy = cos * a - sin * b, sin * a + cos * b
    X_next = torch.stack((X[..., 0] + dx, X[..., 1] + dy, X[..., 2] + phi), -1)
    zero, one = torch.zeros_like(dx), torch.ones_like(dx)
    A = torch.stack((torch.stack((one, zero, -dy), -1),
                     torch.stack((zero, one, dx), -1),
                     torch.stack((zero, zero, one), -1)), -2)
    da_dv, db_dv = dt * S, dt * C
    da_dw, db_dw = v * dt * dt * dS, v * dt * dt * dC
    G = torch.stack((torch.stack((cos * da_dv - sin * db_dv,
                                  cos * da_dw - sin * db_dw), -1),
                     torch.stack((sin * da_dv + cos * db_dv,
                                  sin * da_dw + cos * db_dw), -1),
                     torch.stack((zero, dt * one), -1)), -2)
    return X_next, A, G


def se2_rollout(X_init: torch.Tensor, v: torch.Tensor, omega: torch.Tensor,
                dt: float) -> torch.Tensor:
    """Poses after each of T constant twists, without a loop over time.

    The heading integrates independently of the position (yaw_t = yaw_0 +
    dt * sum omega), so the T exact arcs are cumulative sums.

    Args:
        X_init: initial poses (..., 3).
        v, omega: twists (..., T), m/s and rad/s, each held for ``dt`` s
            (leading dimensions broadcast with those of ``X_init``).

    Returns:
        poses (..., T+1, 3), the first being ``X_init``; equal to T calls of
        :func:`se2_step`.
    """
    batch = torch.broadcast_shapes(X_init.shape[:-1], v.shape[:-1], omega.shape[:-1])
    X_init = X_init.expand(batch + (3,))
    phi = omega * dt
    S, C = _arc_coefficients(phi)
    yaw = torch.cat((X_init[..., 2:], X_init[..., 2:] + torch.cumsum(phi, dim=-1)), -1)
    a, b = v * dt * S, v * dt * C
    cos, sin = torch.cos(yaw[..., :-1]), torch.sin(yaw[..., :-1])
    steps = torch.stack((cos * a - sin * b, sin * a + cos * b), dim=-1)
    p = torch.cat((X_init[..., None, :2],
                   X_init[..., None, :2] + torch.cumsum(steps, dim=-2)), dim=-2)
    return torch.cat((p, yaw.unsqueeze(-1)), dim=-1)


def se2_rollout_jacobian(X: torch.Tensor, v: torch.Tensor, omega: torch.Tensor,
                         dt: float, input_jacobian: torch.Tensor | None = None
                         ) -> torch.Tensor:
    r"""Sensitivity of a rollout to every twist (or input), in closed form.

    On SE(2) the state Jacobians compose exactly: a heading change at step
    s+1 swings every later position about :math:`\mathbf{p}_{s+1}`, so for
    :math:`t > s`

    .. math::

        \frac{\partial\mathbf{p}_t}{\partial\xi_s} = \mathbf{G}^p_s
        + \mathbf{J}(\mathbf{p}_t - \mathbf{p}_{s+1})\,\mathbf{G}^\psi_s,
        \qquad \frac{\partial\psi_t}{\partial\xi_s} = \mathbf{G}^\psi_s,

    with :math:`\mathbf{G}_s` the step Jacobian of :func:`se2_step_jacobians`
    and :math:`\mathbf{J}` the 90-degree rotation.

    Args:
        X: the rollout (..., T+1, 3) of :func:`se2_rollout`.
        v, omega: its twists (..., T).
        input_jacobian: optional ``d(v_s, omega_s)/du_s`` (..., T, 2, m); then
            the result is with respect to the inputs ``u_s``.

    Returns:
        ``dX_t / d(v_s, omega_s)`` (or ``dX_t/du_s``) as (..., T+1, 3, T, m),
        zero for t <= s.
    """
    _, _, G = se2_step_jacobians(X[..., :-1, :], v, omega, dt)  # (..., T, 3, 2)
    if input_jacobian is not None:
        G = G @ input_jacobian
    T = v.shape[-1]
    # Laid out (..., t, i, s, j) directly, so that callers can flatten (s, j).
    G = G.transpose(-2, -3)  # (..., 3, T, m)
    offset = X[..., :, None, :2] - X[..., None, 1:, :2]  # p_t - p_{s+1}: (..., T+1, T, 2)
    later = _strictly_lower(T + 1, T, X.dtype, X.device)[..., None]
    heading = G[..., None, 2, :, :] * later  # (..., T+1, T, m)
    return torch.stack((G[..., None, 0, :, :] * later - offset[..., 1:] * heading,
                        G[..., None, 1, :, :] * later + offset[..., :1] * heading,
                        heading), dim=-3)


def compose(X_AB: torch.Tensor, X_BC: torch.Tensor) -> torch.Tensor:
    """Returns ``X_AC = X_AB * X_BC`` for poses (..., 3)."""
    cos, sin = torch.cos(X_AB[..., 2]), torch.sin(X_AB[..., 2])
    return torch.stack((X_AB[..., 0] + cos * X_BC[..., 0] - sin * X_BC[..., 1],
                        X_AB[..., 1] + sin * X_BC[..., 0] + cos * X_BC[..., 1],
                        X_AB[..., 2] + X_BC[..., 2]), dim=-1)


def inverse(X_AB: torch.Tensor) -> torch.Tensor:
    """Returns ``X_BA`` for poses (..., 3)."""
    cos, sin = torch.cos(X_AB[..., 2]), torch.sin(X_AB[..., 2])
    x, y = X_AB[..., 0], X_AB[..., 1]
    return torch.stack((-cos * x - sin * y, sin * x - cos * y, -X_AB[..., 2]), -1)


def relative(X_WA: torch.Tensor, X_WB: torch.Tensor) -> torch.Tensor:
    """Returns ``X_AB``, the pose of B seen from A, given both in W."""
    return compose(inverse(X_WA), X_WB)


def transform_points(X_AB: torch.Tensor, p_BQ: torch.Tensor) -> torch.Tensor:
    """Returns ``p_AQ`` for points ``p_BQ`` (..., N, 2) and poses (..., 3)."""
    cos = torch.cos(X_AB[..., 2]).unsqueeze(-1)
    sin = torch.sin(X_AB[..., 2]).unsqueeze(-1)
    x, y = p_BQ[..., 0], p_BQ[..., 1]
    return torch.stack((X_AB[..., 0:1] + cos * x - sin * y,
                        X_AB[..., 1:2] + sin * x + cos * y), dim=-1)


def _saturate(z: torch.Tensor, limit: float | None) -> torch.Tensor:
    """Returns ``limit*tanh(z/limit)`` (identity if ``limit`` is None)."""
    return z if limit is None else limit * torch.tanh(z / limit)


def _saturate_and_derivative(z: torch.Tensor, limit: float | None):
    """Returns :func:`_saturate` and its derivative."""
    if limit is None:
        return z, torch.ones_like(z)
    t = torch.tanh(z / limit)
    return limit * t, 1 - t * t


def _saturate_derivatives(z: torch.Tensor, limit: float | None):
    """Returns :func:`_saturate` and its first and second derivatives."""
    if limit is None:
        return z, torch.ones_like(z), torch.zeros_like(z)
    t = torch.tanh(z / limit)
    return limit * t, 1 - t * t, -2 * t * (1 - t * t) / limit


def _unsaturate(y: torch.Tensor, limit: float | None, margin: float = 0.99):
    """Inverse of :func:`_saturate`, clipping ``|y|`` to ``margin * limit``."""
    if limit is None:
        return y
    return limit * torch.atanh(torch.clamp(y / limit, -margin, margin))


class VehicleModel(abc.ABC):
    """A planar vehicle whose input maps to a body twist (v, omega).

    Subclasses define :meth:`twist`, :meth:`twist_and_jacobian` and
    :meth:`input_for_twist`; everything else (vector field, exact step,
    Jacobians) follows.
    """

    state_size = 3
    input_size = 2

    @property
    @abc.abstractmethod
    def min_turning_radius(self) -> float | None:
        """Smallest radius of any path the model can drive, meters (None: 0)."""

    @abc.abstractmethod
    def twist(self, u: torch.Tensor):
        """Body twist ``(v, omega)``, each (...), produced by inputs (..., 2)."""

    @abc.abstractmethod
    def twist_and_jacobian(self, u: torch.Tensor):
        """Maps inputs (..., 2) to ``(v, omega, J)``; ``J = d(v, omega)/du``
        (..., 2, 2)."""

    @abc.abstractmethod
    def twist_hessians(self, u: torch.Tensor):
        """Returns ``(v, omega, J, H_v, H_omega)``: the twist, its Jacobian and
        the Hessians of v and omega with respect to u, each (..., 2, 2)."""

    @abc.abstractmethod
    def input_for_twist(self, v: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
        """An input (..., 2) whose twist is ``(v, omega)``, or the closest
        feasible one (curvature clipped just inside the limit)."""

    def time_derivatives(self, X: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Continuous-time vector field (..., 3): (v cos yaw, v sin yaw, omega)."""
        self._check_tensor("state", X, self.state_size)
        v, omega = self.twist(u)
        return self._checked("the vector field", torch.stack(
            (v * torch.cos(X[..., 2]), v * torch.sin(X[..., 2]), omega), dim=-1))

    def step(self, X: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
        """Exact step (..., 3) with ``u`` held for ``dt`` seconds."""
        self._check_tensor("state", X, self.state_size)
        v, omega = self.twist(u)
        return self._checked("the step", se2_step(X, v, omega, _check_dt(self, dt)))

    def step_and_jacobians(self, X: torch.Tensor, u: torch.Tensor, dt: float):
        """Returns ``(X_next, A, B)`` with ``A = dX_next/dX`` (..., 3, 3) and
        ``B = dX_next/du`` (..., 3, 2), analytic."""
        self._check_tensor("state", X, self.state_size)
        v, omega, J = self.twist_and_jacobian(u)
        X_next, A, G = se2_step_jacobians(X, v, omega, _check_dt(self, dt))
        return self._checked("the step", X_next, A, G @ J)

    def rollout(self, X_init: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
        """Poses (..., T+1, 3) from ``X_init`` (..., 3) under inputs (..., T, 2)
        each held ``dt`` seconds: exact and without a loop over time."""
        self._check_tensor("state", X_init, self.state_size)
        v, omega = self.twist(u)
        return self._checked("the rollout", se2_rollout(X_init, v, omega, _check_dt(self, dt)))

    def linearize_rollout(self, X_init: torch.Tensor, u: torch.Tensor, dt: float, *,
                          second_order: bool = False) -> "RolloutLinearization":
        """The rollout of inputs (..., T, 2) from ``X_init`` (..., 3), its
        Jacobian with respect to every input and, with ``second_order``, what
        :meth:`RolloutLinearization.weighted_hessian` needs."""
        self._check_tensor("state", X_init, self.state_size)
        linearization = RolloutLinearization(self, X_init, u, _check_dt(self, dt), second_order)
        self._checked("the rollout", linearization.X, linearization.S)
        return linearization

    def linearize_steps(self, X_init: torch.Tensor, u: torch.Tensor, dt: float, *,
                        second_order: bool = False) -> "StepLinearization":
        """The rollout of inputs (..., T, 2) from ``X_init`` (..., 3) and each
        step's Jacobians; with ``second_order``, what
        :meth:`StepLinearization.curvature` needs. Memory and work grow as T."""
        self._check_tensor("state", X_init, self.state_size)
        linearization = StepLinearization(self, X_init, u, _check_dt(self, dt), second_order)
        self._checked("the rollout", linearization.X, linearization.A, linearization.B)
        return linearization

    def check(self, X: torch.Tensor | None = None, u: torch.Tensor | None = None):
        """Raises ValueError unless ``X``/``u`` (those not None) are float32 or
        float64 tensors ending in the state/input size, with every value finite
        and at most 1e9 in magnitude."""
        for name, value, size in (("state", X, self.state_size),
                                  ("input", u, self.input_size)):
            if value is not None:
                self._check_tensor(name, value, size)

    def _check_tensor(self, name: str, value, size: int):
        """Raises ValueError unless ``value`` is a finite float32/float64 tensor
        within +-1e9 whose last dimension is ``size`` (None: any shape)."""
        owner = type(self).__name__
        expected = f"(..., {size})" if size else "(...)"
        if not torch.is_tensor(value):
            raise ValueError(f"{owner}: {name} must be a torch.Tensor of shape {expected}, "
                             f"got {type(value).__name__}")
        if size and (value.ndim == 0 or value.shape[-1] != size):
            raise ValueError(f"{owner}: {name} must have shape {expected}, got "
                             f"{tuple(value.shape)}")
        if value.dtype not in _DTYPES:
            raise ValueError(f"{owner}: {name} must be float32 or float64, got {value.dtype}")
        if _traced(value) or not value.numel() or value.abs().max() <= _MAX_VALUE:
            return  # (the comparison is False for NaN)
        if not torch.isfinite(value).all():
            raise ValueError(f"{owner}: {name} contains NaN or inf")
        raise ValueError(f"{owner}: {name} values must lie within +-{_MAX_VALUE:g}, got "
                         f"{value.abs().max().item():g}")

    def _check_twist(self, v, omega):
        self._check_tensor("speed", v, None)
        self._check_tensor("turn rate", omega, None)

    def _checked(self, what: str, *outputs: torch.Tensor):
        """``outputs``, or a ValueError if one overflowed (inputs too large)."""
        if not _traced(outputs[0]) and not all(torch.isfinite(o).all() for o in outputs):
            raise ValueError(f"{type(self).__name__}: {what} overflows "
                             f"{outputs[0].dtype}; the inputs are too large")
        return outputs if len(outputs) > 1 else outputs[0]


class _Linearization:
    """A rollout ``X`` (..., T+1, 3) of inputs ``u`` (..., T, 2), with the
    twists, their input Jacobian and, with ``second_order``, their Hessians."""

    def __init__(self, model: VehicleModel, X_init: torch.Tensor, u: torch.Tensor, dt: float,
                 second_order: bool):
        if second_order:
            v, omega, J, self._H_v, self._H_omega = model.twist_hessians(u)
        else:
            v, omega, J = model.twist_and_jacobian(u)
        self.X = se2_rollout(X_init, v, omega, dt)
        self._v, self._omega, self._J, self._dt = v, omega, J, dt
        self._second_order = second_order


class RolloutLinearization(_Linearization):
    r"""A rollout ``X`` (..., T+1, 3), its input Jacobian ``S = dX_t/du_s``
    (..., T+1, 3, T, 2) (zero for t <= s) and, if made with
    ``second_order``, the closed-form weighted Hessian of
    :meth:`weighted_hessian`.

    Made by :meth:`VehicleModel.linearize_rollout`. The models' speed depends
    on the speed command ``u[..., 0]`` only, which the Hessian's chain rule
    uses.
    """

    def __init__(self, model: VehicleModel, X_init: torch.Tensor, u: torch.Tensor, dt: float,
                 second_order: bool):
        super().__init__(model, X_init, u, dt, second_order)
        self.S = se2_rollout_jacobian(self.X, self._v, self._omega, dt, input_jacobian=self._J)

    def weighted_hessian(self, weights: torch.Tensor) -> torch.Tensor:
        r"""Hessian of :math:`\sum_t \boldsymbol{\lambda}_t^\top\mathbf{X}_t(\mathbf{u})`
        with respect to all inputs, in closed form.

        This is the curvature a Gauss-Newton method drops (with
        :math:`\boldsymbol{\lambda}_t = \mathbf{Q}_t\tilde{\mathbf{x}}_t`).
        Positions are :math:`\mathbf{p}_t = \mathbf{p}_0 + \sum_{s<t}
        \mathbf{R}(\psi_s)\mathbf{d}_s(\xi_s)` with body displacements
        :math:`\mathbf{d}_s` and headings :math:`\psi_s = \psi_0 + dt\sum_{r<s}
        \omega_r`, so the weighted sum is :math:`\sum_s \boldsymbol{\Lambda}_s^\top
        \mathbf{R}(\psi_s)\mathbf{d}_s + dt\,\Lambda^\psi_s\omega_s` with the
        suffix sums :math:`\boldsymbol{\Lambda}_s = \sum_{t>s}\boldsymbol{\lambda}_t`,
        whose second derivatives follow term by term.

        Args:
            weights: :math:`\boldsymbol{\lambda}` (..., T+1, 3).

        Returns:
            (..., 2T, 2T), symmetric, ordered like ``u.reshape(..., 2T)``.
        """
        if not self._second_order:
            raise ValueError("weighted_hessian needs linearize_rollout(..., second_order=True)")
        v, omega, J, dt, X = self._v, self._omega, self._J, self._dt, self.X
        T = v.shape[-1]
        suffix = torch.flip(torch.cumsum(torch.flip(weights[..., 1:, :], (-2,)), -2), (-2,))
        cos, sin = torch.cos(X[..., :-1, 2]), torch.sin(X[..., :-1, 2])
        mu_a = cos * suffix[..., 0] + sin * suffix[..., 1]  # body-frame position weight
        mu_b = -sin * suffix[..., 0] + cos * suffix[..., 1]
        phi = omega * dt
        S, C = _arc_coefficients(phi)
        dS, dC = _arc_derivatives(phi)
        d2S, d2C = _arc_second_derivatives(phi)
        a, b = v * dt * S, v * dt * C
        psi = mu_a * a + mu_b * b  # the step's weighted displacement
        swing = mu_b * a - mu_a * b  # its derivative with respect to the heading
        # derivatives of psi and swing with respect to the step's own twist
        dpsi_v, dpsi_w = dt * (mu_a * S + mu_b * C), v * dt * dt * (mu_a * dS + mu_b * dC)
        dswing_v = dt * (mu_b * S - mu_a * C)
        dswing_w = v * dt * dt * (mu_b * dS - mu_a * dC)
        own_vw = dt * dt * (mu_a * dS + mu_b * dC)
        own_ww = v * dt ** 3 * (mu_a * d2S + mu_b * d2C)
        # Twist Hessian blocks (..., r, s): a heading change at r < s turns
        # every later step s; the v-v block is zero.
        later = _strictly_lower(T, T, X.dtype, X.device).mT  # [r < s]
        tail = torch.flip(torch.cumsum(torch.flip(psi, (-1,)), -1), (-1,))  # sum_{s>=k}
        tail = torch.cat((tail[..., 1:], torch.zeros_like(tail[..., :1])), -1)  # s > k
        index = torch.arange(T, device=X.device)
        last = torch.maximum(index[:, None], index[None, :])
        H_wv = torch.diag_embed(own_vw) + dt * later * dswing_v[..., None, :]
        upper = dt * later * dswing_w[..., None, :]
        H_ww = (torch.diag_embed(own_ww) + upper + upper.mT - dt * dt * tail[..., last])
        # chain rule through the input-to-twist map J = [[v_u, 0], [w_u, w_d]]
        v_u, w_u, w_d = J[..., 0, 0], J[..., 1, 0], J[..., 1, 1]
        grad_w = dpsi_w + dt * (torch.flip(torch.cumsum(torch.flip(swing, (-1,)), -1), (-1,))
                                - swing + suffix[..., 2])
        own_u = dpsi_v[..., None, None] * self._H_v + grad_w[..., None, None] * self._H_omega
        cross = w_u[..., :, None] * H_ww + v_u[..., :, None] * H_wv.mT  # rows: u_v at r
        H_00 = cross * w_u[..., None, :] + (w_u[..., :, None] * H_wv) * v_u[..., None, :]
        H_01 = cross * w_d[..., None, :]
        H_11 = w_d[..., :, None] * H_ww * w_d[..., None, :]
        H_00 = H_00 + torch.diag_embed(own_u[..., 0, 0])
        H_01 = H_01 + torch.diag_embed(own_u[..., 0, 1])
        H_11 = H_11 + torch.diag_embed(own_u[..., 1, 1])
        H = torch.stack((torch.stack((H_00, H_01), -1), torch.stack((H_01.mT, H_11), -1)), -3)
        return H.reshape(X.shape[:-2] + (2 * T, 2 * T))


class StepLinearization(_Linearization):
    r"""A rollout ``X`` (..., T+1, 3) of inputs ``u`` (..., T, 2) with each
    step's Jacobians ``A_t = dX_{t+1}/dX_t`` (..., T, 3, 3) and ``B_t =
    dX_{t+1}/du_t`` (..., T, 3, 2): the per-step form of
    :class:`RolloutLinearization`, for Riccati recursions over time.

    Made by :meth:`VehicleModel.linearize_steps`.
    """

    def __init__(self, model: VehicleModel, X_init: torch.Tensor, u: torch.Tensor, dt: float,
                 second_order: bool):
        super().__init__(model, X_init, u, dt, second_order)
        _, self.A, G = se2_step_jacobians(self.X[..., :-1, :], self._v, self._omega, dt)
        self.B = G @ self._J

    def curvature(self, costates: torch.Tensor):
        r"""Second derivatives of :math:`\boldsymbol{\lambda}_{t+1}^\top
        \mathbf{F}(\mathbf{x}_t, \mathbf{u}_t)` for each step t, in closed form:
        the costate-weighted dynamics curvature of a Newton step's Lagrangian.

        With body-frame weights :math:`\boldsymbol{\mu} = \mathbf{R}(\psi_t)^\top
        \boldsymbol{\lambda}^p_{t+1}` the weighted step is :math:`\mu_a a + \mu_b
        b + \lambda^\psi_{t+1}\omega\,dt`, (a, b) the body displacement, so only
        the heading and the inputs carry curvature.

        Args:
            costates: :math:`\boldsymbol{\lambda}_{t+1}` (..., T, 3).

        Returns:
            ``(xx, ux, uu)``: the heading-heading term (..., T), the
            input-heading column (..., T, 2) (the other state columns are zero)
            and the input-input block (..., T, 2, 2).
        """
        if not self._second_order:
            raise ValueError("curvature needs linearize_steps(..., second_order=True)")
        v, omega, J, dt = self._v, self._omega, self._J, self._dt
        cos, sin = torch.cos(self.X[..., :-1, 2]), torch.sin(self.X[..., :-1, 2])
        mu_a = cos * costates[..., 0] + sin * costates[..., 1]
        mu_b = -sin * costates[..., 0] + cos * costates[..., 1]
        phi = omega * dt
        S, C = _arc_coefficients(phi)
        dS, dC = _arc_derivatives(phi)
        d2S, d2C = _arc_second_derivatives(phi)
        weighted_dS = mu_a * dS + mu_b * dC
        W_v = dt * (mu_a * S + mu_b * C)
        W_w = v * dt * dt * weighted_dS + dt * costates[..., 2]
        W_vw = dt * dt * weighted_dS
        W_ww = v * dt ** 3 * (mu_a * d2S + mu_b * d2C)
        W_yaw = torch.stack((dt * (mu_b * S - mu_a * C), v * dt * dt * (mu_b * dS - mu_a * dC)), -1)
        xx = -v * dt * (mu_a * S + mu_b * C)
        ux = (J.mT @ W_yaw.unsqueeze(-1)).squeeze(-1)
        W_twist = torch.stack((torch.stack((torch.zeros_like(W_vw), W_vw), -1),
                               torch.stack((W_vw, W_ww), -1)), -2)
        uu = J.mT @ W_twist @ J + W_v[..., None, None] * self._H_v \
            + W_w[..., None, None] * self._H_omega
        return xx, ux, uu


def _traced(tensor: torch.Tensor) -> bool:
    """Whether ``tensor`` is inside a torch.func transform (vmap, jacrev, ...),
    where data-dependent checks are impossible, or the caller is trusted."""
    return getattr(_TRUSTED, "active", False) or \
        torch._C._functorch.is_functorch_wrapped_tensor(tensor)


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _check_positive(owner: str, **values):
    low, high = PARAMETER_RANGE
    for name, value in values.items():
        if value is not None and not (_is_real(value) and low <= value <= high):
            raise ValueError(f"{owner}: {name} must be a positive finite number in "
                             f"[{low:g}, {high:g}] or None, got {value!r}")


def _check_dt(model: VehicleModel, dt) -> float:
    """``dt`` as a float, or a ValueError naming the valid range."""
    low, high = PARAMETER_RANGE
    if not (_is_real(dt) and low <= dt <= high):
        raise ValueError(f"{type(model).__name__}: dt must be a number of seconds in "
                         f"[{low:g}, {high:g}], got {dt!r}")
    return float(dt)


@dataclass(frozen=True)
class DubinsCar(VehicleModel):
    """Unicycle with input (speed v in m/s, turn rate in rad/s).

    Args:
        turning_radius: minimum turning radius R_min in meters, enforced as
            ``|omega| <= |v| / R_min`` by a smooth saturation; None: no limit.
        max_speed: optional speed limit in m/s (smooth, symmetric).
    """

    turning_radius: float | None = None
    max_speed: float | None = None

    def __post_init__(self):
        _check_positive("DubinsCar", turning_radius=self.turning_radius,
                        max_speed=self.max_speed)

    @property
    def min_turning_radius(self):
        return self.turning_radius

    def _max_turn_rate(self, v):
        """omega_max(v) and its derivative with respect to v."""
        # |v| <= _MAX_VALUE, so v * v cannot overflow (torch.hypot would change
        # the last bit of the limit that the tests hold against this formula)
        norm = torch.sqrt(v * v + _EPSILON_SPEED ** 2)
        return norm / self.turning_radius, v / (norm * self.turning_radius)

    def twist(self, u):
        self._check_tensor("input", u, self.input_size)
        v = _saturate(u[..., 0], self.max_speed)
        if self.turning_radius is None:
            return v, u[..., 1]
        w_max = self._max_turn_rate(v)[0]
        return self._checked("the twist", v, w_max * torch.tanh(u[..., 1] / w_max))

    def twist_and_jacobian(self, u):
        self._check_tensor("input", u, self.input_size)
        v, dv = _saturate_and_derivative(u[..., 0], self.max_speed)
        if self.turning_radius is None:
            omega, dw_du, dw_dv = u[..., 1], torch.ones_like(v), torch.zeros_like(v)
        else:
            w_max, dwmax_dv = self._max_turn_rate(v)
            z = u[..., 1] / w_max
            t = torch.tanh(z)
            omega, dw_du = w_max * t, 1 - t * t
            dw_dv = dwmax_dv * (t - z * dw_du) * dv
        J = torch.stack((torch.stack((dv, torch.zeros_like(v)), -1),
                         torch.stack((dw_dv, dw_du), -1)), -2)
        return self._checked("the twist", v, omega, J)

    def twist_hessians(self, u):
        self._check_tensor("input", u, self.input_size)
        v, dv, d2v = _saturate_derivatives(u[..., 0], self.max_speed)
        zero = torch.zeros_like(v)
        H_v = torch.stack((torch.stack((d2v, zero), -1), torch.stack((zero, zero), -1)), -2)
        if self.turning_radius is None:
            J = torch.stack((torch.stack((dv, zero), -1),
                             torch.stack((zero, torch.ones_like(v)), -1)), -2)
            return v, u[..., 1], J, H_v, torch.zeros_like(H_v)
        norm = torch.sqrt(v * v + _EPSILON_SPEED ** 2)
        w = norm / self.turning_radius  # omega_max(v) and its derivatives in v
        dw = v / (norm * self.turning_radius)
        d2w = _EPSILON_SPEED ** 2 / (norm ** 3 * self.turning_radius)
        t = torch.tanh(u[..., 1] / w)
        sech2 = 1 - t * t
        # z only matters where sech2 > 0 (|z| < 20); elsewhere z * z could
        # overflow and turn the zero terms into NaN.
        z = torch.where(sech2 > 0, u[..., 1] / w, 0.0)
        omega = w * t
        F_w = t - z * sech2  # derivatives of w tanh(u/w) in (w, u)
        F_ww = -2 * t * z * z * sech2 / w
        F_wu = 2 * t * z * sech2 / w
        F_uu = -2 * t * sech2 / w
        dw_du = dw * dv
        J = torch.stack((torch.stack((dv, zero), -1),
                         torch.stack((F_w * dw_du, sech2), -1)), -2)
        H_vv = F_ww * dw_du * dw_du + F_w * (d2w * dv * dv + dw * d2v)
        H_omega = torch.stack((torch.stack((H_vv, F_wu * dw_du), -1),
                               torch.stack((F_wu * dw_du, F_uu), -1)), -2)
        return self._checked("the twist", v, omega, J, H_v, H_omega)

    def input_for_twist(self, v, omega):
        self._check_twist(v, omega)
        u_v = _unsaturate(v, self.max_speed)
        v = _saturate(u_v, self.max_speed)
        if self.turning_radius is None:
            return torch.stack((u_v, omega), -1)
        return torch.stack((u_v, _unsaturate(omega, self._max_turn_rate(v)[0])), -1)


@dataclass(frozen=True)
class KinematicBicycle(VehicleModel):
    """Kinematic bicycle about the rear axle: input (speed v in m/s,
    front steering angle in rad), ``omega = v tan(delta) / L``.

    Args:
        wheelbase: L in meters.
        max_steering: delta_max in radians, in (0, pi/2); the steering is
            saturated smoothly, so ``R_min = L / tan(delta_max)``.
        max_speed: optional speed limit in m/s (smooth, symmetric).
    """

    wheelbase: float = 0.5
    max_steering: float = math.atan(0.5 / 1.46)  # R_min = 1.46 m, the default robot's
    max_speed: float | None = None

    def __post_init__(self):
        if self.wheelbase is None:
            raise ValueError("KinematicBicycle: wheelbase must be a positive number of "
                             "meters, got None")
        _check_positive("KinematicBicycle", wheelbase=self.wheelbase,
                        max_speed=self.max_speed)
        if not (_is_real(self.max_steering) and 0 < self.max_steering < math.pi / 2):
            raise ValueError("KinematicBicycle: max_steering must lie in (0, pi/2) "
                             f"radians, got {self.max_steering!r}")

    @classmethod
    def from_turning_radius(cls, turning_radius: float, wheelbase: float = 0.5,
                            max_speed: float | None = None) -> "KinematicBicycle":
        """The bicycle whose minimum turning radius is ``turning_radius`` (m)."""
        if turning_radius is None:
            raise ValueError("KinematicBicycle: turning_radius must be a positive number of "
                             "meters, got None")
        _check_positive("KinematicBicycle", turning_radius=turning_radius, wheelbase=wheelbase)
        return cls(wheelbase, math.atan(wheelbase / turning_radius), max_speed)

    @property
    def min_turning_radius(self):
        return self.wheelbase / math.tan(self.max_steering)

    def twist(self, u):
        self._check_tensor("input", u, self.input_size)
        v = _saturate(u[..., 0], self.max_speed)
        omega = v * torch.tan(_saturate(u[..., 1], self.max_steering)) / self.wheelbase
        return self._checked("the twist", v, omega)

    def twist_and_jacobian(self, u):
        self._check_tensor("input", u, self.input_size)
        v, dv = _saturate_and_derivative(u[..., 0], self.max_speed)
        delta, ddelta = _saturate_and_derivative(u[..., 1], self.max_steering)
        tan = torch.tan(delta)
        omega = v * tan / self.wheelbase
        J = torch.stack((torch.stack((dv, torch.zeros_like(v)), -1),
                         torch.stack((tan / self.wheelbase * dv,
                                      v * (1 + tan * tan) / self.wheelbase * ddelta),
                                     -1)), -2)
        return self._checked("the twist", v, omega, J)

    def twist_hessians(self, u):
        self._check_tensor("input", u, self.input_size)
        v, dv, d2v = _saturate_derivatives(u[..., 0], self.max_speed)
        delta, ddelta, d2delta = _saturate_derivatives(u[..., 1], self.max_steering)
        L = self.wheelbase
        tan = torch.tan(delta)
        sec2 = 1 + tan * tan
        zero = torch.zeros_like(v)
        J = torch.stack((torch.stack((dv, zero), -1),
                         torch.stack((tan / L * dv, v * sec2 / L * ddelta), -1)), -2)
        H_v = torch.stack((torch.stack((d2v, zero), -1), torch.stack((zero, zero), -1)), -2)
        mixed = sec2 / L * dv * ddelta
        H_omega = torch.stack((torch.stack((tan / L * d2v, mixed), -1),
                               torch.stack((mixed, v / L * sec2 * (2 * tan * ddelta * ddelta
                                                                   + d2delta)), -1)), -2)
        return self._checked("the twist", v, v * tan / L, J, H_v, H_omega)

    def input_for_twist(self, v, omega):
        self._check_twist(v, omega)
        u_v = _unsaturate(v, self.max_speed)
        v = _saturate(u_v, self.max_speed)
        # Steering that yields omega at speed v; at v = 0 the limit is taken
        # (and at v = omega = 0 straight ahead, where atan2 has no gradient).
        y = torch.where(v < 0, -omega, omega) * self.wheelbase
        rest = (y == 0) & (v == 0)
        delta = torch.atan2(torch.where(rest, 0.0, y), torch.where(rest, 1.0, v.abs()))
        return torch.stack((u_v, _unsaturate(delta, self.max_steering)), -1)
