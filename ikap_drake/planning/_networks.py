r"""Perception and planning networks of iKap (Sec. III-B), after iPlanner.

The perception network encodes depth into :math:`\mathcal{O}_t \in
\mathbb{R}^{C \times M}` with a ResNet layout *without* normalisation layers
(as iPlanner's ``PerceptNet``; iPlanner keeps a BatchNorm only on the strided
shortcuts, dropped here so that training and deployment compute the same
function at any batch size) and bias-free convolutions. The planning network
embeds the goal :math:`\mathbf{p}^g_t \in \mathbb{R}^2` (robot frame, meters)
with one linear layer into :math:`C^*` channels tiled over the M cells,
concatenates (:math:`C' = C + C^*`), and maps the result through convolutions
and fully connected layers to n key points (robot frame, meters) and, from
the first fully connected layer, a collision logit (the fear head).

Under ``torch.inference_mode`` on CPU every convolution runs on a cached
channels-last copy of its weight (:class:`Conv2d`), so feature maps stay
channels-last (NHWC) through the network and PyTorch picks its NHWC
convolution and max-pool kernels: at batch 1 with the ``cpu`` preset they
measured 1.4x faster for the perception network and 5x for the max pool
than the contiguous (NCHW) ones. Values equal the NCHW path to float
rounding; training and ``torch.no_grad`` use the weights as they are.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
from torch import nn

from ikap_drake.planning._config import PlannerConfig
from ikap_drake.planning._depth import check_depth, preprocess_depth

__all__ = ["MAX_GOAL_DISTANCE", "Conv2d", "NetworkOutput", "check_goal", "check_weights",
           "PerceptionNetwork", "PlannerNetwork", "PlanningHead"]

MAX_GOAL_DISTANCE = 1e4
"""The largest |x| or |y| of a goal the networks accept, meters: a local
planner's goals lie meters away, and far larger values overflow its layers."""


class NetworkOutput(NamedTuple):
    """What :class:`PlannerNetwork` predicts."""

    keypoints: torch.Tensor
    """(B, n, 2) key points (x forward, y left) in the robot frame, meters."""
    collision_logit: torch.Tensor
    """(B,) logit of the collision probability (use BCE-with-logits on it)."""


class Conv2d(nn.Conv2d):
    """``nn.Conv2d`` that, under ``torch.inference_mode`` on CPU, convolves with
    a channels-last copy of its weight: same state dict, outputs equal to
    float rounding, NHWC output.

    The copy is cached and rebuilt when the weight tensor is replaced, moved,
    converted or updated in place (its identity, data pointer and version).
    """

    _inference_weight: tuple | None = None

    def forward(self, input):
        weight = self.weight
        if (not torch.is_inference_mode_enabled() or weight.device.type != "cpu"
                or weight.is_inference()):
            return super().forward(input)
        key = (id(weight), weight.data_ptr(), weight._version)
        cached = self._inference_weight
        if cached is None or cached[0] != key:
            # empty_like, unlike .contiguous, also restrides ambiguous shapes
            # such as (C, 1, k, k), so a one-channel input's output is NHWC too.
            channels_last = torch.empty_like(weight, memory_format=torch.channels_last)
            # Holding the weight keeps its id from being reused by another tensor.
            cached = self._inference_weight = key, channels_last.copy_(weight), weight
        return self._conv_forward(input, cached[1], self.bias)

    def __getstate__(self):
        """Copies and pickles leave the cache behind."""
        state = dict(super().__getstate__())
        state.pop("_inference_weight", None)
        return state


class _BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual shortcut (1x1 conv when reshaping)."""

    def __init__(self, in_channels: int, out_channels: int, stride: int):
        super().__init__()
        self.conv1 = Conv2d(in_channels, out_channels, 3, stride, 1, bias=False)
        self.conv2 = Conv2d(out_channels, out_channels, 3, 1, 1, bias=False)
        self.downsample = (Conv2d(in_channels, out_channels, 1, stride, bias=False)
                           if stride != 1 or in_channels != out_channels else None)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.conv2(torch.relu(self.conv1(x)))
        return torch.relu(out + identity)


def check_goal(goal, batch: int) -> torch.Tensor:
    """``goal`` if it is a finite float tensor (batch, 2) within
    :data:`MAX_GOAL_DISTANCE` meters in x and y; else a ValueError naming it."""
    if (not isinstance(goal, torch.Tensor) or goal.dim() != 2
            or goal.shape != (batch, 2) or not goal.is_floating_point()):
        described = (f"{tuple(goal.shape)} {goal.dtype}" if isinstance(
            goal, torch.Tensor) else type(goal).__name__)
        raise ValueError(f"goal must be a float tensor of shape ({batch}, 2) "
                         f"(batch of depth, x/y in meters), got {described}")
    if goal.numel() and not goal.abs().amax() <= MAX_GOAL_DISTANCE:  # False for NaN, inf
        bad = ~torch.isfinite(goal) | (goal.abs() > MAX_GOAL_DISTANCE)
        raise ValueError(f"goal must be finite and within {MAX_GOAL_DISTANCE:g} m of the "
                         f"robot in x and y, got {goal[bad][0].item():g}")
    return goal


def check_weights(state_dict, network: nn.Module) -> None:
    """Checks that ``state_dict`` holds exactly the entries of ``network``'s,
    each a finite floating-point tensor of the same shape; else a ValueError
    naming the first entry that does not."""
    if not isinstance(state_dict, dict):
        raise ValueError(f"state_dict must be a mapping of names to tensors, got "
                         f"{type(state_dict).__name__}")
    expected = network.state_dict()
    missing = [name for name in expected if name not in state_dict]
    unexpected = [name for name in state_dict if name not in expected]
    if missing or unexpected:
        names = ", ".join(map(repr, (missing or unexpected)[:3]))
        raise ValueError(f"state_dict does not match the network's config: "
                         f"{'it lacks' if missing else 'unexpected entries'} {names}"
                         f"{' ...' if len(missing or unexpected) > 3 else ''}")
    for name, tensor in state_dict.items():
        if not (isinstance(tensor, torch.Tensor) and tensor.layout == torch.strided
                and tensor.is_floating_point()):
            described = (tensor.dtype if isinstance(tensor, torch.Tensor)
                         else type(tensor).__name__)
            raise ValueError(f"state_dict entry {name!r} must be a dense floating-point "
                             f"tensor, got {described}")
        if tensor.shape != expected[name].shape:
            raise ValueError(f"state_dict entry {name!r} has shape {tuple(tensor.shape)}, "
                             f"the network's config gives {tuple(expected[name].shape)}")
        if not torch.isfinite(tensor).all():
            raise ValueError(f"state_dict entry {name!r} holds NaN or infinite values; "
                             f"weights must be finite")


class PerceptionNetwork(nn.Module):
    """Depth image (B, input_channels, H, W) -> feature map (B, C, h, w)."""

    def __init__(self, config: PlannerConfig):
        super().__init__()
        self.stem = Conv2d(config.input_channels, config.stem_channels,
                           config.stem_kernel, config.stem_stride,
                           config.stem_kernel // 2, bias=False)
        self.pool = (nn.MaxPool2d(3, 2, 1) if config.stem_max_pool else nn.Identity())
        stages, channels = [], config.stem_channels
        for width, blocks, stride in zip(config.stage_channels, config.stage_blocks,
                                         config.stage_strides):
            layers = [_BasicBlock(channels, width, stride)]
            layers += [_BasicBlock(width, width, 1) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*layers))
            channels = width
        self.stages = nn.Sequential(*stages)
        for module in self.modules():
            if isinstance(module, nn.Conv2d):  # as iPlanner (and torchvision ResNet)
                nn.init.kaiming_normal_(module.weight, mode="fan_out",
                                        nonlinearity="relu")

    def forward(self, image):
        return self.stages(self.pool(torch.relu(self.stem(image))))


@functools.lru_cache(maxsize=16)
def _line_fractions(num_keypoints: int, dtype: torch.dtype,
                    device: torch.device) -> torch.Tensor:
    """(n, 1) fractions i / n, i = 1..n, built once outside inference mode (so
    autograd may save them)."""
    with torch.inference_mode(False):
        fractions = torch.arange(1, num_keypoints + 1, dtype=dtype, device=device)
        return (fractions / num_keypoints)[:, None]


class PlanningHead(nn.Module):
    """Feature map (B, C, h, w) and goal (B, 2) -> :class:`NetworkOutput`."""

    def __init__(self, config: PlannerConfig):
        super().__init__()
        self.num_keypoints = config.num_keypoints
        self.keypoint_prior = config.keypoint_prior
        self.goal_encoder = nn.Linear(2, config.goal_channels)
        convs, channels = [], config.stage_channels[-1] + config.goal_channels
        for width, kernel, padding in zip(config.head_channels, config.head_kernels,
                                          config.head_paddings):
            convs += [Conv2d(channels, width, kernel, 1, padding), nn.ReLU()]
            channels = width
        self.convs = nn.Sequential(*convs)
        flat = config.head_output_shape[0] * config.head_output_shape[1] \
            * config.head_output_shape[2]
        first, *rest = config.fc_features
        self.trunk = nn.Sequential(nn.Linear(flat, first), nn.ReLU())
        layers, width = [], first
        for features in rest:
            layers += [nn.Linear(width, features), nn.ReLU()]
            width = features
        layers.append(nn.Linear(width, 2 * config.num_keypoints))
        self.keypoint_mlp = nn.Sequential(*layers)
        self.fear_mlp = nn.Sequential(nn.Linear(first, config.fear_features), nn.ReLU(),
                                      nn.Linear(config.fear_features, 1))

    def forward(self, features, goal):
        goal_features = self.goal_encoder(goal)[:, :, None, None]
        tiled = goal_features.expand(-1, -1, features.shape[2], features.shape[3])
        x = self.convs(torch.cat((features, tiled), dim=1))
        shared = self.trunk(torch.flatten(x, 1))
        keypoints = self.keypoint_mlp(shared).view(-1, self.num_keypoints, 2)
        if self.keypoint_prior == "goal_line":
            fractions = _line_fractions(self.num_keypoints, goal.dtype, goal.device)
            keypoints = keypoints + fractions * goal[:, None, :]
        return NetworkOutput(keypoints, self.fear_mlp(shared).squeeze(-1))


class PlannerNetwork(nn.Module):
    """Raw depth and goal -> key points and collision logit: the trained part.

    Depth preprocessing (:func:`~ikap_drake.planning.preprocess_depth`) is the
    first layer, so the module goes from sensor output to prediction.

    Args:
        config: the layout; see :class:`~ikap_drake.planning.PlannerConfig`.

    Example:
        >>> net = PlannerNetwork(preset("cpu"))
        >>> out = net(torch.full((1, 90, 160), 3.0), torch.tensor([[5.0, 1.0]]))
        >>> out.keypoints.shape, out.collision_logit.shape
        (torch.Size([1, 5, 2]), torch.Size([1]))
    """

    def __init__(self, config: PlannerConfig):
        super().__init__()
        if not isinstance(config, PlannerConfig):
            raise ValueError(f"PlannerNetwork needs a PlannerConfig, got "
                             f"{type(config).__name__}")
        self.config = config
        self.perception = PerceptionNetwork(config)
        self.head = PlanningHead(config)

    def forward(self, depth: torch.Tensor, goal: torch.Tensor) -> NetworkOutput:
        """
        Args:
            depth: raw depth (B, 1, H, W) or (B, H, W), meters (any size).
            goal: (B, 2) goal position in the robot frame, meters.
        """
        depth = check_depth(depth)
        check_goal(goal, depth.shape[0])
        return self.head(self._encode(depth), goal.to(self.head.goal_encoder.weight.dtype))

    def encode(self, depth: torch.Tensor) -> torch.Tensor:
        """Raw depth (B, 1, H, W) or (B, H, W), meters -> the feature map
        (B, C, h, w) that :attr:`head` takes with goals."""
        return self._encode(check_depth(depth))

    def _encode(self, depth: torch.Tensor) -> torch.Tensor:
        config = self.config
        image = preprocess_depth(depth.to(self.head.goal_encoder.weight.dtype),
                                 (config.input_height, config.input_width), config.max_depth,
                                 config.resize, config.normalize_depth, config.input_channels)
        return self.perception(image)
