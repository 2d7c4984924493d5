"""TrackingMPC(solver="compiled") against the torch solver it compiles."""

import multiprocessing

import numpy as np
import pytest
import torch

from ikap_drake import _compiled_mpc
from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import _START_STEPS, TrackingMPC, warm_start_inputs

DT = 0.1
MODELS = {
    "dubins": DubinsCar(turning_radius=1.46),
    "dubins-speed-limit": DubinsCar(turning_radius=1.0, max_speed=2.0),
    "unicycle": DubinsCar(),
    "bicycle": KinematicBicycle.from_turning_radius(1.46),
    "bicycle-speed-limit": KinematicBicycle.from_turning_radius(0.8, wheelbase=0.3,
                                                                max_speed=1.5),
}


def hostile(batch=32, horizon=15, dtype=torch.float64):
    return hostile_references(batch, horizon, DT, 1.46, seed=5, dtype=dtype)[0]


def gradient(mpc, reference, weights):
    reference = reference.clone().requires_grad_()
    solution = mpc(reference)
    ((solution.states * weights[0]).sum() + (solution.inputs * weights[1]).sum()).backward()
    return solution, reference.grad


SEARCHES = [("open-loop", "arcs"), ("closed-loop", "reference-lqr")]


@pytest.mark.parametrize("line_search, warm_start", SEARCHES)
@pytest.mark.parametrize("hessian", ["newton", "gauss-newton"])
@pytest.mark.parametrize("name", list(MODELS))
def test_compiled_solver_takes_the_torch_solvers_iterates(name, hessian, line_search,
                                                          warm_start):
    """Same iterations, convergence, solution and gradient as the torch
    solver with Riccati steps, in float64 on hostile references, with either
    line search and first iterate."""
    model, reference = MODELS[name], hostile()
    options = dict(hessian=hessian, line_search=line_search, warm_start=warm_start)
    torch_solver = TrackingMPC(model, DT, newton_solve="riccati", **options)
    compiled = TrackingMPC(model, DT, solver="compiled", **options)
    generator = torch.Generator().manual_seed(0)
    weights = (torch.randn(32, 16, 3, generator=generator, dtype=torch.float64),
               torch.randn(32, 15, 2, generator=generator, dtype=torch.float64))
    expected, expected_grad = gradient(torch_solver, reference, weights)
    solution, grad = gradient(compiled, reference, weights)
    assert torch.equal(solution.iterations, expected.iterations)
    assert torch.equal(solution.converged, expected.converged)
    assert solution.converged.float().mean() > 0.5
    # (the closed-loop search's feedback carries the roundings forward: 4e-6
    # measured on one Gauss-Newton bicycle sample)
    atol, cost_rtol = (1e-6, 1e-9) if line_search == "open-loop" else (1e-5, 1e-7)
    torch.testing.assert_close(solution.inputs, expected.inputs, atol=atol, rtol=0)
    torch.testing.assert_close(solution.states, expected.states, atol=atol, rtol=0)
    torch.testing.assert_close(solution.cost, expected.cost, atol=0, rtol=cost_rtol)
    torch.testing.assert_close(grad, expected_grad, atol=atol * expected_grad.abs().max(),
                               rtol=0)


def test_compiled_gradient_matches_central_differences():
    """The exact derivative of the converged solution (a tight tolerance)."""
    t = torch.linspace(0, 1.5, 11, dtype=torch.float64)
    reference = torch.stack((t, 0.3 * torch.sin(2 * t), 0.6 * torch.cos(2 * t)), -1)[None]
    mpc = TrackingMPC(MODELS["dubins"], DT, solver="compiled", tolerance=1e-12,
                      max_iterations=50)

    def loss(r):
        solution = mpc(r)
        return solution.inputs[..., 1].sum() + solution.states[..., 1].square().sum()

    reference.requires_grad_()
    loss(reference).backward()
    numeric = torch.zeros_like(reference)
    step = 1e-6
    with torch.no_grad():
        for index in [(0, 3, 0), (0, 5, 1), (0, 7, 2), (0, 10, 1)]:
            shifted = reference.detach().clone()
            shifted[index] += step
            up = loss(shifted)
            shifted[index] -= 2 * step
            numeric[index] = (up - loss(shifted)) / (2 * step)
            assert reference.grad[index].item() == pytest.approx(numeric[index].item(),
                                                                 rel=1e-5, abs=1e-8)


def test_compiled_float32_solution_is_the_torch_one_within_the_tolerance():
    reference = hostile(64, 25, torch.float32)
    torch_solution = TrackingMPC(MODELS["dubins"], DT)(reference)
    solution = TrackingMPC(MODELS["dubins"], DT, solver="compiled")(reference)
    assert solution.inputs.dtype == solution.states.dtype == torch.float32
    both = solution.converged & torch_solution.converged
    assert both.float().mean() > 0.9
    # Both stop within the tolerance (1e-3) of the same optimum, but for the
    # odd non-convex sample that float32 rounding sends to another one.
    gap = (solution.inputs - torch_solution.inputs).abs().amax((-1, -2))[both]
    same = gap < 3e-3
    assert same.float().mean() >= 0.95
    torch.testing.assert_close(solution.cost[both][same], torch_solution.cost[both][same],
                               atol=0, rtol=1e-4)


def test_compiled_solver_without_gradient_stops_at_the_cap_like_the_torch_one():
    """Without a gradient a sample at the cap is not linearised again, and
    counts as not converged, as in the torch solver."""
    reference = hostile(16, 15)
    for max_iterations in (1, 3):
        expected = TrackingMPC(MODELS["bicycle"], DT, max_iterations=max_iterations,
                               newton_solve="riccati")(reference)
        solution = TrackingMPC(MODELS["bicycle"], DT, max_iterations=max_iterations,
                               solver="compiled")(reference)
        assert torch.equal(solution.converged, expected.converged)
        assert torch.equal(solution.iterations, expected.iterations)
        torch.testing.assert_close(solution.inputs, expected.inputs, atol=1e-8, rtol=0)


def test_compiled_solver_from_a_wild_warm_start_follows_the_torch_one():
    reference = hostile(4, 10)
    u_init = warm_start_inputs(MODELS["dubins"], reference, DT)
    u_init[1], u_init[2] = 1e8, -3e5
    expected = TrackingMPC(MODELS["dubins"], DT, newton_solve="riccati")(reference,
                                                                         u_init=u_init)
    solution = TrackingMPC(MODELS["dubins"], DT, solver="compiled")(reference, u_init=u_init)
    assert torch.isfinite(solution.inputs).all()
    assert torch.equal(solution.iterations, expected.iterations)
    # (from inputs of 1e5 and more, the roundings of the two grow with them)
    torch.testing.assert_close(solution.inputs, expected.inputs, atol=1e-4, rtol=0)


def test_compiled_solver_gives_the_same_solution_on_every_thread_count():
    reference = hostile(37, 15)
    mpc = TrackingMPC(MODELS["bicycle"], DT, solver="compiled")
    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        alone = mpc(reference)
        torch.set_num_threads(2)
        split = mpc(reference)
    finally:
        torch.set_num_threads(previous)
    assert torch.get_num_threads() == previous
    for a, b in zip(alone, split):
        assert torch.equal(a, b)


def _solve_in_child(queue):
    torch.set_num_threads(2)
    reference = hostile(8, 10)
    queue.put(TrackingMPC(MODELS["dubins"], DT, solver="compiled")(reference).inputs.sum().item())


def test_compiled_solver_threads_work_in_a_forked_child():
    """The thread pool made in the parent is made again in a forked child
    (a pool's threads do not survive fork)."""
    reference = hostile(8, 10)
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        expected = TrackingMPC(MODELS["dubins"], DT, solver="compiled")(reference)
        assert _compiled_mpc._pool is not None
        context = multiprocessing.get_context("fork")
        queue = context.Queue()
        child = context.Process(target=_solve_in_child, args=(queue,))
        child.start()
        child.join(timeout=60)
        if child.is_alive():  # it hangs waiting on threads that fork did not copy
            child.kill()
        assert child.exitcode == 0
        assert queue.get(timeout=5) == pytest.approx(expected.inputs.sum().item(), abs=1e-9)
    finally:
        torch.set_num_threads(previous)


class _OtherModel(DubinsCar):
    """A model the compiled solver does not know."""


def test_compiled_solver_names_what_it_solves():
    with pytest.raises(ValueError, match="solver='compiled' solves DubinsCar and "
                                         "KinematicBicycle, got _OtherModel"):
        TrackingMPC(_OtherModel(), DT, solver="compiled")


@pytest.mark.parametrize("line_search, warm_start", [("open-loop", "reference-lqr"),
                                                     ("closed-loop", "arcs")])
def test_compiled_solver_follows_each_search_and_start_alone(line_search, warm_start):
    model, reference = MODELS["dubins"], hostile()
    options = dict(line_search=line_search, warm_start=warm_start)
    expected = TrackingMPC(model, DT, newton_solve="riccati", **options)(reference)
    solution = TrackingMPC(model, DT, solver="compiled", **options)(reference)
    assert torch.equal(solution.iterations, expected.iterations)
    torch.testing.assert_close(solution.inputs, expected.inputs, atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", ["dubins", "bicycle-speed-limit"])
def test_compiled_reference_start_is_the_torch_one(name):
    model, reference = MODELS[name], hostile()
    mpc = TrackingMPC(model, DT)
    x_init = 0.1 * torch.randn(32, 3, generator=torch.Generator().manual_seed(3),
                               dtype=torch.float64)
    arcs = warm_start_inputs(model, reference, DT)
    expected = mpc._reference_start(reference, x_init, arcs)
    if name == "dubins":
        kind, parameters = _compiled_mpc.DUBINS, [model.turning_radius, 0.0, 0.0]
    else:
        kind, parameters = _compiled_mpc.BICYCLE, [model.wheelbase, model.max_steering,
                                                   model.max_speed]
    weights = torch.cat((mpc.Q.expand(15, 3, 3), mpc.Q_terminal[None])).numpy()
    for n in range(32):
        u = arcs[n].numpy().copy()
        _compiled_mpc._reference_start(kind, np.array(parameters), reference[n].numpy(),
                                       x_init[n].numpy(), u, weights, mpc.R.numpy(), DT,
                                       np.array(_START_STEPS))
        np.testing.assert_allclose(u, expected[n].numpy(), atol=1e-9, rtol=0)
    assert not torch.equal(expected, arcs)  # the start moved most samples
