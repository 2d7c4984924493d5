"""The numpy Gauss-Newton step of the closed-loop MPC tracker against the
batched torch solver, finite differences, and the converged MPC."""

import math

import numpy as np
import pytest
import torch

from ikap_drake._compiled_kinematics import (BICYCLE, DUBINS, compiled_model, rollout,
                                             rollout_jacobian, twists)
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import TrackingMPC
from ikap_drake.systems import MpcTracker, MpcTrackerConfig, ReferencePath, relative_poses
from ikap_drake.systems._realtime_iteration import (GaussNewtonStep, reference_in_body,
                                                    shifted_inputs)

T, DT = 15, 0.1
MODELS = {"bicycle": KinematicBicycle.from_turning_radius(1.46, max_speed=1.5),
          "dubins": DubinsCar(turning_radius=1.0, max_speed=1.5),
          "unicycle": DubinsCar()}


def step_for(model, mpc: TrackingMPC) -> GaussNewtonStep:
    return GaussNewtonStep(model, DT, mpc.Q.numpy(), mpc.R.numpy(), mpc.Q_terminal.numpy(), T,
                           mpc.tolerance)


def random_problem(rng):
    t = np.arange(T + 1) * DT
    reference = np.stack([1.2 * t + rng.normal(0, 0.05, T + 1), rng.normal(0, 0.4) * t ** 2,
                          rng.normal(0, 0.6) * t], -1)
    u = np.stack([rng.uniform(0, 1.5, T), rng.normal(0, 0.3, T)], -1)
    return reference, u


@pytest.mark.parametrize("name", MODELS)
def test_step_equals_the_torch_gauss_newton_iteration(name):
    model, rng = MODELS[name], np.random.default_rng(0)
    mpc = TrackingMPC(model, DT, max_iterations=1, hessian="gauss-newton")
    step = step_for(model, mpc)
    problems = [random_problem(rng) for _ in range(20)]
    # Straight driving: turn rates exactly 0 and ~1e-9 (the series branches).
    straight = np.stack([np.arange(T + 1) * 0.15, np.zeros(T + 1), np.zeros(T + 1)], -1)
    problems += [(straight, np.stack([np.full(T, 1.0), np.full(T, w)], -1)) for w in (0.0, 1e-9)]
    moved = 0
    for reference, u in problems:
        expected = mpc(torch.from_numpy(reference)[None],
                       u_init=torch.from_numpy(u)[None]).inputs[0].numpy()
        actual = step(reference, u)
        np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-10)
        moved += not np.array_equal(actual, u)
    assert moved >= 20  # the steps did change the inputs


class _OtherModel(DubinsCar):
    """A model the compiled twists do not know: its own torch code serves."""


@pytest.mark.parametrize("name", MODELS)
def test_one_compiled_call_equals_the_step_in_parts_bit_for_bit(name):
    """The step in one compiled call (the Dubins car and the bicycle) gives
    the very floats of the step in parts (compiled pieces and numpy glue,
    the path of any other model): steps taken, refused and below the
    tolerance alike."""
    model, rng = MODELS[name], np.random.default_rng(4)
    mpc = TrackingMPC(model, DT)
    whole, parts = step_for(model, mpc), step_for(model, mpc)
    parts._compiled_model = None
    problems = [random_problem(rng) for _ in range(40)]
    reference, u = problems[0]
    for _ in range(30):  # near the optimum: steps below the tolerance
        u = parts(reference, u)
    problems.append((reference, u))
    outcomes = set()
    for reference, u in problems:
        expected = parts(reference, u)
        np.testing.assert_array_equal(whole(reference, u), expected)
        outcomes.add(np.array_equal(expected, u))
    assert outcomes == {True, False}


def test_compiled_model_describes_the_two_models_only():
    kind, parameters = compiled_model(DubinsCar(turning_radius=1.5))
    assert kind == DUBINS and parameters.tolist() == [1.5, 0.0, 0.0]
    kind, parameters = compiled_model(KinematicBicycle(0.4, 0.5, max_speed=2.0))
    assert kind == BICYCLE and parameters.tolist() == [0.4, 0.5, 2.0]
    assert compiled_model(_OtherModel(turning_radius=1.0)) is None


@pytest.mark.parametrize("num_poses", [1, 2, 26])
def test_reference_in_body_equals_sampling_then_relative_poses(num_poses):
    """The tracker's compiled reference equals ReferencePath.sample followed
    by relative_poses bit for bit, before, inside and after the path."""
    rng = np.random.default_rng(num_poses)
    for _ in range(50):
        X_WP = np.cumsum(rng.normal(0, 1, (num_poses, 3)), axis=0)
        path = ReferencePath(X_WP, rng.uniform(-1, 5), rng.uniform(0.05, 0.3))
        times = path.start_time + rng.uniform(-1, 3) + np.arange(T + 1) * DT
        X_WB = rng.normal(0, 3, 3)
        np.testing.assert_array_equal(
            reference_in_body(path.X_WP, path.start_time, path.dt, times, X_WB),
            relative_poses(X_WB, path.sample(times)))


def test_shifted_inputs_equal_np_interp():
    rng = np.random.default_rng(5)
    knots = np.arange(T)
    for shift in [0.0, 0.2, 1.0, 2.7, T + 3.0, *rng.uniform(0, 3, 20)]:
        inputs = rng.normal(0, 1, (T, 2))
        expected = np.stack([np.interp(knots + shift, knots, inputs[:, i]) for i in range(2)],
                            -1)
        np.testing.assert_array_equal(shifted_inputs(inputs, shift), expected)


@pytest.mark.parametrize("model", [*MODELS.values(), KinematicBicycle(0.4, 0.5),
                                   DubinsCar(turning_radius=2.0),
                                   _OtherModel(turning_radius=1.0, max_speed=1.0)], ids=repr)
def test_compiled_twists_equal_the_models_own(model):
    """The compiled twists of the Dubins car and the bicycle (and the torch
    fallback of any other model) against the models' torch code (itself
    checked against autograd), at random inputs, at zero and far in the
    saturation."""
    rng = np.random.default_rng(3)
    u = np.concatenate([rng.normal(0, 2, (200, 2)),
                        [[0.0, 0.0], [-0.0, 0.3], [0.0, -5.0], [40.0, 40.0], [-40.0, 1e-9]]])
    actual = twists(model, u.reshape(41, 5, 2))
    with torch.inference_mode():
        expected = model.twist_and_jacobian(torch.from_numpy(u))
    for got, want in zip(actual, expected):
        np.testing.assert_allclose(got.reshape(want.shape), want.numpy(), rtol=1e-13,
                                   atol=1e-15)


@pytest.mark.parametrize("name", MODELS)
def test_jacobian_matches_finite_differences(name):
    model, rng = MODELS[name], np.random.default_rng(1)
    step = step_for(model, TrackingMPC(model, DT))
    _, u = random_problem(rng)
    with torch.inference_mode():
        v, omega, J = (x.numpy() for x in model.twist_and_jacobian(torch.from_numpy(u)))
    S = rollout_jacobian(rollout(v, omega, DT), v, omega, J, DT)
    eps = 1e-6
    for s in range(T):
        for j in range(2):
            du = np.zeros_like(u)
            du[s, j] = eps
            numeric = (rollout(*step.twist(u + du), DT) -
                       rollout(*step.twist(u - du), DT)) / (2 * eps)
            np.testing.assert_allclose(S[:, :, s, j], numeric, atol=1e-6)


def test_repeated_steps_reach_the_mpc_optimum():
    model = MODELS["bicycle"]
    solver = TrackingMPC(model, DT, max_iterations=50, tolerance=1e-9)
    step = GaussNewtonStep(model, DT, solver.Q.numpy(), solver.R.numpy(),
                           solver.Q_terminal.numpy(), T, 1e-9)
    reference, u = random_problem(np.random.default_rng(2))
    for _ in range(40):
        u = step(reference, u)
    expected = solver(torch.from_numpy(reference)[None]).inputs[0].numpy()
    np.testing.assert_allclose(u, expected, atol=1e-6)


def test_tracker_gauss_newton_updates_equal_the_torch_solver():
    """The tracker's warm updates with hessian="gauss-newton" (numpy) give
    the actuation of the same update made by the torch solver."""
    model = MODELS["bicycle"]
    tracker = MpcTracker(model, MpcTrackerConfig(hessian="gauss-newton"))
    torch_step = TrackingMPC(model, DT, max_iterations=1, hessian="gauss-newton")
    t = np.arange(40) * DT
    X_WP = np.stack([1.2 * t, 0.6 * np.sin(0.4 * t), np.arctan(0.24 * np.cos(0.4 * t))], -1)
    reference = ReferencePath(X_WP, 0.0, DT)
    memory = np.concatenate(([math.nan], np.zeros(2 * T)))
    X_WB = np.array([0.0, 0.1, 0.05])
    for k in range(10):
        time = 0.02 * k
        previous = memory.copy()
        u, memory = tracker._control(time, X_WB, reference, memory)
        if k > 0:
            shifted = np.arange(T) + (time - previous[0]) / DT
            u_init = np.stack([np.interp(shifted, np.arange(T), previous[1:].reshape(T, 2)[:, i])
                               for i in range(2)], -1)
            target = relative_poses(X_WB, reference.sample(time + np.arange(T + 1) * DT))
            expected = torch_step(torch.from_numpy(target)[None],
                                  u_init=torch.from_numpy(u_init)[None]).inputs[0, 0].numpy()
            np.testing.assert_allclose(u, expected, atol=1e-10)
        X_WB = X_WB + np.array([0.024, 0.002, 0.001])
    assert tracker.cold_solves == 1
