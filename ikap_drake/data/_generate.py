"""Dataset generation: worlds -> exploration -> Drake depth rendering -> shards.

The unit of work is one world: a process builds the world from its seed, its
ESDF, the frame plan (:func:`plan_frames`) and its own rendering Diagram
(:class:`DepthRenderer`), then renders and writes the world's shards that
are not finished yet. Everything a world produces depends only on the
settings and its seed, so worker count and interruptions do not change a
single byte. The parent process owns the manifest and rewrites it
(atomically) after every finished file.
"""

from __future__ import annotations

import functools
import multiprocessing
import os
import queue
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from tqdm import tqdm

from ikap_drake._files import remove_stale_temporaries
from ikap_drake._workers import WorkerPool, exit_if_orphaned
from ikap_drake.configs import Config
from ikap_drake.data._exploration import ExplorationConfig, plan_frames
from ikap_drake.data._format import (DATASET_FORMAT, DATASET_FORMAT_VERSION, DEPTH_NO_RETURN,
                                     DEPTH_TOO_CLOSE, DEPTH_UNIT, MANIFEST, DatasetError,
                                     encode_depth, file_sha256, npz_bytes, read_manifest,
                                     world_seed, write_file, write_manifest)
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import (DEFAULT_ESDF_RESOLUTION, DEFAULT_WORLD_SIZE, MAX_WORLD_SIZE,
                               WORLD_FAMILIES, compute_esdf, make_world)

__all__ = ["DEFAULT_ENVS", "MAX_FRAMES_PER_ENV", "GenerationSettings", "generate"]

DEFAULT_ENVS = ("forest", "garage", "indoor", "campus")
_MAX_DEPTH_FOR_UINT16 = 65.0
MAX_FRAMES_PER_ENV = 10_000_000
"""The most frames per env of one dataset (288 GB of 160x90 depth): the
manifest lists every shard, so a count far beyond it would exhaust memory."""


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

    def __post_init__(self):
        envs = self.envs.split(",") if isinstance(self.envs, str) else self.envs
        object.__setattr__(self, "envs", tuple(env.strip() for env in envs))
        unknown = [env for env in self.envs if env not in WORLD_FAMILIES]
        if unknown or not self.envs:
            raise ValueError(f"unknown env names {unknown or '(none given)'}; valid: "
                             f"{', '.join(sorted(WORLD_FAMILIES))}")
        if len(set(self.envs)) != len(self.envs):
            raise ValueError(f"env names repeat: {list(self.envs)}")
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
        if not (isinstance(self.world_size, (int, float, np.floating, np.integer))
                and self.world_size <= MAX_WORLD_SIZE):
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


@dataclass(frozen=True)
class _WorldTask:
    """What a worker needs to produce (part of) one world; plain data."""

    world_id: int
    env: str
    seed: int
    num_frames: int
    name: str
    write_world_files: bool
    shards: tuple[tuple[int, int, int, str], ...]  # (manifest index, start, count, file)
    settings: GenerationSettings


def _plan_manifest(settings: GenerationSettings) -> dict:
    """The manifest of a fresh dataset: every world and shard, nothing done."""
    worlds, shards = [], []
    first_frame = 0
    for env in settings.envs:
        for index in range(settings.worlds_per_env):
            base, extra = divmod(settings.frames_per_env, settings.worlds_per_env)
            num_frames = base + (index < extra)
            name = f"{env}_{index:03d}"
            world_id = len(worlds)
            worlds.append({"world_id": world_id, "env": env, "index": index,
                           "seed": world_seed(settings.seed, env, index),
                           "num_frames": num_frames, "world_file": f"worlds/{name}.json",
                           "esdf_file": f"worlds/{name}_esdf.npz", "world_sha256": None,
                           "esdf_sha256": None})
            for k, start in enumerate(range(0, num_frames, settings.shard_size)):
                count = min(settings.shard_size, num_frames - start)
                shards.append({"file": f"shards/{name}_{k:03d}.npz", "world_id": world_id,
                               "start": start, "first_frame": first_frame + start,
                               "num_frames": count, "sha256": None})
            first_frame += num_frames
    camera = settings.camera
    return {"format": DATASET_FORMAT, "version": DATASET_FORMAT_VERSION,
            "settings": settings.to_dict(), "camera": camera.describe(),
            "depth_encoding": {"dtype": "uint16", "meters_per_count": DEPTH_UNIT,
                               "too_close": DEPTH_TOO_CLOSE, "no_return": DEPTH_NO_RETURN},
            "goal_kinds": {"0": "trajectory", "1": "free_space"},
            "num_frames": first_frame, "worlds": worlds, "shards": shards}


def _open_directory(root: Path, settings: GenerationSettings) -> dict | None:
    """Checks ``root`` and returns its manifest (None for a new dataset)."""
    if root.exists() and not root.is_dir():
        raise DatasetError(f"output {root} exists and is not a directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=root, prefix=f".write_test.{os.getpid()}.",
                                         suffix=".tmp"):
            pass
    except OSError as error:
        raise DatasetError(f"cannot write to output directory {root}: {error}") from error
    # The temporary files of writes cut short by a kill -9.
    for folder in (root, root / "shards", root / "worlds"):
        remove_stale_temporaries(folder)
    if not (root / MANIFEST).exists():
        # Leftovers of an atomic write killed before the first manifest are ours.
        if any(not (p.name.startswith(".") and p.name.endswith(".tmp")) for p in root.iterdir()):
            raise DatasetError(f"output directory {root} is not empty and holds no "
                               f"ikap_drake dataset ({MANIFEST}); use an empty or new directory")
        return None
    manifest = read_manifest(root)
    stored = _with_defaults(manifest.get("settings"))
    if stored != settings.to_dict():
        wanted = settings.to_dict()
        differ = sorted(k for k in set(wanted) | set(stored or {})
                        if (stored or {}).get(k) != wanted.get(k))
        raise DatasetError(f"{root} holds a dataset generated with other settings "
                           f"(differ: {', '.join(differ)}); re-run with the same settings to "
                           "resume it, or choose another --out")
    return manifest


def _with_defaults(stored):
    """Stored settings with the fields added since they were written filled
    in with their defaults (so an older dataset resumes); as stored if they
    do not parse."""
    try:
        return GenerationSettings.from_dict(stored).to_dict()
    except (TypeError, ValueError):
        return stored


def _verified(root: Path, relative_path: str, sha: str | None) -> bool:
    """True if the file exists with the recorded SHA-256; warns if it is corrupt."""
    if sha is None:
        return False
    actual = file_sha256(root / relative_path)
    if actual != sha:
        tqdm.write(f"{relative_path}: {'missing' if actual is None else 'corrupted'}, "
                   "regenerating it")
        return False
    return True


def _world_tasks(root: Path, manifest: dict, settings: GenerationSettings) -> list[_WorldTask]:
    tasks = []
    for world in manifest["worlds"]:
        files_done = (_verified(root, world["world_file"], world["world_sha256"])
                      & _verified(root, world["esdf_file"], world["esdf_sha256"]))
        if not files_done:
            world["world_sha256"] = world["esdf_sha256"] = None
        todo = []
        for index, shard in enumerate(manifest["shards"]):
            if shard["world_id"] == world["world_id"]:
                if not _verified(root, shard["file"], shard["sha256"]):
                    shard["sha256"] = None
                    todo.append((index, shard["start"], shard["num_frames"], shard["file"]))
        if todo or not files_done:
            tasks.append(_WorldTask(world["world_id"], world["env"], world["seed"],
                                    world["num_frames"], Path(world["world_file"]).stem,
                                    not files_done, tuple(todo), settings))
    return tasks


def _write(path: Path, data: bytes) -> str:
    """:func:`write_file`, unless this is a worker whose parent is gone."""
    exit_if_orphaned()
    return write_file(path, data)


def _run_world(task: _WorldTask, root: str, report: Callable[[tuple], None]) -> None:
    """Produces a world's files and unfinished shards, reporting each one."""
    root = Path(root)
    settings = task.settings
    world = make_world(task.env, task.seed, size=settings.world_size)
    esdf = compute_esdf(world, resolution=settings.esdf_resolution)
    if task.write_world_files:
        world_sha = _write(root / f"worlds/{task.name}.json", world.to_json().encode())
        esdf_sha = _write(root / f"worlds/{task.name}_esdf.npz", npz_bytes(
            {"values": esdf.values, "origin_W": esdf.origin_W,
             "resolution": np.float64(esdf.resolution)}))
        report(("world", task.world_id, world_sha, esdf_sha))
    if not task.shards:
        return
    rng = np.random.default_rng([task.seed, 1])
    plan = plan_frames(world, esdf, task.num_frames, rng, settings.exploration)
    renderer = _renderer(settings.camera)
    renderer.set_world(world)
    for index, start, count, file in task.shards:
        depth = np.empty((count, settings.camera.height, settings.camera.width), np.float32)
        for k in range(count):
            depth[k] = renderer.render(plan.X_WB[start + k])
            if k % 16 == 15:
                report(("frames", 16))
        report(("frames", count % 16))
        frames = slice(start, start + count)
        sha = _write(root / file, npz_bytes({
            "depth": encode_depth(depth), "X_WB": plan.X_WB[frames],
            "goals_B": plan.goals_B[frames],
            "goal_kind": plan.goal_kind[frames],
            "world_id": np.full(count, task.world_id, np.int32),
            "trajectory_id": plan.trajectory_id[frames]}))
        report(("shard", index, sha))


_renderers: dict[DepthCameraConfig, DepthRenderer] = {}


def _renderer(camera: DepthCameraConfig) -> DepthRenderer:
    """This process' renderer for ``camera``, reused from world to world."""
    if camera not in _renderers:
        _renderers[camera] = DepthRenderer(camera=camera)
    return _renderers[camera]


_report_queue = None


def _init_worker(report_queue) -> None:
    """Run by :func:`~ikap_drake._workers.start_worker` once the worker dies
    with its parent (a killed parent leaves no orphan writing shards)."""
    global _report_queue
    _report_queue = report_queue
    # Each worker is one of several processes on few cores.
    torch.set_num_threads(1)


def _worker(task: _WorldTask, root: str) -> int:
    _run_world(task, root, _report_queue.put)
    _report_queue.put(("done", task.world_id))
    return task.world_id


def generate(out: str | os.PathLike, *, envs=DEFAULT_ENVS, frames_per_env: int = 1000,
             seed: int = 0, workers: int = 1, worlds_per_env: int = 4,
             camera: DepthCameraConfig | None = None,
             exploration: ExplorationConfig | None = None,
             world_size: float = DEFAULT_WORLD_SIZE, shard_size: int = 256,
             esdf_resolution: float = DEFAULT_ESDF_RESOLUTION, progress: bool = True) -> dict:
    """Generates (or resumes) a dataset in directory ``out``.

    Args:
        out: the dataset directory: new, empty, or a dataset made with the
            same settings (then only the missing or corrupted files are made).
        envs: world families (forest, garage, indoor, campus), a sequence or
            a comma-separated string.
        frames_per_env: frames per family (total = frames_per_env * len(envs)).
        seed: base seed of the world seeds.
        workers: processes (spawned; each builds its own Drake Diagram).
        worlds_per_env: distinct worlds per family (validation splits by world).
        camera: the depth camera (default :class:`DepthCameraConfig`, 160x90).
        exploration: trajectories and goals (default :class:`ExplorationConfig`).
        world_size: side of each world, meters.
        shard_size: frames per shard file.
        esdf_resolution: cell size of the stored ESDFs, meters.
        progress: show a tqdm bar.

    Returns:
        the final manifest (a dict, as in ``out/manifest.json``).

    Raises:
        ValueError (DatasetError): bad settings, an unusable directory.
    """
    settings = GenerationSettings(tuple(envs), frames_per_env, seed, worlds_per_env, world_size,
                                  shard_size, esdf_resolution, camera or DepthCameraConfig(),
                                  exploration or ExplorationConfig())
    if not (isinstance(workers, (int, np.integer)) and workers >= 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    root = Path(out)
    manifest = _open_directory(root, settings)
    if manifest is None:
        manifest = _plan_manifest(settings)
        write_manifest(root, manifest)
    tasks = _world_tasks(root, manifest, settings)
    done_frames = sum(s["num_frames"] for s in manifest["shards"] if s["sha256"] is not None)
    bar = tqdm(total=manifest["num_frames"], initial=done_frames, unit="frame",
               desc=f"generate {root.name}", disable=not progress)

    def handle(message: tuple) -> None:
        kind = message[0]
        if kind == "frames":
            bar.update(message[1])
        elif kind == "world":
            world = manifest["worlds"][message[1]]
            world["world_sha256"], world["esdf_sha256"] = message[2], message[3]
            write_manifest(root, manifest)
        elif kind == "shard":
            manifest["shards"][message[1]]["sha256"] = message[2]
            write_manifest(root, manifest)

    try:
        if workers == 1 or len(tasks) <= 1:
            for task in tasks:
                _run_world(task, str(root), handle)
        else:
            _run_pool(tasks, root, min(workers, len(tasks)), handle)
    finally:
        bar.close()
    return manifest


def _run_pool(tasks: list[_WorldTask], root: Path, workers: int,
              handle: Callable[[tuple], None]) -> None:
    """Runs the tasks in spawned processes; the parent handles their reports
    as they come, and each world's up to its last before going on. A
    worker's exception (or its death) is re-raised here."""
    report_queue = multiprocessing.get_context("spawn").Queue()
    finished = set()  # world ids whose last report is handled

    def handle_report() -> None:
        """Handles the next report, waiting 0.2 s at most for one."""
        try:
            message = report_queue.get(timeout=0.2)
        except queue.Empty:
            return
        if message[0] == "done":
            finished.add(message[1])
        else:
            handle(message)

    with WorkerPool(workers, f"{__name__}:_init_worker", (report_queue,)) as pool:
        for task, _ in pool.map_unordered(functools.partial(_worker, root=str(root)), tasks,
                                          idle=handle_report):
            while task.world_id not in finished:
                handle_report()
