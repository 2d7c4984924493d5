import math

import pytest
import torch

from ikap_drake.costs import (collision_labels, environment_cost, fear_cost, goal_cost,
                              obstacle_cost, straight_path_cost, tracking_cost)


def test_obstacle_cost_by_hand():
    d = torch.tensor([2.0, 1.0, 0.5, 0.0, -0.5])
    torch.testing.assert_close(obstacle_cost(d, 1.0), torch.tensor([0.0, 0.0, 0.25, 1.0, 2.25]))
    with pytest.raises(ValueError, match="safety_distance must be positive"):
        obstacle_cost(d, 0.0)


def test_obstacle_cost_gradient_pushes_away_from_obstacles():
    d = torch.tensor([0.3], requires_grad=True)
    obstacle_cost(d, 1.0).sum().backward()
    assert d.grad.item() == pytest.approx(-2 * 0.7)  # d/dd (1 - d)^2


def test_collision_labels_and_fear_cost_by_hand():
    distances = torch.tensor([[1.0, 0.5, 0.2], [1.0, 0.9, 0.31]])
    labels = collision_labels(distances, robot_radius=0.3)
    torch.testing.assert_close(labels, torch.tensor([1.0, 0.0]))
    logit = torch.tensor([0.0, 2.0])
    # -log(sigmoid(0)) = log 2; -log(1 - sigmoid(2)) = log(1 + e^2)
    torch.testing.assert_close(fear_cost(logit, labels),
                               torch.tensor([math.log(2.0), math.log(1 + math.e ** 2)]))


def test_environment_cost_by_hand():
    keypoints = torch.tensor([[2.0, 0.5]])  # costs 0 and 0.25 -> mean 0.125
    path = torch.tensor([[0.0, 1.0, 1.5, -1.0]])  # costs 1, 0, 0, 4 -> mean 1.25
    torch.testing.assert_close(environment_cost(keypoints, path, 1.0), torch.tensor([1.375]))


def test_goal_cost_by_hand():
    torch.testing.assert_close(goal_cost(torch.tensor([[3.0, 4.0]]), torch.zeros(1, 2)),
                               torch.tensor([math.log(6.0)]))
    assert goal_cost(torch.ones(1, 2), torch.ones(1, 2)).item() == 0.0


def test_straight_path_cost_by_hand():
    last = torch.tensor([[4.0, 0.0]])
    uniform = torch.stack((torch.arange(5.0), torch.zeros(5)), -1).unsqueeze(0)
    assert straight_path_cost(uniform, last).item() == pytest.approx(0.0, abs=1e-7)
    bent = uniform.clone()
    bent[0, 2, 1] = 1.0  # one point 1 m off the line: mean over 4 points
    assert straight_path_cost(bent, last).item() == pytest.approx(0.25)


def test_tracking_cost_by_hand_with_wrapped_heading():
    reference = torch.zeros(1, 3, 3)
    states = torch.tensor([[[5.0, 5.0, 0.0], [3.0, 4.0, 0.0], [0.0, 0.0, 2 * math.pi + 0.5]]])
    # t = 0 is not counted; errors 5 and 0.5 (2 pi wraps away)
    assert tracking_cost(states, reference).item() == pytest.approx(2.75)


def test_costs_are_differentiable_at_zero_error():
    path = torch.zeros(1, 4, 3, requires_grad=True)
    tracking_cost(path, torch.zeros(1, 4, 3)).sum().backward()
    assert torch.isfinite(path.grad).all()
