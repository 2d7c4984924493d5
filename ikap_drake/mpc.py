r"""Batched, differentiable trajectory-tracking MPC with PyPose as reference.

The lower level of iKap (paper Sec. III-C, Eq. 2-4): given reference poses
:math:`\mathbf{x}^{\text{ref}}_{0:T}` in the robot frame, find inputs
:math:`\mathbf{u}_{0:T-1}` of a vehicle model :math:`\mathbf{F}` that solve

.. math::

    \min_{\mathbf{u}} \sum_{t=0}^{T-1}\big(\tilde{\mathbf{x}}_t^\top\mathbf{Q}
    \tilde{\mathbf{x}}_t + \mathbf{u}_t^\top\mathbf{R}\mathbf{u}_t\big)
    + \tilde{\mathbf{x}}_T^\top\mathbf{Q}_T\tilde{\mathbf{x}}_T
    \quad\text{s.t.}\quad \mathbf{x}_{t+1} = \mathbf{F}(\mathbf{x}_t, \mathbf{u}_t),
    \ \mathbf{x}_0 = \mathbf{x}_{\text{init}},

with :math:`\tilde{\mathbf{x}}_t = \mathbf{x}_t - \mathbf{x}^{\text{ref}}_t`, its
heading component wrapped to :math:`[-\pi, \pi)`.

Three solvers share that problem:

* ``solver="batched"`` (default): Newton's method in the inputs. The vehicle
  models' rollouts, their Jacobians :math:`\mathbf{S}_t = \partial
  \mathbf{x}_t/\partial\mathbf{u}` and the curvature term below are
  closed-form on SE(2) (see
  :meth:`~ikap_drake.kinematics.VehicleModel.linearize_rollout` and
  :meth:`~ikap_drake.kinematics.RolloutLinearization.weighted_hessian`), so
  an iteration is a few batched tensor operations with no loop over time or
  batch. The step solves the condensed system
  :math:`(\mathbf{H} + \mu\mathbf{I})\,\delta\mathbf{u} = -\mathbf{g}` by
  Cholesky, with

  .. math::

      \mathbf{H} = \underbrace{\textstyle\sum_t\mathbf{S}_t^\top\mathbf{Q}_t
      \mathbf{S}_t + \bar{\mathbf{R}}}_{\text{Gauss-Newton (iLQR)}}
      + \textstyle\sum_t (\mathbf{Q}_t\tilde{\mathbf{x}}_t)^\top
      \nabla^2_{\mathbf{u}}\mathbf{x}_t,

  a per-sample Levenberg-Marquardt damping :math:`\mu`, a batched line search
  and convergence test; a sample whose :math:`\mathbf{H}` is not positive
  definite steps with the Gauss-Newton part for that iteration. The line
  search (default ``line_search="open-loop"``) scales the inputs along the
  step; ``line_search="closed-loop"`` tries step lengths :math:`\alpha` as
  DDP's forward pass does: :math:`\mathbf{u}_t + \alpha
  \delta\mathbf{u}_t + \mathbf{K}_t(\mathbf{x}'_t - \mathbf{x}_t - \alpha
  \mathbf{S}_t\delta\mathbf{u})` rolled out in closed loop, with
  :math:`\mathbf{K}_t` the Gauss-Newton LQR's feedback gains, over the
  step lengths :data:`_CLOSED_LOOP_STEPS` (up to 2); the full step is taken
  without trying the others where its cost falls at least as much as the
  quadratic model predicts. The feedback vanishes as the step does, so the
  fixed points are unchanged. ``warm_start="reference-lqr"`` starts from
  the arcs improved by one LQR step of the multiple-shooting problem about
  the reference states (:meth:`TrackingMPC._reference_lqr`). On the hostile
  references of :mod:`ikap_drake.hostile`, both together converge on more
  samples in fewer iterations to lower optima (B = 64, T = 25, float32,
  seeds 1-4: 100 % converged with a mean of 5.7-6.0 iterations and 6-20 %
  less cost in all, against 94-100 % with 7.9-9.2); with the compiled
  solver a solve is 1.1-1.2x faster than the open-loop search's from the
  arcs, with the torch solver about 2x slower (its closed-loop rollouts step
  through time one tensor operation at a time). Training uses them; the class defaults
  stay open-loop from the arcs. A step whose
  predicted decrease is below the cost's rounding is taken at full length.
  ``hessian="gauss-newton"`` drops the curvature term everywhere: that is the
  LQR subproblem PyPose's (and mpc.pytorch's) iLQR solves, with the states
  eliminated. ``newton_solve="riccati"`` computes the same step (and the
  gradient) by a Riccati recursion over time instead of the condensed
  Cholesky (see :meth:`TrackingMPC._riccati_step`): work and memory grow as
  T, not T^3 and T^2, at the price of 2T small operations per pass, so
  ``"auto"`` (the default) takes it for large B T^2 only.
* ``solver="compiled"``: the batched solver's algorithm with Riccati steps
  (damping, fallbacks, either line search and first iterate, rounding rule,
  convergence and stall tests alike) in compiled float64 loops, one sample at a time
  (:mod:`ikap_drake._compiled_mpc`, numba), the batch split over torch's
  threads; its backward pass is the batched solver's, with the Riccati
  record of its last step. In float64 it takes the batched solver's iterates
  (the same iteration counts; solutions to 1e-6,
  ``tests/test_compiled_mpc.py``), without the cost per tensor operation
  that dominates the batched solver at training's sizes. Dubins car and
  bicycle only; training's default.
* ``solver="pypose"``: stock :class:`pypose.module.LQR` on a
  :class:`VehicleSystem` (analytic A/B), full steps, and PyPose's own
  gradient: one LQR pass with autograd at the converged point. The reference.

Gradients (Amos et al. 2018, Differentiable MPC for End-to-end Planning and
Control, Sec. 4): the batched solver's backward is the implicit function
theorem at the fixed point, one Cholesky solve with the saved factor,
:math:`\nabla_{\mathbf{x}^{\text{ref}}_t}\ell = \mathbf{Q}_t\mathbf{S}_t
\mathbf{H}^{-1}(\nabla_{\mathbf{u}}\ell + \sum_t\mathbf{S}_t^\top
\nabla_{\mathbf{x}_t}\ell)`.

What the gradient drops:
    With ``hessian="newton"`` nothing: it is the exact derivative of the
    converged solution (it matches central differences to ~1e-5, see
    ``tests/test_mpc.py``), as long as the solve converged and H is positive
    definite there (else the Gauss-Newton H is used). With
    ``hessian="gauss-newton"``, and in PyPose's and mpc.pytorch's MPC, the
    KKT matrix lacks the residual-weighted curvature
    :math:`\sum_t(\mathbf{Q}_t\tilde{\mathbf{x}}_t)^\top\nabla^2_{\mathbf{u}}
    \mathbf{x}_t` (the costate-weighted :math:`\nabla^2\mathbf{F}`): exact for
    linear dynamics and references tracked exactly, otherwise off in
    proportion to the residual (2.5 % on a mildly curved reference, 25 % on
    a wiggly one, measured). Gradients flow to the reference only, not to
    ``x_init``, the weights or the model.
"""

from __future__ import annotations

import math
import numbers
import warnings
from typing import NamedTuple

import numpy as np
import pypose as pp
import torch

from ikap_drake import _compiled_mpc
from ikap_drake._compiled_kinematics import compiled_model
from ikap_drake._validation import fail
from ikap_drake.kinematics import (_DTYPES, _MAX_VALUE, PARAMETER_RANGE, VehicleModel, _trusted,
                                   wrap_angle)

__all__ = [
    "MpcSolution",
    "TrackingMPC",
    "VehicleSystem",
    "stock_pypose_mpc",
    "warm_start_inputs",
]

_LINE_SEARCH_STEPS = (1.0, 0.5, 0.25, 0.1, 0.03)
# The closed-loop line search's step lengths: its rollouts stay near the
# linearisation, so longer steps and a finer grid pay off (chosen on the
# hostile set's seeds 1-4, benchmarks/mpc_warm_starts.py).
_CLOSED_LOOP_STEPS = (2.0, 1.4, 1.0, 0.7, 0.45, 0.2, 0.05)
# The closed-loop search takes the full step without trying the others where
# its cost falls by at least this share of the quadratic model's decrease
# (half the first-order one), as trust-region methods accept a step whose
# model holds (chosen on the hostile set's seeds 1-4).
_CLOSED_LOOP_ACCEPT = 1.0
# The step lengths of warm_start="reference-lqr"'s first iterate.
_START_STEPS = (1.0, 0.5, 0.25)
# A step whose first-order decrease -g.du is below this many float roundings
# of the cost cannot be judged by comparing costs: it is taken (full length)
# unless its cost rises by more than that.
_COST_ROUNDING = 100
# Levenberg-Marquardt damping of the Hessian: a sample counts as
# converged only with damping at most _DAMPING_CONVERGED, and as stalled once
# a step fails with damping above _DAMPING_MAX.
_DAMPING_CONVERGED = 1e-3
# newton_solve="auto" takes Riccati steps from B * T^2 = this on: below it
# the condensed Cholesky's few large operations cost less than the
# recursion's 2T small ones (benchmarks/mpc_newton_solve.py)
_RICCATI_MIN_WORK = 4e5
_DAMPING_MAX = 1e3
# The largest |value| of a reference or initial pose (meters, radians): a
# robot-frame reference 1,000 km away is no plan, and beyond this bound the
# float32 cost and its curvature would overflow.
MAX_REFERENCE = 1e6
# The most Newton iterations a solve may take (the compiled solver counts
# them in 64-bit integers).
_MAX_ITERATIONS = 10 ** 9


class _StockVehicleSystem(pp.module.NLS):
    """The model as a stock PyPose NLS: Jacobians by autograd (B = 1 only)."""

    def __init__(self, model: VehicleModel, dt: float):
        super().__init__()
        self.model, self.dt = model, float(dt)

    def state_transition(self, state, input, t=None):
        return self.model.step(state, input, self.dt)

    def observation(self, state, input, t=None):
        return state


class VehicleSystem(_StockVehicleSystem):
    """A :class:`~ikap_drake.kinematics.VehicleModel` stepped every ``dt``
    seconds, as a PyPose NLS whose linearisation is the model's analytic
    Jacobians (no cross-batch autograd Jacobians).

    Args:
        model: the vehicle model.
        dt: step, seconds.
    """

    def set_refpoint(self, state=None, input=None, t=None):
        self._ref_state, self._ref_input = state, input
        self._ref_f, self._A, self._B = self.model.step_and_jacobians(state, input, self.dt)
        self._ref_g = state
        return self

    @property
    def A(self):
        return self._A

    @property
    def B(self):
        return self._B


class MpcSolution(NamedTuple):
    """Result of :class:`TrackingMPC`.

    Attributes:
        states: (B, T+1, 3) optimised poses, ``states[:, 0] == x_init``.
        inputs: (B, T, 2) optimised inputs.
        cost: (B,) the tracking cost of Eq. 2 at the solution.
        converged: (B,) bool, whether the sample met the tolerance. Without
            gradients, a sample stopped by ``max_iterations`` is not
            re-checked and counts as unconverged.
        iterations: (B,) int, accepted Newton steps per sample.
    """

    states: torch.Tensor
    inputs: torch.Tensor
    cost: torch.Tensor
    converged: torch.Tensor
    iterations: torch.Tensor


def warm_start_inputs(model: VehicleModel, reference: torch.Tensor, dt: float) -> torch.Tensor:
    """Inputs (B, T, 2) that drive the constant-twist arc through each pair of
    consecutive reference positions, turning by the reference heading change
    (exact for references made of feasible arcs; curvature clipped to the
    model's limit otherwise)."""
    dp = reference[..., 1:, :2] - reference[..., :-1, :2]
    dyaw = wrap_angle(reference[..., 1:, 2] - reference[..., :-1, 2])
    half = 0.5 * dyaw
    chord_heading = reference[..., :-1, 2] + half
    chord = dp[..., 0] * torch.cos(chord_heading) + dp[..., 1] * torch.sin(chord_heading)
    # An arc of length s turning by 2*half has chord s*sinc(half); a reference
    # behind the robot gives chord < 0, i.e. reversing.
    sinc = torch.sinc(half / torch.pi).clamp_min(0.2)
    # (clamped to the inputs the models accept, for tiny dt)
    return model.input_for_twist((chord / (dt * sinc)).clamp(-_MAX_VALUE, _MAX_VALUE),
                                 (dyaw / dt).clamp(-_MAX_VALUE, _MAX_VALUE))


def _real(value) -> float | None:
    """``value`` as a float where it is a real number (not a bool) that a
    float holds, else None."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        return float(value)
    except OverflowError:
        return None


def _largest(tensor: torch.Tensor) -> float:
    """The largest magnitude in ``tensor``; 0 where it is empty."""
    return tensor.abs().max().item() if tensor.numel() else 0.0


def _symmetric_sqrt(weight: torch.Tensor) -> torch.Tensor:
    values, vectors = torch.linalg.eigh(weight)
    return vectors @ torch.diag(values.clamp_min(0).sqrt()) @ vectors.mT


def _as_weight(value, size: int, name: str) -> torch.Tensor:
    try:
        weight = torch.as_tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(f"TrackingMPC: {name} must be a finite ({size},) diagonal or "
                         f"({size}, {size}) matrix, got {value!r}") from None
    if weight.shape == (size,):
        weight = torch.diag(weight)
    if weight.shape != (size, size) or not torch.isfinite(weight).all():
        raise ValueError(f"TrackingMPC: {name} must be a finite ({size},) diagonal or "
                         f"({size}, {size}) matrix, got shape {tuple(weight.shape)}")
    symmetric = 0.5 * (weight + weight.mT)
    if not torch.isfinite(symmetric).all():
        fail("TrackingMPC", f"{name}'s symmetric part (W + W^T)/2 overflows float64, got "
                            f"entries up to {_largest(weight):g}")
    weight = symmetric
    if torch.linalg.eigvalsh(weight).min() < -1e-12:
        raise ValueError(f"TrackingMPC: {name} must be positive semi-definite")
    return weight


def _factor(H, H_fallback, damping):
    """Cholesky factors of ``H + damping``, using ``H_fallback + damping``
    (positive definite) for the samples where that is not positive definite."""
    factor, info = torch.linalg.cholesky_ex(H + damping)
    indefinite = info != 0
    if indefinite.any():
        damping = damping[indefinite] if torch.is_tensor(damping) else damping
        fallback, info = torch.linalg.cholesky_ex(H_fallback[indefinite] + damping)
        # Rounding can leave even that singular (huge, ill-conditioned
        # problems): then the diagonal, positive since R is.
        singular = info != 0
        if singular.any():
            diagonal = torch.diagonal(H_fallback[indefinite][singular] + (
                damping[singular] if torch.is_tensor(damping) else damping), dim1=-2, dim2=-1)
            fallback[singular] = torch.diag_embed(diagonal.clamp_min(
                torch.finfo(H.dtype).tiny).sqrt())
        factor[indefinite] = fallback
    return factor


def _suffix_sum(values):
    """sum_{s >= t} values[:, s] along dim 1, for every t."""
    return torch.flip(torch.cumsum(torch.flip(values, (1,)), 1), (1,))


def _riccati_backward(stage, dynamics, terminal):
    """The LQR backward pass in homogeneous coordinates (dx, 1).

    Args:
        stage: (b, T, 6, 6) stage Hessians over (dx, 1, du), the gradient in
            the (1, du) blocks.
        dynamics: (b, T, 4, 6), ``(dx, 1)_{t+1} = dynamics_t (dx, 1, du)_t``.
        terminal: (3, 3) the final state weight.

    Returns:
        ``(gains, inverses, failed)``: ``[K_t | k_t]`` (b, T, 2, 4), the
        inverses of Q_uu,t (b, T, 2, 2), and (b,) whether some Q_uu,t was not
        positive definite.
    """
    b, T = stage.shape[:2]
    P = stage.new_zeros(b, 4, 4)
    P[:, :3, :3] = terminal
    gains, inverses, curvatures = [], [], []
    for D, L in zip(dynamics.unbind(1)[::-1], stage.unbind(1)[::-1]):
        M = torch.baddbmm(L, D.mT, P @ D)
        Q_uu, Q_ux = M[:, 4:, 4:], M[:, 4:, :4]
        inverse = torch.linalg.inv_ex(Q_uu)[0]
        K = inverse @ Q_ux
        P = torch.baddbmm(M[:, :4, :4], Q_ux.mT, K, alpha=-1)
        gains.append(K)
        inverses.append(inverse)
        curvatures.append(Q_uu)
    failed = (torch.linalg.cholesky_ex(torch.stack(curvatures, 1))[1] != 0).any(1)
    return -torch.stack(gains[::-1], 1), torch.stack(inverses[::-1], 1), failed


def _riccati_gains(stage, curved, dynamics, terminal, damping):
    """Gains and Q_uu inverses of :func:`_riccati_backward` for the stage
    Hessians ``curved`` (Newton; None: Gauss-Newton) plus ``damping`` (b,)
    (None: undamped) on the inputs. Samples where Newton's Q_uu is not
    positive definite take Gauss-Newton's ``stage``; where rounding breaks
    even that (huge, ill-conditioned problems), steepest descent scaled by
    (R + damping)^-1."""
    if damping is not None:
        shift = damping[:, None, None, None] * torch.eye(2).to(stage)
        stage = stage.clone()
        stage[:, :, 4:, 4:] += shift
        if curved is not None:
            curved = curved.clone()
            curved[:, :, 4:, 4:] += shift
    if curved is None:
        gains, inverses, _ = _riccati_backward(stage, dynamics, terminal)
    else:
        gains, inverses, failed = _riccati_backward(curved, dynamics, terminal)
        if failed.any():
            gains[failed], inverses[failed], _ = _riccati_backward(
                stage[failed], dynamics[failed], terminal)
    failed = ~torch.isfinite(gains).all(-1).all(-1).all(-1)
    if failed.any():
        inverses[failed] = torch.linalg.inv(stage[failed][:, :, 4:, 4:])
        gains[failed] = -inverses[failed] @ stage[failed][:, :, 4:, :4]
    return gains, inverses


def _empty_solution(reference: torch.Tensor) -> MpcSolution:
    """The solution for a reference (0, T+1, 3) of no samples: states
    (0, T+1, 3) and inputs (0, T, 2) in the reference's autograd graph (their
    gradient is empty), cost, converged and iterations (0,)."""
    states = 0 * reference
    flags = torch.zeros(0, dtype=torch.bool, device=reference.device)
    return MpcSolution(states, states[:, 1:, :2], reference.new_zeros(0), flags,
                       torch.zeros(0, dtype=torch.long, device=reference.device))


def _tracking_error(states, reference):
    e = states - reference
    return torch.cat((e[..., :2], wrap_angle(e[..., 2:])), dim=-1)


class TrackingMPC(torch.nn.Module):
    r"""Batched, differentiable MPC that tracks reference poses with a vehicle
    model (see the module docstring for the problem and the gradient).

    Args:
        model: vehicle model, e.g. ``DubinsCar(turning_radius=1.0)``.
        dt: time between reference poses, seconds, in [1e-6, 1e6].
        Q: (3,) or (3, 3) state weight (x, y, yaw), positive semi-definite.
        R: (2,) or (2, 2) input weight, positive definite.
        Q_terminal: weight of the final state error; default ``Q``. The
            weights' entries must lie within the reference dtype's range.
        max_iterations: Newton iteration cap per solve, in [1, 1e9].
        tolerance: a sample has converged when its (undamped) Newton step
            changes no input by more than this, in input units.
        solver: ``"batched"`` (torch), ``"compiled"`` (the batched solver's
            iterations with Riccati steps in compiled float64 loops, sample
            by sample, on as many threads as torch's; for
            :class:`~ikap_drake.kinematics.DubinsCar` and
            :class:`~ikap_drake.kinematics.KinematicBicycle`; the same
            iterates to float64 rounding and the batched solver's implicit
            gradient) or ``"pypose"`` (stock
            ``pypose.module.LQR``).
        hessian: ``"newton"`` (exact) or ``"gauss-newton"`` (iLQR, as PyPose),
            for the batched solver's steps and gradient.
        line_search: how the batched solver's line search applies a step:
            ``"open-loop"`` (the inputs scaled along the step) or
            ``"closed-loop"`` (with the Gauss-Newton LQR's feedback on the
            deviation from the linearised trajectory, as DDP's forward pass,
            over longer and finer step lengths; fewer iterations far from
            the optimum, and lower optima on references beyond the turning
            limit).
        warm_start: the first iterate where ``forward`` gets no ``u_init``:
            ``"arcs"`` (:func:`warm_start_inputs`) or ``"reference-lqr"``
            (the arcs improved by one Gauss-Newton LQR step of the
            multiple-shooting problem about the reference states, which
            closes the arcs' dynamics gaps in closed loop; see
            :meth:`_reference_start`).
        newton_solve: how the batched solver computes each step and the
            gradient: ``"condensed"`` (Cholesky of the 2T x 2T system, work
            growing as T^3), ``"riccati"`` (a recursion over time, as T) or
            ``"auto"``: Riccati where B * T^2 >= 4e5, where it measured faster.
        compile: run the condensed solve's linearisation (the rollout's
            Jacobian and Hessians, the Newton system) through
            ``torch.compile`` with dynamic shapes: a C++ compiler builds it in
            the first solve (about a minute on 2 cores, again for a new
            dtype); results equal the eager ones to float rounding. Where
            compiling fails it warns once and stays eager.

    Example:
        >>> import torch
        >>> from ikap_drake.kinematics import DubinsCar
        >>> from ikap_drake.mpc import TrackingMPC
        >>> mpc = TrackingMPC(DubinsCar(turning_radius=1.0), dt=0.1)
        >>> t = torch.linspace(0, 2.5, 26)
        >>> reference = torch.stack((t, torch.zeros_like(t), torch.zeros_like(t)), -1)
        >>> solution = mpc(reference.unsqueeze(0))
        >>> print(solution.states.shape, solution.inputs.shape)
        torch.Size([1, 26, 3]) torch.Size([1, 25, 2])
        >>> print(f"{solution.inputs[0, 0, 0].item():.2f}")
        1.00
    """

    def __init__(self, model: VehicleModel, dt: float, Q=(1.0, 1.0, 0.1),
                 R=(0.01, 0.01), Q_terminal=None, max_iterations: int = 20,
                 tolerance: float = 1e-3, solver: str = "batched", hessian: str = "newton",
                 line_search: str = "open-loop", warm_start: str = "arcs",
                 newton_solve: str = "auto", compile: bool = False):
        super().__init__()
        if not isinstance(model, VehicleModel):
            raise ValueError(f"TrackingMPC: model must be a VehicleModel, got {model!r}")
        low, high = PARAMETER_RANGE  # the models' range of time steps
        if not (_real(dt) is not None and low <= dt <= high):
            fail("TrackingMPC", f"dt must be positive seconds in [{low:g}, {high:g}], got {dt!r}")
        if solver not in ("batched", "compiled", "pypose"):
            raise ValueError(f"TrackingMPC: solver must be 'batched', 'compiled' or 'pypose', "
                             f"got {solver!r}")
        if hessian not in ("newton", "gauss-newton"):
            raise ValueError(f"TrackingMPC: hessian must be 'newton' or 'gauss-newton', "
                             f"got {hessian!r}")
        if newton_solve not in ("auto", "condensed", "riccati"):
            raise ValueError(f"TrackingMPC: newton_solve must be 'auto', 'condensed' or "
                             f"'riccati', got {newton_solve!r}")
        if line_search not in ("closed-loop", "open-loop"):
            raise ValueError(f"TrackingMPC: line_search must be 'closed-loop' or 'open-loop', "
                             f"got {line_search!r}")
        if warm_start not in ("arcs", "reference-lqr"):
            raise ValueError(f"TrackingMPC: warm_start must be 'arcs' or 'reference-lqr', "
                             f"got {warm_start!r}")
        if solver == "compiled" and compiled_model(model) is None:
            raise ValueError(f"TrackingMPC: solver='compiled' solves DubinsCar and "
                             f"KinematicBicycle, got {type(model).__name__}")
        if not isinstance(compile, bool):
            raise ValueError(f"TrackingMPC: compile must be True or False, got {compile!r}")
        if compile and solver != "batched":
            raise ValueError(f"TrackingMPC: compile=True compiles the batched solver's "
                             f"linearisation, got solver={solver!r}")
        if isinstance(max_iterations, bool) or not isinstance(max_iterations, numbers.Integral) \
                or not 1 <= max_iterations <= _MAX_ITERATIONS:
            fail("TrackingMPC", f"max_iterations must be an integer in [1, {_MAX_ITERATIONS}], "
                                f"got {max_iterations!r}")
        if not (_real(tolerance) is not None and tolerance >= 0):
            fail("TrackingMPC", f"tolerance must be a non-negative number of input units, "
                                f"got {tolerance!r}")
        self.model, self.dt, self.solver, self.hessian = model, float(dt), solver, hessian
        self.line_search, self.warm_start, self.newton_solve = line_search, warm_start, newton_solve
        self.max_iterations, self.tolerance = int(max_iterations), float(tolerance)
        self.compile = compile
        self._compiled_linearise = None  # built at the first solve that needs it
        self.register_buffer("Q", _as_weight(Q, 3, "Q"))
        self.register_buffer("R", _as_weight(R, 2, "R"))
        self.register_buffer("Q_terminal", self.Q.clone() if Q_terminal is None
                             else _as_weight(Q_terminal, 3, "Q_terminal"))
        if torch.linalg.eigvalsh(self.R).min() <= 0:
            raise ValueError("TrackingMPC: R must be positive definite")
        self.system = VehicleSystem(model, dt)

    def tracking_cost(self, states, inputs, reference) -> torch.Tensor:
        """Eq. 2 for states (..., T+1, 3), inputs (..., T, 2): cost (...)."""
        e = _tracking_error(states, reference)
        stage = ((e[..., :-1, :] @ self.Q.to(e)) * e[..., :-1, :]).sum((-1, -2))
        terminal = ((e[..., -1, :] @ self.Q_terminal.to(e)) * e[..., -1, :]).sum(-1)
        effort = ((inputs @ self.R.to(e)) * inputs).sum((-1, -2))
        return stage + terminal + effort

    def forward(self, reference: torch.Tensor, x_init: torch.Tensor | None = None,
                u_init: torch.Tensor | None = None) -> MpcSolution:
        """Solves the MPC for each reference.

        Args:
            reference: (B, T+1, 3) poses (x, y, yaw) at times ``t * dt``,
                usually in the robot frame at the planning instant; B = 0
                gives empty results.
            x_init: (B, 3) or (3,) initial state; default zeros.
            u_init: optional (B, T, 2) initial inputs; default the
                ``warm_start``.

        Returns:
            :class:`MpcSolution`; ``states`` and ``inputs`` carry gradients to
            ``reference``.
        """
        start = u_init is None and self.warm_start == "reference-lqr"
        reference, x_init, u_init = self._check(reference, x_init, u_init)
        if reference.shape[0] == 0:
            return _empty_solution(reference)
        if self.solver == "pypose":
            if start:
                with torch.no_grad():
                    u_init = self._reference_start(reference, x_init, u_init)
            solution = self._solve_pypose(reference, x_init, u_init)
        elif not (torch.is_grad_enabled() and reference.requires_grad):
            with torch.no_grad():
                solution = MpcSolution(*self._solve_batched(reference, x_init, u_init, start,
                                                            need_gradient=False)[:5])
        else:
            solution = MpcSolution(*_ImplicitMPC.apply(reference, x_init, u_init, start, self))
        if not all(torch.isfinite(value).all() for value in solution[:3]):
            raise ValueError("TrackingMPC: the solution overflows "
                             f"{reference.dtype}; the reference, weights or dt are too large")
        return solution

    def _check(self, reference, x_init, u_init):
        if not torch.is_tensor(reference) or reference.ndim != 3 \
                or reference.shape[-1] != 3 or reference.shape[1] < 2:
            shape = tuple(reference.shape) if torch.is_tensor(reference) else type(reference)
            raise ValueError("TrackingMPC: reference must be a tensor of shape (B, T+1, 3) "
                             f"with T >= 1, got {shape}")
        if not reference.is_floating_point():
            raise ValueError(f"TrackingMPC: reference must be floating point, got "
                             f"{reference.dtype}")
        if reference.dtype not in _DTYPES:
            raise ValueError(f"TrackingMPC: reference must be float32 or float64, got "
                             f"{reference.dtype} (half precision cannot hold the cost)")
        if not torch.isfinite(reference).all():
            raise ValueError("TrackingMPC: reference contains NaN or inf")
        if _largest(reference) > MAX_REFERENCE:
            raise ValueError(f"TrackingMPC: reference values must lie within "
                             f"+-{MAX_REFERENCE:g} (m, rad), got {_largest(reference):g}")
        largest = torch.finfo(reference.dtype).max  # the solvers compute in this dtype
        for name, weight in (("Q", self.Q), ("R", self.R), ("Q_terminal", self.Q_terminal)):
            if _largest(weight) > largest:
                fail("TrackingMPC", f"{name}'s entries must lie within +-{largest:g} for "
                                    f"{reference.dtype} references, got {_largest(weight):g}")
        B, T = reference.shape[0], reference.shape[1] - 1
        if x_init is None:
            x_init = reference.new_zeros(B, 3)
        else:
            try:
                x_init = torch.as_tensor(x_init).to(reference)
            except (TypeError, ValueError, RuntimeError):
                raise ValueError(f"TrackingMPC: x_init must be a tensor of shape (3,) or "
                                 f"({B}, 3), got {type(x_init).__name__}") from None
        if x_init.shape == (3,):
            x_init = x_init.expand(B, 3)
        if x_init.shape != (B, 3) or not torch.isfinite(x_init).all() \
                or _largest(x_init) > MAX_REFERENCE:
            raise ValueError(f"TrackingMPC: x_init must be finite with shape (3,) or "
                             f"({B}, 3) and values within +-{MAX_REFERENCE:g}, got "
                             f"{tuple(x_init.shape)}")
        if u_init is None:
            with torch.no_grad():
                u_init = warm_start_inputs(self.model, reference.detach(), self.dt)
        elif not (torch.is_tensor(u_init) and u_init.is_floating_point()) \
                or u_init.shape != (B, T, 2) or not torch.isfinite(u_init).all() \
                or _largest(u_init) > _MAX_VALUE:
            shape = tuple(u_init.shape) if torch.is_tensor(u_init) else type(u_init).__name__
            raise ValueError(f"TrackingMPC: u_init must be finite with shape ({B}, {T}, 2) "
                             f"and values within +-{_MAX_VALUE:g}, got {shape}")
        # (a copy: the solver updates its inputs in place)
        return reference, x_init.detach(), u_init.detach().to(reference, copy=True)

    def _uses_riccati(self, B, T):
        """Whether a solve of B samples over T steps takes Riccati steps."""
        if self.solver == "compiled":
            return True
        if self.newton_solve == "auto":
            return B * T * T >= _RICCATI_MIN_WORK
        return self.newton_solve == "riccati"

    def _step(self, reference, x_init, u, damping, riccati):
        """The damped Newton step about inputs ``u`` (b, T, 2), by
        :meth:`_riccati_step` or :meth:`_condensed_step`: ``(x, g, du, dx,
        record, undamped)``, ``dx`` None where the line search does not need
        it."""
        if riccati:
            return self._riccati_step(reference, x_init, u, damping)
        return self._condensed_step(reference, x_init, u, damping)

    def _condensed_step(self, reference, x_init, u, damping):
        """The step by Cholesky of the condensed (2T x 2T) system.

        Returns:
            ``(x, g, du, dx, record)``: the rollout (b, T+1, 3), gradient
            (b, 2T), step (b, T, 2), its linearised state change (b, T+1, 3)
            (closed-loop line search only, else None), ``(factor, S)``: the
            Cholesky factor (b, 2T, 2T) and the rollout Jacobian S
            (b, T+1, 3, T, 2), for :meth:`_implicit_gradient`, and a function
            of a (b,) mask giving that record for the undamped Hessian.
        """
        b, T = u.shape[:2]
        identity = torch.eye(2 * T, dtype=u.dtype, device=u.device)
        R = torch.kron(identity[:T, :T], self.R.to(u))
        x, S, g, H_gauss_newton, H = self._linearisation(reference, x_init, u, R)
        factor = _factor(H, H_gauss_newton, damping[:, None, None] * identity)
        du = -torch.cholesky_solve(g.unsqueeze(-1), factor).view(b, T, 2)
        dx = None
        if self.line_search == "closed-loop":
            dx = (S.view(b, T + 1, 3, 2 * T) @ du.view(b, 1, 2 * T, 1)).squeeze(-1)
        return x, g, du, dx, (factor, S), \
            lambda keep: (_factor(H[keep], H_gauss_newton[keep], 0.0), S[keep])

    def _linearisation(self, *args):
        """:meth:`_linearise`, through ``torch.compile`` with ``compile``; a
        compilation that fails warns and leaves this instance eager."""
        if not self.compile:
            return self._linearise(*args)
        if self._compiled_linearise is None:
            self._compiled_linearise = torch.compile(self._linearise, dynamic=True)
        try:
            with warnings.catch_warnings():
                # the cached masks of ikap_drake.kinematics depend on shapes only
                warnings.filterwarnings("ignore", "Dynamo detected a call to a "
                                        "`functools.lru_cache`", UserWarning)
                return self._compiled_linearise(*args)
        except torch._dynamo.exc.BackendCompilerFailed as error:
            warnings.warn(f"TrackingMPC(compile=True): torch.compile failed ({error}); "
                          f"solving eagerly", RuntimeWarning, stacklevel=2)
            self.compile = False
            return self._linearise(*args)

    def __getstate__(self):
        """Copies and pickles leave the compiled function behind."""
        state = dict(super().__getstate__())
        state["_compiled_linearise"] = None
        return state

    def _linearise(self, reference, x_init, u, R):
        """Newton system about inputs ``u`` (B, T, 2), with ``R`` the input
        weight of all steps (2T, 2T). Returns the rollout, its Jacobian S
        (B, T+1, 3, T, 2), the gradient g (B, 2T), the Gauss-Newton Hessian
        and the exact one (the same tensor with ``hessian="gauss-newton"``),
        (B, 2T, 2T) each; g and the Hessians are halved."""
        B, T = u.shape[:2]
        rollout = self.model.linearize_rollout(x_init, u, self.dt,
                                               second_order=self.hessian == "newton")
        x, S = rollout.X, rollout.S
        S_flat = S[:, 1:].reshape(B, T, 3, 2 * T)
        weights = self._state_weights(T, u)
        QS = (weights @ S_flat).view(B, 3 * T, 2 * T)
        e = _tracking_error(x[:, 1:], reference[:, 1:])
        H = torch.baddbmm(R, S_flat.view(B, 3 * T, 2 * T).mT, QS)
        g = (e.reshape(B, 1, 3 * T) @ QS).squeeze(1) + u.reshape(B, 2 * T) @ R
        if self.hessian == "gauss-newton":
            return x, S, g, H, H
        costate = torch.cat((torch.zeros_like(e[:, :1]),
                             (weights @ e.unsqueeze(-1)).squeeze(-1)), dim=1)
        return x, S, g, H, H + rollout.weighted_hessian(costate)

    def _riccati_step(self, reference, x_init, u, damping):
        r"""The damped Newton (or Gauss-Newton) step about inputs ``u`` (b, T, 2)
        by a Riccati recursion over time: the same step as the condensed
        system, in work and memory that grow as T.

        The costates :math:`\boldsymbol{\lambda}_t = \mathbf{Q}_t\tilde{\mathbf{x}}_t
        + \mathbf{A}_t^\top\boldsymbol{\lambda}_{t+1}` give the (halved)
        gradient :math:`\mathbf{g}_t = \mathbf{R}\mathbf{u}_t +
        \mathbf{B}_t^\top\boldsymbol{\lambda}_{t+1}` and the stage Hessians of
        the Lagrangian (the dynamics curvature weighted by
        :math:`\boldsymbol{\lambda}_{t+1}`, dropped with Gauss-Newton); the LQR
        backward pass in homogeneous coordinates :math:`(\delta\mathbf{x}, 1)`
        yields the gains :math:`[\mathbf{K}_t\,|\,\mathbf{k}_t]`, whose
        forward pass from :math:`\delta\mathbf{x}_0 = 0` is the step (Dunn and
        Bertsekas 1989). The reduced Hessian is positive definite exactly where
        every :math:`\mathbf{Q}_{uu,t}` is; samples where one is not step with
        Gauss-Newton.

        Returns:
            ``(x, g, du, dx, record)``: the rollout (b, T+1, 3), gradient
            (b, 2T), step (b, T, 2), its linearised state change (b, T+1, 3),
            ``(A, B, K, Q_uu^-1)`` (b, T, ...) for :meth:`_implicit_gradient`,
            and a function of a (b,) mask giving that record undamped.
        """
        b, T = u.shape[:2]
        lin = self.model.linearize_steps(x_init, u, self.dt,
                                         second_order=self.hessian == "newton")
        x, A, B = lin.X, lin.A, lin.B
        weights = self._state_weights(T, u)
        qe = (weights @ _tracking_error(x[:, 1:], reference[:, 1:]).unsqueeze(-1)).squeeze(-1)
        # costates lambda_{t+1} for t = 0..T-1, by suffix sums: A_t is the
        # identity but for its heading column (-dy_t, dx_t, 1)
        costate_p = _suffix_sum(qe[..., :2])
        swing = (A[:, :, :2, 2] * costate_p).sum(-1)
        costate_yaw = _suffix_sum(qe[..., 2]) + torch.cat(
            (_suffix_sum(swing[:, 1:]), swing.new_zeros(b, 1)), 1)
        costates = torch.cat((costate_p, costate_yaw.unsqueeze(-1)), -1)
        R = self.R.to(u)
        g = u @ R + (B.mT @ costates.unsqueeze(-1)).squeeze(-1)
        # stage blocks in (dx, 1, du): [[L_xx, 0, L_xu], [0, 0, g^T], [L_ux, g, L_uu]]
        stage = u.new_zeros(b, T, 6, 6)
        stage[:, 1:, :3, :3] = weights[:-1]
        stage[:, :, 4:, 3] = g
        stage[:, :, 4:, 4:] = R
        stage[:, :, 3, 4:] = g
        dynamics = u.new_zeros(b, T, 4, 6)  # (dx, 1)_{t+1} = dynamics_t (dx, 1, du)_t
        dynamics[:, :, :3, :3], dynamics[:, :, 3, 3], dynamics[:, :, :3, 4:] = A, 1.0, B
        terminal = self.Q_terminal.to(u)
        curved = None
        if self.hessian == "newton":
            xx, ux, uu = lin.curvature(costates)
            curved = stage.clone()
            curved[:, :, 2, 2] += xx
            curved[:, :, 4:, 2] = curved[:, :, 2, 4:] = ux
            curved[:, :, 4:, 4:] += uu
        gains, inverses = _riccati_gains(stage, curved, dynamics, terminal, damping)

        def undamped(keep):
            gains, inverses = _riccati_gains(stage[keep], None if curved is None else curved[keep],
                                             dynamics[keep], terminal, None)
            return A[keep], B[keep], gains[..., :3], inverses

        state = u.new_zeros(b, 4, 1)
        state[:, 3] = 1.0
        du, dx = [], [state]
        for K, D in zip(gains.unbind(1), dynamics.unbind(1)):
            du.append(K @ state)
            state = D @ torch.cat((state, du[-1]), 1)
            dx.append(state)
        du = torch.stack(du, 1).view(b, T, 2)
        dx = torch.stack(dx, 1)[:, :, :3, 0]
        return x, g.reshape(b, 2 * T), du, dx, (A, B, gains[..., :3], inverses), undamped

    def _state_weights(self, T, like):
        """Q_t for t = 1..T: (T, 3, 3)."""
        return torch.cat((self.Q.expand(T - 1, 3, 3), self.Q_terminal[None])).to(like)

    def _solve_batched(self, reference, x_init, u, start, need_gradient=True):
        """Damped Newton (or Gauss-Newton) from ``u`` (improved by
        :meth:`_reference_start` with ``start``) with a line search over
        :data:`_LINE_SEARCH_STEPS` (closed-loop: :data:`_CLOSED_LOOP_STEPS`)
        and per-sample convergence; converged
        samples leave the batch. Returns the solution, per-sample status, and
        the record of the undamped step at the solution (see :meth:`_step`)
        for the backward pass; without ``need_gradient`` no record (None), and
        the samples that reach the iteration cap are not linearised again."""
        if self.solver == "compiled":
            return self._solve_compiled(reference, x_init, u, start, need_gradient)
        with _trusted():  # inputs checked in forward; overflow is handled here
            if start:
                u = self._reference_start(reference, x_init, u)
            return self._newton(reference, x_init, u, need_gradient)

    def _solve_compiled(self, reference, x_init, u, start, need_gradient):
        """:meth:`_newton` with Riccati steps (from :meth:`_reference_start`
        with ``start``), by :func:`ikap_drake._compiled_mpc.solve` in float64."""
        B, T = u.shape[:2]
        kind, parameters = compiled_model(self.model)
        closed_loop = self.line_search == "closed-loop"

        def array(tensor):
            return np.ascontiguousarray(tensor.detach().cpu().numpy(), dtype=np.float64)

        u_solved = array(u)
        states, cost, converged, iterations, *record = _compiled_mpc.solve(
            kind, parameters, array(reference), array(x_init), u_solved, array(self.Q),
            array(self.Q_terminal), array(self.R), self.dt, self.hessian == "newton",
            self.max_iterations, self.tolerance, _COST_ROUNDING * torch.finfo(reference.dtype).eps,
            _DAMPING_CONVERGED, _DAMPING_MAX,
            np.asarray(_CLOSED_LOOP_STEPS if closed_loop else _LINE_SEARCH_STEPS), closed_loop,
            _CLOSED_LOOP_ACCEPT if closed_loop else math.inf,
            np.asarray(_START_STEPS if start else (), dtype=np.float64), need_gradient,
            threads=torch.get_num_threads())
        if need_gradient:  # the record of _riccati_step: A, B, K, Q_uu^-1
            A, G, gains, inverses = (torch.from_numpy(value).to(reference) for value in record)
            record = A, G, gains[..., :3], inverses
        device = reference.device
        return (torch.from_numpy(states).to(reference), torch.from_numpy(u_solved).to(reference),
                torch.from_numpy(cost).to(reference), torch.from_numpy(converged).to(device),
                torch.from_numpy(iterations).to(device), record if need_gradient else None)

    def _reference_lqr(self, reference, x_init, u):
        r"""The Gauss-Newton LQR step of the multiple-shooting problem about
        the nominal states :math:`\bar{\mathbf{x}}_0 = \mathbf{x}_{\text{init}}`
        (B, 3), :math:`\bar{\mathbf{x}}_t = \mathbf{x}^{\text{ref}}_t` for t >= 1
        (so the state costs' gradients vanish) and the inputs ``u`` (B, T, 2),
        whose dynamics gaps :math:`\mathbf{c}_t = \mathbf{F}(\bar{\mathbf{x}}_t,
        \mathbf{u}_t) - \bar{\mathbf{x}}_{t+1}` (heading wrapped) enter the
        recursion as affine terms: :math:`\delta\mathbf{x}_{t+1} =
        \mathbf{A}_t\delta\mathbf{x}_t + \mathbf{B}_t\delta\mathbf{u}_t +
        \mathbf{c}_t`. Returns the nominal states (B, T+1, 3), the gaps (B, T, 3),
        the Jacobians A (B, T, 3, 3), B (B, T, 3, 2) and the gains
        :math:`[\mathbf{K}_t|\mathbf{k}_t]` (B, T, 2, 4), with
        :math:`\delta\mathbf{u}_t = \mathbf{K}_t\delta\mathbf{x}_t + \mathbf{k}_t`."""
        B, T = u.shape[:2]
        nominal = torch.cat((x_init[:, None], reference[:, 1:]), 1)
        following, A, G = self.model.step_and_jacobians(nominal[:, :-1], u, self.dt)
        gaps = _tracking_error(following, nominal[:, 1:])
        R = self.R.to(u)
        stage = u.new_zeros(B, T, 6, 6)  # over (dx, 1, du), as _riccati_step's
        stage[:, 1:, :3, :3] = self._state_weights(T, u)[:-1]
        stage[:, :, 4:, 3] = stage[:, :, 3, 4:] = u @ R
        stage[:, :, 4:, 4:] = R
        dynamics = u.new_zeros(B, T, 4, 6)
        dynamics[:, :, :3, :3], dynamics[:, :, :3, 4:], dynamics[:, :, 3, 3] = A, G, 1.0
        dynamics[:, :, :3, 3] = gaps
        gains = _riccati_backward(stage, dynamics, self.Q_terminal.to(u))[0]
        return nominal, gaps, A, G, gains

    def _reference_start(self, reference, x_init, u):
        r"""The first iterate of ``warm_start="reference-lqr"``: the step of
        :meth:`_reference_lqr` applied in closed loop from x_init, so the gaps
        close: the inputs :math:`\mathbf{u}_t + a\mathbf{k}_t +
        \mathbf{K}_t(\mathbf{x}'_t - \bar{\mathbf{x}}_t)` (the deviation's
        heading wrapped) for each a in :data:`_START_STEPS`. Returns (B, T, 2),
        per sample, the cheapest of those and ``u``."""
        B, T = u.shape[:2]
        nominal, *_, gains = self._reference_lqr(reference, x_init, u)
        steps = torch.tensor(_START_STEPS).to(u).view(-1, 1, 1)
        state = x_init.expand(steps.shape[0], B, 3)
        states, inputs = [state], []
        for t in range(T):
            deviation = _tracking_error(state, nominal[:, t])
            inputs.append(u[:, t] + steps * gains[:, t, :, 3]
                          + (gains[:, t, :, :3] @ deviation.unsqueeze(-1)).squeeze(-1))
            state = self.model.step(state, inputs[-1], self.dt)
            states.append(state)
        candidates = torch.cat((torch.stack(inputs, -2), u[None]))  # (L+1, B, T, 2)
        rollouts = torch.cat((torch.stack(states, -2),
                              self.model.rollout(x_init, u, self.dt)[None]))
        costs = self.tracking_cost(rollouts, candidates, reference)
        best = torch.where(torch.isfinite(costs), costs, torch.inf).min(0)[1]
        best = torch.where(torch.isfinite(costs).any(0), best, steps.shape[0])  # else u
        return candidates[best, torch.arange(B)]

    def _gains(self, x, u):
        """Feedback gains K (B, T, 2, 3) of the Gauss-Newton LQR about the
        rollout ``x`` (B, T+1, 3) of inputs ``u`` (B, T, 2): the Riccati
        recursion, batched, with a loop over time."""
        _, A, G = self.model.step_and_jacobians(x[:, :-1], u, self.dt)
        Q, R = self.Q.to(u), self.R.to(u)
        P = self.Q_terminal.to(u).expand(u.shape[0], 3, 3)
        gains = []
        for t in range(u.shape[1] - 1, -1, -1):
            PG = P @ G[:, t]
            H_uu = R + G[:, t].mT @ PG
            H_ux = PG.mT @ A[:, t]
            # the 2x2 inverse in closed form (H_uu is positive definite, as R is)
            det = H_uu[:, 0, 0] * H_uu[:, 1, 1] - H_uu[:, 0, 1] * H_uu[:, 1, 0]
            adjugate = torch.stack((torch.stack((H_uu[:, 1, 1], -H_uu[:, 0, 1]), -1),
                                    torch.stack((-H_uu[:, 1, 0], H_uu[:, 0, 0]), -1)), -2)
            K = -(adjugate @ H_ux) / det[:, None, None]
            gains.append(K)
            P = Q + A[:, t].mT @ P @ A[:, t] + H_ux.mT @ K
        return torch.stack(gains[::-1], 1)

    def _candidates(self, x_init, x, u, du, dx, gains, steps):
        """Line-search candidates about the rollout ``x`` (b, T+1, 3) of ``u``
        (b, T, 2): for each step length a in ``steps`` (L,), the inputs
        ``u + a du + K (x' - x - a dx)`` applied in closed loop from
        ``x_init`` (b, 3), with ``dx`` (b, T+1, 3) the linearised state change
        of ``du``. Returns inputs (L, b, T, 2) and states (L, b, T+1, 3)."""
        a = steps.view(-1, 1, 1)
        state = x_init.expand(steps.shape[0], -1, -1)
        states, inputs = [state], []
        for t in range(u.shape[1]):
            deviation = state - x[:, t] - a * dx[:, t]
            inputs.append(u[:, t] + a * du[:, t]
                          + (gains[:, t] @ deviation.unsqueeze(-1)).squeeze(-1))
            state = self.model.step(state, inputs[-1], self.dt)
            states.append(state)
        return torch.stack(inputs, -2), torch.stack(states, -2)

    def _newton(self, reference, x_init, u, need_gradient):
        B, T = u.shape[:2]
        cost = self.tracking_cost(self.model.rollout(x_init, u, self.dt), u, reference)
        wild = ~torch.isfinite(cost)
        if wild.any():  # a warm start that overflows: start those from rest
            u = torch.where(wild[:, None, None], torch.zeros_like(u), u)
            cost = self.tracking_cost(self.model.rollout(x_init, u, self.dt), u, reference)
        states = u.new_empty(B, T + 1, 3)
        records = None  # per sample, what the gradient needs (see _step)
        converged = torch.zeros(B, dtype=torch.bool, device=u.device)
        iterations = torch.zeros(B, dtype=torch.long, device=u.device)
        damping = torch.zeros_like(cost)
        stalled = torch.zeros(B, dtype=torch.bool, device=u.device)
        lengths = _CLOSED_LOOP_STEPS if self.line_search == "closed-loop" else _LINE_SEARCH_STEPS
        steps, full = torch.tensor(lengths).to(u), lengths.index(1.0)
        riccati = self._uses_riccati(B, T)
        index = torch.arange(B, device=u.device)  # samples still iterating
        for iteration in range(self.max_iterations + 1):
            if iteration == self.max_iterations and not need_gradient:
                states[index] = self.model.rollout(x_init[index], u[index], self.dt)
                break
            ref, u_i, mu = reference[index], u[index], damping[index]
            x, g, du, dx, record, undamped = self._step(ref, x_init[index], u_i, mu, riccati)
            decrease = -(g * du.view(-1, 2 * T)).sum(-1)
            small = (du.abs().amax((-1, -2)) <= self.tolerance) & (mu <= _DAMPING_CONVERGED)
            done = small | stalled[index] | (iteration == self.max_iterations)
            if done.any():
                finished = index[done]
                converged[finished] = small[done]
                states[finished] = x[done]
                if need_gradient:
                    if records is None:
                        records = [value.new_empty((B,) + value.shape[1:]) for value in record]
                    for stored, value in zip(records, record):
                        stored[finished] = value[done]
                    damped = done & (mu > 0)  # their gradient needs the undamped step
                    if damped.any():
                        for stored, value in zip(records, undamped(damped)):
                            stored[index[damped]] = value
                index, ref, u_i, du = index[~done], ref[~done], u_i[~done], du[~done]
                x, decrease = x[~done], decrease[~done]
                dx = dx[~done] if dx is not None else None
                if index.numel() == 0:
                    break
            if self.line_search == "closed-loop":
                candidates, rollouts = self._candidates(x_init[index], x, u_i, du, dx,
                                                        self._gains(x, u_i), steps)
            else:
                candidates = u_i + steps.view(-1, 1, 1, 1) * du  # (L, b, T, 2)
                rollouts = self.model.rollout(x_init[index], candidates, self.dt)
            costs = self.tracking_cost(rollouts, candidates, ref)  # (L, b)
            best_cost, best = torch.where(torch.isfinite(costs), costs, torch.inf).min(0)
            if self.line_search == "closed-loop":  # a full step the model predicts
                drop = cost[index] - costs[full]
                good = (drop > 0) & (drop >= _CLOSED_LOOP_ACCEPT * 0.5 * decrease)
                best = torch.where(good, full, best)
                best_cost = torch.where(good, costs[full], best_cost)
            rounding = _COST_ROUNDING * torch.finfo(u.dtype).eps * cost[index].abs()
            unresolved = (decrease <= rounding) & (costs[full] <= cost[index] + rounding)
            improved = best_cost < cost[index]
            best = torch.where(unresolved & ~improved, full, best)
            best_cost = torch.where(unresolved & ~improved, costs[full], best_cost)
            improved |= unresolved
            u[index] = torch.where(improved[:, None, None],
                                   candidates[best, torch.arange(index.numel())], u_i)
            cost[index] = torch.where(improved, best_cost, cost[index])
            iterations[index] += improved
            # Long steps relax the damping; short or failed ones stiffen it,
            # and a sample that fails even when fully damped has stalled.
            mu = damping[index]
            mu = torch.where(improved & (steps[best] >= 0.5), mu / 10, (10 * mu).clamp_min(1e-3))
            damping[index] = torch.where(mu < 1e-6, 0.0, mu)
            stalled[index] = ~improved & (mu > _DAMPING_MAX)
        return states, u, cost, converged, iterations, records

    def _implicit_gradient(self, record, grad_states, grad_inputs, riccati: bool):
        r"""The reference's gradient (B, T+1, 3) from the solution's,
        :math:`\mathbf{Q}_t\mathbf{S}_t\mathbf{z}` with :math:`\mathbf{H}
        \mathbf{z} = \mathbf{w} = \nabla_{\mathbf{u}}\ell +
        \sum_t\mathbf{S}_t^\top\nabla_{\mathbf{x}_t}\ell`, for a record of
        :meth:`_step` at the solution (a Riccati one where ``riccati``)."""
        batch, T = grad_inputs.shape[:2]
        weights = self._state_weights(T, grad_inputs)
        change = (self._riccati_state_change if riccati else self._condensed_state_change)(
            record, grad_states, grad_inputs)
        return torch.cat((torch.zeros_like(grad_states[:, :1]),
                          (weights @ change.unsqueeze(-1)).squeeze(-1)), dim=1)

    @staticmethod
    def _condensed_state_change(record, grad_states, grad_inputs):
        """S_t z (B, T, 3) for t = 1..T, z by the Cholesky factor of H."""
        factor, S = record
        batch, T = grad_inputs.shape[:2]
        w = grad_inputs.reshape(batch, 2 * T) + torch.einsum(
            "btic,bti->bc", S.reshape(batch, T + 1, 3, 2 * T), grad_states)
        z = torch.cholesky_solve(w.unsqueeze(-1), factor)
        return (S[:, 1:].reshape(batch, T, 3, 2 * T) @ z.unsqueeze(1)).squeeze(-1)

    @staticmethod
    def _riccati_state_change(record, grad_states, grad_inputs):
        """S_t z (B, T, 3) for t = 1..T: z is the negated step of the LQR of
        the Riccati record with linear terms w, whose states -S z come from
        its forward pass."""
        A, G, K, inverse = record
        batch, T = grad_inputs.shape[:2]
        p = grad_states[:, T].unsqueeze(-1)
        feedforward = []
        for t in range(T - 1, -1, -1):
            q_u = grad_inputs[:, t].unsqueeze(-1) + G[:, t].mT @ p
            feedforward.append(inverse[:, t] @ q_u)
            p = grad_states[:, t].unsqueeze(-1) + A[:, t].mT @ p + K[:, t].mT @ q_u
        dx, states = grad_inputs.new_zeros(batch, 3, 1), []
        for t, k in enumerate(feedforward[::-1]):
            dx = A[:, t] @ dx + G[:, t] @ (K[:, t] @ dx - k)
            states.append(dx)
        return -torch.stack(states, 1).squeeze(-1)

    def _problem(self, reference, states):
        """PyPose's ``(Q, p)`` (B, T+1, 5, 5), (B, T+1, 5) about ``states``,
        with the reference heading unwrapped to within pi of the states so the
        quadratic is exact. The extra input u_T moves nothing (its optimum is
        0): it is how a terminal cost fits PyPose's LQR."""
        B, N = reference.shape[:2]
        C = reference.new_zeros(N, 5, 5)
        C[:, :3, :3] = 2 * self.Q.to(reference)
        C[-1, :3, :3] = 2 * self.Q_terminal.to(reference)
        C[:, 3:, 3:] = 2 * self.R.to(reference)
        C = C.expand(B, N, 5, 5)
        near = states.detach() - _tracking_error(states.detach(), reference.detach())
        target = torch.cat((reference[..., :2], reference[..., 2:] + near[..., 2:]
                            - reference[..., 2:].detach(), reference.new_zeros(B, N, 2)), -1)
        return C, -(C @ target.unsqueeze(-1)).squeeze(-1)

    def _solve_pypose(self, reference, x_init, u_init):
        """:meth:`_solve_pypose_steps`; where float32 rounding makes PyPose's
        Riccati recursion lose positive definiteness, again in float64 (the
        solution is returned in the reference's dtype)."""
        try:
            return self._solve_pypose_steps(reference, x_init, u_init)
        except torch.linalg.LinAlgError:
            if reference.dtype == torch.float64:
                raise ValueError("TrackingMPC: stock PyPose LQR failed (its Riccati recursion "
                                 "is not positive definite on this reference); use "
                                 "solver='batched'") from None
        solution = self._solve_pypose(reference.double(), x_init.double(), u_init.double())
        return MpcSolution(*(value.to(reference.dtype) for value in solution[:3]),
                           *solution[3:])

    def _solve_pypose_steps(self, reference, x_init, u_init):
        """Stock pypose.module.LQR Newton steps, then PyPose's differentiable pass."""
        B, N = reference.shape[:2]
        u = torch.cat((u_init, torch.zeros_like(u_init[:, :1])), dim=1)
        iterations = torch.zeros(B, dtype=torch.long, device=reference.device)
        active = torch.ones(B, dtype=torch.bool, device=reference.device)
        with torch.no_grad():
            x = self.model.rollout(x_init, u_init, self.dt)
            for _ in range(self.max_iterations):
                lqr = pp.module.LQR(self.system, *self._problem(reference, x), N)
                x_new, u_new, _ = lqr(x_init, self.dt, u_traj=u)
                step = (u_new - u)[:, :-1].abs().amax((-1, -2))
                x = torch.where(active[:, None, None], x_new[:, :-1], x)
                u = torch.where(active[:, None, None], u_new, u)
                iterations += active
                active &= step > self.tolerance
                if not active.any():
                    break
        lqr = pp.module.LQR(self.system, *self._problem(reference, x), N)
        x, u, _ = lqr(x_init, self.dt, u_traj=u)
        x, u = x[:, :-1], u[:, :-1]
        cost = self.tracking_cost(x.detach(), u.detach(), reference.detach())
        return MpcSolution(x, u, cost, ~active, iterations)


class _ImplicitMPC(torch.autograd.Function):
    """Forward: the batched Newton solve. Backward: the implicit
    function theorem at its fixed point (see the module docstring)."""

    @staticmethod
    def forward(ctx, reference, x_init, u_init, start, mpc):
        with torch.no_grad():
            x, u, cost, converged, iterations, record = mpc._solve_batched(
                reference, x_init, u_init, start)
        ctx.save_for_backward(*record)
        ctx.mpc, ctx.riccati = mpc, mpc._uses_riccati(*u_init.shape[:2])
        ctx.mark_non_differentiable(cost, converged, iterations)
        return x, u, cost, converged, iterations

    @staticmethod
    def backward(ctx, grad_states, grad_inputs, *_):
        return ctx.mpc._implicit_gradient(ctx.saved_tensors, grad_states, grad_inputs,
                                          ctx.riccati), None, None, None, None


def stock_pypose_mpc(mpc: TrackingMPC, reference: torch.Tensor,
                     x_init: torch.Tensor | None = None, iterations: int = 10):
    """Solves ``mpc``'s problem for ONE reference (1, T+1, 3) with stock
    :class:`pypose.module.MPC` as shipped (autograd Jacobians, its own
    stepper), ``iterations`` LQR passes in all, the last with gradients.

    The heading error is not wrapped here (PyPose's cost is plain quadratic);
    use references whose headings stay within pi of the solution.

    Returns:
        ``(states (1, T+1, 3), inputs (1, T, 2))``, differentiable.
    """
    reference, x_init, u_init = mpc._check(reference, x_init, None)
    if reference.shape[0] != 1:
        raise ValueError("stock_pypose_mpc: PyPose's MPC solves one sample (B = 1); "
                         f"got B = {reference.shape[0]}")
    C, p = mpc._problem(reference, reference)
    # tol=-inf and unlimited patience: exactly `iterations` passes.
    stepper = pp.utils.ReduceToBason(steps=iterations, patience=iterations + 1,
                                     tol=-float("inf"))
    system = _StockVehicleSystem(mpc.model, mpc.dt)
    solver = pp.module.MPC(system, C, p, reference.shape[1], stepper=stepper)
    u = torch.cat((u_init, torch.zeros_like(u_init[:, :1])), dim=1)
    x, u, _ = solver(mpc.dt, x_init, u_init=u)
    return x[:, :-1], u[:, :-1]
