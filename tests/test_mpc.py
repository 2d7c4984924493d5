import math
import pickle

import pytest
import torch

from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import (TrackingMPC, VehicleSystem, _StockVehicleSystem,
                            stock_pypose_mpc, warm_start_inputs)

DT = 0.1


def arc(radius, steps, speed=1.0, dtype=torch.float64):
    """Reference poses (1, steps+1, 3) along a left arc from the origin."""
    t = torch.arange(steps + 1, dtype=dtype) * DT
    yaw = speed * t / radius
    return torch.stack((radius * torch.sin(yaw), radius * (1 - torch.cos(yaw)), yaw),
                       -1).unsqueeze(0)


def wiggly(steps, dtype=torch.float64):
    t = torch.arange(steps + 1, dtype=dtype) * DT
    return arc(2.0, steps, dtype=dtype) + torch.stack((0 * t, 0.1 * torch.sin(3 * t), 0 * t), -1)


def objective(solution, w_states, w_inputs):
    return (solution.states * w_states).sum() + (solution.inputs * w_inputs).sum()


def reference_gradient(mpc, reference, w_states, w_inputs):
    reference = reference.clone().requires_grad_()
    solution = mpc(reference)
    objective(solution, w_states, w_inputs).backward()
    return solution, reference.grad


def test_feasible_reference_is_tracked_to_near_zero_error():
    model = DubinsCar(turning_radius=1.0)
    inputs = torch.stack((torch.full((20,), 1.2), 0.6 * torch.sin(torch.arange(20) * 0.4)),
                         -1).double().unsqueeze(0)
    reference = model.rollout(torch.zeros(1, 3, dtype=torch.float64), inputs, DT)
    mpc = TrackingMPC(model, DT, R=(1e-8, 1e-8), tolerance=1e-9, max_iterations=50)
    solution = mpc(reference)
    assert (solution.states - reference).abs().max() < 1e-4
    # With the default effort weight the error stays small too.
    default = TrackingMPC(model, DT)(reference)
    assert (default.states - reference)[..., :2].norm(dim=-1).max() < 0.1
    assert default.converged.all()


def test_default_float32_arc_and_docstring_example():
    mpc = TrackingMPC(DubinsCar(turning_radius=1.0), DT)
    solution = mpc(arc(3.0, 25, dtype=torch.float32))
    assert solution.states.dtype == torch.float32
    assert (solution.states - arc(3.0, 25, dtype=torch.float32))[..., :2].abs().max() < 0.1
    v, omega = mpc.model.twist(solution.inputs)
    # (the last inputs trade the terminal error against effort)
    curvature = (omega / v)[:, :15]
    torch.testing.assert_close(curvature, torch.full_like(curvature, 1 / 3.0), atol=0.03,
                               rtol=0)


@pytest.mark.parametrize("model", [DubinsCar(turning_radius=1.0),
                                   KinematicBicycle.from_turning_radius(1.0)], ids=repr)
def test_infeasible_references_give_finite_paths_that_honour_the_turning_radius(model):
    steps = 25
    t = torch.arange(steps + 1, dtype=torch.float64) * DT
    tight = arc(0.3, steps)[0]
    u_turn = torch.stack((-t, 0 * t, torch.full_like(t, math.pi)), -1)  # goal behind
    star = torch.stack((t * 2, 1.5 * torch.sign(torch.sin(t * 12)), 12 * torch.cos(t * 12)),
                       -1)  # zig-zag with headings swinging by 24 rad/s
    at_robot = torch.zeros_like(tight)
    huge = torch.stack((t * 1e3, t * 1e3, 0 * t), -1)
    references = torch.stack((tight, u_turn, star, at_robot, huge))
    mpc = TrackingMPC(model, DT, max_iterations=30)
    solution = mpc(references)
    assert torch.isfinite(solution.states).all() and torch.isfinite(solution.inputs).all()
    assert torch.isfinite(solution.cost).all()
    v, omega = model.twist(solution.inputs)
    moving = v.abs() > 0.1
    assert ((omega[moving] / v[moving]).abs() <= 1.0001 / model.min_turning_radius).all()
    # The states are a rollout of the inputs: feasible by construction.
    torch.testing.assert_close(solution.states, model.rollout(
        torch.zeros(5, 3, dtype=torch.float64), solution.inputs, DT))
    # And the solver improved on its warm start.
    warm = warm_start_inputs(model, references, DT)
    warm_cost = mpc.tracking_cost(model.rollout(torch.zeros(5, 3, dtype=torch.float64),
                                                warm, DT), warm, references)
    assert (solution.cost <= warm_cost + 1e-9).all()
    assert solution.cost[3] < 1e-9  # a goal at the robot: stay put


def test_batch_invariance():
    torch.manual_seed(0)
    keys = torch.cumsum(torch.randn(64, 6, 2).abs() * torch.tensor([0.5, 0.2]), dim=1)
    t = torch.linspace(0, 1, 26)
    # piecewise-linear references through random forward key points
    index = (t * 5).long().clamp(max=4)
    frac = (t * 5 - index)[None, :, None]
    start = torch.cat((torch.zeros(64, 1, 2), keys[:, :-1]), 1)
    p = start[:, index] + frac * (keys[:, index] - start[:, index])
    yaw = torch.atan2(keys[:, index, 1] - start[:, index, 1], keys[:, index, 0] - start[:, index, 0])
    reference = torch.cat((p, yaw.unsqueeze(-1)), -1).double()
    mpc = TrackingMPC(DubinsCar(turning_radius=1.0), DT, max_iterations=15)
    batch = mpc(reference)
    for i in (0, 17, 63):
        alone = mpc(reference[i:i + 1])
        torch.testing.assert_close(alone.states[0], batch.states[i], atol=1e-9, rtol=0)
        torch.testing.assert_close(alone.inputs[0], batch.inputs[i], atol=1e-9, rtol=0)
        assert alone.iterations[0] == batch.iterations[i]


def test_analytic_pypose_system_matches_autograd_linearisation():
    model = KinematicBicycle()
    x, u = torch.tensor([[0.3, -0.2, 0.7]]), torch.tensor([[0.8, 0.2]])
    analytic = VehicleSystem(model, DT).set_refpoint(x, u)
    stock = _StockVehicleSystem(model, DT)
    stock.set_refpoint(x, u)
    torch.testing.assert_close(analytic.A, stock.A.squeeze(-2))
    torch.testing.assert_close(analytic.B, stock.B.squeeze(-2))


def test_pypose_solver_matches_stock_pypose_mpc_with_equal_iterations():
    """Our loop over stock pypose.module.LQR == pypose.module.MPC as shipped.

    (Without a turning limit: near the limit PyPose's full Newton steps do not
    converge, and its MPC keeps its 'best' iterate, so the two part ways.)"""
    model = DubinsCar()
    reference = wiggly(12)
    mpc = TrackingMPC(model, DT, max_iterations=5, tolerance=0.0, solver="pypose")
    ours = mpc(reference)
    states, inputs = stock_pypose_mpc(mpc, reference, iterations=6)  # 5 + 1 with grad
    torch.testing.assert_close(ours.states, states, atol=1e-10, rtol=0)
    torch.testing.assert_close(ours.inputs, inputs, atol=1e-10, rtol=0)


def test_batched_solver_agrees_with_stock_pypose_at_convergence():
    """Same problem, same fixed point and the same (PyPose) gradient."""
    model = DubinsCar()
    reference = wiggly(12)
    batched = TrackingMPC(model, DT, tolerance=1e-11, max_iterations=60,
                          hessian="gauss-newton")
    torch.manual_seed(1)
    w_states, w_inputs = torch.randn(1, 13, 3).double(), torch.randn(1, 12, 2).double()
    solution, gradient = reference_gradient(batched, reference, w_states, w_inputs)
    stock = TrackingMPC(model, DT, tolerance=1e-11, max_iterations=60, solver="pypose")
    stock_solution, stock_gradient = reference_gradient(stock, reference, w_states, w_inputs)
    assert stock_solution.converged.all()
    torch.testing.assert_close(solution.states, stock_solution.states, atol=1e-8, rtol=0)
    torch.testing.assert_close(gradient, stock_gradient, atol=1e-6, rtol=1e-6)
    r = reference.clone().requires_grad_()
    states, inputs = stock_pypose_mpc(batched, r, iterations=20)
    ((states * w_states).sum() + (inputs * w_inputs).sum()).backward()
    torch.testing.assert_close(states, solution.states, atol=1e-8, rtol=0)
    torch.testing.assert_close(r.grad, gradient, atol=1e-6, rtol=1e-6)


def test_gradients_match_mpc_pytorch():
    """mpc.pytorch (Amos et al.) on the same LQR problem: same solution and
    the same implicit gradient."""
    mpt = pytest.importorskip("mpc.mpc")
    model = DubinsCar(turning_radius=1.0)
    reference = wiggly(12)
    mpc = TrackingMPC(model, DT, tolerance=1e-11, max_iterations=60, hessian="gauss-newton")
    torch.manual_seed(2)
    w_states, w_inputs = torch.randn(1, 13, 3).double(), torch.randn(1, 12, 2).double()
    solution, gradient = reference_gradient(mpc, reference, w_states, w_inputs)

    class Dynamics(torch.nn.Module):
        def forward(self, x, u):
            return model.step(x, u, DT)

    r = reference.clone().requires_grad_()
    C, p = mpc._problem(r, solution.states.detach())
    u_init = torch.cat((solution.inputs.detach(), torch.zeros(1, 1, 2).double()), 1)
    controller = mpt.MPC(3, 2, 13, u_init=u_init.transpose(0, 1), lqr_iter=20, eps=1e-10,
                         exit_unconverged=False, detach_unconverged=False, verbose=-1,
                         grad_method=mpt.GradMethods.AUTO_DIFF)
    states, inputs, _ = controller(torch.zeros(1, 3).double(),
                                   mpt.QuadCost(C.transpose(0, 1), p.transpose(0, 1)),
                                   Dynamics())
    states, inputs = states.transpose(0, 1), inputs.transpose(0, 1)[:, :-1]
    ((states * w_states).sum() + (inputs * w_inputs).sum()).backward()
    torch.testing.assert_close(states, solution.states, atol=1e-7, rtol=0)
    torch.testing.assert_close(r.grad, gradient, atol=1e-5, rtol=1e-5)


def central_differences(mpc, reference, w_states, w_inputs, eps=1e-6):
    grad = torch.zeros_like(reference)
    for index in torch.cartesian_prod(*(torch.arange(n) for n in reference.shape[1:])):
        delta = torch.zeros_like(reference)
        delta[0, index[0], index[1]] = eps
        grad[0, index[0], index[1]] = (objective(mpc(reference + delta), w_states, w_inputs)
                                       - objective(mpc(reference - delta), w_states,
                                                   w_inputs)) / (2 * eps)
    return grad


def curved_reference(steps=8):
    inputs = torch.stack((torch.full((steps,), 1.0),
                          0.3 * torch.sin(torch.arange(steps) * 0.5)), -1).double().unsqueeze(0)
    model = DubinsCar(turning_radius=1.0)
    return model, model.rollout(torch.zeros(1, 3, dtype=torch.float64), inputs, DT)


def fd_relative_error(mpc, reference, seed=3):
    torch.manual_seed(seed)
    w_states = torch.randn(reference.shape).double()
    w_inputs = torch.randn(1, reference.shape[1] - 1, 2).double()
    _, gradient = reference_gradient(mpc, reference, w_states, w_inputs)
    numeric = central_differences(mpc, reference, w_states, w_inputs)
    # r_0 enters only the warm start, not the converged solution
    return ((gradient[:, 1:] - numeric[:, 1:]).norm() / numeric.norm()).item()


def test_newton_gradient_matches_finite_differences():
    model, reference = curved_reference()
    mpc = TrackingMPC(model, DT, tolerance=1e-12, max_iterations=100)
    assert fd_relative_error(mpc, reference) < 1e-4  # measured 2.5e-5
    # Gauss-Newton is off by 25 % here; Newton's 2.4e-4 is the finite
    # differences' own noise (the solve converges to ~1e-10).
    assert fd_relative_error(mpc, wiggly(10)) < 1e-3


def test_riccati_newton_gradient_matches_finite_differences():
    model, reference = curved_reference()
    mpc = TrackingMPC(model, DT, tolerance=1e-12, max_iterations=100, newton_solve="riccati")
    assert fd_relative_error(mpc, reference) < 1e-4
    assert fd_relative_error(mpc, wiggly(10)) < 1e-3


@pytest.mark.parametrize("hessian", ["newton", "gauss-newton"])
@pytest.mark.parametrize("line_search", ["open-loop", "closed-loop"])
def test_riccati_and_condensed_solves_agree(hessian, line_search):
    """Same iterates, solution and gradient to float64 rounding on hard
    references, where many Newton Hessians are indefinite along the way."""
    reference = hostile_references(16, 15, DT, 1.46, dtype=torch.float64)[0]
    generator = torch.Generator().manual_seed(4)
    w_states = torch.randn(reference.shape, dtype=torch.float64, generator=generator)
    w_inputs = torch.randn(16, 15, 2, dtype=torch.float64, generator=generator)
    results = [reference_gradient(TrackingMPC(DubinsCar(turning_radius=1.46), DT,
                                              hessian=hessian, line_search=line_search,
                                              newton_solve=solve), reference, w_states, w_inputs)
               for solve in ("condensed", "riccati")]
    (condensed, grad_condensed), (riccati, grad_riccati) = results
    assert torch.equal(condensed.iterations, riccati.iterations)
    assert torch.equal(condensed.converged, riccati.converged)
    assert condensed.iterations.float().mean() > 3
    torch.testing.assert_close(riccati.inputs, condensed.inputs, atol=1e-10, rtol=0)
    torch.testing.assert_close(riccati.states, condensed.states, atol=1e-10, rtol=0)
    torch.testing.assert_close(grad_riccati, grad_condensed, atol=1e-9, rtol=1e-9)


def test_compiled_linearisation_equals_the_eager_one():
    """compile=True (torch.compile of the Newton system, dynamic shapes: the
    batch shrinks as samples converge) gives the eager iterates, solution
    and gradient to float64 rounding; copies leave the compiled code behind."""
    reference = hostile_references(12, 10, DT, 1.46, dtype=torch.float64)[0]
    generator = torch.Generator().manual_seed(5)
    w_states = torch.randn(reference.shape, dtype=torch.float64, generator=generator)
    w_inputs = torch.randn(12, 10, 2, dtype=torch.float64, generator=generator)
    model = DubinsCar(turning_radius=1.46)
    compiled = TrackingMPC(model, DT, compile=True)
    (eager, grad_eager), (fast, grad_fast) = [
        reference_gradient(mpc, reference, w_states, w_inputs)
        for mpc in (TrackingMPC(model, DT), compiled)]
    assert compiled.compile and compiled._compiled_linearise is not None
    assert torch.equal(eager.iterations, fast.iterations)
    assert eager.iterations.float().mean() > 3
    torch.testing.assert_close(fast.inputs, eager.inputs, atol=1e-12, rtol=0)
    torch.testing.assert_close(grad_fast, grad_eager, atol=1e-11, rtol=1e-11)
    copy = pickle.loads(pickle.dumps(compiled))
    assert copy.compile and copy._compiled_linearise is None
    torch.testing.assert_close(copy(reference).inputs, eager.inputs, atol=1e-12, rtol=0)


def test_a_failed_compilation_warns_and_solves_eagerly(monkeypatch):
    def failing_compile(function, **options):
        def run(*args):
            raise torch._dynamo.exc.BackendCompilerFailed(function, RuntimeError("no C++"), None)
        return run

    monkeypatch.setattr(torch, "compile", failing_compile)
    reference = hostile_references(4, 8, DT, 1.46, dtype=torch.float64)[0]
    model = DubinsCar(turning_radius=1.46)
    mpc = TrackingMPC(model, DT, compile=True)
    with pytest.warns(RuntimeWarning,
                      match="(?s)torch.compile failed .*no C\\+\\+.*solving eagerly"):
        solution = mpc(reference)
    assert not mpc.compile
    assert torch.equal(solution.inputs, TrackingMPC(model, DT)(reference).inputs)


def test_auto_newton_solve_takes_riccati_steps_on_large_problems():
    model = DubinsCar(turning_radius=1.46)
    for batch, horizon, expected in ((2, 20, "condensed"), (256, 40, "riccati")):
        reference = hostile_references(batch, horizon, DT, 1.46, dtype=torch.float64)[0]
        auto = TrackingMPC(model, DT, max_iterations=3)(reference)
        chosen = TrackingMPC(model, DT, max_iterations=3, newton_solve=expected)(reference)
        assert torch.equal(auto.inputs, chosen.inputs), (batch, horizon)


def test_gauss_newton_gradient_is_exact_only_without_residual():
    """The Gauss-Newton (PyPose) gradient drops residual-weighted curvature: it
    equals finite differences for a reference tracked exactly (no effort
    cost), and is off by a few percent with a residual (measured 2.5 %)."""
    model, reference = curved_reference()
    exact = TrackingMPC(model, DT, R=(1e-8, 1e-8), tolerance=1e-12, max_iterations=100,
                        hessian="gauss-newton")
    assert fd_relative_error(exact, reference) < 1e-4
    residual = TrackingMPC(model, DT, tolerance=1e-12, max_iterations=100,
                           hessian="gauss-newton")
    assert 1e-3 < fd_relative_error(residual, reference) < 0.05


def test_gradcheck_on_a_tiny_horizon():
    model = DubinsCar(turning_radius=1.5)
    inputs = torch.tensor([[[1.0, 0.2], [0.9, -0.1], [1.1, 0.3]]], dtype=torch.float64)
    reference = model.rollout(torch.zeros(1, 3, dtype=torch.float64), inputs, DT)
    reference = reference + 0.05 * torch.randn(reference.shape, dtype=torch.float64,
                                               generator=torch.Generator().manual_seed(0))
    mpc = TrackingMPC(model, DT, tolerance=1e-13, max_iterations=100)
    # r_0 only enters the warm start, not the converged solution: check r_1..r_T.
    head = reference[:, :1]
    assert torch.autograd.gradcheck(
        lambda tail: mpc(torch.cat((head, tail), 1)).states,
        (reference[:, 1:].clone().requires_grad_(),), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_heading_error_is_wrapped():
    model = DubinsCar(turning_radius=1.0)
    reference = arc(2.0, 15)
    shifted = reference + torch.tensor([0.0, 0.0, 2 * math.pi], dtype=torch.float64)
    mpc = TrackingMPC(model, DT)
    torch.testing.assert_close(mpc(reference).states, mpc(shifted).states)


def test_warm_start_recovers_the_inputs_of_feasible_arcs():
    for model in (DubinsCar(turning_radius=0.8), KinematicBicycle(0.4, 0.5)):
        inputs = torch.tensor([[[1.0, 0.3], [0.7, -0.2], [1.3, 0.0], [0.5, 0.4]]],
                              dtype=torch.float64)
        reference = model.rollout(torch.zeros(1, 3, dtype=torch.float64), inputs, DT)
        torch.testing.assert_close(warm_start_inputs(model, reference, DT), inputs)


def test_solution_reports_convergence_and_cost():
    mpc = TrackingMPC(DubinsCar(turning_radius=1.0), DT, max_iterations=1)
    solution = mpc(wiggly(20))
    assert not solution.converged.any() and solution.iterations.item() <= 1
    torch.testing.assert_close(solution.cost, mpc.tracking_cost(
        solution.states, solution.inputs, wiggly(20)))


@pytest.mark.parametrize("reference, message", [
    (torch.zeros(4, 3), r"shape \(B, T\+1, 3\)"),
    (torch.zeros(2, 5, 2), r"shape \(B, T\+1, 3\)"),
    (torch.zeros(2, 1, 3), "T >= 1"),
    (torch.zeros(2, 5, 3, dtype=torch.long), "floating point"),
    (torch.full((2, 5, 3), float("nan")), "NaN or inf"),
])
def test_bad_references_raise_clear_errors(reference, message):
    with pytest.raises(ValueError, match=message):
        TrackingMPC(DubinsCar(), DT)(reference)


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="x_init must be finite with shape"):
        TrackingMPC(DubinsCar(), DT)(torch.zeros(2, 5, 3), x_init=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="u_init must be finite with shape"):
        TrackingMPC(DubinsCar(), DT)(torch.zeros(2, 5, 3), u_init=torch.zeros(2, 5, 2))
    with pytest.raises(ValueError, match="hessian must be 'newton' or 'gauss-newton'"):
        TrackingMPC(DubinsCar(), DT, hessian="exact")
    with pytest.raises(ValueError, match="newton_solve must be 'auto', 'condensed' or"):
        TrackingMPC(DubinsCar(), DT, newton_solve="banded")
    with pytest.raises(ValueError, match="compile must be True or False"):
        TrackingMPC(DubinsCar(), DT, compile="yes")
    with pytest.raises(ValueError, match="solver must be 'batched', 'compiled' or 'pypose'"):
        TrackingMPC(DubinsCar(), DT, solver="fast")
    with pytest.raises(ValueError, match="compile=True compiles the batched solver"):
        TrackingMPC(DubinsCar(), DT, solver="compiled", compile=True)
    with pytest.raises(ValueError, match="R must be positive definite"):
        TrackingMPC(DubinsCar(), DT, R=(0.0, 1.0))
    with pytest.raises(ValueError, match="Q must be positive semi-definite"):
        TrackingMPC(DubinsCar(), DT, Q=(1.0, -1.0, 0.0))
    with pytest.raises(ValueError, match="model must be a VehicleModel"):
        TrackingMPC("dubins", DT)
    with pytest.raises(ValueError, match="B = 1"):
        stock_pypose_mpc(TrackingMPC(DubinsCar(), DT), torch.zeros(2, 5, 3))


def test_docstring_examples():
    import doctest

    import ikap_drake.mpc

    assert doctest.testmod(ikap_drake.mpc).failed == 0
