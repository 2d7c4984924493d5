"""The deployable planner (raw depth + goal -> reference) and its file format.

A planner file is written by :func:`save_planner` with ``torch.save`` and read
by :func:`load_planner` with ``torch.load(weights_only=True)``; it holds only
plain types and tensors, no pickled code::

    {"format": "ikap_drake.planner", "version": 1,
     "kind": "ikap" | "iplanner" | ...,     # how it was trained (free-form)
     "config": PlannerConfig.to_dict(),     # num_poses is the planner's horizon
     "state_dict": PlannerNetwork.state_dict(),
     "metadata": {...}}                     # JSON-serialisable, e.g. seed, data
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn

from ikap_drake._files import load_weights_only, write_atomic
from ikap_drake.planning._config import PlannerConfig
from ikap_drake.planning._networks import PlannerNetwork
from ikap_drake.planning._reference import keypoints_to_reference

__all__ = ["FILE_FORMAT", "FILE_VERSION", "PlanResult", "Planner", "PlannerFileError",
           "load_planner", "save_planner"]

FILE_FORMAT = "ikap_drake.planner"
FILE_VERSION = 1


class PlannerFileError(ValueError):
    """A planner file that cannot be read: corrupted, foreign or incompatible."""


class PlanResult(NamedTuple):
    """One planning step's output, batched."""

    keypoints: torch.Tensor
    """(B, n, 2) key points in the robot frame, meters."""
    reference: torch.Tensor
    """(B, T + 1, 3) dense reference poses (x, y, yaw) in the robot frame."""
    collision_probability: torch.Tensor
    """(B,) predicted probability that the path meets an obstacle, in [0, 1]."""
    collision_logit: torch.Tensor
    """(B,) its logit."""


class Planner(nn.Module):
    """Raw depth and goal to key points, dense reference and collision probability.

    Args:
        network: the trained :class:`PlannerNetwork`.
        num_poses: poses of the reference (T + 1); default ``config.num_poses``.
        kind: how the network was trained (``"ikap"``, ``"iplanner"``, ...).
        metadata: free-form information, e.g. read from a planner file.

    :meth:`forward` keeps gradients (training); :meth:`plan` is the deployment
    path under ``torch.inference_mode``.
    """

    def __init__(self, network: PlannerNetwork, num_poses: int | None = None,
                 kind: str | None = None, metadata: dict | None = None):
        super().__init__()
        if not isinstance(network, PlannerNetwork):
            raise ValueError(f"Planner needs a PlannerNetwork, got "
                             f"{type(network).__name__}")
        self.network = network
        self.num_poses = network.config.num_poses if num_poses is None else num_poses
        if isinstance(self.num_poses, bool) or not isinstance(self.num_poses, int) \
                or self.num_poses < 2:
            raise ValueError(f"num_poses must be an int >= 2, got {self.num_poses!r}")
        self.kind = kind
        self.metadata = dict(metadata or {})

    @property
    def config(self) -> PlannerConfig:
        """The network's config, with ``num_poses`` set to this planner's."""
        return PlannerConfig.from_dict({**self.network.config.to_dict(),
                                        "num_poses": self.num_poses})

    def forward(self, depth: torch.Tensor, goal: torch.Tensor) -> PlanResult:
        """
        Args:
            depth: raw depth (B, 1, H, W) or (B, H, W), meters; 0, inf, NaN
                and values beyond ``config.max_depth`` are invalid.
            goal: (B, 2) goal position in the robot frame, meters.
        """
        keypoints, logit = self.network(depth, goal)
        return PlanResult(keypoints, keypoints_to_reference(keypoints, self.num_poses),
                          torch.sigmoid(logit), logit)

    @torch.inference_mode()
    def plan(self, depth, goal) -> PlanResult:
        """:meth:`forward` without autograd; array inputs are converted and
        moved to the planner's device and dtype."""
        weight = self.network.head.goal_encoder.weight
        return self(torch.as_tensor(depth, device=weight.device),
                    torch.as_tensor(goal, dtype=weight.dtype, device=weight.device))


def _unwrap(network_or_planner) -> tuple[PlannerNetwork, int]:
    module = getattr(network_or_planner, "module", network_or_planner)  # DDP
    if isinstance(module, Planner):
        return module.network, module.num_poses
    if isinstance(module, PlannerNetwork):
        return module, module.config.num_poses
    raise ValueError(f"save_planner needs a Planner or PlannerNetwork, got "
                     f"{type(network_or_planner).__name__}")


def save_planner(path, network_or_planner, kind: str, metadata: dict | None = None) -> Path:
    """Writes a planner file atomically (temp file + ``os.replace``).

    Args:
        path: destination file (conventionally ``*.pt``).
        network_or_planner: a :class:`PlannerNetwork`, :class:`Planner`, or
            either wrapped in DistributedDataParallel.
        kind: how it was trained, e.g. ``"ikap"`` or ``"iplanner"``.
        metadata: JSON-serialisable dict stored alongside (seed, data, ...).

    Returns:
        the path written.
    """
    network, num_poses = _unwrap(network_or_planner)
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"kind must be a non-empty string, got {kind!r}")
    metadata = {} if metadata is None else metadata
    if not isinstance(metadata, dict):
        raise ValueError(f"metadata must be a dict, got {type(metadata).__name__}")
    try:  # JSON-able values are exactly what weights_only loading accepts back
        json.dumps(metadata)
    except (TypeError, ValueError) as error:
        raise ValueError(f"metadata must be a JSON-serialisable dict: {error}") from None
    config = {**network.config.to_dict(), "num_poses": num_poses}
    payload = {"format": FILE_FORMAT, "version": FILE_VERSION, "kind": kind,
               "config": config,
               "state_dict": {name: tensor.detach().cpu()
                              for name, tensor in network.state_dict().items()},
               "metadata": metadata}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return write_atomic(path, buffer.getvalue())


def load_planner(path, device="cpu") -> Planner:
    """Reads a planner file written by :func:`save_planner`.

    Args:
        path: the planner file.
        device: where to put the network.

    Raises:
        FileNotFoundError: no such file.
        PlannerFileError: the file is truncated or corrupted, not a planner
            file, of another version, or its config or weights do not fit.
    """
    path = Path(path)
    try:
        payload = load_weights_only(path)
    except ValueError as error:
        raise PlannerFileError(f"{path} is not a readable torch file (truncated, "
                               f"corrupted or holding pickled code): {error}") from None
    if not isinstance(payload, dict) or payload.get("format") != FILE_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload)
        raise PlannerFileError(f"{path} is not a planner file: expected format "
                               f"{FILE_FORMAT!r}, found {found!r}")
    if payload.get("version") != FILE_VERSION:
        raise PlannerFileError(f"{path} has planner file version "
                               f"{payload.get('version')!r}; this code reads version "
                               f"{FILE_VERSION}")
    missing = {"kind", "config", "state_dict", "metadata"} - set(payload)
    if missing:
        raise PlannerFileError(f"{path} lacks the entries {sorted(missing)}")
    try:
        config = PlannerConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as error:
        raise PlannerFileError(f"{path} has an invalid config: {error}") from None
    network = PlannerNetwork(config)
    try:
        network.load_state_dict(payload["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as error:
        raise PlannerFileError(f"{path}: the weights do not match its config: "
                               f"{error}") from None
    return Planner(network.to(device), kind=payload["kind"],
                   metadata=payload["metadata"])
