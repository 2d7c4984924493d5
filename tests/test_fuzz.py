"""Seeded fuzz of the MPC, the planner and the vehicle models: every hostile
input gives a clean ValueError or finite outputs (and finite gradients), plus
the cases found by earlier fuzzing, one by one."""

import collections
import math

import pytest
import torch

from ikap_drake._fuzz import run_case
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import TrackingMPC, warm_start_inputs
from ikap_drake.planning import Planner, PlannerNetwork, preset

CASES = {"kinematics": 300, "planner": 100, "mpc": 100}


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("subject", list(CASES))
def test_fuzz_gives_clean_errors_or_finite_results(subject):
    results = [run_case(subject, seed=0, index=i) for i in range(CASES[subject])]
    outcomes = collections.Counter(result.outcome for result in results)
    failures = [(i, r.outcome, r.detail) for i, r in enumerate(results)
                if r.outcome not in ("ok", "rejected")]
    assert not failures, failures[:5]
    # The fuzz must reach the computations, not only the argument checks.
    assert outcomes["ok"] >= 0.15 * len(results), outcomes


def straight(steps=25, length=2.5, dtype=torch.float32):
    s = torch.linspace(0, 1, steps + 1, dtype=dtype)
    return torch.stack((length * s, 0 * s, 0 * s), -1).unsqueeze(0)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_mpc_refuses_half_precision(dtype):
    with pytest.raises(ValueError, match="float32 or float64"):
        TrackingMPC(DubinsCar(1.46), 0.1)(straight(dtype=dtype))


def test_pypose_solver_tracks_a_goal_behind_the_robot():
    reference = straight(length=-9.5)
    solution = TrackingMPC(DubinsCar(1.46), 0.1, solver="pypose")(reference)
    assert torch.isfinite(solution.states).all() and torch.isfinite(solution.cost).all()


def test_mpc_refuses_references_beyond_its_range():
    for scale in (1e10, 1e20):
        with pytest.raises(ValueError, match=r"within \+-1e\+06"):
            TrackingMPC(DubinsCar(1.46), 0.1)(straight(length=scale))


def test_mpc_gradients_stay_finite_for_wild_initial_inputs():
    model = DubinsCar(1.46)
    reference = straight().requires_grad_()
    u_init = warm_start_inputs(model, reference.detach(), 0.1) * 1e6
    solution = TrackingMPC(model, 0.1)(reference, u_init=u_init)
    solution.states.sum().backward()
    assert torch.isfinite(solution.cost).all() and torch.isfinite(reference.grad).all()
    with pytest.raises(ValueError, match="u_init must be finite"):
        TrackingMPC(model, 0.1)(reference, u_init=u_init * 1e6)


def test_mpc_far_reference_gives_finite_gradients():
    reference = (straight() + 1e5).requires_grad_()
    solution = TrackingMPC(DubinsCar(1.46), 0.1)(reference)
    solution.states.sum().backward()
    assert torch.isfinite(solution.states).all() and torch.isfinite(reference.grad).all()


@pytest.mark.parametrize("kwargs, message", [
    ({"dt": "0.1"}, "dt must be positive seconds"),
    ({"dt": None}, "dt must be positive seconds"),
    ({"dt": 0.1, "max_iterations": None}, "max_iterations must be an integer"),
    ({"dt": 0.1, "Q": "big"}, "Q must be a finite"),
])
def test_mpc_constructor_refuses_junk(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrackingMPC(DubinsCar(1.46), **kwargs)


@pytest.fixture(scope="module")
def planner():
    torch.manual_seed(0)
    return Planner(PlannerNetwork(preset("cpu")))


@pytest.mark.parametrize("shape", [(1, 0, 160), (1, 90, 0), (1, 1, 0, 0)])
def test_planner_refuses_empty_images(planner, shape):
    with pytest.raises(ValueError, match="H >= 1 and W >= 1"):
        planner.plan(torch.zeros(shape), torch.tensor([[5.0, 0.0]]))


@pytest.mark.parametrize("goal", [math.nan, math.inf, 1e38, -2e4])
def test_planner_refuses_unusable_goals(planner, goal):
    with pytest.raises(ValueError, match="goal must be finite and within 10000 m"):
        planner(torch.full((1, 90, 160), 4.0), torch.tensor([[goal, 0.0]]))


def test_planner_computes_half_precision_input_in_its_own_dtype(planner):
    result = planner.plan(torch.full((1, 90, 160), 4.0, dtype=torch.float16),
                          torch.tensor([[5.0, 1.0]]))
    assert result.reference.dtype == torch.float32 and torch.isfinite(result.reference).all()


@pytest.mark.parametrize("call, message", [
    (lambda m: m.step(torch.zeros(4), torch.zeros(2), 0.1), r"state must have shape \(\.\.\., 3\)"),
    (lambda m: m.step(torch.zeros(3), torch.zeros(2), math.nan), "dt must be a number"),
    (lambda m: m.step(torch.zeros(3), torch.zeros(2), "0.1"), "dt must be a number"),
    (lambda m: m.rollout(torch.zeros(3), torch.zeros(5, 2), math.inf), "dt must be a number"),
    (lambda m: m.step(torch.tensor([0, math.nan, 0]), torch.zeros(2), 0.1), "NaN or inf"),
    (lambda m: m.twist(torch.tensor([math.inf, 0.0])), "NaN or inf"),
    (lambda m: m.twist(torch.tensor([1.9e19, 1.0])), r"within \+-1e\+09"),
    (lambda m: m.twist(torch.zeros(2, dtype=torch.float16)), "float32 or float64"),
    (lambda m: m.twist(None), "must be a torch.Tensor"),
    (lambda m: m.input_for_twist(torch.tensor(math.nan), torch.tensor(0.0)), "NaN or inf"),
])
@pytest.mark.parametrize("model", [DubinsCar(1.46), KinematicBicycle()], ids=repr)
def test_kinematics_refuses_bad_inputs(model, call, message):
    with pytest.raises(ValueError, match=message):
        call(model)


@pytest.mark.parametrize("make", [
    lambda: DubinsCar(turning_radius="1.0"), lambda: DubinsCar(max_speed=math.nan),
    lambda: DubinsCar(turning_radius=True), lambda: KinematicBicycle(wheelbase=None),
    lambda: KinematicBicycle(max_steering="0.3"), lambda: DubinsCar(turning_radius=1e-300),
    lambda: KinematicBicycle.from_turning_radius(None),
])
def test_kinematics_constructors_refuse_junk_with_value_errors(make):
    with pytest.raises(ValueError, match="must"):
        make()


def test_bicycle_inverse_at_rest_has_a_finite_gradient():
    v, omega = torch.zeros(1, requires_grad=True), torch.zeros(1, requires_grad=True)
    KinematicBicycle().input_for_twist(v, omega).sum().backward()
    assert torch.isfinite(v.grad).all() and torch.isfinite(omega.grad).all()
