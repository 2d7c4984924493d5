"""TrackingMPC's arguments: every solver refuses the same out-of-range
settings and inputs with the same one-line message (one check, before any
solver runs), accepts the ends of each range, and solves an empty batch
(B = 0) to empty results, differentiable where the solution is."""

import math

import pytest
import torch
from _damage import expect_error, expect_result

from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import TrackingMPC, warm_start_inputs

KIND = "MPC arguments"
SOLVERS = ("batched", "compiled", "pypose")
DT, T = 0.1, 5


def straight(batch=1, dtype=torch.float32):
    """A feasible reference (batch, T+1, 3): 1 m/s along x."""
    s = torch.arange(T + 1, dtype=dtype) * DT
    return torch.stack((s, 0 * s, 0 * s), -1).expand(batch, T + 1, 3).clone()


# name, TrackingMPC keyword arguments, forward keyword arguments, the message
OUT_OF_RANGE = [
    ("dt 1e-12", {"dt": 1e-12}, {}, "dt must be positive seconds in [1e-06, 1e+06], got 1e-12"),
    ("dt 1e-7", {"dt": 1e-7}, {}, "dt must be positive seconds in [1e-06, 1e+06], got 1e-07"),
    ("dt 1e7", {"dt": 1e7}, {}, "dt must be positive seconds in [1e-06, 1e+06], got 10000000.0"),
    ("dt 0", {"dt": 0.0}, {}, "dt must be positive seconds"),
    ("dt negative", {"dt": -0.1}, {}, "dt must be positive seconds"),
    ("dt nan", {"dt": math.nan}, {}, "dt must be positive seconds"),
    ("dt inf", {"dt": math.inf}, {}, "dt must be positive seconds"),
    ("dt bool", {"dt": True}, {}, "dt must be positive seconds"),
    ("dt beyond float", {"dt": 10 ** 400}, {}, "dt must be positive seconds"),
    ("Q negative", {"Q": (1.0, -1.0, 0.1)}, {}, "Q must be positive semi-definite"),
    ("Q nan", {"Q": (math.nan, 1.0, 0.1)}, {}, "Q must be a finite (3,) diagonal"),
    ("Q shape", {"Q": (1.0, 1.0)}, {}, "Q must be a finite (3,) diagonal"),
    ("Q overflowing symmetric part", {"Q": [[1.0, 1e308, 0.0], [1e308, 1.0, 0.0],
                                            [0.0, 0.0, 1.0]]}, {},
     "Q's symmetric part (W + W^T)/2 overflows float64, got entries up to 1e+308"),
    ("Q_terminal negative", {"Q_terminal": (-1.0, 1.0, 1.0)}, {},
     "Q_terminal must be positive semi-definite"),
    ("R zero", {"R": (0.0, 1.0)}, {}, "R must be positive definite"),
    ("R negative", {"R": (-0.01, 0.01)}, {}, "R must be positive"),
    ("R inf", {"R": (math.inf, 0.01)}, {}, "R must be a finite (2,) diagonal"),
    ("R beyond float32", {"R": (1e40, 0.01)}, {},
     "R's entries must lie within +-3.40282e+38 for torch.float32 references, got 1e+40"),
    ("Q beyond float32", {"Q": (1.0, 1.0, 1e39)}, {},
     "Q's entries must lie within +-3.40282e+38 for torch.float32 references"),
    ("max_iterations 0", {"max_iterations": 0}, {},
     "max_iterations must be an integer in [1, 1000000000], got 0"),
    ("max_iterations 1e10", {"max_iterations": 10 ** 10}, {},
     "max_iterations must be an integer in [1, 1000000000], got 10000000000"),
    ("max_iterations beyond int64", {"max_iterations": 2 ** 63}, {},
     "max_iterations must be an integer in [1, 1000000000]"),
    ("max_iterations float", {"max_iterations": 2.5}, {}, "max_iterations must be an integer"),
    ("tolerance negative", {"tolerance": -1e-3}, {},
     "tolerance must be a non-negative number of input units, got -0.001"),
    ("tolerance nan", {"tolerance": math.nan}, {}, "tolerance must be a non-negative number"),
    ("tolerance beyond float", {"tolerance": 10 ** 400}, {},
     "tolerance must be a non-negative number"),
    ("turning radius 1e-9", {"model": lambda: DubinsCar(turning_radius=1e-9)}, {},
     "DubinsCar: turning_radius must be a positive finite number in [1e-06, 1e+06]"),
    ("speed limit inf", {"model": lambda: DubinsCar(1.46, max_speed=math.inf)}, {},
     "DubinsCar: max_speed must be a positive finite number"),
    ("steering limit pi/2", {"model": lambda: KinematicBicycle(max_steering=math.pi / 2)}, {},
     "KinematicBicycle: max_steering must lie in (0, pi/2)"),
    ("reference nan", {}, {"reference": straight().index_fill(1, torch.tensor([2]), math.nan)},
     "reference contains NaN or inf"),
    ("reference beyond 1e6", {}, {"reference": straight() * 1e7},
     "reference values must lie within +-1e+06 (m, rad), got 5e+06"),
    ("reference half precision", {}, {"reference": straight().half()}, "float32 or float64"),
    ("reference no steps", {}, {"reference": straight()[:, :1]}, "T >= 1"),
    ("reference 2D poses", {}, {"reference": straight()[..., :2]}, "shape (B, T+1, 3)"),
    ("x_init nan", {}, {"x_init": torch.tensor([0.0, math.nan, 0.0])},
     "x_init must be finite with shape (3,) or (1, 3) and values within +-1e+06"),
    ("x_init beyond 1e6", {}, {"x_init": torch.tensor([2e6, 0.0, 0.0])},
     "x_init must be finite with shape (3,) or (1, 3) and values within +-1e+06"),
    ("x_init shape", {}, {"x_init": torch.zeros(2, 3)}, "x_init must be finite with shape"),
    ("u_init shape", {}, {"u_init": torch.zeros(1, T + 1, 2)},
     f"u_init must be finite with shape (1, {T}, 2) and values within +-1e+09"),
    ("u_init beyond 1e9", {}, {"u_init": torch.full((1, T, 2), 2e9)},
     "u_init must be finite with shape"),
    ("u_init inf", {}, {"u_init": torch.full((1, T, 2), math.inf)},
     "u_init must be finite with shape"),
    ("u_init integer", {}, {"u_init": torch.zeros(1, T, 2, dtype=torch.long)},
     "u_init must be finite with shape"),
]


def solve(solver, settings, inputs):
    """TrackingMPC(solver=solver, **settings) on the straight reference,
    ``inputs`` replacing forward's arguments."""
    settings = {"dt": DT, **settings}
    model = settings.pop("model", lambda: DubinsCar(turning_radius=1.46))()
    arguments = {"reference": straight(), **inputs}
    return TrackingMPC(model, solver=solver, **settings)(**arguments)


@pytest.mark.parametrize("settings, inputs, message",
                         [variant[1:] for variant in OUT_OF_RANGE],
                         ids=[variant[0] for variant in OUT_OF_RANGE])
def test_every_solver_refuses_the_same_arguments_with_the_same_message(settings, inputs,
                                                                     message):
    messages = {solver: expect_error(KIND, lambda: solve(solver, settings, inputs), message)
                for solver in SOLVERS}
    assert len(set(messages.values())) == 1, messages


def finite_solution(batch, horizon=T):
    """Whether a solution has the shapes of ``batch`` samples over ``horizon``
    steps and finite states, inputs and cost."""
    def check(solution):
        return (solution.states.shape == (batch, horizon + 1, 3) and solution.inputs.shape
                == (batch, horizon, 2) and all(torch.isfinite(value).all()
                                               for value in solution[:3]))
    return check


# name, TrackingMPC keyword arguments, reference dtype: the ends of the ranges
IN_RANGE = [
    ("dt 1e-6", {"dt": 1e-6}, torch.float32),
    ("dt 1e6", {"dt": 1e6}, torch.float64),
    ("R 1e38", {"R": (1e38, 0.01)}, torch.float32),
    ("R 1e40 in float64", {"R": (1e40, 0.01)}, torch.float64),
    ("max_iterations 1e9", {"max_iterations": 10 ** 9}, torch.float64),
    ("tolerance 0", {"tolerance": 0.0}, torch.float64),
]


@pytest.mark.parametrize("settings, dtype", [variant[1:] for variant in IN_RANGE],
                         ids=[variant[0] for variant in IN_RANGE])
def test_every_solver_solves_at_the_ends_of_the_ranges(settings, dtype):
    for solver in SOLVERS:
        expect_result(KIND, lambda: solve(solver, settings, {"reference": straight(2, dtype)}),
                      finite_solution(2))


def test_a_singular_lqr_step_falls_back_in_the_compiled_solver_as_in_the_torch_one():
    """A huge terminal weight makes some Q_uu,t singular in float64: the
    compiled solver takes the steepest-descent fallback, as the torch one."""
    references = hostile_references(8, 10, DT, 1.46, seed=1)[0].double()
    model = DubinsCar(turning_radius=1.46)
    batched = TrackingMPC(model, DT, Q_terminal=(1e25,) * 3)(references)
    compiled = expect_result(KIND, lambda: TrackingMPC(model, DT, solver="compiled",
                                                       Q_terminal=(1e25,) * 3)(references),
                             finite_solution(8, 10))
    assert torch.equal(compiled.converged, batched.converged)


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("line_search", ["open-loop", "closed-loop"])
@pytest.mark.parametrize("warm_start", ["arcs", "reference-lqr"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_an_empty_batch_gives_empty_results(solver, line_search, warm_start, dtype):
    model = KinematicBicycle()
    mpc = TrackingMPC(model, DT, solver=solver, line_search=line_search, warm_start=warm_start)
    reference = straight(0, dtype).requires_grad_()

    def check(solution):
        states, inputs, cost, converged, iterations = solution
        shapes = [tuple(value.shape) for value in solution]
        if shapes != [(0, T + 1, 3), (0, T, 2), (0,), (0,), (0,)] \
                or [value.dtype for value in solution] \
                != [dtype, dtype, dtype, torch.bool, torch.long]:
            return False
        (states.sum() + inputs.sum()).backward()
        return reference.grad.shape == reference.shape

    expect_result(KIND, lambda: mpc(reference), check)
    for x_init in (torch.zeros(3), torch.zeros(0, 3)):
        expect_result(KIND, lambda: mpc(reference.detach(), x_init=x_init,
                                        u_init=torch.zeros(0, T, 2, dtype=dtype)),
                      lambda solution: solution.inputs.shape == (0, T, 2))


def test_empty_batch_warm_start_inputs_are_empty():
    expect_result(KIND, lambda: warm_start_inputs(DubinsCar(1.46), straight(0), DT),
                  lambda u: u.shape == (0, T, 2))
