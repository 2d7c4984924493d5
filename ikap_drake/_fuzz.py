"""Seeded hostile inputs for the numerical entry points: the tracking MPC, the
planner and the vehicle models.

:func:`run_case` draws one case from its own generator (``seed``, ``index``),
calls one entry point and classifies what happened:

- ``ok``: every output is finite, and so is every gradient where the call is
  differentiable;
- ``rejected``: a ``ValueError`` (the documented reaction to bad input);
- ``crash``: any other exception;
- ``nonfinite``: an output holds NaN or inf;
- ``nan_gradient``: a gradient holds NaN or inf;
- ``hang``: the case took longer than ``time_limit`` seconds.

``tests/test_fuzz.py`` runs a few hundred cases and ``benchmarks/fuzz.py``
tens of thousands; a case is reproduced by its (seed, index).
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass

import numpy as np
import torch

from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import TrackingMPC, warm_start_inputs

__all__ = ["OUTCOMES", "SUBJECTS", "CaseResult", "run_case"]

SUBJECTS = ("mpc", "planner", "kinematics")
OUTCOMES = ("ok", "rejected", "crash", "nonfinite", "nan_gradient", "hang")

_SCALES = (0.0, 1e-30, 1e-3, 1.0, 1.0, 1.0, 3.0, 10.0, 100.0, 1e4, 1e6, 1e10, 1e20, 1e38)
_SPECIALS = (float("nan"), float("inf"), float("-inf"), 1e38, -3e38, 1e300)
_DTYPES = (torch.float32,) * 9 + (torch.float64,) * 4 + (torch.float16, torch.bfloat16,
                                                         torch.int64)
_JUNK = (None, "abc", [1.0, 2.0], 3.0)


@dataclass
class CaseResult:
    """What one case did: its subject, outcome, wall time and, for a crash,
    non-finite output or gradient, a one-line description."""

    subject: str
    outcome: str
    seconds: float
    detail: str = ""


def _pick(rng, options):
    return options[rng.integers(len(options))]


def _hostile(rng, shape, scale=None, dtype=None, corrupt=0.15):
    """A tensor of ``shape``: random values times a scale from the pool, now
    and then with a special value, another dtype or garbage instead."""
    if rng.random() < 0.03:
        return _pick(rng, _JUNK)
    scale = _pick(rng, _SCALES) if scale is None else scale
    values = rng.standard_normal(shape) * scale
    if rng.random() < corrupt and values.size:
        values.flat[rng.integers(values.size)] = _pick(rng, _SPECIALS)
    dtype = _pick(rng, _DTYPES) if dtype is None else dtype
    with np.errstate(over="ignore", invalid="ignore"):
        tensor = torch.from_numpy(values)
        return tensor.to(dtype) if dtype.is_floating_point else tensor.clamp(-1e9, 1e9).to(dtype)


def _finite(*tensors) -> bool:
    return all(torch.isfinite(t).all() for t in tensors if torch.is_tensor(t))


def _model(rng):
    radius = _pick(rng, (None, 0.3, 1.0, 1.46, 5.0))
    speed = _pick(rng, (None, None, 2.0))
    if rng.random() < 0.5:
        return DubinsCar(turning_radius=radius, max_speed=speed)
    return KinematicBicycle.from_turning_radius(radius or 1.46,
                                                wheelbase=_pick(rng, (0.3, 0.5, 2.0)),
                                                max_speed=speed)


def _reference(rng, B, T, dtype):
    """A plausible reference shape (arc, line, goal behind, zig-zag, at rest),
    then scaled and perhaps corrupted."""
    t = np.arange(T + 1)[:, None] * 0.1 * np.ones((1, B))
    kind = rng.integers(5)
    if kind == 0:  # arcs
        radius = rng.uniform(0.2, 10, B) * rng.choice([-1, 1], B)
        yaw = rng.uniform(0.3, 3, B) * t / radius
        poses = np.stack((radius * np.sin(yaw), radius * (1 - np.cos(yaw)), yaw), -1)
    elif kind == 1:  # lines to a goal anywhere, behind the robot included
        goal = rng.uniform(-10, 10, (B, 2))
        s = t / t[-1]
        heading = np.arctan2(goal[:, 1], goal[:, 0])
        poses = np.stack((s * goal[:, 0], s * goal[:, 1], s * 0 + heading), -1)
    elif kind == 2:  # zig-zag
        poses = np.stack((2 * t, 1.5 * np.sign(np.sin(12 * t)), 12 * np.cos(12 * t)), -1)
    elif kind == 3:
        poses = rng.standard_normal((T + 1, B, 3)).cumsum(0)
    else:
        poses = np.zeros((T + 1, B, 3))
    poses = poses.transpose(1, 0, 2) * _pick(rng, _SCALES[3:])
    if rng.random() < 0.1:
        poses.flat[rng.integers(poses.size)] = _pick(rng, _SPECIALS)
    with np.errstate(over="ignore", invalid="ignore"):
        return torch.from_numpy(poses).to(dtype)


def _mpc_case(rng):
    model = _model(rng)
    pypose = rng.random() < 0.15
    mpc = TrackingMPC(model, dt=0.1, max_iterations=int(rng.integers(1, 6 if pypose else 25)),
                      solver="pypose" if pypose else _pick(rng, ("batched", "compiled")),
                      hessian=_pick(rng, ("newton", "gauss-newton")),
                      newton_solve=_pick(rng, ("auto", "condensed", "riccati")),
                      line_search=_pick(rng, ("open-loop", "closed-loop")),
                      warm_start=_pick(rng, ("arcs", "reference-lqr")))
    B, T = int(rng.integers(1, 5)), int(rng.integers(1, 12 if pypose else 31))
    dtype = _pick(rng, _DTYPES)
    if rng.random() < 0.05:
        reference = _hostile(rng, _pick(rng, ((B, T + 1, 2), (B, T + 1), (B, 1, 3))))
    else:
        reference = _reference(rng, B, T, dtype)
    x_init = u_init = None
    if rng.random() < 0.2:
        x_init = _hostile(rng, _pick(rng, ((3,), (B, 3))), dtype=torch.float32)
    if rng.random() < 0.2 and torch.is_tensor(reference) and reference.shape == (B, T + 1, 3) \
            and reference.dtype in (torch.float32, torch.float64) and _finite(reference):
        u_init = warm_start_inputs(model, reference, 0.1) * _pick(rng, _SCALES)
    elif rng.random() < 0.05:
        u_init = _hostile(rng, (B, T, 2))
    grad = rng.random() < 0.5 and torch.is_tensor(reference) and reference.is_floating_point()
    if grad:
        reference = reference.clone().requires_grad_()
    solution = mpc(reference, x_init=x_init, u_init=u_init)
    outputs = (solution.states, solution.inputs, solution.cost)
    if not _finite(*outputs):
        return "nonfinite", f"{model}, B {B}, T {T}, solver {mpc.solver}"
    if grad:
        weights = torch.from_numpy(rng.standard_normal(tuple(solution.states.shape)))
        (solution.states * weights.to(solution.states)).sum().backward()
        if not _finite(reference.grad):
            return "nan_gradient", f"{model}, B {B}, T {T}, hessian {mpc.hessian}"
    return "ok", ""


_PLANNERS = {}


def _planner():
    if "cpu" not in _PLANNERS:
        from ikap_drake.planning import Planner, PlannerNetwork, preset

        with torch.random.fork_rng():
            torch.manual_seed(0)
            _PLANNERS["cpu"] = Planner(PlannerNetwork(preset("cpu")))
    return _PLANNERS["cpu"]


def _planner_case(rng):
    planner = _planner()
    B = int(rng.integers(1, 3))
    H = int(_pick(rng, (0, 1, 3, 17, 45, 90, 90, 90, 91, 360)))
    W = int(_pick(rng, (0, 1, 5, 31, 80, 160, 160, 160, 161, 640)))
    shape = _pick(rng, ((B, H, W),) * 4 + ((B, 1, H, W),) * 4 + ((B, 2, H, W), (H, W)))
    depth = _hostile(rng, shape, scale=_pick(rng, (1.0, 4.0, 4.0, 20.0, 1e38)))
    if torch.is_tensor(depth) and depth.is_floating_point() and depth.numel():
        depth = depth.abs()
        holes = torch.from_numpy(rng.random(tuple(depth.shape)) < 0.1)
        depth[holes] = _pick(rng, (0.0, float("inf"), float("nan"), -1.0))
    goal = _hostile(rng, _pick(rng, ((B, 2),) * 8 + ((B, 3), (B + 1, 2))),
                    scale=_pick(rng, (1.0, 3.0, 5.0, 5.0, 10.0, 10.0, 100.0, 1e4, 1e38)))
    # (plan() converts its arguments with torch.as_tensor, so only tensors go there)
    if rng.random() < 0.5 and torch.is_tensor(depth) and torch.is_tensor(goal):
        result = planner.plan(depth, goal)
        if not _finite(*result):
            return "nonfinite", f"plan, depth {tuple(shape)}"
        return "ok", ""
    planner.zero_grad(set_to_none=True)
    result = planner(depth, goal)
    if not _finite(*result):
        return "nonfinite", f"forward, depth {tuple(shape)}"
    (result.reference.sum() + result.collision_logit.sum()).backward()
    if not _finite(*(p.grad for p in planner.parameters() if p.grad is not None)):
        return "nan_gradient", f"forward, depth {tuple(shape)}"
    return "ok", ""


_CONSTRUCTOR_VALUES = (None, "1.0", float("nan"), float("inf"), -1.0, 0.0, 1e-300, 1e300,
                       True, [1.0], 0.5, 1.46)


def _kinematics_case(rng):
    if rng.random() < 0.15:
        value = _pick(rng, _CONSTRUCTOR_VALUES)
        if rng.random() < 0.5:
            model = DubinsCar(turning_radius=value, max_speed=_pick(rng, (None, value)))
        else:
            model = KinematicBicycle(wheelbase=value, max_steering=_pick(rng, (0.3, value)))
    else:
        model = _model(rng)
    lead = _pick(rng, ((), (4,), (2, 3)))
    T = int(rng.integers(1, 8))
    method = _pick(rng, ("step", "step_and_jacobians", "rollout", "linearize_rollout",
                         "twist", "twist_and_jacobian", "twist_hessians", "time_derivatives",
                         "input_for_twist"))
    dtype = _pick(rng, _DTYPES)
    state_size = _pick(rng, (3,) * 9 + (2, 4))
    rollout = method in ("rollout", "linearize_rollout")
    X = _hostile(rng, lead + (state_size,), dtype=dtype)
    u = _hostile(rng, lead + ((T,) if rollout else ()) + (_pick(rng, (2,) * 9 + (1, 3)),),
                 dtype=dtype)
    dt = _pick(rng, (0.1,) * 20 + (1e-3, 1.0, 0.0, -0.1, float("nan"), float("inf"), 1e30,
                                   "0.1", None))
    grad = rng.random() < 0.5 and all(torch.is_tensor(v) and v.is_floating_point()
                                      for v in (X, u))
    if grad:
        X, u = X.clone().requires_grad_(), u.clone().requires_grad_()
    if method == "input_for_twist":
        outputs = model.input_for_twist(u[..., 0] if torch.is_tensor(u) else u,
                                        u[..., -1] if torch.is_tensor(u) else u)
    elif method.startswith("twist"):
        outputs = getattr(model, method)(u)
    elif method == "linearize_rollout":
        linearization = model.linearize_rollout(X, u, dt, second_order=True)
        weights = torch.ones_like(linearization.X)
        outputs = (linearization.X, linearization.S, linearization.weighted_hessian(weights))
    elif method == "time_derivatives":
        outputs = model.time_derivatives(X, u)
    else:
        outputs = getattr(model, method)(X, u, dt)
    outputs = outputs if isinstance(outputs, tuple) else (outputs,)
    if not _finite(*outputs):
        return "nonfinite", f"{model}.{method}"
    if grad:
        total = sum(o.sum() for o in outputs if torch.is_tensor(o) and o.requires_grad)
        if torch.is_tensor(total):
            total.backward()
            if not _finite(X.grad, u.grad):
                return "nan_gradient", f"{model}.{method}"
    return "ok", ""


_CASES = {"mpc": _mpc_case, "planner": _planner_case, "kinematics": _kinematics_case}


def run_case(subject: str, seed: int, index: int, time_limit: float = 10.0) -> CaseResult:
    """Runs case ``index`` of ``subject`` (one of :data:`SUBJECTS`) for ``seed``."""
    rng = np.random.default_rng([seed, SUBJECTS.index(subject), index])
    started = time.perf_counter()
    try:
        outcome, detail = _CASES[subject](rng)
    except ValueError as error:
        outcome, detail = "rejected", str(error).splitlines()[0][:200] if str(error) else ""
    except Exception as error:  # the fuzz counts every other exception as a crash
        frame = traceback.extract_tb(error.__traceback__)[-1]
        outcome = "crash"
        detail = (f"{type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''}"
                  f" at {frame.filename.rsplit('/', 1)[-1]}:{frame.lineno}")
    seconds = time.perf_counter() - started
    if seconds > time_limit and outcome in ("ok", "rejected"):
        outcome, detail = "hang", f"{seconds:.1f} s"
    return CaseResult(subject, outcome, seconds, detail)
