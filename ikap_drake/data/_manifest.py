"""The manifest of a dataset: its settings, the files they imply and the
checks every reader runs (:class:`NavigationDataset`, ``data info`` and a
resumed ``generate``).

Everything in a manifest but the files' digests follows from its settings
(:func:`plan_manifest`), so a reader checks the stored manifest against the
plan field by field: a missing or retyped field, an empty or changed list of
worlds or shards, is a one-line :class:`DatasetError` naming the file and the
field. Every finished file records its SHA-256 and (version 2) an identity,
``sha256("<format>/2/<settings digest>/<world seed>/<file>/<file SHA-256>")``,
which ties the file's bytes to its world and to this dataset's settings: a
file copied in from another dataset, even with its own SHA-256 written into
the manifest, does not match. Version 1 manifests (no identities) still load.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ikap_drake._validation import check_positive
from ikap_drake.configs import Config
from ikap_drake.data._exploration import ExplorationConfig
from ikap_drake.data._format import (DATASET_FORMAT, DEPTH_NO_RETURN, DEPTH_TOO_CLOSE,
                                     DEPTH_UNIT, MANIFEST, DatasetError, sha256, world_seed)
from ikap_drake.systems import DepthCameraConfig
from ikap_drake.worlds import (DEFAULT_ESDF_RESOLUTION, DEFAULT_WORLD_SIZE, MAX_WORLD_SIZE,
                               WORLD_FAMILIES, World, make_world)

__all__ = ["GenerationSettings", "MAX_FRAMES_PER_ENV", "read_manifest"]

MANIFEST_VERSION = 2
READABLE_VERSIONS = (1, 2)
DEFAULT_ENVS = ("forest", "garage", "indoor", "campus")
MAX_FRAMES_PER_ENV = 10_000_000
"""The most frames per env of one dataset (288 GB of 160x90 depth): the
manifest lists every shard, so a count far beyond it would exhaust memory."""
_MAX_DEPTH_FOR_UINT16 = 65.0
# The file fields of world and shard entries: (name, SHA-256, identity).
_WORLD_FILES = (("world_file", "world_sha256", "world_identity"),
                ("esdf_file", "esdf_sha256", "esdf_identity"))
_SHARD_FILE = ("file", "sha256", "identity")
_DIGEST_FIELDS = {name for fields in (*_WORLD_FILES, _SHARD_FILE) for name in fields[1:]}
_REPAIR = "restore it, or generate into a new --out"


@dataclass(frozen=True)
class GenerationSettings(Config):
    """Everything that determines a dataset's bytes (stored in the manifest).

    Args:
        envs: world families, in order.
        frames_per_env: frames per family, split evenly over its worlds.
        seed: base seed; world seeds are ``world_seed(seed, env, index)``.
        worlds_per_env: worlds per family.
        world_size: side of each square world, meters.
        shard_size: frames per shard file.
        esdf_resolution: cell size of the stored world ESDFs, meters.
        camera: the depth camera.
        exploration: trajectories, frames and goals.
        scenes: worlds of scene files (canonical JSON,
            :meth:`World.to_json`), one env each after ``envs``, named by
            its family; its worlds share the scene and differ in their
            seeds' trajectories. Left out of the manifest when empty.
    """

    envs: tuple[str, ...] = DEFAULT_ENVS
    frames_per_env: int = 1000
    seed: int = 0
    worlds_per_env: int = 4
    world_size: float = DEFAULT_WORLD_SIZE
    shard_size: int = 256
    esdf_resolution: float = DEFAULT_ESDF_RESOLUTION
    camera: DepthCameraConfig = field(default_factory=DepthCameraConfig)
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig)
    scenes: tuple[str, ...] = ()

    def __post_init__(self):
        envs = self.envs.split(",") if isinstance(self.envs, str) else self.envs
        object.__setattr__(self, "envs", tuple(env.strip() for env in envs if env.strip()))
        unknown = [env for env in self.envs if env not in WORLD_FAMILIES]
        if unknown or not (self.envs or self.scenes):
            raise ValueError(f"unknown env names {unknown or '(none given)'}; valid: "
                             f"{', '.join(sorted(WORLD_FAMILIES))}")
        object.__setattr__(self, "scenes", tuple(self.scenes))
        scenes = [World.from_json(text if isinstance(text, str) else "", where=f"scenes[{i}]")
                  for i, text in enumerate(self.scenes)]
        if len(set(self.all_envs)) != len(self.all_envs):
            raise ValueError(f"env names repeat: {list(self.all_envs)}")
        for scene in scenes:
            x_min, y_min, x_max, y_max = scene.bounds
            if max(x_max - x_min, y_max - y_min) - 2 * self.exploration.robot_radius < \
                    self.exploration.path_distance[0] + 1.0:
                raise ValueError(f"scene {scene.family}'s bounds {scene.bounds} are too small "
                                 f"for paths of {self.exploration.path_distance[0]} m")
        if not (isinstance(self.frames_per_env, (int, np.integer))
                and 1 <= self.frames_per_env <= MAX_FRAMES_PER_ENV):
            raise ValueError(f"frames per env must be an integer in [1, {MAX_FRAMES_PER_ENV}], "
                             f"got {self.frames_per_env!r} (zero frames make no dataset)")
        if not (isinstance(self.worlds_per_env, (int, np.integer)) and
                1 <= self.worlds_per_env <= self.frames_per_env):
            raise ValueError(f"worlds per env must be between 1 and frames per env "
                             f"({self.frames_per_env}), got {self.worlds_per_env!r}")
        if not (isinstance(self.seed, (int, np.integer)) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (isinstance(self.shard_size, (int, np.integer)) and self.shard_size >= 1):
            raise ValueError(f"shard size must be an integer >= 1, got {self.shard_size!r}")
        check_positive("GenerationSettings", **{
            name: value.item() if isinstance(value, np.generic) else value
            for name, value in (("world_size", self.world_size),
                                ("esdf_resolution", self.esdf_resolution))})
        if self.world_size > MAX_WORLD_SIZE:
            raise ValueError(f"world size must be at most {MAX_WORLD_SIZE:g} m, got "
                             f"{self.world_size!r}")
        if self.camera.depth_max > _MAX_DEPTH_FOR_UINT16:
            raise ValueError(f"depth_max {self.camera.depth_max} m does not fit the uint16 "
                             f"millimetre encoding (max {_MAX_DEPTH_FOR_UINT16} m)")
        if self.camera.width * self.camera.height > 4096 * 4096:
            raise ValueError(f"resolution {self.camera.width}x{self.camera.height} is too large")
        # A world must hold a straight path of the minimum length.
        if self.world_size - 2 * self.exploration.robot_radius < \
                self.exploration.path_distance[0] + 1.0:
            raise ValueError(f"world size {self.world_size} m is too small for paths of "
                             f"{self.exploration.path_distance[0]} m")
        for name, kind in (("frames_per_env", int), ("seed", int), ("worlds_per_env", int),
                           ("world_size", float), ("shard_size", int),
                           ("esdf_resolution", float)):
            object.__setattr__(self, name, kind(getattr(self, name)))


    @property
    def all_envs(self) -> tuple[str, ...]:
        """The env names: ``envs``, then each scene's family."""
        return self.envs + tuple(json.loads(text)["family"] for text in self.scenes)

    def world(self, env: str, seed: int) -> World:
        """The world of ``env``: its scene's, or the family's world of
        ``seed`` at ``world_size``."""
        for text in self.scenes:
            if json.loads(text)["family"] == env:
                return World.from_json(text)
        return make_world(env, seed, size=self.world_size)

    def to_dict(self) -> dict:
        """:meth:`Config.to_dict`, without ``scenes`` where there are none
        (the manifests of procedural datasets)."""
        data = super().to_dict()
        if not self.scenes:
            del data["scenes"]
        return data


def plan_manifest(settings: GenerationSettings, version: int = MANIFEST_VERSION) -> dict:
    """The manifest of a fresh dataset of ``settings`` in format ``version``:
    every world and shard, no file finished."""
    worlds, shards = [], []
    first_frame = 0
    for env in settings.all_envs:
        for index in range(settings.worlds_per_env):
            base, extra = divmod(settings.frames_per_env, settings.worlds_per_env)
            num_frames = base + (index < extra)
            name = f"{env}_{index:03d}"
            world_id = len(worlds)
            worlds.append({"world_id": world_id, "env": env, "index": index,
                           "seed": world_seed(settings.seed, env, index),
                           "num_frames": num_frames, "world_file": f"worlds/{name}.json",
                           "esdf_file": f"worlds/{name}_esdf.npz", "world_sha256": None,
                           "esdf_sha256": None,
                           **({} if version == 1 else {"world_identity": None,
                                                       "esdf_identity": None})})
            for k, start in enumerate(range(0, num_frames, settings.shard_size)):
                count = min(settings.shard_size, num_frames - start)
                shards.append({"file": f"shards/{name}_{k:03d}.npz", "world_id": world_id,
                               "start": start, "first_frame": first_frame + start,
                               "num_frames": count, "sha256": None,
                               **({} if version == 1 else {"identity": None})})
            first_frame += num_frames
    camera = settings.camera
    return {"format": DATASET_FORMAT, "version": version,
            "settings": settings.to_dict(), "camera": camera.describe(),
            "depth_encoding": {"dtype": "uint16", "meters_per_count": DEPTH_UNIT,
                               "too_close": DEPTH_TOO_CLOSE, "no_return": DEPTH_NO_RETURN},
            "goal_kinds": {"0": "trajectory", "1": "free_space"},
            "num_frames": first_frame, "worlds": worlds, "shards": shards}


@dataclass(frozen=True)
class FileRecord:
    """One file of a manifest: the world or shard ``entry`` (a dict of the
    manifest, updated in place by :func:`mark_finished`) and its field names."""

    entry: dict
    fields: tuple[str, str, str]  # (file, SHA-256, identity)
    seed: int  # of the file's world

    @property
    def kind(self) -> str:
        """"world", "esdf" or "shard"."""
        return {"world_file": "world", "esdf_file": "esdf", "file": "shard"}[self.fields[0]]

    @property
    def file(self) -> str:
        return self.entry[self.fields[0]]

    @property
    def sha256(self) -> str | None:
        return self.entry[self.fields[1]]


def file_records(manifest: dict) -> list[FileRecord]:
    """Every file of a checked manifest: each world's JSON and ESDF, then the shards."""
    worlds = manifest["worlds"]
    return ([FileRecord(world, fields, world["seed"]) for world in worlds
             for fields in _WORLD_FILES]
            + [FileRecord(shard, _SHARD_FILE, worlds[shard["world_id"]]["seed"])
               for shard in manifest["shards"]])


def settings_digest(settings: GenerationSettings) -> str:
    """SHA-256 of the settings' canonical JSON."""
    return sha256(json.dumps(settings.to_dict(), sort_keys=True,
                             separators=(",", ":")).encode())


def file_identity(digest: str, record: FileRecord, sha: str) -> str:
    """The identity of ``record``'s file with SHA-256 ``sha`` in the dataset of
    settings digest ``digest`` (see the module docstring)."""
    return sha256(f"{DATASET_FORMAT}/{MANIFEST_VERSION}/{digest}/{record.seed}/{record.file}/"
                  f"{sha}".encode())


def mark_finished(manifest: dict, record: FileRecord, sha: str, digest: str) -> None:
    """Records the file of ``record`` as written with SHA-256 ``sha``."""
    record.entry[record.fields[1]] = sha
    if manifest["version"] != 1:
        record.entry[record.fields[2]] = file_identity(digest, record, sha)


def file_problem(root: Path, manifest: dict, record: FileRecord, digest: str,
                 data: bytes | None = None) -> str | None:
    """What is wrong with ``record``'s file (its ``data`` if already read):
    None if it is finished, present, of the recorded SHA-256 and (version 2)
    of the recorded identity; else "unfinished", "missing", "corrupted" or
    "foreign"."""
    if record.sha256 is None:
        return "unfinished"
    if data is None:
        try:
            data = (root / record.file).read_bytes()
        except OSError:
            return "missing"
    sha = sha256(data)
    if sha != record.sha256:
        return "corrupted"
    if manifest["version"] != 1 and \
            record.entry[record.fields[2]] != file_identity(digest, record, sha):
        return "foreign"
    return None


def problem_message(path: Path, problem: str, world: dict) -> str:
    """The one-line error for a file with ``problem`` (see :func:`file_problem`)."""
    what = {"missing": "is missing",
            "corrupted": "is corrupted (SHA-256 differs from the manifest)",
            "foreign": f"belongs to another dataset (its identity is not the one of world "
                       f"{world['env']}_{world['index']:03d} of these settings)"}[problem]
    return (f"{path} {what}; re-run the same `python -m ikap_drake.data generate` command "
            "to regenerate it")


def unverifiable_warning(root: str | Path, manifest: dict) -> str | None:
    """A one-line warning for a manifest whose files cannot be fully verified."""
    if manifest["version"] == 1:
        return (f"{Path(root) / MANIFEST} has format version 1, which records no file "
                "identities (files copied from another dataset go unnoticed); re-run the "
                "same `python -m ikap_drake.data generate` command to upgrade it")
    return None


def open_manifest(root: str | Path) -> tuple[dict, GenerationSettings]:
    """The checked manifest of the dataset at ``root`` and its settings.

    Raises:
        DatasetError: no manifest, not JSON, another format or version, or
            a field that is missing, mistyped or not the one the settings imply.
    """
    path = Path(root) / MANIFEST
    try:
        manifest = json.loads(path.read_bytes())
    except FileNotFoundError as error:
        raise DatasetError(f"{root} is not an ikap_drake dataset (no {MANIFEST}); create one "
                           "with `python -m ikap_drake.data generate --out DIR`") from error
    except OSError as error:
        raise DatasetError(f"cannot read {path}: {error}") from error
    except ValueError as error:  # also bytes that are not UTF-8
        raise DatasetError(f"{path} is not valid JSON ({error}); {_REPAIR}") from None
    return manifest, check_manifest(manifest, path)


def read_manifest(root: str | Path) -> dict:
    """The manifest of the dataset at ``root``, checked against its settings;
    DatasetError if there is none or any field is off (see :func:`open_manifest`)."""
    return open_manifest(root)[0]


def check_manifest(manifest, path: Path) -> GenerationSettings:
    """Checks a manifest read from ``path`` and returns its settings; a
    DatasetError names the first field that is off."""
    if not isinstance(manifest, dict) or manifest.get("format") != DATASET_FORMAT:
        raise DatasetError(f"{path} is not an {DATASET_FORMAT} manifest (field format must "
                           f"be {DATASET_FORMAT!r})")
    version = manifest.get("version")
    if type(version) is not int or version not in READABLE_VERSIONS:
        raise DatasetError(f"{path} has format version {_shown(version)}; this code reads "
                           f"versions {', '.join(map(str, READABLE_VERSIONS))}")
    if "settings" not in manifest:
        raise DatasetError(f"{path}: field settings is missing; {_REPAIR}")
    try:
        settings = GenerationSettings.from_dict(manifest["settings"])
    except (TypeError, ValueError) as error:
        raise DatasetError(f"{path}: field settings: {error}; {_REPAIR}") from None
    planned = plan_manifest(settings, version)
    for name, wanted in planned.items():
        if name not in manifest:
            raise DatasetError(f"{path}: field {name} is missing; {_REPAIR}")
        value = manifest[name]
        if name in ("worlds", "shards"):
            _check_entries(path, name, value, wanted)
        elif name == "camera":
            if not isinstance(value, dict):
                raise DatasetError(f"{path}: field camera must be an object (the camera "
                                   f"model), got {_shown(value)}; {_REPAIR}")
        elif name != "settings" and not _same(value, wanted):
            raise DatasetError(f"{path}: field {name} must be {_shown(wanted)} (as the "
                               f"settings imply), got {_shown(value)}; {_REPAIR}")
    return settings


def _check_entries(path: Path, name: str, entries, planned: list[dict]) -> None:
    if not isinstance(entries, list) or len(entries) != len(planned):
        got = (f"{len(entries)} entries" if isinstance(entries, list)
               else _shown(entries))
        raise DatasetError(f"{path}: field {name} must list the {len(planned)} {name} the "
                           f"settings imply, got {got}; {_REPAIR}")
    for index, (entry, wanted) in enumerate(zip(entries, planned)):
        where = f"{name}[{index}]"
        if not isinstance(entry, dict):
            raise DatasetError(f"{path}: field {where} must be an object, got "
                               f"{_shown(entry)}; {_REPAIR}")
        for key, value in wanted.items():
            if key not in entry:
                raise DatasetError(f"{path}: field {where}.{key} is missing; {_REPAIR}")
            if key in _DIGEST_FIELDS:
                if not (entry[key] is None or _is_digest(entry[key])):
                    raise DatasetError(f"{path}: field {where}.{key} must be null or 64 hex "
                                       f"digits, got {_shown(entry[key])}; {_REPAIR}")
            elif not _same(entry[key], value):
                raise DatasetError(f"{path}: field {where}.{key} must be {_shown(value)} (as "
                                   f"the settings imply), got {_shown(entry[key])}; {_REPAIR}")


def _same(a, b) -> bool:
    """Equal as JSON (so 1, 1.0 and true differ)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def _is_digest(value) -> bool:
    return isinstance(value, str) and len(value) == 64 and \
        all(c in "0123456789abcdef" for c in value)


def _shown(value) -> str:
    """``repr(value)``, cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
