"""The deployable planner (raw depth + goal -> reference) and its file format.

A planner file is written by :func:`save_planner` with ``torch.save`` and read
by :func:`load_planner` with ``torch.load(weights_only=True)``; it holds only
plain types and tensors, no pickled code::

    {"format": "ikap_drake.planner", "version": 3,
     "kind": "ikap" | "iplanner" | ...,     # how it was trained (free-form)
     "config": PlannerConfig.to_dict(),     # num_poses is the planner's horizon
     "profile": RobotProfile.to_dict(),     # the robot it was trained for
     "state_dict": PlannerNetwork.state_dict(),
     "metadata": {...},                     # JSON-serialisable, e.g. seed, data
     "sha256": "..."}                       # tensor_digest of all the rest

:func:`load_planner` checks a file in one pass and refuses it, naming the
file and the entry, at the first problem: unreadable, foreign, of another
version, missing or unknown entries, a checksum that does not fit, a kind
that is not a string, metadata that is not a JSON mapping, a config or
profile its class refuses (values and ranges), a horizon other than the
config's, weights that are not finite tensors of the shapes the config gives.

Version-2 files, whose checksum ``state_sha256`` covers the tensors only,
load as written. Version-1 files (no profile, no checksum) still load, with
the profile they imply (:data:`~ikap_drake.profile.LEGACY_PROFILE`: no speed
limit) and a one-line warning.
"""

from __future__ import annotations

import hashlib
import io
import json
import warnings
from pathlib import Path
from typing import NamedTuple

import torch
from torch import nn

from ikap_drake._files import load_weights_only, tensor_digest, write_atomic
from ikap_drake.profile import DEFAULT_PROFILE, LEGACY_PROFILE, RobotProfile
from ikap_drake.planning._config import PlannerConfig
from ikap_drake.planning._depth import check_depth
from ikap_drake.planning._networks import PlannerNetwork, check_goal, check_weights
from ikap_drake.planning._reference import keypoints_to_reference

__all__ = ["FILE_FORMAT", "FILE_VERSION", "PlanResult", "Planner", "PlannerFileError",
           "load_planner", "save_planner"]

FILE_FORMAT = "ikap_drake.planner"
FILE_VERSION = 3
_READABLE_VERSIONS = (1, 2, 3)
# The entries of a planner file of each version besides format and version.
_ENTRIES = {1: ("kind", "config", "state_dict", "metadata"),
            2: ("kind", "config", "profile", "state_dict", "state_sha256", "metadata"),
            3: ("kind", "config", "profile", "state_dict", "metadata", "sha256")}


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
    goal: torch.Tensor
    """(B, 2) the local goal the network saw: the goal within the profile's
    reach (robot frame, meters)."""


class Planner(nn.Module):
    """Raw depth and goal to key points, dense reference and collision probability.

    The network sees the *local goal*: the goal projected onto the profile's
    reach (``max_speed * horizon * dt``) when farther, in training and in
    deployment alike.

    Args:
        network: the trained :class:`PlannerNetwork`.
        num_poses: poses of the reference (T + 1); default the profile's
            ``horizon + 1``, else ``config.num_poses``.
        kind: how the network was trained (``"ikap"``, ``"iplanner"``, ...).
        metadata: free-form information, e.g. read from a planner file.
        profile: the robot it plans for; default
            :data:`~ikap_drake.profile.DEFAULT_PROFILE` with the horizon
            ``num_poses - 1``.

    :meth:`forward` keeps gradients (training); :meth:`plan` is the deployment
    path under ``torch.inference_mode``, where the network's convolutions run
    channels-last on CPU (see :class:`~ikap_drake.planning._networks.Conv2d`);
    its outputs equal :meth:`forward`'s to float rounding.
    """

    def __init__(self, network: PlannerNetwork, num_poses: int | None = None,
                 kind: str | None = None, metadata: dict | None = None,
                 profile: RobotProfile | None = None):
        super().__init__()
        if not isinstance(network, PlannerNetwork):
            raise ValueError(f"Planner needs a PlannerNetwork, got "
                             f"{type(network).__name__}")
        if profile is not None and not isinstance(profile, RobotProfile):
            raise ValueError(f"Planner: profile must be a RobotProfile, got "
                             f"{type(profile).__name__}")
        self.network = network
        if num_poses is None:
            num_poses = network.config.num_poses if profile is None else profile.num_poses
        if isinstance(num_poses, bool) or not isinstance(num_poses, int) or num_poses < 2:
            raise ValueError(f"num_poses must be an int >= 2, got {num_poses!r}")
        if profile is None:
            profile = DEFAULT_PROFILE.replace(horizon=num_poses - 1)
        if profile.num_poses != num_poses:
            raise ValueError(f"Planner: num_poses {num_poses} does not match the profile's "
                             f"horizon {profile.horizon} (num_poses = horizon + 1)")
        self.num_poses, self.profile = num_poses, profile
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
            goal: (B, 2) goal position in the robot frame, meters (any
                distance: the network sees it within the profile's reach).
        """
        depth = check_depth(depth)
        goal = self.profile.local_goal(check_goal(goal, depth.shape[0]))
        keypoints, logit = self.network(depth, goal)
        return PlanResult(keypoints, keypoints_to_reference(keypoints, self.num_poses),
                          torch.sigmoid(logit), logit, goal)

    @torch.inference_mode()
    def plan(self, depth, goal) -> PlanResult:
        """:meth:`forward` without autograd; array inputs are converted and
        moved to the planner's device and dtype."""
        weight = self.network.head.goal_encoder.weight
        problem = ("Planner.plan: depth must be an array of meters (B, [1,] H, W) and goal an "
                   "array (B, 2) of meters")
        depth = _as_tensor(depth, problem, device=weight.device)
        goal = _as_tensor(goal, problem, dtype=weight.dtype, device=weight.device)
        return self(depth, goal)

    @torch.inference_mode()
    def plan_goals(self, depth, goals) -> PlanResult:
        """:meth:`plan` for one depth image and K goals, the image encoded once
        (:meth:`encode`, then :meth:`plan_encoded`).

        Args:
            depth: raw depth (1, 1, H, W), (1, H, W) or (H, W), meters.
            goals: (K, 2) goal positions in the robot frame, meters; K >= 0.

        Returns:
            the :class:`PlanResult` of batch K, goal k's plan at index k.
        """
        return self.plan_encoded(self.encode(depth), goals)

    @torch.inference_mode()
    def encode(self, depth) -> torch.Tensor:
        """The feature map (1, C, h, w) of one raw depth image (1, 1, H, W),
        (1, H, W) or (H, W), meters, for :meth:`plan_encoded`; of an empty
        batch (0, 1, H, W) or (0, H, W), the empty map (0, C, h, w)."""
        depth = _as_tensor(depth, "Planner.encode: depth must be an array of meters "
                           "([1, [1,]] H, W)", device=self.network.head.goal_encoder.weight.device)
        if depth.dim() == 2:
            depth = depth[None]
        if depth.dim() not in (3, 4) or depth.shape[0] > 1:
            raise ValueError(f"Planner.encode takes one depth image ((H, W), (1, H, W) "
                             f"or (1, 1, H, W)), got shape {tuple(depth.shape)}")
        return self.network.encode(depth)

    @torch.inference_mode()
    def plan_encoded(self, features: torch.Tensor, goals) -> PlanResult:
        """The plans from one image's feature map (1, C, h, w) (:meth:`encode`)
        to K goals (K, 2) in the robot frame, meters: a :class:`PlanResult` of
        batch K (K = 0 also from the empty map (0, C, h, w))."""
        weight = self.network.head.goal_encoder.weight
        goals = _as_tensor(goals, "Planner.plan_encoded: goals must be an array (K, 2) of meters",
                           dtype=weight.dtype, device=weight.device)
        goals = self.profile.local_goal(check_goal(goals, goals.shape[0] if goals.dim() else 0))
        shape = (1, *self.network.config.feature_map_shape)
        if not (isinstance(features, torch.Tensor) and features.shape[1:] == shape[1:]
                and (features.shape[0] == 1 or features.shape[0] == len(goals) == 0)):
            described = (tuple(features.shape) if isinstance(features, torch.Tensor)
                         else type(features).__name__)
            raise ValueError(f"Planner.plan_encoded takes the feature map {shape} of one "
                             f"image (Planner.encode), got {described}")
        keypoints, logit = self.network.head(features.expand(len(goals), -1, -1, -1), goals)
        return PlanResult(keypoints, keypoints_to_reference(keypoints, self.num_poses),
                          torch.sigmoid(logit), logit, goals)


def _as_tensor(value, problem: str, **kwargs) -> torch.Tensor:
    """``torch.as_tensor(value, **kwargs)``; where that fails, a ValueError
    of ``problem`` and the reason."""
    try:
        return torch.as_tensor(value, **kwargs)
    except (TypeError, ValueError, RuntimeError) as error:
        raise ValueError(f"{problem}: {error}") from None


def _unwrap(network_or_planner) -> tuple[PlannerNetwork, int, RobotProfile | None]:
    module = getattr(network_or_planner, "module", network_or_planner)  # DDP
    if isinstance(module, Planner):
        return module.network, module.num_poses, module.profile
    if isinstance(module, PlannerNetwork):
        return module, module.config.num_poses, None
    raise ValueError(f"save_planner needs a Planner or PlannerNetwork, got "
                     f"{type(network_or_planner).__name__}")


def _state_sha256(state_dict: dict) -> str:
    """SHA-256 over the tensors of a state dict: names, dtypes, shapes and
    bytes, in name order (the checksum of version-2 files)."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name]
        if not isinstance(tensor, torch.Tensor):
            raise TypeError(f"entry {name!r} is a {type(tensor).__name__}, not a tensor")
        tensor = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def save_planner(path, network_or_planner, kind: str, metadata: dict | None = None,
                 profile: RobotProfile | None = None) -> Path:
    """Writes a planner file atomically (temp file + ``os.replace``).

    Args:
        path: destination file (conventionally ``*.pt``).
        network_or_planner: a :class:`PlannerNetwork`, :class:`Planner`, or
            either wrapped in DistributedDataParallel.
        kind: how it was trained, e.g. ``"ikap"`` or ``"iplanner"``.
        metadata: JSON-serialisable dict stored alongside (seed, data, ...).
        profile: the robot it was trained for; default the Planner's, or for
            a bare network :data:`~ikap_drake.profile.DEFAULT_PROFILE` with
            its horizon.

    Returns:
        the path written.
    """
    network, num_poses, own_profile = _unwrap(network_or_planner)
    profile = profile or own_profile or DEFAULT_PROFILE.replace(horizon=num_poses - 1)
    if not isinstance(profile, RobotProfile) or profile.num_poses != num_poses:
        raise ValueError(f"save_planner: profile must be a RobotProfile with horizon "
                         f"{num_poses - 1} (the planner's num_poses - 1), got {profile!r}")
    _check_kind(kind)
    metadata = {} if metadata is None else metadata
    _check_metadata(metadata)
    config = {**network.config.to_dict(), "num_poses": num_poses}
    state_dict = {name: tensor.detach().cpu() for name, tensor in network.state_dict().items()}
    payload = {"format": FILE_FORMAT, "version": FILE_VERSION, "kind": kind,
               "config": config, "profile": profile.to_dict(), "state_dict": state_dict,
               "metadata": metadata}
    buffer = io.BytesIO()
    torch.save({**payload, "sha256": tensor_digest(payload)}, buffer)
    return write_atomic(path, buffer.getvalue())


def _check_kind(kind) -> None:
    if not isinstance(kind, str) or not kind:
        raise ValueError(f"kind must be a non-empty string (how the planner was trained, "
                         f"e.g. 'ikap'), got {_shown(kind)}")


def _check_metadata(metadata) -> None:
    if not isinstance(metadata, dict):
        raise ValueError(f"metadata must be a dict (a JSON object), got "
                         f"{type(metadata).__name__}")
    try:  # JSON-able values are exactly what weights_only loading accepts back
        json.dumps(metadata)
    except (TypeError, ValueError, RecursionError) as error:
        raise ValueError(f"metadata must be a JSON-serialisable dict: {error}") from None


def _shown(value) -> str:
    """A value read from a file in one short line: the repr of a short plain
    value, else its type's name."""
    text = repr(value) if isinstance(value, (str, int, float, type(None))) else ""
    return text if 0 < len(text) <= 60 else type(value).__name__


def load_planner(path, device="cpu") -> Planner:
    """Reads a planner file written by :func:`save_planner`, checked as the
    module docstring says.

    Args:
        path: the planner file.
        device: where to put the network.

    Raises:
        FileNotFoundError: no such file.
        PlannerFileError: the path cannot be read (a directory, no
            permission), the file is truncated or damaged (its contents do
            not match their checksum), not a planner file, of another
            version, or an entry is missing or invalid: one line naming the
            file and the entry.
    """
    path = Path(path)
    payload = _read(path)
    version = _check_entries(path, payload)
    _check_checksum(path, payload, version)
    try:
        _check_kind(payload["kind"])
        _check_metadata(payload["metadata"])
    except ValueError as error:
        raise PlannerFileError(f"{path}: {error}") from None
    try:
        config = PlannerConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as error:
        raise PlannerFileError(f"{path} has an invalid config: {error}") from None
    try:
        profile = (LEGACY_PROFILE.replace(horizon=config.num_poses - 1) if version == 1
                   else RobotProfile.from_dict(payload["profile"]))
    except (TypeError, ValueError) as error:
        raise PlannerFileError(f"{path} has an invalid robot profile: {error}") from None
    if profile.num_poses != config.num_poses:
        raise PlannerFileError(f"{path}: the profile's horizon {profile.horizon} does not "
                               f"match the config's num_poses {config.num_poses} (num_poses "
                               f"must be horizon + 1)")
    if version == 1:
        warnings.warn(f"{path} is a version-1 planner file without a robot profile; "
                      f"assuming {profile.describe()}", stacklevel=2)
    network = PlannerNetwork(config)
    try:
        check_weights(payload["state_dict"], network)
    except ValueError as error:
        raise PlannerFileError(f"{path}: {error}") from None
    network.load_state_dict(payload["state_dict"])
    return Planner(network.to(device), kind=payload["kind"], metadata=payload["metadata"],
                   profile=profile)


def _read(path: Path):
    """The object of the torch file ``path`` (FileNotFoundError where none is)."""
    try:
        return load_weights_only(path)
    except FileNotFoundError:
        raise
    except OSError as error:
        raise PlannerFileError(f"cannot read the planner file {path}: "
                               f"{error.strerror or error}") from None
    except ValueError as error:
        raise PlannerFileError(f"{path} is not a readable torch file (truncated, "
                               f"corrupted or holding pickled code): {error}") from None


def _check_entries(path: Path, payload) -> int:
    """The version of a planner file's ``payload`` after checking its format,
    version and entries."""
    found = payload.get("format") if isinstance(payload, dict) else payload
    if not isinstance(payload, dict) or not (isinstance(found, str) and found == FILE_FORMAT):
        raise PlannerFileError(f"{path} is not a planner file: expected format "
                               f"{FILE_FORMAT!r}, found {_shown(found)}")
    version = payload.get("version")
    if not isinstance(version, int) or isinstance(version, bool) \
            or version not in _READABLE_VERSIONS:
        raise PlannerFileError(f"{path} has planner file version {_shown(version)}; this "
                               f"code reads versions {', '.join(map(str, _READABLE_VERSIONS))}")
    missing = set(_ENTRIES[version]) - set(payload)
    if missing:
        raise PlannerFileError(f"{path} lacks the entries {sorted(missing)}")
    unknown = set(payload) - {"format", "version", *_ENTRIES[version]}
    if version == FILE_VERSION and unknown:
        raise PlannerFileError(f"{path} has unknown entries {sorted(map(str, unknown))}; "
                               f"a planner file holds format, version, "
                               f"{', '.join(_ENTRIES[version])}")
    return version


def _check_checksum(path: Path, payload: dict, version: int) -> None:
    """Checks the checksum of a planner file: over everything but itself
    (version 3), over the tensors (version 2), none (version 1)."""
    if version == 1:
        return
    try:
        if version == 2:
            stored, digest = payload["state_sha256"], _state_sha256(payload["state_dict"])
        else:
            stored = payload["sha256"]
            digest = tensor_digest({key: value for key, value in payload.items()
                                    if key != "sha256"})
    except (TypeError, AttributeError, RuntimeError, RecursionError) as error:
        raise PlannerFileError(f"{path}: cannot compute its checksum ({error}); the "
                               f"state_dict must be a dict of dense tensors") from None
    if not (isinstance(stored, str) and stored == digest):
        covered = "weights do" if version == 2 else "contents do"
        raise PlannerFileError(f"{path} is damaged: its {covered} not match the checksum "
                               f"recorded when it was written")
