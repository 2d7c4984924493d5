r"""Raw depth images to network input, inside the model.

Drake's ``depth_image_32F`` (and a RealSense converted to meters) hold Z-depth
in meters, with 0 for "closer than the range minimum", +inf for "no return"
and possibly NaN. As iPlanner does, every pixel that is non-finite, <= 0 or
beyond ``max_depth`` becomes 0: the network learns that 0 means "no
information". (Far and too-near pixels share the value; iPlanner trains on
the same convention, so weights and data stay comparable.)

Resizing never mixes invalid zeros into valid depth. The default
``"valid_min"`` gives each output pixel the *nearest valid depth* in its
source window (the windows of ``adaptive_max_pool2d``: rows
``floor(i H / h) .. ceil((i + 1) H / h)``), and 0 only if the whole window is
invalid. Taking the minimum keeps thin, near obstacles (poles, table legs)
that averaging or subsampling would lose, so it errs on the safe side.
``"nearest"`` samples one source pixel per output pixel (cheaper, may drop
thin obstacles). Bilinear or area resizing would average a 0 with valid
depth and invent obstacles at their edges, so neither is offered.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ikap_drake.planning._config import RESIZE_MODES

__all__ = ["preprocess_depth"]


def check_depth(depth: torch.Tensor) -> torch.Tensor:
    """Returns raw depth as (B, 1, H, W), B >= 0, or raises ValueError naming
    the shape."""
    if not isinstance(depth, torch.Tensor):
        raise ValueError(f"depth must be a torch.Tensor of shape (B, 1, H, W) or "
                         f"(B, H, W) in meters, got {type(depth).__name__}")
    if not depth.is_floating_point():
        raise ValueError(f"depth must be a floating-point tensor in meters, got "
                         f"dtype {depth.dtype} (convert e.g. uint16 millimeters "
                         "with depth.float() / 1000)")
    if depth.dim() == 3:
        depth = depth.unsqueeze(1)
    if depth.dim() != 4 or depth.shape[1] != 1 or min(depth.shape[2:]) == 0:
        raise ValueError(f"depth must have shape (B, 1, H, W) or (B, H, W) with "
                         f"H >= 1 and W >= 1, got {tuple(depth.shape)}")
    return depth


def preprocess_depth(depth: torch.Tensor, size: tuple[int, int], max_depth: float = 10.0,
                     resize: str = "valid_min", normalize: bool = False,
                     channels: int = 1) -> torch.Tensor:
    """Maps raw depth to network input (``PlannerNetwork`` calls it with its
    config's ``input_height/width``, ``max_depth``, ``resize``,
    ``normalize_depth`` and ``input_channels``).

    Args:
        depth: raw depth (B, 1, H, W) or (B, H, W), meters, any floating dtype;
            0, +inf, NaN and values above ``max_depth`` are invalid.
        size: (height, width) of the output, pixels.
        max_depth: range limit, meters.
        resize: ``"valid_min"`` or ``"nearest"`` (see the module docstring).
        normalize: if True, divide by ``max_depth`` (output in [0, 1]).
        channels: repeat the depth channel this many times.

    Returns:
        (B, channels, height, width): valid depth in meters (or normalised),
        invalid pixels 0; same dtype as depth.
    """
    depth = check_depth(depth)
    if resize not in RESIZE_MODES:
        raise ValueError(f"resize must be one of {RESIZE_MODES}, got {resize!r}")
    size = tuple(size)
    if depth.shape[-2:] != size and resize == "nearest":
        depth = F.interpolate(depth, size=size, mode="nearest-exact")  # commutes
    if depth.shape[-2:] == size:
        valid = (depth > 0) & (depth <= max_depth)  # False for NaN and +-inf
        image = torch.where(valid, depth, 0.0)
    else:
        # Min-pool as -max_pool(-depth) with pixels <= 0 and NaN at -inf. Depth
        # beyond max_depth may win a window only if nothing valid is in it, so
        # the range test can wait until after the pooling (on fewer pixels).
        negated = torch.where(depth > 0, -depth, float("-inf"))
        (height, width), (h, w) = depth.shape[-2:], size
        if height % h == 0 and width % w == 0:  # same windows, a faster kernel
            pooled = F.max_pool2d(negated, kernel_size=(height // h, width // w))
        else:
            pooled = F.adaptive_max_pool2d(negated, size)
        image = torch.where(pooled >= -max_depth, -pooled, 0.0)
    if normalize:
        image = image / max_depth
    return image.expand(-1, channels, -1, -1)
