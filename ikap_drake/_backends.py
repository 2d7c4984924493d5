"""Where data generation and the evaluation run their jobs: this machine's
spawned worker processes (``"local"``, :class:`~ikap_drake._workers.WorkerPool`,
the default) or Ray tasks (``"ray"``, :class:`RayBackend`; the optional
``[ray]`` extra, imported only when asked for).

Both offer one interface: ``map_unordered(function, jobs, idle=None)``
yields ``(job, function(job))`` as each job finishes, every worker process
first running the backend's initializer (``"module:function"``), and
``close()`` ends the processes (also a context manager). ``shares_files``
says whether the workers see this machine's files: the local pool's workers
read planner files by path and write dataset files themselves; Ray's get
large blobs through Ray's object store (:meth:`RayBackend.put`, once) and
return their results' bytes, which the driver writes.

Without an address a Ray backend starts a local Ray instance that listens on
127.0.0.1 only, with ``workers`` CPUs, no dashboard and the workers' output
not forwarded; with one it joins that cluster. At most ``workers`` tasks run
at once. A task whose worker process died (killed, out of memory, its node
lost) runs again, up to :data:`MAX_RETRIES` times; a task that raised is not
retried, and its exception is raised in the driver as the job raised it (its
one-line message, not Ray's traceback). A worker whose package or libraries
differ from the driver's (:func:`environment`) refuses its first task.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import importlib.metadata
import logging
import os
import platform
import socket
from pathlib import Path
from typing import Callable, Iterable, Iterator

import ikap_drake
from ikap_drake._validation import check_choice, check_count
from ikap_drake._workers import WorkerPool

__all__ = ["BACKENDS", "MAX_RETRIES", "RayBackend", "environment", "fetch", "import_ray",
           "make_backend"]

BACKENDS = ("local", "ray")
MAX_RETRIES = 3
"""Runs more of a Ray task whose worker process died."""
LOOPBACK = "127.0.0.1"
_INSTALL = 'the ray backend needs ray: pip install -e ".[ray]"'
_started: set[str] = set()  # the initializers this Ray worker process has run


def import_ray():
    """The ``ray`` module, or a one-line ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError(_INSTALL) from None
    return ray


@functools.cache
def environment() -> dict:
    """What a Ray worker must share with the driver: the versions of
    ikap_drake, Python (major.minor), drake, torch, numpy and numba, and the SHA-256 of the
    package's ``*.py`` files."""
    package = Path(ikap_drake.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(f"{path.relative_to(package).as_posix()}\n".encode() + path.read_bytes())
    return {"ikap_drake": ikap_drake.__version__, "code_sha256": digest.hexdigest(),
            "python": ".".join(platform.python_version_tuple()[:2]),
            **{name: importlib.metadata.version(name)
               for name in ("drake", "torch", "numpy", "numba")}}


def _check_environment(driver: dict) -> None:
    here = environment()
    differ = [f"{key} {here.get(key)} (driver {driver[key]})" for key in driver
              if here.get(key) != driver[key]]
    if differ:
        raise ValueError(f"the Ray worker on {socket.gethostname()} differs from the driver: "
                         f"{', '.join(differ)}; install the same ikap_drake and libraries on "
                         f"every node (pip install -e \".[ray]\" of the same commit)")


def _call(function: Callable, job, initializer: str | None, initargs: tuple, driver: dict):
    """One Ray task: ``function(job)``, after the process' first task of this
    ``initializer`` checked the environment and ran it with ``initargs``."""
    key = initializer or ""
    if key not in _started:
        _check_environment(driver)
        if initializer is not None:
            module, _, name = initializer.partition(":")
            getattr(importlib.import_module(module), name)(*initargs)
        _started.add(key)
    return function(job)


def fetch(handle):
    """In a Ray task: the value :meth:`RayBackend.put` stored."""
    return import_ray().get(handle)


class RayBackend:
    """Ray tasks with :class:`~ikap_drake._workers.WorkerPool`'s interface.

    Args:
        workers: tasks run at once (and the CPUs of a local instance).
        initializer: ``"module:function"`` each worker process runs before
            its first task, with ``initargs`` (None: none).
        initargs: its arguments (picklable).
        jobs_per_worker: tasks per worker process before Ray replaces it
            (None: no limit).
        address: a Ray cluster to join (``ray.init(address=...)``); None: a
            local instance on 127.0.0.1, started at the first job and ended
            by :meth:`close`. A Ray already initialised in this process is
            used as it is.

    Raises:
        ValueError: if ray cannot be imported (how to install it).
    """

    shares_files = False

    def __init__(self, workers: int, initializer: str | None = None, initargs: tuple = (),
                 jobs_per_worker: int | None = None, address: str | None = None):
        check_count("RayBackend", workers=workers)
        check_count("RayBackend", optional=True, jobs_per_worker=jobs_per_worker)
        import_ray()
        self.workers, self.initializer, self.initargs = workers, initializer, tuple(initargs)
        self.jobs_per_worker, self.address = jobs_per_worker, address
        self._task, self._owner = None, False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """Ends the local Ray instance this backend started, or leaves the
        cluster it joined (a Ray it found initialised stays)."""
        if self._owner:
            import_ray().shutdown()
        self._task, self._owner = None, False

    def start(self) -> None:
        """Starts the local Ray instance (or joins the cluster) now, not at
        the first job."""
        if self._task is not None:
            return
        ray = import_ray()
        if not ray.is_initialized():
            if self.address is None:
                _start_local(ray, self.workers)
            elif self.address.partition(":")[0] in (LOOPBACK, "localhost"):
                with _single_machine(ray):  # an instance on this machine's loopback
                    ray.init(address=self.address, log_to_driver=False,
                             logging_level=logging.ERROR)
            else:
                ray.init(address=self.address, log_to_driver=False,
                         logging_level=logging.ERROR)
            self._owner = True
        self._task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False,
                                max_calls=self.jobs_per_worker or 0)(_call)

    def put(self, data):
        """Stores ``data`` in Ray's object store once; a job holding the
        returned handle reads it with :func:`fetch`."""
        self.start()
        return import_ray().put(data)

    def map_unordered(self, function: Callable, jobs: Iterable, *,
                      idle: Callable[[], None] | None = None) -> Iterator[tuple]:
        """Yields ``(job, function(job))`` for each job as it finishes; a
        job's exception is raised here as the job raised it, and the tasks
        not finished are cancelled when the iteration stops.

        Args:
            function: a picklable function of one job (importable on the
                workers: a module's function, not a lambda).
            jobs: picklable jobs.
            idle: called again and again while no job is finished (it
                should wait a little); None: block until one is.
        """
        queued, pending = list(jobs)[::-1], {}
        if not queued:
            return
        self.start()
        ray = import_ray()
        driver = environment()
        try:
            while queued or pending:
                while queued and len(pending) < self.workers:
                    job = queued.pop()
                    pending[self._task.remote(function, job, self.initializer, self.initargs,
                                              driver)] = job
                if idle is None:
                    done, _ = ray.wait(list(pending), num_returns=1)
                else:
                    idle()
                    done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
                for ref in done:
                    job = pending.pop(ref)
                    yield job, _result(ray, ref)
        finally:
            for ref in pending:
                ray.cancel(ref)


@contextlib.contextmanager
def _single_machine(ray):
    """Ray's single-machine switch (the one Windows and macOS use) in the
    block: Ray then keeps the node address 127.0.0.1 (it otherwise turns it
    into this machine's, and its servers listen on every interface)."""
    constants = ray._private.ray_constants
    clusters, constants.ENABLE_RAY_CLUSTER = constants.ENABLE_RAY_CLUSTER, False
    try:
        yield
    finally:
        constants.ENABLE_RAY_CLUSTER = clusters


def _start_local(ray, workers: int) -> None:
    """Starts a local Ray instance that listens on 127.0.0.1 only (an
    instance on another address is ended and refused)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with _single_machine(ray):
        ray.init(_node_ip_address=LOOPBACK, include_dashboard=False, num_cpus=workers,
                 log_to_driver=False, logging_level=logging.ERROR)
    address = ray.util.get_node_ip_address()
    if address != LOOPBACK:
        ray.shutdown()
        raise ValueError(f"the local Ray instance took the address {address}, not "
                         f"{LOOPBACK}; start a Ray head yourself and give its --address")


def _result(ray, ref):
    """The task's value; its exception as the job raised it."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as error:
        if isinstance(error.cause, Exception):
            raise error.cause from None
        raise


def make_backend(kind: str, workers: int, initializer: str | None = None,
                 initargs: tuple = (), jobs_per_worker: int | None = None,
                 address: str | None = None) -> WorkerPool | RayBackend:
    """The backend ``kind`` (:data:`BACKENDS`) with these settings (the
    arguments of :class:`RayBackend`; a local pool takes no address).

    Raises:
        ValueError: an unknown kind, an address for the local pool, or
            ``"ray"`` without ray installed.
    """
    check_choice("make_backend", "kind", kind, BACKENDS)
    if kind == "local":
        if address is not None:
            raise ValueError(f"an address ({address}) is for the ray backend; the local "
                             "backend runs on this machine")
        return WorkerPool(workers, initializer, initargs, jobs_per_worker)
    return RayBackend(workers, initializer, initargs, jobs_per_worker, address)
