import time

import numpy as np
import pytest
import torch

from ikap_drake.planning import Planner, PlannerNetwork, PlanResult, preset
from ikap_drake.planning._networks import _line_fractions

# iPlanner's network (leggedrobotics/iPlanner, planner_net.py + percept_net.py
# with a 16-channel goal encoder) has 53,326,864 parameters.
IPLANNER_PARAMETERS = 53_326_864


def expected_parameter_count(config):
    """Closed-form count from the layer arithmetic (not from the modules)."""
    def conv(cin, cout, kernel, bias):
        return cin * cout * kernel * kernel + (cout if bias else 0)

    def linear(cin, cout):
        return cin * cout + cout

    total, channels = conv(config.input_channels, config.stem_channels,
                           config.stem_kernel, False), config.stem_channels
    for width, blocks, stride in zip(config.stage_channels, config.stage_blocks,
                                     config.stage_strides):
        for block in range(blocks):
            cin = channels if block == 0 else width
            total += conv(cin, width, 3, False) + conv(width, width, 3, False)
            if block == 0 and (stride != 1 or channels != width):
                total += conv(channels, width, 1, False)
        channels = width
    total += linear(2, config.goal_channels)
    channels += config.goal_channels
    for width, kernel in zip(config.head_channels, config.head_kernels):
        total += conv(channels, width, kernel, True)
        channels = width
    _, h, w = config.head_output_shape
    width = channels * h * w
    for features in config.fc_features:
        total += linear(width, features)
        width = features
    total += linear(width, 2 * config.num_keypoints)
    total += linear(config.fc_features[0], config.fear_features)
    total += linear(config.fear_features, 1)
    return total


def count(module):
    return sum(parameter.numel() for parameter in module.parameters())


def random_depth(batch, height, width, seed=0):
    generator = torch.Generator().manual_seed(seed)
    depth = torch.rand(batch, 1, height, width, generator=generator) * 12
    depth[:, :, ::5, ::7] = float("inf")
    depth[:, :, 1::9, ::4] = 0.0
    return depth


def test_paper_preset_matches_iplanner_size_and_runs():
    """53.32 M parameters: iPlanner's 53.33 M less 1,792 in the shortcut
    BatchNorms (dropped), 2,565 for 2 instead of 3 outputs per key point
    and 16 for a 2-D instead of 3-D goal."""
    config = preset("paper")
    network = PlannerNetwork(config)
    assert count(network) == expected_parameter_count(config)
    assert count(network) == IPLANNER_PARAMETERS - 1_792 - (512 * 5 + 5) - 16
    assert count(network.head.trunk) == 256 * 8 * 16 * 1024 + 1024  # the 33.6 M FC
    start = time.perf_counter()
    with torch.inference_mode():
        features = network.perception(torch.rand(1, 3, 360, 640))
        out = network(random_depth(1, 360, 640), torch.tensor([[6.0, -2.0]]))
    assert time.perf_counter() - start < 5.0
    assert features.shape == (1, 512, 12, 20)
    assert out.keypoints.shape == (1, 5, 2) and out.collision_logit.shape == (1,)


def test_cpu_preset_size_and_shapes():
    config = preset("cpu")
    network = PlannerNetwork(config)
    assert count(network) == expected_parameter_count(config)
    assert 0.5e6 < count(network) < 3e6
    features = network.perception(torch.rand(2, 1, 90, 160))
    assert features.shape == (2, *config.feature_map_shape) == (2, 128, 6, 10)
    for depth in (random_depth(3, 90, 160)[:, 0], random_depth(3, 360, 640)):
        out = network(depth, torch.randn(3, 2))
        assert out.keypoints.shape == (3, 5, 2) and out.collision_logit.shape == (3,)
        assert torch.isfinite(out.keypoints).all()


def test_overridden_layout_builds_with_matching_count():
    config = preset("cpu", input_height=60, input_width=100, stage_channels=(8, 8, 16),
                    stage_blocks=(1, 2, 1), stage_strides=(1, 2, 2), stem_max_pool=False,
                    head_channels=(16,), head_kernels=(3,), head_paddings=(1,),
                    fc_features=(32,), num_keypoints=3, input_channels=2)
    network = PlannerNetwork(config)
    assert count(network) == expected_parameter_count(config)
    out = network(random_depth(2, 60, 100), torch.randn(2, 2))
    assert out.keypoints.shape == (2, 3, 2)


def test_gradients_reach_every_parameter():
    torch.manual_seed(0)
    network = PlannerNetwork(preset("cpu"))
    out = network(random_depth(4, 90, 160), torch.randn(4, 2) * 3)
    loss = ((out.keypoints - torch.randn(4, 5, 2)) ** 2).mean() \
        + torch.nn.functional.binary_cross_entropy_with_logits(
            out.collision_logit, torch.tensor([0.0, 1.0, 1.0, 0.0]))
    loss.backward()
    for name, parameter in network.named_parameters():
        assert parameter.grad is not None, name
        assert torch.isfinite(parameter.grad).all(), name
        assert parameter.grad.abs().sum() > 0, name


def test_planner_outputs_and_inference_path():
    torch.manual_seed(0)
    planner = Planner(PlannerNetwork(preset("cpu")), num_poses=11)
    depth, goal = random_depth(2, 90, 160), torch.tensor([[5.0, 1.0], [3.0, -2.0]])
    result = planner(depth, goal)
    assert isinstance(result, PlanResult)
    assert result.reference.shape == (2, 11, 3) and result.keypoints.shape == (2, 5, 2)
    torch.testing.assert_close(result.reference[:, -1, :2], result.keypoints[:, -1])
    assert torch.equal(result.reference[:, 0, :2], torch.zeros(2, 2))
    probability = result.collision_probability
    assert probability.shape == (2,) and ((probability >= 0) & (probability <= 1)).all()
    torch.testing.assert_close(probability, torch.sigmoid(result.collision_logit))
    assert result.reference.requires_grad
    fast = planner.plan(depth.numpy(), goal.numpy().astype(np.float64))
    assert not fast.reference.requires_grad and fast.reference.is_inference()
    for a, b in zip(fast, result):
        torch.testing.assert_close(a, b.detach())


@pytest.mark.parametrize("goal, message", [
    (torch.zeros(2, 3), r"shape \(2, 2\)"),
    (torch.zeros(3, 2), r"shape \(2, 2\)"),
    (torch.zeros(2, 2, dtype=torch.long), "float tensor"),
    ([[1.0, 2.0], [3.0, 4.0]], "got list"),
])
def test_bad_goal_raises_clear_error(goal, message):
    network = PlannerNetwork(preset("cpu"))
    with pytest.raises(ValueError, match=message):
        network(torch.ones(2, 90, 160), goal)


def test_state_dict_keys_are_stable():
    """The training loop exports through save_planner; renaming a module would
    break every saved planner file, so the key layout is pinned here."""
    config = preset("cpu", stage_channels=(16, 32), stage_blocks=(2, 1),
                    stage_strides=(1, 2), head_channels=(8,), head_kernels=(3,),
                    head_paddings=(1,), fc_features=(32, 16))
    keys = list(PlannerNetwork(config).state_dict())
    assert keys == [
        "perception.stem.weight",
        "perception.stages.0.0.conv1.weight", "perception.stages.0.0.conv2.weight",
        "perception.stages.0.1.conv1.weight", "perception.stages.0.1.conv2.weight",
        "perception.stages.1.0.conv1.weight", "perception.stages.1.0.conv2.weight",
        "perception.stages.1.0.downsample.weight",
        "head.goal_encoder.weight", "head.goal_encoder.bias",
        "head.convs.0.weight", "head.convs.0.bias",
        "head.trunk.0.weight", "head.trunk.0.bias",
        "head.keypoint_mlp.0.weight", "head.keypoint_mlp.0.bias",
        "head.keypoint_mlp.2.weight", "head.keypoint_mlp.2.bias",
        "head.fear_mlp.0.weight", "head.fear_mlp.0.bias",
        "head.fear_mlp.2.weight", "head.fear_mlp.2.bias",
    ]


def test_docstring_examples():
    import doctest

    from ikap_drake.planning import _config, _networks, _reference

    for module in (_config, _networks, _reference):
        result = doctest.testmod(module, extraglobs={"torch": torch, "preset": preset})
        assert result.attempted > 0 and result.failed == 0, module.__name__


def test_goal_line_prior_puts_an_untrained_plan_on_the_segment_to_the_goal():
    network = PlannerNetwork(preset("cpu", keypoint_prior="goal_line"))
    torch.nn.init.zeros_(network.head.keypoint_mlp[-1].weight)
    torch.nn.init.zeros_(network.head.keypoint_mlp[-1].bias)
    goal = torch.tensor([[5.0, -2.5]])
    keypoints = network(torch.full((1, 90, 160), 4.0), goal).keypoints
    expected = torch.arange(1, 6).float()[:, None] / 5 * goal
    torch.testing.assert_close(keypoints[0], expected)
    with pytest.raises(ValueError, match="keypoint_prior must be one of"):
        preset("cpu", keypoint_prior="spiral")


def test_goal_line_fractions_first_built_in_inference_mode_allow_backward():
    _line_fractions.cache_clear()
    with torch.inference_mode():
        Planner(PlannerNetwork(preset("cpu", num_keypoints=3))).plan(
            random_depth(1, 90, 160), torch.tensor([[4.0, 1.0]]))
    planner = Planner(PlannerNetwork(preset("cpu", num_keypoints=3)))
    goal = torch.tensor([[4.0, 1.0]], requires_grad=True)
    planner(random_depth(1, 90, 160), goal).keypoints.sum().backward()
    assert torch.isfinite(goal.grad).all()
