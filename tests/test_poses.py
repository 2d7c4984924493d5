"""The numpy SE(2) poses against their torch twins in ikap_drake.kinematics."""

import math

import numpy as np
import pytest
import torch

from ikap_drake import kinematics, poses


def _random_poses(rng, shape):
    """Poses (*shape, 3): positions of a few meters, any heading."""
    return np.concatenate((rng.normal(scale=3.0, size=shape + (2,)),
                           rng.uniform(-10.0, 10.0, size=shape + (1,))), -1)


SHAPES = [((3,), (3,)), ((3,), (7, 3)), ((7, 3), (3,)), ((7, 3), (7, 3)), ((4, 1, 3), (5, 3))]


@pytest.mark.parametrize("shape_a, shape_b", SHAPES)
def test_compose_inverse_and_relative_match_the_torch_kinematics(shape_a, shape_b):
    rng = np.random.default_rng(0)
    X_a, X_b = _random_poses(rng, shape_a[:-1]), _random_poses(rng, shape_b[:-1])
    T_a, T_b = torch.from_numpy(X_a), torch.from_numpy(X_b)
    np.testing.assert_allclose(poses.compose(X_a, X_b),
                               kinematics.compose(T_a, T_b).numpy(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(poses.inverse(X_a), kinematics.inverse(T_a).numpy(),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(poses.relative(X_a, X_b),
                               kinematics.relative(T_a, T_b).numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("shape_pose, shape_points", [((3,), (6, 2)), ((4, 3), (4, 6, 2)),
                                                      ((4, 3), (6, 2))])
def test_transform_points_matches_the_torch_kinematics(shape_pose, shape_points):
    rng = np.random.default_rng(1)
    X_AB = _random_poses(rng, shape_pose[:-1])
    p_BQ = rng.normal(scale=3.0, size=shape_points)
    np.testing.assert_allclose(
        poses.transform_points(X_AB, p_BQ),
        kinematics.transform_points(torch.from_numpy(X_AB), torch.from_numpy(p_BQ)).numpy(),
        rtol=0, atol=1e-12)


def test_wrap_matches_the_torch_kinematics_on_floats_and_arrays():
    angles = np.random.default_rng(2).uniform(-30.0, 30.0, size=1000)
    expected = kinematics.wrap_angle(torch.from_numpy(angles)).numpy()
    np.testing.assert_allclose(poses.wrap(angles), expected, rtol=0, atol=1e-12)
    assert all(math.isclose(poses.wrap(float(a)), e, abs_tol=1e-12)
               for a, e in zip(angles, expected))
    assert poses.wrap(math.pi) == -math.pi
    assert np.all((poses.wrap(angles) >= -math.pi) & (poses.wrap(angles) < math.pi))


def test_a_pose_composed_with_its_inverse_is_the_identity():
    X = _random_poses(np.random.default_rng(3), (50,))
    for identity in (poses.compose(X, poses.inverse(X)), poses.compose(poses.inverse(X), X),
                     poses.relative(X, X)):
        np.testing.assert_allclose(identity, np.zeros((50, 3)), rtol=0, atol=1e-12)


def test_relative_undoes_compose():
    rng = np.random.default_rng(4)
    X_WA, X_AB = _random_poses(rng, ()), _random_poses(rng, (9,))
    np.testing.assert_allclose(poses.relative(X_WA, poses.compose(X_WA, X_AB)), X_AB,
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(poses.transform_points(X_WA, X_AB[:, :2]),
                               poses.compose(X_WA, X_AB)[:, :2], rtol=0, atol=1e-12)


def test_the_poses_accept_sequences():
    np.testing.assert_allclose(poses.compose((1.0, 2.0, math.pi / 2), [1.0, 0.0, 0.5]),
                               [1.0, 3.0, math.pi / 2 + 0.5], rtol=0, atol=1e-15)
