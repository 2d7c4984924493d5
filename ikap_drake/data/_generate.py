"""Dataset generation: worlds -> exploration -> Drake depth rendering -> shards.

The unit of work is one world: a process builds the world from its seed, its
ESDF, the frame plan (:func:`plan_frames`) and its own rendering Diagram
(:class:`DepthRenderer`), then renders the world's shards that are not
finished yet. A local worker writes each file itself; a Ray task returns the
files' bytes and the driver writes them. Everything a world produces depends
only on the settings and its seed, so the backend, the worker count and
interruptions do not change a single byte. The parent process owns the
manifest and rewrites it (atomically) after every finished file.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import queue
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch
from tqdm import tqdm

from ikap_drake._backends import BACKENDS, RayBackend, import_ray
from ikap_drake._files import LOCK_NAME, lock_folder, remove_stale_temporaries
from ikap_drake._validation import check_choice
from ikap_drake._workers import WorkerPool, exit_if_orphaned
from ikap_drake.data._exploration import ExplorationConfig, plan_frames
from ikap_drake.data._format import (MANIFEST, DatasetError, encode_depth, npz_bytes,
                                     write_file, write_manifest)
from ikap_drake.data._manifest import (DEFAULT_ENVS, MAX_FRAMES_PER_ENV, GenerationSettings,
                                       file_problem, file_records, mark_finished,
                                       open_manifest, plan_manifest, settings_digest)
from ikap_drake.systems import DepthCameraConfig, DepthRenderer
from ikap_drake.worlds import DEFAULT_ESDF_RESOLUTION, DEFAULT_WORLD_SIZE, World, compute_esdf

__all__ = ["DEFAULT_ENVS", "MAX_FRAMES_PER_ENV", "GenerationSettings", "generate"]

@dataclass(frozen=True)
class _WorldTask:
    """What a worker needs to produce (part of) one world; plain data."""

    world_id: int
    env: str
    seed: int
    num_frames: int
    name: str
    write_world: bool
    write_esdf: bool
    shards: tuple[tuple[int, int, str], ...]  # (start, count, file)
    settings: GenerationSettings


def _open_directory(root: Path, settings: GenerationSettings) -> dict | None:
    """Checks ``root`` and returns its checked manifest (None for a new dataset)."""
    # The temporary files of writes cut short by a kill -9.
    for folder in (root, root / "shards", root / "worlds"):
        remove_stale_temporaries(folder)
    if not (root / MANIFEST).exists():
        # Leftovers of an atomic write killed before the first manifest are ours.
        if any(not (p.name.startswith(".") and p.name.endswith(".tmp") or p.name == LOCK_NAME)
               for p in root.iterdir()):
            raise DatasetError(f"output directory {root} is not empty and holds no "
                               f"ikap_drake dataset ({MANIFEST}); use an empty or new directory")
        return None
    manifest, stored = open_manifest(root)
    if stored != settings:
        wanted, stored = settings.to_dict(), stored.to_dict()
        differ = sorted(k for k in wanted if stored[k] != wanted[k])
        raise DatasetError(f"{root} holds a dataset generated with other settings "
                           f"(differ: {', '.join(differ)}); re-run with the same settings to "
                           "resume it, or choose another --out")
    return manifest


def _resumed_manifest(root: Path, stored: dict | None, settings: GenerationSettings,
                      digest: str) -> dict:
    """The manifest planned for ``settings`` with the files of ``stored`` that
    are present, intact and this dataset's recorded as finished; reports the
    others."""
    manifest = plan_manifest(settings)
    if stored is None:
        return manifest
    for old, new in zip(file_records(stored), file_records(manifest)):
        problem = file_problem(root, stored, old, digest)
        if problem is None:
            mark_finished(manifest, new, old.sha256, digest)
        elif problem != "unfinished":
            tqdm.write(f"{old.file}: {problem}, regenerating it")
    return manifest


def _world_tasks(manifest: dict, settings: GenerationSettings) -> list[_WorldTask]:
    tasks = []
    for world in manifest["worlds"]:
        todo = tuple((shard["start"], shard["num_frames"], shard["file"])
                     for shard in manifest["shards"]
                     if shard["world_id"] == world["world_id"] and shard["sha256"] is None)
        write_world, write_esdf = world["world_sha256"] is None, world["esdf_sha256"] is None
        if todo or write_world or write_esdf:
            tasks.append(_WorldTask(world["world_id"], world["env"], world["seed"],
                                    world["num_frames"], Path(world["world_file"]).stem,
                                    write_world, write_esdf, todo, settings))
    return tasks


def _write(path: Path, data: bytes) -> str:
    """:func:`write_file`, unless this is a worker whose parent is gone."""
    exit_if_orphaned()
    return write_file(path, data)


def _run_world(task: _WorldTask, root: str, report: Callable[[tuple], None]) -> None:
    """Produces a world's files and unfinished shards, reporting each one."""
    for file, data in _world_files(task, report):
        report(("file", file, _write(Path(root) / file, data)))


def _world_bytes(task: _WorldTask) -> list[tuple[str, bytes]]:
    """A Ray task: the world's files and unfinished shards, (file, bytes)."""
    return list(_world_files(task, lambda message: None))


def _world_files(task: _WorldTask,
                 report: Callable[[tuple], None]) -> Iterator[tuple[str, bytes]]:
    """Yields (file, bytes) of the world's files and unfinished shards as each
    is made, reporting the frames rendered."""
    settings = task.settings
    world = settings.world(task.env, task.seed)
    esdf = compute_esdf(world, resolution=settings.esdf_resolution)
    if task.write_world:
        yield f"worlds/{task.name}.json", world.to_json().encode()
    if task.write_esdf:
        yield f"worlds/{task.name}_esdf.npz", npz_bytes(
            {"values": esdf.values, "origin_W": esdf.origin_W,
             "resolution": np.float64(esdf.resolution)})
    if not task.shards:
        return
    rng = np.random.default_rng([task.seed, 1])
    plan = plan_frames(world, esdf, task.num_frames, rng, settings.exploration)
    renderer = _renderer(settings.camera)
    renderer.set_world(world)
    for start, count, file in task.shards:
        depth = np.empty((count, settings.camera.height, settings.camera.width), np.float32)
        for k in range(count):
            depth[k] = renderer.render(plan.X_WB[start + k])
            if k % 16 == 15:
                report(("frames", 16))
        report(("frames", count % 16))
        frames = slice(start, start + count)
        yield file, npz_bytes({
            "depth": encode_depth(depth), "X_WB": plan.X_WB[frames],
            "goals_B": plan.goals_B[frames],
            "goal_kind": plan.goal_kind[frames],
            "world_id": np.full(count, task.world_id, np.int32),
            "trajectory_id": plan.trajectory_id[frames]})


_renderers: dict[DepthCameraConfig, DepthRenderer] = {}


def _renderer(camera: DepthCameraConfig) -> DepthRenderer:
    """This process' renderer for ``camera``, reused from world to world."""
    if camera not in _renderers:
        _renderers[camera] = DepthRenderer(camera=camera)
    return _renderers[camera]


_report_queue = None


def _init_worker(report_queue) -> None:
    """Run by :func:`~ikap_drake._workers.start_worker` once the worker dies
    with its parent (a killed parent leaves no orphan writing shards), or
    before a Ray worker's first task (``report_queue`` None: it reports
    nothing)."""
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
             esdf_resolution: float = DEFAULT_ESDF_RESOLUTION, progress: bool = True,
             scenes: tuple[World, ...] = (), backend: str = "local",
             address: str | None = None) -> dict:
    """Generates (or resumes) a dataset in directory ``out``.

    Args:
        out: the dataset directory: new, empty, or a dataset made with the
            same settings (then only its unfinished, missing, corrupted or
            foreign files are made; see ``_manifest``).
        envs: world families (forest, garage, indoor, campus), a sequence or
            a comma-separated string.
        frames_per_env: frames per family (total = frames_per_env * len(envs)).
        seed: base seed of the world seeds.
        workers: processes (spawned; each builds its own Drake Diagram), or
            Ray tasks at once.
        worlds_per_env: distinct worlds per family (validation splits by world).
        camera: the depth camera (default :class:`DepthCameraConfig`, 160x90).
        exploration: trajectories and goals (default :class:`ExplorationConfig`).
        world_size: side of each world, meters.
        shard_size: frames per shard file.
        esdf_resolution: cell size of the stored ESDFs, meters.
        progress: show a tqdm bar.
        scenes: worlds of scene files (:func:`~ikap_drake.worlds.load_scene`),
            one env each after ``envs``, named by its family, with
            ``worlds_per_env`` worlds (trajectories) each.
        backend: ``"local"`` (this machine's processes) or ``"ray"`` (Ray
            tasks; :mod:`ikap_drake._backends`), the same bytes either way.
        address: the Ray cluster to join (None: a local Ray instance on
            127.0.0.1); ray backend only.

    Returns:
        the final manifest (a dict, as in ``out/manifest.json``).

    Raises:
        ValueError (DatasetError): bad settings, an unusable directory, a
            damaged manifest (left as it is); ValueError: the ray backend
            without ray installed.
    """
    settings = GenerationSettings(tuple(envs), frames_per_env, seed, worlds_per_env, world_size,
                                  shard_size, esdf_resolution, camera or DepthCameraConfig(),
                                  exploration or ExplorationConfig(),
                                  tuple(scene.to_json() for scene in scenes))
    if not (isinstance(workers, (int, np.integer)) and workers >= 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    check_choice("generate", "backend", backend, BACKENDS)
    if backend == "ray":
        import_ray()
    elif address is not None:
        raise ValueError(f"generate: address {address!r} is for the ray backend")
    root = Path(out)
    _check_writable(root)
    with contextlib.ExitStack() as lock:
        try:
            lock.enter_context(lock_folder(root, "data generate"))
        except ValueError as error:  # in use, or cannot be locked
            raise DatasetError(str(error)) from None
        return _generate(root, settings, workers, progress, backend, address)


def _check_writable(root: Path) -> None:
    """Makes ``root`` and checks that files can be written into it."""
    if root.exists() and not root.is_dir():
        raise DatasetError(f"output {root} exists and is not a directory")
    try:
        root.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=root, prefix=f".write_test.{os.getpid()}.",
                                         suffix=".tmp"):
            pass
    except OSError as error:
        raise DatasetError(f"cannot write to output directory {root}: {error}") from error


def _generate(root: Path, settings: GenerationSettings, workers: int, progress: bool,
              backend: str, address: str | None) -> dict:
    """:func:`generate` into ``root``, whose lock the caller holds."""
    stored = _open_directory(root, settings)
    digest = settings_digest(settings)
    manifest = _resumed_manifest(root, stored, settings, digest)
    if manifest != stored:
        write_manifest(root, manifest)
    records = {record.file: record for record in file_records(manifest)}
    tasks = _world_tasks(manifest, settings)
    done_frames = sum(s["num_frames"] for s in manifest["shards"] if s["sha256"] is not None)
    bar = tqdm(total=manifest["num_frames"], initial=done_frames, unit="frame",
               desc=f"generate {root.name}", disable=not progress)

    def handle(message: tuple) -> None:
        kind = message[0]
        if kind == "frames":
            bar.update(message[1])
        elif kind == "file":
            mark_finished(manifest, records[message[1]], message[2], digest)
            write_manifest(root, manifest)

    try:
        if backend == "ray":
            _run_ray(tasks, root, workers, address, handle)
        elif workers == 1 or len(tasks) <= 1:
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


def _run_ray(tasks: list[_WorldTask], root: Path, workers: int, address: str | None,
             handle: Callable[[tuple], None]) -> None:
    """Runs the tasks as Ray tasks; the driver writes each world's files as
    its task returns them (the progress bar moves a world at a time)."""
    if not tasks:
        return
    with RayBackend(min(workers, len(tasks)), f"{__name__}:_init_worker", (None,),
                    address=address) as backend:
        for task, files in backend.map_unordered(_world_bytes, tasks):
            for file, data in files:
                handle(("file", file, write_file(root / file, data)))
            handle(("frames", sum(count for _, count, _ in task.shards)))
