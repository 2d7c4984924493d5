"""The inference path (``Planner.plan``: channels-last convolutions under
``torch.inference_mode``) against the training path (``Planner.forward``)."""

import pytest
import torch
import torch.nn.functional as F

from ikap_drake.planning import Planner, PlannerNetwork, preset
from ikap_drake.planning._networks import Conv2d


def random_depth(batch, seed=0):
    generator = torch.Generator().manual_seed(seed)
    depth = torch.rand(batch, 1, 90, 160, generator=generator) * 12
    depth[:, :, ::7, ::5] = float("inf")
    depth[:, :, 3::11, ::3] = 0.0
    return depth


@pytest.fixture
def planner():
    torch.manual_seed(0)
    return Planner(PlannerNetwork(preset("cpu")))


def assert_plan_matches_forward(planner, depth, goal):
    fast = planner.plan(depth, goal)
    slow = planner(depth, goal)
    for a, b in zip(fast, slow):
        torch.testing.assert_close(a, b.detach(), rtol=0, atol=1e-5)


@pytest.mark.parametrize("batch", [1, 3])
def test_plan_matches_forward(planner, batch):
    goal = torch.tensor([[6.0, 1.5], [3.0, -2.0], [0.5, 0.2]])[:batch]
    assert_plan_matches_forward(planner, random_depth(batch), goal)


def test_inference_runs_channels_last_and_training_does_not(planner):
    stem = planner.network.perception.stem
    image = torch.rand(1, 1, 90, 160)
    with torch.inference_mode():
        assert stem(image).is_contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        assert stem(image).is_contiguous()
    output = stem(image)
    torch.testing.assert_close(output, F.conv2d(image, stem.weight, None, 2, 2),
                               rtol=0, atol=0)
    assert output.requires_grad


def test_cached_weights_follow_weight_changes(planner):
    depth, goal = random_depth(1), torch.tensor([[6.0, 1.5]])
    planner.plan(depth, goal)
    with torch.no_grad():  # an optimizer step: in place
        for parameter in planner.parameters():
            parameter.mul_(0.9)
    assert_plan_matches_forward(planner, depth, goal)
    torch.manual_seed(1)
    planner.network.load_state_dict(PlannerNetwork(preset("cpu")).state_dict())
    assert_plan_matches_forward(planner, depth, goal)
    stem = planner.network.perception.stem
    stem.weight = torch.nn.Parameter(torch.randn_like(stem.weight))
    assert_plan_matches_forward(planner, depth, goal)
    planner.double()
    assert_plan_matches_forward(planner, depth.double(), goal.double())
    assert planner.plan(depth, goal).reference.dtype == torch.float64


def test_gradients_and_state_dict_unchanged_by_inference(planner):
    depth, goal = random_depth(2), torch.tensor([[6.0, 1.5], [3.0, -2.0]])

    def gradients():
        planner.zero_grad()
        result = planner(depth, goal)
        (result.reference.square().sum() + result.collision_logit.sum()).backward()
        return {name: p.grad.clone() for name, p in planner.named_parameters()}

    keys = list(planner.state_dict())
    before = gradients()
    planner.plan(depth, goal)
    after = gradients()
    assert list(planner.state_dict()) == keys
    for name in before:
        assert torch.equal(before[name], after[name]), name


def test_network_built_in_inference_mode_plans(planner):
    with torch.inference_mode():
        network = PlannerNetwork(preset("cpu"))
        network.load_state_dict(planner.network.state_dict())
        other = Planner(network)
        for a, b in zip(other.plan(random_depth(1), torch.tensor([[6.0, 1.5]])),
                        planner.plan(random_depth(1), torch.tensor([[6.0, 1.5]]))):
            torch.testing.assert_close(a, b, rtol=0, atol=1e-5)


def test_conv2d_is_a_drop_in_nn_conv2d():
    torch.manual_seed(0)
    conv = Conv2d(4, 8, 3, 2, 1)
    plain = torch.nn.Conv2d(4, 8, 3, 2, 1)
    plain.load_state_dict(conv.state_dict())
    x = torch.randn(2, 4, 11, 13)
    with torch.inference_mode():
        torch.testing.assert_close(conv(x), plain(x), rtol=0, atol=1e-6)
    assert list(conv.state_dict()) == ["weight", "bias"]


def test_plan_goals_encodes_one_image_for_many_goals(planner):
    depth = random_depth(1)
    goals = torch.tensor([[3.0, 0.0], [2.0, 2.5], [-1.0, -3.0], [9.0, 1.0]])
    many = planner.plan_goals(depth[0, 0], goals)
    for k in range(len(goals)):
        one = planner.plan(depth, goals[k:k + 1])
        for a, b in zip(many, one):
            torch.testing.assert_close(a[k:k + 1], b, rtol=0, atol=1e-5)
    with pytest.raises(ValueError, match="one depth image"):
        planner.plan_goals(random_depth(2), goals[:2])
    with pytest.raises(ValueError, match="goal must be a float tensor of shape"):
        planner.plan_goals(depth, goals[0])


def test_empty_batches_give_empty_results(planner):
    n, poses = planner.config.num_keypoints, planner.num_poses
    shapes = [(0, n, 2), (0, poses, 3), (0,), (0,), (0, 2)]
    image = random_depth(1)
    features = planner.encode(image)
    empty_features = planner.encode(image[:0])
    assert empty_features.shape == (0, *features.shape[1:])
    results = {"plan": planner.plan(image[:0], torch.zeros(0, 2)),
               "plan (B, H, W)": planner.plan(image[:0, 0], torch.zeros(0, 2)),
               "forward": planner(image[:0], torch.zeros(0, 2)),
               "plan_goals": planner.plan_goals(image, torch.zeros(0, 2)),
               "plan_encoded": planner.plan_encoded(features, torch.zeros(0, 2)),
               "plan_encoded of none": planner.plan_encoded(empty_features, torch.zeros(0, 2))}
    for name, result in results.items():
        assert [tuple(value.shape) for value in result] == shapes, name
    with pytest.raises(ValueError, match=r"feature map \(1, 128, 6, 10\) of one image"):
        planner.plan_encoded(empty_features, torch.zeros(2, 2))
    with pytest.raises(ValueError, match=r"feature map .* got \(2, 128, 6, 10\)"):
        planner.plan_encoded(features.expand(2, -1, -1, -1), torch.zeros(2, 2))
