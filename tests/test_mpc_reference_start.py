"""TrackingMPC(warm_start="reference-lqr"): the multiple-shooting LQR step
about the reference states, against a dense solve of the same problem."""

import pytest
import torch

from ikap_drake.hostile import hostile_references
from ikap_drake.kinematics import DubinsCar, KinematicBicycle
from ikap_drake.mpc import TrackingMPC, warm_start_inputs

DT = 0.1
MODELS = [DubinsCar(turning_radius=1.46), KinematicBicycle.from_turning_radius(1.0)]


def references(batch=6, horizon=8, seed=2):
    return hostile_references(batch, horizon, DT, 1.46, seed=seed, dtype=torch.float64)[0]


@pytest.mark.parametrize("model", MODELS, ids=["dubins", "bicycle"])
def test_reference_lqr_step_minimises_the_linearised_problem(model):
    """The gains' step from dx_0 = 0 (du_t = K_t dx_t + k_t through the
    gapped linear dynamics) is the minimiser of the quadratic
    sum_t dx_t^T Q_t dx_t + (u_t + du_t)^T R (u_t + du_t) subject to
    dx_{t+1} = A_t dx_t + B_t du_t + c_t, solved densely here."""
    reference = references()
    B, T = reference.shape[0], reference.shape[1] - 1
    mpc = TrackingMPC(model, DT, Q=(1.0, 2.0, 0.3), R=(0.05, 0.02), Q_terminal=(3.0, 3.0, 1.0))
    x_init = 0.2 * torch.randn(B, 3, generator=torch.Generator().manual_seed(1),
                               dtype=torch.float64)
    u = warm_start_inputs(model, reference, DT)
    _, gaps, A, G, gains = mpc._reference_lqr(reference, x_init, u)
    dx, du = torch.zeros(B, 3, dtype=torch.float64), []
    for t in range(T):
        du.append((gains[:, t, :, :3] @ dx.unsqueeze(-1)).squeeze(-1) + gains[:, t, :, 3])
        dx = (A[:, t] @ dx.unsqueeze(-1) + G[:, t] @ du[-1].unsqueeze(-1)).squeeze(-1) \
            + gaps[:, t]
    du = torch.stack(du, 1).reshape(B, 2 * T)
    # dense: dx_{1..T} = M du + m, by superposition of the linear dynamics
    M = torch.zeros(B, 3 * T, 2 * T, dtype=torch.float64)
    m = torch.zeros(B, 3 * T, dtype=torch.float64)
    for s in range(T):  # rows 3t..3t+2 hold dx_{t+1}
        response, propagated = G[:, s], gaps[:, s]
        for t in range(s, T):
            if t > s:
                response = A[:, t] @ response
                propagated = (A[:, t] @ propagated.unsqueeze(-1)).squeeze(-1)
            M[:, 3 * t:3 * t + 3, 2 * s:2 * s + 2] = response
            m[:, 3 * t:3 * t + 3] += propagated
    W = torch.block_diag(*[mpc.Q] * (T - 1), mpc.Q_terminal)
    Rbar = torch.block_diag(*[mpc.R] * T)
    H = M.mT @ W @ M + Rbar
    rhs = -(M.mT @ (W @ m.unsqueeze(-1)) + Rbar @ u.reshape(B, 2 * T, 1))
    expected = torch.linalg.solve(H, rhs).squeeze(-1)
    torch.testing.assert_close(du, expected, atol=1e-9, rtol=1e-9)


@pytest.mark.parametrize("model", MODELS, ids=["dubins", "bicycle"])
def test_reference_start_never_costs_more_than_the_arcs(model):
    reference = references(64, 25, seed=3)
    mpc = TrackingMPC(model, DT)
    x_init = torch.zeros(64, 3, dtype=torch.float64)
    arcs = warm_start_inputs(model, reference, DT)
    start = mpc._reference_start(reference, x_init, arcs)

    def cost(u):
        return mpc.tracking_cost(model.rollout(x_init, u, DT), u, reference)

    assert (cost(start) <= cost(arcs)).all()
    assert (cost(start) < 0.9 * cost(arcs)).float().mean() > 0.5


def test_reference_start_leaves_a_given_u_init_alone():
    reference = references()
    u_init = warm_start_inputs(MODELS[0], reference, DT)
    solutions = [TrackingMPC(MODELS[0], DT, warm_start=start, max_iterations=1)(
        reference, u_init=u_init) for start in ("arcs", "reference-lqr")]
    torch.testing.assert_close(solutions[0].inputs, solutions[1].inputs, atol=0, rtol=0)


def test_bad_warm_start_raises():
    with pytest.raises(ValueError, match="warm_start must be 'arcs' or 'reference-lqr', "
                                         "got 'pursuit'"):
        TrackingMPC(MODELS[0], DT, warm_start="pursuit")
