"""The torch ``Dataset`` over a generated dataset, and the split by world."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from ikap_drake.data._exploration import GOAL_FREE_SPACE, GOAL_TRAJECTORY
from ikap_drake.data._format import SHARD_ARRAYS, DatasetError, decode_depth, npz_arrays
from ikap_drake.data._manifest import (file_problem, file_records, open_manifest,
                                       problem_message, settings_digest, unverifiable_warning)
from ikap_drake.systems import DepthCameraConfig
from ikap_drake.worlds import Esdf, World, crop_esdf, load_world

__all__ = ["NavigationDataset", "split_by_world"]

_GOAL_FILTERS = {"all": None, "trajectory": GOAL_TRAJECTORY, "free_space": GOAL_FREE_SPACE}


class NavigationDataset(Dataset):
    """Depth frames with goals, poses and local ESDF crops, from a dataset
    directory made by ``generate``.

    Item ``i`` is one (frame, goal) pair; a dict of tensors:

    - ``depth``: (1, H, W) float32 meters, raw semantics: 0 = closer than
      the camera's ``depth_min``, +inf = no return (beyond ``depth_max``).
    - ``goal_B``: (2,) float32 goal position in the robot frame B, meters.
    - ``goal_kind``: int, 0 = on the future trajectory, 1 = free space.
    - ``X_WB``: (3,) float32 pose (x, y, yaw) of the robot in W.
    - ``esdf``: (1, n, n) float32 axis-aligned crop of the world ESDF around
      the robot, ``n = esdf_extent / esdf_resolution``, meters.
    - ``esdf_origin_W``: (2,) float32 world xy of the crop's cell (0, 0) centre.
    - ``esdf_resolution``: () float32 cell size, meters.
    - ``world_id``: int, index of the world in ``manifest["worlds"]``.

    The crop feeds ``ikap_drake.worlds.sample_esdf(item["esdf"],
    item["esdf_origin_W"], item["esdf_resolution"], p_W)`` after default
    collation; the whole map of a world is :meth:`esdf`.

    Every world, ESDF and shard file is verified (SHA-256 and, for format
    version 2, its identity: see ``ikap_drake.data._manifest``), each shard
    against its manifest entry (frames, image size, world id); the shards
    are held in memory as uint16 (``frames * H * W * 2`` bytes).

    Args:
        root: the dataset directory.
        esdf_extent: side of the ESDF crop, meters (default 24: paths up to
            ~12 m from the robot in any direction stay inside).
        esdf_resolution: cell size of the crop, meters.
        goals: "all", "trajectory" or "free_space": which goals make items.

    Raises:
        DatasetError: missing, foreign, incomplete or corrupted datasets.
    """

    def __init__(self, root: str | Path, *, esdf_extent: float = 24.0,
                 esdf_resolution: float = 0.1, goals: str = "all"):
        if goals not in _GOAL_FILTERS:
            raise ValueError(f"goals must be one of {sorted(_GOAL_FILTERS)}, got {goals!r}")
        if not (esdf_resolution > 0 and round(esdf_extent / esdf_resolution) >= 2):
            raise ValueError(f"need esdf_resolution > 0 and esdf_extent >= 2 cells, got "
                             f"{esdf_extent} m at {esdf_resolution} m")
        self.root = Path(root)
        self.manifest, settings = open_manifest(self.root)
        warning = unverifiable_warning(self.root, self.manifest)
        if warning:
            warnings.warn(warning, stacklevel=2)
        missing = [s["file"] for s in self.manifest["shards"] if s["sha256"] is None]
        if missing:
            raise DatasetError(f"{self.root} is incomplete ({len(missing)} of "
                               f"{len(self.manifest['shards'])} shards missing); re-run the "
                               "same `python -m ikap_drake.data generate` command to finish it")
        self.camera = settings.camera
        self.esdf_extent, self.esdf_resolution = float(esdf_extent), float(esdf_resolution)
        digest = settings_digest(settings)
        parts = {name: [] for name in SHARD_ARRAYS}
        self._esdf = {}
        for record in file_records(self.manifest):
            world = self.manifest["worlds"][record.entry["world_id"]]
            path = self.root / record.file
            try:
                data = path.read_bytes()
            except OSError:
                data = None
            problem = file_problem(self.root, self.manifest, record, digest, data)
            if problem:
                raise DatasetError(problem_message(path, problem, world))
            if record.kind == "shard":
                arrays = npz_arrays(path, data, SHARD_ARRAYS)
                _check_shard(path, arrays, record.entry, self.camera)
                for name in SHARD_ARRAYS:
                    parts[name].append(arrays[name])
            elif record.kind == "esdf":
                arrays = npz_arrays(path, data, ("values", "origin_W", "resolution"))
                self._esdf[world["world_id"]] = Esdf(arrays["origin_W"],
                                                     float(arrays["resolution"]),
                                                     arrays["values"])
        data = {name: np.concatenate(parts[name]) for name in SHARD_ARRAYS}
        self._depth, self._X_WB = data["depth"], data["X_WB"]
        self._goals_B, self._goal_kind = data["goals_B"], data["goal_kind"]
        self._frame_world = data["world_id"]
        self.trajectory_ids = data["trajectory_id"]
        kind = _GOAL_FILTERS[goals]
        frame, slot = np.nonzero(np.ones_like(self._goal_kind, dtype=bool) if kind is None
                                 else self._goal_kind == kind)
        self._items = np.stack((frame, slot), axis=1)

    @property
    def num_frames(self) -> int:
        return len(self._depth)

    @property
    def item_world_ids(self) -> np.ndarray:
        """(len(self),) world id of every item."""
        return self._frame_world[self._items[:, 0]]

    def esdf(self, world_id: int) -> Esdf:
        """The full ESDF map of a world (numpy; see ``ikap_drake.worlds.Esdf``)."""
        return self._esdf[world_id]

    def world(self, world_id: int) -> World:
        """The world description, loaded from its JSON file."""
        return load_world(self.root / self.manifest["worlds"][world_id]["world_file"])

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, index: int) -> dict:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} items")
        frame, slot = self._items[index]
        X_WB = self._X_WB[frame]
        world_id = int(self._frame_world[frame])
        crop = crop_esdf(self._esdf[world_id], X_WB[:2], extent=self.esdf_extent,
                         resolution=self.esdf_resolution)
        return {
            "depth": torch.from_numpy(decode_depth(self._depth[frame])[None]),
            "goal_B": torch.from_numpy(self._goals_B[frame, slot].astype(np.float32)),
            "goal_kind": int(self._goal_kind[frame, slot]),
            "X_WB": torch.from_numpy(X_WB.astype(np.float32)),
            "esdf": torch.from_numpy(crop.values[None]),
            "esdf_origin_W": torch.from_numpy(crop.origin_W.astype(np.float32)),
            "esdf_resolution": torch.tensor(crop.resolution, dtype=torch.float32),
            "world_id": world_id,
        }


def _check_shard(path: Path, arrays: dict, shard: dict, camera: DepthCameraConfig) -> None:
    """Checks a shard's arrays against its manifest entry and the camera."""
    n = shard["num_frames"]
    expected = {"depth": ((n, camera.height, camera.width), np.uint16),
                "X_WB": ((n, 3), np.float64), "world_id": ((n,), np.int32),
                "trajectory_id": ((n,), np.int32)}
    for name, (shape, dtype) in expected.items():
        if arrays[name].shape != shape or arrays[name].dtype != dtype:
            raise DatasetError(f"{path}: array {name} must be {np.dtype(dtype)} of shape "
                               f"{shape}, got {arrays[name].dtype} {arrays[name].shape}; re-run "
                               "`python -m ikap_drake.data generate` to regenerate it")
    goals = arrays["goals_B"].shape
    if arrays["goal_kind"].shape != goals[:2] or goals[:1] != (n,) or goals[2:] != (2,):
        raise DatasetError(f"{path}: arrays goals_B {goals} and goal_kind "
                           f"{arrays['goal_kind'].shape} must be ({n}, G, 2) and ({n}, G); "
                           "re-run `python -m ikap_drake.data generate` to regenerate it")
    if (arrays["world_id"] != shard["world_id"]).any():
        raise DatasetError(f"{path}: array world_id must be {shard['world_id']} (the "
                           "manifest's world of this shard); re-run `python -m "
                           "ikap_drake.data generate` to regenerate it")


def split_by_world(dataset: NavigationDataset, *, val_fraction: float = 0.25,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Item indices (train, val) with every world on one side only.

    In each env, ``round(val_fraction * worlds)`` worlds (at least one, and
    one fewer than all, where the env has two or more) go to validation,
    chosen by ``numpy.random.default_rng(seed)``; an env with a single world
    stays in training.

    Raises:
        ValueError: if no env has two worlds (nothing to validate on), or
            ``val_fraction`` is not in (0, 1).
    """
    if not 0 < val_fraction < 1:
        raise ValueError(f"val_fraction must lie in (0, 1), got {val_fraction!r}")
    rng = np.random.default_rng(seed)
    by_env: dict[str, list[int]] = {}
    for world in dataset.manifest["worlds"]:
        by_env.setdefault(world["env"], []).append(world["world_id"])
    val_worlds = []
    for env in sorted(by_env):
        ids = by_env[env]
        if len(ids) < 2:
            continue
        count = min(max(1, math.floor(val_fraction * len(ids) + 0.5)), len(ids) - 1)
        val_worlds += [ids[k] for k in rng.permutation(len(ids))[:count]]
    if not val_worlds:
        raise ValueError("split_by_world needs an env with at least 2 worlds; generate with "
                         "--worlds-per-env 2 or more")
    is_val = np.isin(dataset.item_world_ids, val_worlds)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)
