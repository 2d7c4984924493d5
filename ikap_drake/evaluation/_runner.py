"""Runs episodes in worker processes, each building its own Diagram, and
keeps every finished episode in a resumable cache.

An :class:`Episode` is plain data: a world spec, a planner file, a
:class:`~ikap_drake.diagrams.ClosedLoopConfig` and a task (track one plan,
navigate to a goal, or visit a sequence of goals). Its key is the SHA-256 of
all of that (the planner by its file's digest), so an episode asked for by
two experiments runs once, and a rerun of an interrupted command skips what
is done. Episodes of the same world, planner and loop are grouped into jobs;
a job builds its loop once and runs each episode with
:func:`~ikap_drake.diagrams.run_episode`, which resets the loop's Context and
integrator, so each episode is bit-identical to one run on a fresh loop (the
backend, the worker count and the grouping do not change any number). On the
ray backend (:mod:`ikap_drake._backends`) each planner file travels once, by
content, through Ray's object store, and the driver appends the records.

The cache is a JSON-lines file appended (and fsynced) after each job; a
line cut short by a kill, or one that does not hold a valid record, is
ignored when it is read back, and where a key appears twice the later line
holds. A runner made with ``restart=True`` runs again every episode it is
asked for and appends the new records; the other episodes of the cache (other
commands, seeds or planners) stay as they are.

An episode's key also holds :func:`code_fingerprint`, so a change of code
that could change what an episode returns runs it again. The fingerprint is
the SHA-256 of

- every ``ikap_drake/**/*.py`` module (its path and code) except those of
  :data:`NOT_FINGERPRINTED`: the command lines (``cli_types`` and the data,
  training and evaluation ``_cli`` and ``__main__``), the evaluation's
  report, plots and summary over seeds, and its experiments (they build
  episodes, whose data are all in the key, and summarise records). Each
  module is parsed with :mod:`ast` and dumped without its docstrings and
  other bare string statements, so comments, docstrings and formatting do
  not count;
- the versions of drake (its distribution's), torch, numpy and numba (it
  compiles the closed loop's kinematics).

A user controller (an import path, see
:class:`~ikap_drake.diagrams.ClosedLoopConfig`) adds the SHA-256 of its
module's source file (:func:`controller_fingerprint`).

Not fingerprinted: the other libraries (scipy, ...), the Python version
(beyond its ast dump, which may differ from one Python to the next), files
other than ``*.py``, the planner files (the key holds each file's SHA-256)
and the configs (the key holds the world spec, the loop config and the task).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib
import importlib.metadata
import json
import os
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ikap_drake._backends import BACKENDS, fetch, make_backend
from ikap_drake._validation import check_choice
from ikap_drake.diagrams import CONTROLLERS, ClosedLoopConfig, build_closed_loop
from ikap_drake.evaluation._planners import PlannerSpec, planner_block
from ikap_drake.evaluation._scenarios import WorldSpec
from ikap_drake.evaluation._tasks import (NavigateTask, Record, SequenceTask, TrackTask,
                                          record_from_dict)
from ikap_drake.worlds import compute_esdf

__all__ = ["Episode", "JOBS_PER_WORKER", "NOT_FINGERPRINTED", "Runner", "code_fingerprint",
           "controller_fingerprint"]

_PACKAGE = Path(__file__).resolve().parents[1]
NOT_FINGERPRINTED = frozenset({
    "cli_types.py", "data/__main__.py", "data/_cli.py", "evaluation/__main__.py",
    "evaluation/_cli.py", "evaluation/_experiments.py", "evaluation/_plots.py",
    "evaluation/_report.py", "evaluation/_seeds.py", "training/__main__.py",
    "training/_cli.py"})
"""The package modules (paths in ``ikap_drake/``) that no episode executes."""

Task = TrackTask | NavigateTask | SequenceTask

# Episodes per job, by task kind: jobs balance the workers; each builds a loop.
_CHUNK = {"track": 10, "navigate": 2, "sequence": 1}
JOBS_PER_WORKER = 20
"""The worker processes are replaced after this many jobs each on average
(a fresh :class:`~ikap_drake._workers.WorkerPool` after
``JOBS_PER_WORKER * workers`` jobs): every closed loop built in a process
stays in memory (Python LeafSystems in pydrake diagrams are never freed;
measured ~31 MB per loop with the forest world and the depth camera), so a
worker's memory grows by ~0.6 GB at most."""


@dataclass(frozen=True)
class Episode:
    """One episode to run (plain data, picklable).

    Args:
        world: where.
        planner: which planner file.
        loop: the closed loop's config.
        task: what to do.
    """

    world: WorldSpec
    planner: PlannerSpec
    loop: ClosedLoopConfig
    task: Task

    def _identity(self) -> dict:
        identity = {"code": code_fingerprint(), "world": self.world.to_dict(),
                    "planner": self.planner.identity(), "loop": self.loop.to_dict()}
        if self.loop.controller not in CONTROLLERS:
            identity["controller_code"] = controller_fingerprint(self.loop.controller)
        return identity

    def group(self) -> str:
        """Episodes with the same group share a loop."""
        return _digest(self._identity())

    def key(self) -> str:
        return _digest({**self._identity(), "task": self.task.to_dict()})


def _digest(data: dict) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


class _WithoutDocstrings(ast.NodeTransformer):
    def visit_Expr(self, node: ast.Expr):
        if isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            return None
        return node


def _code(source: str) -> str:
    """``source``'s :mod:`ast` dump without bare string statements."""
    return ast.dump(_WithoutDocstrings().visit(ast.parse(source)))


@functools.cache
def code_fingerprint() -> str:
    """SHA-256 hex of the code an episode runs (the module docstring says
    what counts), computed once per process."""
    digest = hashlib.sha256()
    modules = sorted((path.relative_to(_PACKAGE).as_posix(), path)
                     for path in _PACKAGE.rglob("*.py"))
    for name, path in modules:
        if name not in NOT_FINGERPRINTED:
            digest.update(f"{name}\n{_code(path.read_text(encoding='utf-8'))}\n".encode())
    versions = {"drake": importlib.metadata.version("drake"), "torch": torch.__version__,
                "numpy": np.__version__, "numba": importlib.metadata.version("numba")}
    digest.update(json.dumps(versions, sort_keys=True).encode())
    return digest.hexdigest()


@functools.cache
def controller_fingerprint(path: str) -> str:
    """SHA-256 hex of the source file of a user controller's module (the
    import path's ``package.module``), so a change of its code runs its
    episodes again."""
    module = importlib.import_module(path.partition(":")[0])
    source = getattr(module, "__file__", None)
    if source is None:
        raise ValueError(f"controller {path!r}: its module has no source file to fingerprint")
    return hashlib.sha256(Path(source).read_bytes()).hexdigest()


@dataclass(frozen=True)
class _Job:
    world: WorldSpec
    planner: PlannerSpec
    loop: ClosedLoopConfig
    tasks: tuple[tuple[str, Task], ...]  # (key, task)


# Per-process caches of the worker side.
_PLANNERS: dict = {}
_WORLDS: dict = {}


def _init_worker() -> None:
    # Run by start_worker once the worker dies with its parent: no orphan keeps
    # running episodes after a kill -9, not even one still importing this module.
    torch.set_num_threads(1)


def _world_and_esdf(spec: WorldSpec):
    key = json.dumps(spec.to_dict(), sort_keys=True)
    if key not in _WORLDS:
        if len(_WORLDS) >= 8:
            _WORLDS.pop(next(iter(_WORLDS)))
        world = spec.build()
        _WORLDS[key] = (world, compute_esdf(world))
    return _WORLDS[key]


def _planner(spec: PlannerSpec):
    """The loaded planner file of ``spec`` (None for a control without one)."""
    if spec.path is None:
        return None
    key = spec.file_sha256 or spec.sha256
    if key not in _PLANNERS:
        _PLANNERS[key] = spec.load()
    return _PLANNERS[key]


def _run_job(job: _Job) -> list[tuple[str, Record]]:
    """Builds the job's loop once and runs its tasks (in a worker or here)."""
    world, esdf = _world_and_esdf(job.world)
    planner = _planner(job.planner)
    loop = build_closed_loop(world=world, planner=planner_block(job.planner, planner, world, esdf,
                                                                job.loop),
                             config=job.loop, esdf=esdf)
    return [(key, task.run(loop, planner)) for key, task in job.tasks]


@dataclass(frozen=True)
class _RemoteJob:
    """A job for a worker without the driver's files: ``planner_file`` is
    the handle of its planner file's bytes (None for a control without one)."""

    job: _Job
    planner_file: object


def _run_remote_job(remote: _RemoteJob) -> list[tuple[str, Record]]:
    """:func:`_run_job`, the planner loaded from the bytes of its file."""
    spec = remote.job.planner
    key = spec.file_sha256 or spec.sha256
    if spec.path is not None and key not in _PLANNERS:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / Path(spec.path).name
            path.write_bytes(fetch(remote.planner_file))
            _PLANNERS[key] = replace(spec, path=str(path)).load()  # checks the SHA-256
    return _run_job(remote.job)


@dataclass
class RunStats:
    """What a :class:`Runner` did: episodes run and found in the cache, and
    the summed simulation wall time of those it ran, seconds."""

    run: int = 0
    cached: int = 0
    episode_wall_time: float = 0.0
    by_kind: dict = field(default_factory=lambda: defaultdict(list))

    def to_dict(self) -> dict:
        walls = {kind: {"episodes": len(v), "mean_wall_time_s": float(np.mean(v)),
                        "median_wall_time_s": float(np.median(v))}
                 for kind, v in self.by_kind.items() if v}
        return {"episodes_run": self.run, "episodes_cached": self.cached,
                "episode_wall_time_s": self.episode_wall_time, "by_kind": walls}


class Runner:
    """Runs :class:`Episode` lists over ``workers`` processes with a cache.

    Args:
        workers: processes (1: everything in this process; more: spawned
            workers, each building its own Diagrams), or Ray tasks at once.
        cache: the JSON-lines cache file, or None for none.
        restart: run every episode asked for again, though it is cached
            (other cached episodes are kept and still served).
        progress: show tqdm bars.
        backend: ``"local"`` (this machine's processes) or ``"ray"`` (Ray
            tasks, even with one worker); the same records either way.
        address: the Ray cluster to join (None: a local Ray instance on
            127.0.0.1); ray backend only.

    Use as a context manager (the pool is closed on exit).
    """

    def __init__(self, *, workers: int = 1, cache: Path | None = None, restart: bool = False,
                 progress: bool = True, backend: str = "local", address: str | None = None):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        check_choice("Runner", "backend", backend, BACKENDS)
        self.workers, self.progress = workers, progress
        self.cache = None if cache is None else Path(cache)
        self.records: dict[str, Record] = {}
        self.stats = RunStats()
        self._restart = restart
        self._fresh: set[str] = set()  # the keys run by this runner
        self._pool = make_backend(backend, workers, f"{__name__}:_init_worker",
                                  jobs_per_worker=JOBS_PER_WORKER, address=address)
        self._planner_files: dict[str, object] = {}  # file digest -> handle (ray)
        if self.cache is not None and self.cache.exists():
            if not self.cache.is_file():
                raise ValueError(f"the episode cache {self.cache} is not a file")
            self.records = _read_cache(self.cache)
            _end_with_newline(self.cache)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self._pool.close()
        self._planner_files.clear()

    def run(self, episodes: list[Episode], description: str = "episodes") -> list[Record]:
        """The record of each episode, in order (running the missing ones)."""
        keys = [episode.key() for episode in episodes]
        jobs = self._jobs(episodes, keys)
        missing = sum(len(job.tasks) for job in jobs)
        self.stats.cached += len(set(keys)) - missing
        with tqdm(total=missing, desc=description, unit="episode", disable=not self.progress,
                  dynamic_ncols=True) as bar:
            for job, records in self._execute(jobs):
                self._store(job, records)
                bar.update(len(records))
        return [self.records[key] for key in keys]

    def _jobs(self, episodes: list[Episode], keys: list[str]) -> list[_Job]:
        groups: dict[str, list] = {}
        seen = set()
        for episode, key in zip(episodes, keys):
            if key in seen or (key in self.records
                               and (not self._restart or key in self._fresh)):
                continue
            seen.add(key)
            groups.setdefault(episode.group(), []).append((key, episode))
        jobs = []
        for members in groups.values():
            first = members[0][1]
            size = _CHUNK[first.task.kind]
            for start in range(0, len(members), size):
                chunk = members[start:start + size]
                jobs.append(_Job(first.world, first.planner, first.loop,
                                 tuple((key, episode.task) for key, episode in chunk)))
        return jobs

    def _execute(self, jobs: list[_Job]):
        if not self._pool.shares_files:
            remote = [_RemoteJob(job, self._planner_file(job.planner)) for job in jobs]
            for each, records in self._pool.map_unordered(_run_remote_job, remote):
                yield each.job, records
        elif self.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                yield job, _run_job(job)
        else:
            yield from self._pool.map_unordered(_run_job, jobs)

    def _planner_file(self, spec: PlannerSpec):
        """The handle of the planner file's bytes, put once (None: no file)."""
        if spec.path is None:
            return None
        key = spec.file_sha256 or spec.sha256
        if key not in self._planner_files:
            data = Path(spec.path).read_bytes()
            if hashlib.sha256(data).hexdigest() != key:
                raise ValueError(f"planner file {spec.path} changed during the evaluation")
            self._planner_files[key] = self._pool.put(data)
        return self._planner_files[key]

    def _store(self, job: _Job, records: list[tuple[str, Record]]) -> None:
        lines = []
        for (key, task), (_, record) in zip(job.tasks, records):
            self.records[key] = record
            self._fresh.add(key)
            self.stats.run += 1
            self.stats.episode_wall_time += record.wall_time
            self.stats.by_kind[task.kind].append(record.wall_time)
            lines.append(json.dumps({"key": key, "record": record.to_dict()}) + "\n")
        if self.cache is not None:
            self.cache.parent.mkdir(parents=True, exist_ok=True)
            with self.cache.open("a") as file:
                file.write("".join(lines))
                file.flush()
                os.fsync(file.fileno())


def _end_with_newline(path: Path) -> None:
    """Closes a line cut short by a kill, so that appends start a new line."""
    with path.open("rb+") as file:
        file.seek(0, os.SEEK_END)
        if file.tell() == 0:
            return
        file.seek(-1, os.SEEK_END)
        if file.read(1) != b"\n":
            file.write(b"\n")


def _read_cache(path: Path) -> dict[str, Record]:
    """The records of the cache's intact lines; a line cut short by a kill,
    or damaged (not UTF-8, not JSON, not a key and a record), is skipped and
    its episode runs again."""
    records = {}
    with path.open("rb") as file:
        for line in file:
            try:
                entry = json.loads(line.decode("utf-8"))
                if isinstance(entry, dict) and isinstance(entry.get("key"), str) \
                        and isinstance(entry.get("record"), dict) \
                        and isinstance(entry["record"].get("wall_time"), (int, float)):
                    records[entry["key"]] = record_from_dict(entry["record"])
            except (UnicodeDecodeError, ValueError, TypeError):
                continue
    return records
