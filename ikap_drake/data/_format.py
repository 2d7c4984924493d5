"""The on-disk dataset format: manifest, shards, depth encoding, world seeds.

Layout of a dataset directory (all paths relative, all writes atomic)::

    manifest.json               what follows, plus the generation settings
    worlds/<env>_<k>.json       the World (ikap_drake.worlds JSON)
    worlds/<env>_<k>_esdf.npz   values (h, w) float32 m, origin_W (2,), resolution ()
    shards/<env>_<k>_<s>.npz    up to shard_size frames of world <env>_<k>:
        depth        (n, H, W) uint16  depth in millimetres (see below)
        X_WB         (n, 3)    float64 vehicle pose (x, y, yaw)
        goals_B      (n, G, 2) float32 goals in the robot frame B, meters
        goal_kind    (n, G)    uint8   0 = on the future trajectory, 1 = free space
        world_id     (n,)      int32   index into manifest["worlds"]
        trajectory_id (n,)     int32   trajectory within the world

Depth encoding (uint16): ``round(depth / 1 mm)`` clipped to [1, 65534];
``0`` = closer than the camera's ``depth_min`` (Drake's 0), ``65535`` = no
return: beyond ``depth_max`` or nothing hit (Drake's +inf).

The manifest records a SHA-256 and an identity for every finished file
(``null`` until it is written), so that a re-run resumes where it stopped and
a reader detects damaged, missing and foreign files (``_manifest``). npz
files are written with fixed zip timestamps and no absolute paths, so the
same settings give the same bytes.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from ikap_drake._files import write_atomic

__all__ = ["DEPTH_NO_RETURN", "DEPTH_TOO_CLOSE", "DatasetError", "decode_depth",
           "encode_depth", "world_seed"]

DATASET_FORMAT = "ikap_drake.dataset"
MANIFEST = "manifest.json"
DEPTH_TOO_CLOSE = 0
DEPTH_NO_RETURN = 65535
DEPTH_UNIT = 0.001  # meters per count
_DEPTH_MAX_COUNT = 65534
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
SHARD_ARRAYS = ("depth", "X_WB", "goals_B", "goal_kind", "world_id", "trajectory_id")


class DatasetError(ValueError):
    """A dataset directory or file is unusable; the message says why and what to do."""


def world_seed(base_seed: int, env: str, world_index: int, *, split: str = "train") -> int:
    """The generator seed of world ``world_index`` of ``env`` for ``base_seed``.

    ``int(sha256("ikap_drake/<split>/<base_seed>/<env>/<world_index>")[:13 hex])``,
    a 52-bit integer (exact in JSON). Datasets use ``split="train"``; drawing
    evaluation worlds with another split name gives seeds that differ from all
    training seeds except with probability ~2^-52 per pair (and the manifest
    lists the training seeds, so a checker can prove it).
    """
    key = f"ikap_drake/{split}/{int(base_seed)}/{env}/{int(world_index)}"
    return int(hashlib.sha256(key.encode()).hexdigest()[:13], 16)


def encode_depth(depth: np.ndarray) -> np.ndarray:
    """float depth in meters (0 too close, +inf no return) -> uint16 counts."""
    depth = np.asarray(depth, dtype=np.float32)
    if not depth.min(initial=0.0) >= 0:  # also false for NaN
        raise ValueError("depth images must not hold NaN or negative values")
    counts = np.rint(depth * np.float32(1 / DEPTH_UNIT))
    np.clip(counts, 1, _DEPTH_MAX_COUNT, out=counts)
    counts[depth == 0] = DEPTH_TOO_CLOSE
    counts[depth == np.inf] = DEPTH_NO_RETURN
    return counts.astype(np.uint16)


def decode_depth(counts: np.ndarray) -> np.ndarray:
    """uint16 counts -> float32 meters with the raw semantics (0, +inf)."""
    counts = np.asarray(counts)
    depth = counts.astype(np.float32) * np.float32(DEPTH_UNIT)
    depth[counts == DEPTH_NO_RETURN] = np.inf
    return depth


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A deflated .npz archive with fixed timestamps (same arrays, same bytes)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, array in arrays.items():
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(array), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.external_attr = 0o644 << 16
            archive.writestr(info, member.getvalue(), compress_type=zipfile.ZIP_DEFLATED,
                             compresslevel=1)
    return buffer.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def write_file(path: Path, data: bytes) -> str:
    """Writes atomically and returns the SHA-256 of ``data``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, data)
    return sha256(data)


def npz_arrays(path: Path, data: bytes, names) -> dict[str, np.ndarray]:
    """The arrays ``names`` of the npz file ``path`` read as ``data``, checking
    the zip CRCs; DatasetError naming the file if anything is off."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as archive:
            return {name: archive[name] for name in names}
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as error:
        raise DatasetError(f"{path} is corrupted or not a dataset file ({error}); re-run "
                           "`python -m ikap_drake.data generate` to regenerate it") from error


def write_manifest(root: Path, manifest: dict) -> None:
    write_atomic(root / MANIFEST, (json.dumps(manifest, indent=1, sort_keys=True)
                                   + "\n").encode())
