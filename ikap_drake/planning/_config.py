"""The planner's one configuration object and its named presets."""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

from ikap_drake.configs import Config

__all__ = ["PRESETS", "PlannerConfig", "preset"]

RESIZE_MODES = ("valid_min", "nearest")
KEYPOINT_PRIORS = ("none", "goal_line")


@dataclass(frozen=True)
class PlannerConfig(Config):
    """Everything that fixes a planner network's layout and its depth input.

    The defaults are the ``paper`` preset: the iPlanner/iKap network (a
    ResNet-18 layout without BatchNorm, 3x360x640 input, a 512 x 12 x 20
    feature map, i.e. the paper's C = 512, M = 240). Sequences are tuples;
    lists are converted back by ``from_dict``.
    """

    # Depth input and preprocessing (see ikap_drake.planning._depth).
    input_height: int = 360
    """Rows of the network input, pixels; raw depth of any size is resized to it."""
    input_width: int = 640
    """Columns of the network input, pixels."""
    input_channels: int = 3
    """Channels of the network input: the depth image repeated (iPlanner: 3)."""
    max_depth: float = 10.0
    """Range limit, meters: depth above it, non-finite or <= 0 becomes 0."""
    normalize_depth: bool = False
    """If True, the network sees depth / max_depth in [0, 1] instead of meters."""
    resize: str = "valid_min"
    """``"valid_min"``: each output pixel is the nearest valid depth in its
    window (0 if none is valid); ``"nearest"``: nearest-neighbour sampling."""

    # Perception network (encoder): stem, then residual stages.
    stem_channels: int = 64
    """Output channels of the stem convolution."""
    stem_kernel: int = 7
    """Stem convolution kernel size, pixels (padding kernel // 2)."""
    stem_stride: int = 2
    """Stem convolution stride."""
    stem_max_pool: bool = True
    """If True, a 3x3 stride-2 max pool follows the stem (as in ResNet)."""
    stage_channels: tuple[int, ...] = (64, 128, 256, 512)
    """Channels of each residual stage; the last one is the paper's C."""
    stage_blocks: tuple[int, ...] = (2, 2, 2, 2)
    """Basic blocks (two 3x3 convolutions and a shortcut) per stage."""
    stage_strides: tuple[int, ...] = (1, 2, 2, 2)
    """Stride of each stage's first block."""

    # Planning network (head).
    goal_channels: int = 16
    """C*: width of the goal embedding tiled over the feature map."""
    head_channels: tuple[int, ...] = (512, 256)
    """Output channels of the head convolutions on the C + C* channel input."""
    head_kernels: tuple[int, ...] = (5, 3)
    """Kernel size of each head convolution, pixels."""
    head_paddings: tuple[int, ...] = (1, 0)
    """Zero padding of each head convolution, pixels (iPlanner: 1 and 0)."""
    fc_features: tuple[int, ...] = (1024, 512)
    """Widths of the fully connected layers; the first is shared with the fear
    head, the others lead to the key points."""
    fear_features: int = 128
    """Hidden width of the fear (collision probability) head."""
    num_keypoints: int = 5
    """n: key points predicted, each (x, y) in the robot frame, meters."""
    keypoint_prior: str = "none"
    """``"none"``: the head outputs the key points (iPlanner); ``"goal_line"``:
    it outputs offsets from evenly spaced points on the segment from the robot
    to the goal (key point i of n at (i/n) * goal), so an untrained network
    already heads for the goal and training learns the deviations."""
    num_poses: int = 26
    """Poses of the dense reference, origin included (T + 1)."""

    def __post_init__(self):
        hints = typing.get_type_hints(type(self))
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            hint = hints[field.name]
            if hint is bool:
                if not isinstance(value, bool):
                    raise ValueError(f"PlannerConfig.{field.name} must be a bool, "
                                     f"got {value!r}")
            elif hint is int:
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(f"PlannerConfig.{field.name} must be a positive "
                                     f"int, got {value!r}")
            elif hint is float:
                if (isinstance(value, bool) or not isinstance(value, (int, float))
                        or not math.isfinite(value) or value <= 0):
                    raise ValueError(f"PlannerConfig.{field.name} must be a positive "
                                     f"finite number (meters), got {value!r}")
                object.__setattr__(self, field.name, float(value))
            elif hint == tuple[int, ...]:
                if not isinstance(value, (tuple, list)) or not value or any(
                        isinstance(v, bool) or not isinstance(v, int) or v < 0
                        for v in value):
                    raise ValueError(f"PlannerConfig.{field.name} must be a non-empty "
                                     f"sequence of non-negative ints, got {value!r}")
                object.__setattr__(self, field.name, tuple(value))
        if self.resize not in RESIZE_MODES:
            raise ValueError(f"PlannerConfig.resize must be one of {RESIZE_MODES}, "
                             f"got {self.resize!r}")
        if self.keypoint_prior not in KEYPOINT_PRIORS:
            raise ValueError(f"PlannerConfig.keypoint_prior must be one of "
                             f"{KEYPOINT_PRIORS}, got {self.keypoint_prior!r}")
        for group in (("stage_channels", "stage_blocks", "stage_strides"),
                      ("head_channels", "head_kernels", "head_paddings")):
            lengths = {name: len(getattr(self, name)) for name in group}
            if len(set(lengths.values())) != 1:
                raise ValueError(f"PlannerConfig: {', '.join(group)} must have equal "
                                 f"lengths, got {lengths}")
        for name in ("stage_channels", "stage_blocks", "stage_strides",
                     "head_channels", "head_kernels", "fc_features"):
            if 0 in getattr(self, name):
                raise ValueError(f"PlannerConfig.{name} entries must be >= 1, "
                                 f"got {getattr(self, name)}")
        if self.head_output_shape[1] < 1 or self.head_output_shape[2] < 1:
            raise ValueError(
                f"PlannerConfig: input {self.input_height}x{self.input_width} gives a "
                f"{self.feature_map_shape[1]}x{self.feature_map_shape[2]} feature map "
                f"and a {self.head_output_shape[1]}x{self.head_output_shape[2]} head "
                "output; enlarge the input, or reduce strides, head kernels or "
                "increase head paddings")

    @property
    def feature_map_shape(self) -> tuple[int, int, int]:
        """(C, h, w) of the encoder output; M = h * w."""
        h, w = self.input_height, self.input_width
        h, w = (_conv_size(s, self.stem_kernel, self.stem_stride, self.stem_kernel // 2)
                for s in (h, w))
        if self.stem_max_pool:
            h, w = _conv_size(h, 3, 2, 1), _conv_size(w, 3, 2, 1)
        for stride in self.stage_strides:
            h, w = _conv_size(h, 3, stride, 1), _conv_size(w, 3, stride, 1)
        return self.stage_channels[-1], h, w

    @property
    def head_output_shape(self) -> tuple[int, int, int]:
        """(channels, h, w) after the head convolutions, flattened into the FCs."""
        _, h, w = self.feature_map_shape
        for kernel, padding in zip(self.head_kernels, self.head_paddings):
            h, w = _conv_size(h, kernel, 1, padding), _conv_size(w, kernel, 1, padding)
        return self.head_channels[-1], h, w


def _conv_size(size: int, kernel: int, stride: int, padding: int) -> int:
    return (size + 2 * padding - kernel) // stride + 1


PRESETS: dict[str, PlannerConfig] = {
    # iPlanner / iKap sizes: ~53 M parameters, ~10 GMAC per frame.
    "paper": PlannerConfig(),
    # 1x90x160 normalised depth -> 128 x 6 x 10 feature map (M = 60); ~1.5 M
    # parameters, ~0.06 GMAC: plans in a few ms on one CPU thread. Key points
    # are offsets from the segment to the goal, which trains in minutes here.
    "cpu": PlannerConfig(
        input_height=90, input_width=160, input_channels=1, normalize_depth=True,
        stem_channels=16, stem_kernel=5,
        stage_channels=(16, 32, 64, 128), stage_blocks=(1, 1, 2, 2),
        stage_strides=(1, 2, 2, 1),
        goal_channels=16, head_channels=(128, 64), head_kernels=(3, 3),
        head_paddings=(1, 0), fc_features=(256, 128), fear_features=64,
        keypoint_prior="goal_line"),
}


def preset(name: str, **overrides) -> PlannerConfig:
    """Returns the named preset (``"paper"`` or ``"cpu"``) with fields overridden.

    Example:
        >>> preset("cpu", num_keypoints=7).num_keypoints
        7
    """
    if name not in PRESETS:
        raise ValueError(f"unknown planner preset {name!r}; valid presets: "
                         f"{', '.join(PRESETS)}")
    return PlannerConfig.from_dict({**PRESETS[name].to_dict(), **overrides})
