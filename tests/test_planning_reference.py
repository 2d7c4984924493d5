import math

import pypose as pp
import pytest
import torch

from ikap_drake.planning import keypoints_to_reference
from ikap_drake.planning._reference import (_MIN_TANGENT_SQUARED, _spline_matrices,
                                            _spline_operator)

F64 = torch.float64


def circle_keypoints(radius, step, n):
    """Key points every ``step`` radians on a left-turning circle through the
    origin (centre (0, radius)), heading 0 at the origin."""
    phi = torch.arange(1, n + 1, dtype=F64) * step
    return torch.stack((radius * torch.sin(phi), radius * (1 - torch.cos(phi))), -1)[None]


@pytest.mark.parametrize("angle", [0.0, 0.7, -2.5])
def test_straight_keypoints_give_straight_uniform_reference(angle):
    direction = torch.tensor([math.cos(angle), math.sin(angle)], dtype=F64)
    keypoints = (torch.arange(1, 6, dtype=F64)[:, None] * 1.5 * direction)[None]
    reference = keypoints_to_reference(keypoints, 26)[0]
    expected_xy = torch.linspace(0, 7.5, 26, dtype=F64)[:, None] * direction
    torch.testing.assert_close(reference[:, :2], expected_xy, rtol=0, atol=1e-12)
    torch.testing.assert_close(reference[:, 2], torch.full((26,), angle, dtype=F64),
                               rtol=0, atol=1e-12)


def test_circle_headings_match_analytic_tangent():
    """Eight key points 30 deg apart on a 2 m circle, turning 240 deg (past pi).

    The tangent of a point p on the circle has heading phi(p) = atan2(p_x,
    R - p_y). Catmull-Rom tangents at interior knots of equally spaced circle
    points are exactly tangent; between knots the heading error is 0.56 deg
    here (tolerance 0.015 rad) and the radial error 3.4 mm (tolerance 5 mm).
    The end tangents are the first and last chords, off by half the step.
    """
    radius, step, n, per_segment = 2.0, math.radians(30), 8, 8
    reference = keypoints_to_reference(circle_keypoints(radius, step, n),
                                       n * per_segment + 1)[0]
    xy, yaw = reference[:, :2], reference[:, 2]
    phi = torch.atan2(xy[:, 0], radius - xy[:, 1])
    phi = torch.where(phi < -1e-9, phi + 2 * math.pi, phi)  # continuous past pi
    knots = torch.arange(per_segment, n * per_segment, per_segment)
    torch.testing.assert_close(yaw[knots], phi[knots], rtol=0, atol=1e-9)
    interior = slice(per_segment, -per_segment)
    assert (yaw[interior] - phi[interior]).abs().max() < 0.015
    radial = (xy - torch.tensor([0.0, radius], dtype=F64)).norm(dim=-1) - radius
    assert radial[interior].abs().max() < 0.005
    assert yaw[0].item() == pytest.approx(step / 2, abs=1e-12)
    assert yaw[-1].item() == pytest.approx(n * step - step / 2, abs=1e-12)
    assert (torch.diff(yaw[interior]) > 0).all() and yaw.max() > math.pi  # unwrapped


@pytest.mark.parametrize("per_segment", [4, 5])
def test_positions_match_pypose_chspline(per_segment):
    torch.manual_seed(0)
    keypoints = torch.randn(3, 5, 2, dtype=F64) * 2
    points = torch.cat((torch.zeros(3, 1, 2, dtype=F64), keypoints), 1)
    expected = pp.chspline(points, 1 / per_segment)
    reference = keypoints_to_reference(keypoints, 5 * per_segment + 1)
    torch.testing.assert_close(reference[..., :2], expected, rtol=0, atol=1e-12)


def test_headings_match_finite_differences_of_pypose_chspline():
    torch.manual_seed(1)
    keypoints = torch.randn(2, 4, 2, dtype=F64) + torch.tensor([1.0, 0.0], dtype=F64)
    points = torch.cat((torch.zeros(2, 1, 2, dtype=F64), keypoints), 1)
    fine = pp.chspline(points, 1 / 256)  # 4 * 256 + 1 samples
    # Central differences at the 4 * 8 + 1 coarse poses, excluding the ends
    # and the knots (the tangent is continuous there, one-sided is enough).
    idx = torch.arange(1, 32) * 32
    idx = idx[idx % 256 != 0]
    velocity = fine[:, idx + 1] - fine[:, idx - 1]
    expected = torch.atan2(velocity[..., 1], velocity[..., 0])
    yaw = keypoints_to_reference(keypoints, 33)[..., 2][:, idx // 32]
    difference = torch.remainder(yaw - expected + math.pi, 2 * math.pi) - math.pi
    assert difference.abs().max() < 1e-4


def test_gradcheck_float64():
    torch.manual_seed(2)
    keypoints = (torch.randn(2, 3, 2, dtype=F64) + 1).requires_grad_()
    assert torch.autograd.gradcheck(lambda k: keypoints_to_reference(k, 7), (keypoints,))


@pytest.mark.parametrize("keypoints", [
    torch.zeros(2, 5, 2),
    torch.tensor([[[1.0, 0.0], [2.0, 1.0], [2.0, 1.0], [2.0, 1.0], [2.0, 1.0]]]),
    torch.tensor([[[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [3.0, 1.0]]]),
], ids=["all_at_origin", "repeated_at_end", "repeated_at_start"])
def test_degenerate_keypoints_stay_finite(keypoints):
    keypoints = keypoints.clone().requires_grad_()
    reference = keypoints_to_reference(keypoints, 26)
    assert torch.isfinite(reference).all()
    (reference ** 2).sum().backward()
    assert torch.isfinite(keypoints.grad).all()
    torch.testing.assert_close(reference[:, 0, :2], torch.zeros_like(keypoints[:, 0]))
    torch.testing.assert_close(reference[:, -1, :2], keypoints[:, -1].detach())


def test_all_at_origin_gives_zero_reference():
    reference = keypoints_to_reference(torch.zeros(1, 5, 2), 11)
    assert torch.equal(reference, torch.zeros(1, 11, 3))


def test_stationary_tail_holds_heading():
    """After the last key point is reached and repeated the path stands
    still; its heading is the last valid one, not an atan2(0, 0) artefact."""
    keypoints = torch.tensor([[[1.0, 1.0], [2.0, 2.0], [3.0, 3.0], [3.0, 3.0],
                               [3.0, 3.0]]], dtype=F64)
    reference = keypoints_to_reference(keypoints, 26)[0]
    still = torch.arange(20, 26)  # segment 4 (s in [4, 5]) is the constant point
    torch.testing.assert_close(reference[still, :2], keypoints[0, -1].expand(6, 2))
    assert (reference[still, 2] == reference[19, 2]).all()


def test_shapes_dtypes_and_errors():
    reference = keypoints_to_reference(torch.randn(4, 3, 2), 10)
    assert reference.shape == (4, 10, 3) and reference.dtype == torch.float32
    assert keypoints_to_reference(torch.randn(1, 1, 2, dtype=F64), 2).dtype == F64
    for bad in (torch.randn(4, 3), torch.randn(4, 3, 3), torch.zeros(4, 0, 2),
                torch.zeros(1, 3, 2, dtype=torch.long)):
        with pytest.raises(ValueError, match=r"\(B, n, 2\)"):
            keypoints_to_reference(bad, 10)
    with pytest.raises(ValueError, match="num_poses"):
        keypoints_to_reference(torch.randn(1, 3, 2), 1)


def oracle_reference(keypoints, num_poses):
    """(B, T+1, 3) float64 poses, one pose at a time: positions from the
    float64 spline matrices, headings held over vanishing tangents (the first
    valid one before it, 0 without any) and unwrapped."""
    position, derivative = _spline_matrices(keypoints.shape[1], num_poses)
    out = []
    for points in keypoints.double():
        xy, velocity = position @ points, derivative @ points
        valid = [(v * v).sum() > _MIN_TANGENT_SQUARED for v in velocity]
        raw = [math.atan2(v[1], v[0]) for v in velocity.tolist()]
        first = next((j for j, ok in enumerate(valid) if ok), None)
        yaw, held = [], 0.0 if first is None else raw[first]
        for j in range(num_poses):
            held = raw[j] if valid[j] else held
            yaw.append(held)
        for j in range(1, num_poses):
            step = (yaw[j] - yaw[j - 1] + math.pi) % (2 * math.pi) - math.pi
            yaw[j] = yaw[j - 1] + step
        out.append(torch.cat((xy, torch.tensor(yaw, dtype=F64)[:, None]), 1))
    return torch.stack(out)


def assert_same_poses(actual, expected):
    """Positions to 1e-5 m; headings to 1e-5 rad modulo 2 pi (a reversal of
    exactly pi, as behind repeated key points, unwraps to either side)."""
    torch.testing.assert_close(actual[..., :2], expected[..., :2], rtol=0, atol=1e-5)
    step = torch.remainder(actual[..., 2] - expected[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert step.abs().max() < 1e-5


@pytest.mark.parametrize("num_poses", [2, 11, 26])
def test_reference_matches_a_per_pose_oracle(num_poses):
    torch.manual_seed(0)
    keypoints = torch.cat((
        torch.randn(4, 5, 2) * 3,
        torch.zeros(1, 5, 2),
        torch.tensor([[[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]]),
        torch.tensor([[[1.0, 0.0], [1.0, 0.0], [-1.0, 0.5], [2.0, 0.0], [2.0, 0.0]]])))
    expected = oracle_reference(keypoints, num_poses)
    for dtype in (torch.float32, F64):
        assert_same_poses(keypoints_to_reference(keypoints.to(dtype), num_poses),
                          expected.to(dtype))
        with torch.inference_mode():
            assert_same_poses(keypoints_to_reference(keypoints.to(dtype), num_poses),
                              expected.to(dtype))


def test_cached_matrix_first_built_in_inference_mode_allows_backward():
    _spline_operator.cache_clear()
    with torch.inference_mode():
        keypoints_to_reference(torch.randn(1, 3, 2), 7)
    keypoints = torch.randn(2, 3, 2, requires_grad=True)
    keypoints_to_reference(keypoints, 7).sum().backward()
    assert torch.isfinite(keypoints.grad).all()
