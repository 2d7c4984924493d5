import math

import pytest
import torch

from ikap_drake.kinematics import (DubinsCar, KinematicBicycle, compose, inverse,
                                   relative, se2_rollout, se2_step, se2_step_jacobians,
                                   transform_points, wrap_angle)

MODELS = [DubinsCar(), DubinsCar(turning_radius=1.46), DubinsCar(1.0, max_speed=2.0),
          KinematicBicycle(), KinematicBicycle(0.3, 0.6, max_speed=3.0)]


def test_step_matches_closed_form_arc():
    v, omega, dt = 1.3, 0.7, 0.9
    X = torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)
    X_next = se2_step(X, torch.tensor([v], dtype=torch.float64),
                      torch.tensor([omega], dtype=torch.float64), dt)[0]
    radius, phi = v / omega, omega * dt
    expected = torch.tensor([radius * math.sin(phi), radius * (1 - math.cos(phi)), phi],
                            dtype=torch.float64)
    torch.testing.assert_close(X_next, expected, rtol=0, atol=1e-12)


def test_step_matches_closed_form_line_in_rotated_frame():
    X = torch.tensor([2.0, -1.0, 2.5], dtype=torch.float64)
    X_next = se2_step(X, torch.tensor(0.8, dtype=torch.float64),
                      torch.tensor(0.0, dtype=torch.float64), 2.0)
    expected = torch.tensor([2.0 + 1.6 * math.cos(2.5), -1.0 + 1.6 * math.sin(2.5), 2.5],
                            dtype=torch.float64)
    torch.testing.assert_close(X_next, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("omega", [0.0, 1e-7, 1e-3, 0.5, -3.0])
def test_step_is_exact_under_subdivision(omega):
    """A constant twist for dt equals ten steps of dt/10 (Euler would not)."""
    X = torch.tensor([0.3, 0.2, -0.4], dtype=torch.float64)
    v, w = torch.tensor(1.7, dtype=torch.float64), torch.tensor(omega, dtype=torch.float64)
    one = se2_step(X, v, w, 1.0)
    many = X
    for _ in range(10):
        many = se2_step(many, v, w, 0.1)
    torch.testing.assert_close(one, many, rtol=0, atol=1e-12)


def test_step_float32_small_angle_series_is_accurate():
    """Near omega*dt = 0.1 (the series switch) float32 keeps ~1e-7 accuracy."""
    X = torch.zeros(3)
    for phi in (0.0999, 0.1001, 1e-4):
        out = se2_step(X, torch.tensor(1.0), torch.tensor(phi), 1.0)
        ref = se2_step(X.double(), torch.tensor(1.0).double(),
                       torch.tensor(phi).double(), 1.0)
        assert (out.double() - ref).abs().max() < 1e-6


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("model", MODELS, ids=lambda m: repr(m))
def test_jacobians_match_jacrev(model, dtype):
    torch.manual_seed(0)
    X = torch.randn(7, 3, dtype=dtype)
    u = torch.randn(7, 2, dtype=dtype)
    u[0] = torch.tensor([1.0, 0.0])  # straight line
    u[1] = torch.tensor([0.5, 1e-5])  # near-straight, series branch
    u[2, 0] = 0.0  # standing still
    X_next, A, B = model.step_and_jacobians(X, u, 0.1)
    A_ref, B_ref = torch.func.vmap(torch.func.jacrev(
        lambda x, uu: model.step(x, uu, 0.1), argnums=(0, 1)))(X, u)
    tol = 1e-12 if dtype == torch.float64 else 2e-6
    torch.testing.assert_close(A, A_ref, rtol=0, atol=tol)
    torch.testing.assert_close(B, B_ref, rtol=0, atol=tol)
    torch.testing.assert_close(X_next, model.step(X, u, 0.1), rtol=0, atol=tol)
    assert X_next.dtype == A.dtype == B.dtype == dtype


@pytest.mark.parametrize("model", MODELS, ids=lambda m: repr(m))
def test_time_derivatives_are_the_limit_of_the_step(model):
    X = torch.tensor([[0.4, -0.2, 1.1]], dtype=torch.float64)
    u = torch.tensor([[0.9, 0.4]], dtype=torch.float64)
    h = 1e-6
    finite_difference = (model.step(X, u, h) - X) / h
    torch.testing.assert_close(model.time_derivatives(X, u), finite_difference,
                               rtol=0, atol=1e-5)


def test_wrap_angle():
    angles = torch.tensor([0.0, math.pi - 1e-9, math.pi + 0.1, -math.pi - 0.1, 7.0, -20.0],
                          dtype=torch.float64)
    wrapped = wrap_angle(angles)
    assert torch.all(wrapped >= -math.pi) and torch.all(wrapped < math.pi)
    torch.testing.assert_close(torch.sin(wrapped), torch.sin(angles))
    torch.testing.assert_close(torch.cos(wrapped), torch.cos(angles))
    assert wrap_angle(torch.tensor(math.pi + 0.1)).item() == pytest.approx(-math.pi + 0.1)


def test_steps_keep_yaw_continuous():
    X = torch.tensor([0.0, 0.0, 3.0])
    X_next = se2_step(X, torch.tensor(1.0), torch.tensor(2.0), 0.5)
    assert X_next[2].item() == pytest.approx(4.0)  # not wrapped to 4 - 2 pi


@pytest.mark.parametrize("model", [DubinsCar(turning_radius=1.46), DubinsCar(0.5, 1.0),
                                   KinematicBicycle.from_turning_radius(1.46),
                                   KinematicBicycle(0.8, 1.2)], ids=repr)
def test_saturation_honours_min_turning_radius(model):
    torch.manual_seed(1)
    u = torch.randn(10_000, 2, dtype=torch.float64) * torch.tensor([3.0, 50.0],
                                                                   dtype=torch.float64)
    v, omega = model.twist(u)
    # |omega| <= sqrt(v^2 + eps^2) / R_min, eps = 1e-3 m/s (a bicycle: eps = 0).
    assert torch.all(omega.abs() <= torch.sqrt(v * v + 1e-6) / model.min_turning_radius)
    moving = v.abs() > 0.1
    curvature = (omega[moving] / v[moving]).abs()
    assert curvature.max() <= 1 / model.min_turning_radius * (1 + 1e-4)
    # ... and the limit is approached, not just respected.
    assert curvature.max() >= 0.95 / model.min_turning_radius


def test_bicycle_turning_radius_relation():
    bicycle = KinematicBicycle.from_turning_radius(1.46, wheelbase=0.4)
    assert bicycle.min_turning_radius == pytest.approx(1.46)
    assert math.tan(bicycle.max_steering) == pytest.approx(0.4 / 1.46)


@pytest.mark.parametrize("model", MODELS, ids=repr)
def test_input_for_twist_round_trip(model):
    v = torch.tensor([0.5, 1.0, -0.7, 1.2], dtype=torch.float64)
    radius = 3.0 * (model.min_turning_radius or 1.0)
    omega = torch.tensor([0.0, 1.0, -0.7, -1.2], dtype=torch.float64) / radius
    v_out, omega_out = model.twist(model.input_for_twist(v, omega))
    torch.testing.assert_close(v_out, v, rtol=0, atol=1e-9)
    torch.testing.assert_close(omega_out, omega, rtol=0, atol=1e-9)


def test_input_for_infeasible_twist_is_clipped_inside_the_limit():
    model = DubinsCar(turning_radius=2.0)
    v, omega = model.twist(model.input_for_twist(torch.tensor([1.0]), torch.tensor([5.0])))
    assert torch.isfinite(omega).all()
    assert 0.9 * 0.5 < omega.item() <= 0.5


def test_frame_algebra():
    torch.manual_seed(2)
    X_WA, X_AB = torch.randn(2, 5, 3, dtype=torch.float64)
    X_WB = compose(X_WA, X_AB)
    torch.testing.assert_close(relative(X_WA, X_WB)[..., :2], X_AB[..., :2])
    torch.testing.assert_close(wrap_angle(relative(X_WA, X_WB)[..., 2] - X_AB[..., 2]),
                               torch.zeros(5, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(compose(X_WA, inverse(X_WA)),
                               torch.zeros(5, 3, dtype=torch.float64), atol=1e-12, rtol=0)
    p_BQ = torch.randn(5, 4, 2, dtype=torch.float64)
    p_WQ = transform_points(X_WB, p_BQ)
    p_WQ_two_steps = transform_points(X_WA, transform_points(X_AB, p_BQ))
    torch.testing.assert_close(p_WQ, p_WQ_two_steps)


def test_bad_shapes_and_parameters_raise_clear_errors():
    with pytest.raises(ValueError, match=r"input must have shape \(\.\.\., 2\)"):
        DubinsCar().step(torch.zeros(3), torch.zeros(3), 0.1)
    with pytest.raises(ValueError, match="turning_radius must be a positive"):
        DubinsCar(turning_radius=-1.0)
    with pytest.raises(ValueError, match=r"max_steering must lie in \(0, pi/2\)"):
        KinematicBicycle(0.5, 2.0)
    with pytest.raises(ValueError, match="wheelbase"):
        KinematicBicycle(float("nan"), 0.3)


def test_se2_step_jacobians_broadcast_over_leading_dims():
    X = torch.randn(4, 6, 3)
    v, omega = torch.randn(4, 6), torch.randn(4, 6)
    X_next, A, G = se2_step_jacobians(X, v, omega, 0.2)
    assert X_next.shape == (4, 6, 3) and A.shape == (4, 6, 3, 3) and G.shape == (4, 6, 3, 2)
    assert se2_rollout(X[:, 0], v, omega, 0.2).shape == (4, 7, 3)
    # a batch of inputs over one initial pose broadcasts
    assert se2_rollout(X[0, 0], v, omega, 0.2).shape == (4, 7, 3)


@pytest.mark.parametrize("model", MODELS, ids=repr)
def test_twist_hessians_match_autograd(model):
    torch.manual_seed(4)
    u = torch.randn(6, 2, dtype=torch.float64)
    v, omega, J, H_v, H_omega = model.twist_hessians(u)
    twist = lambda x: torch.stack(model.twist(x))  # noqa: E731
    torch.testing.assert_close(J, torch.func.vmap(torch.func.jacrev(twist))(u))
    H = torch.func.vmap(torch.func.hessian(twist))(u)
    torch.testing.assert_close(H_v, H[:, 0])
    torch.testing.assert_close(H_omega, H[:, 1])


@pytest.mark.parametrize("model", MODELS, ids=repr)
def test_rollout_and_its_jacobian_match_steps_and_jacrev(model):
    torch.manual_seed(5)
    X0, u = torch.randn(3, 3, dtype=torch.float64), torch.randn(3, 7, 2, dtype=torch.float64)
    rollout = model.linearize_rollout(X0, u, 0.1)
    X, S = rollout.X, rollout.S
    stepped = [X0]
    for t in range(7):
        stepped.append(model.step(stepped[-1], u[:, t], 0.1))
    torch.testing.assert_close(X, torch.stack(stepped, 1), atol=1e-12, rtol=0)
    reference = torch.func.vmap(torch.func.jacrev(lambda x0, w: model.rollout(x0, w, 0.1),
                                                  argnums=1))(X0, u)
    torch.testing.assert_close(S, reference, atol=1e-12, rtol=0)


@pytest.mark.parametrize("model", MODELS, ids=repr)
def test_weighted_rollout_hessian_matches_autograd(model):
    torch.manual_seed(6)
    X0, u = torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 5, 2, dtype=torch.float64)
    weights = torch.randn(2, 6, 3, dtype=torch.float64)
    H = model.linearize_rollout(X0, u, 0.1, second_order=True).weighted_hessian(weights)
    total = lambda x0, w, lam: (model.rollout(x0, w.view(5, 2), 0.1) * lam).sum()  # noqa
    reference = torch.func.vmap(torch.func.hessian(total, argnums=1))(X0, u.reshape(2, 10),
                                                                      weights)
    torch.testing.assert_close(H, reference, atol=1e-11, rtol=0)
    torch.testing.assert_close(H, H.mT)


def test_weighted_rollout_hessian_at_zero_turn_rate():
    """At omega = 0 (the series branch) compare with central differences of
    the analytic gradient, since autograd's sinc'' is inexact at 0."""
    model = DubinsCar(turning_radius=1.0)
    X0 = torch.tensor([0.2, -0.1, 0.4], dtype=torch.float64)
    u = torch.tensor([[1.0, 0.0], [0.8, 0.0], [1.2, 0.3]], dtype=torch.float64)
    weights = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(7))

    def gradient(w):
        S = model.linearize_rollout(X0, w.view(3, 2), 0.1).S
        return torch.einsum("tisj,ti->sj", S, weights).reshape(6)

    h = 1e-6
    numeric = torch.stack([(gradient(u.reshape(6) + h * e) - gradient(u.reshape(6) - h * e))
                           / (2 * h) for e in torch.eye(6, dtype=torch.float64)], -1)
    rollout = model.linearize_rollout(X0, u, 0.1, second_order=True)
    torch.testing.assert_close(rollout.weighted_hessian(weights), numeric,
                               atol=1e-8, rtol=0)


@pytest.mark.parametrize("model", MODELS, ids=repr)
def test_step_linearization_matches_steps_and_autograd(model):
    torch.manual_seed(8)
    X0, u = torch.randn(2, 3, dtype=torch.float64), torch.randn(2, 5, 2, dtype=torch.float64)
    costates = torch.randn(2, 5, 3, dtype=torch.float64)
    steps = model.linearize_steps(X0, u, 0.1, second_order=True)
    torch.testing.assert_close(steps.X, model.rollout(X0, u, 0.1), atol=1e-12, rtol=0)
    _, A, B = model.step_and_jacobians(steps.X[:, :-1], u, 0.1)
    torch.testing.assert_close(steps.A, A, atol=1e-12, rtol=0)
    torch.testing.assert_close(steps.B, B, atol=1e-12, rtol=0)
    weighted = lambda z, lam: lam @ model.step(z[:3], z[3:], 0.1)  # noqa
    hessian = torch.func.vmap(torch.func.vmap(torch.func.hessian(weighted)))(
        torch.cat((steps.X[:, :-1], u), -1), costates)  # (2, 5, 5, 5) over (x, u)
    xx, ux, uu = steps.curvature(costates)
    torch.testing.assert_close(hessian[..., 2, 2], xx, atol=1e-11, rtol=0)
    torch.testing.assert_close(hessian[..., 3:, 2], ux, atol=1e-11, rtol=0)
    torch.testing.assert_close(hessian[..., 3:, 3:], uu, atol=1e-11, rtol=0)
    assert hessian[..., :2, :].abs().max() < 1e-12  # positions enter linearly
    assert hessian[..., 3:, :2].abs().max() < 1e-12


def test_step_curvature_at_zero_turn_rate():
    """At omega = 0 (the series branch): central differences of the analytic
    step Jacobians' weighted sum."""
    model = DubinsCar(turning_radius=1.0)
    X = torch.tensor([0.2, -0.1, 0.4], dtype=torch.float64)
    u = torch.tensor([1.0, 0.0], dtype=torch.float64)
    costate = torch.tensor([0.3, -0.7, 0.5], dtype=torch.float64)

    def gradient(z):
        _, A, B = model.step_and_jacobians(z[:3], z[3:], 0.1)
        return costate @ torch.cat((A, B), -1)

    z, h = torch.cat((X, u)), 1e-6
    numeric = torch.stack([(gradient(z + h * e) - gradient(z - h * e)) / (2 * h)
                           for e in torch.eye(5, dtype=torch.float64)], -1)
    xx, ux, uu = model.linearize_steps(X, u[None], 0.1, second_order=True).curvature(
        costate[None])
    torch.testing.assert_close(xx[0], numeric[2, 2], atol=1e-8, rtol=0)
    torch.testing.assert_close(ux[0], numeric[3:, 2], atol=1e-8, rtol=0)
    torch.testing.assert_close(uu[0], numeric[3:, 3:], atol=1e-8, rtol=0)


def test_weighted_hessian_needs_a_second_order_linearization():
    rollout = DubinsCar().linearize_rollout(torch.zeros(3), torch.zeros(4, 2), 0.1)
    with pytest.raises(ValueError, match="second_order=True"):
        rollout.weighted_hessian(torch.zeros(5, 3))
    steps = DubinsCar().linearize_steps(torch.zeros(3), torch.zeros(4, 2), 0.1)
    with pytest.raises(ValueError, match="second_order=True"):
        steps.curvature(torch.zeros(4, 3))
