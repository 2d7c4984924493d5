"""Worker processes that die with their parent, and the pool of them that
data generation and the evaluation share.

A spawned worker of ``ProcessPoolExecutor`` outlives a parent killed with
SIGKILL: nothing tells it, so it keeps computing (and writing) as an orphan.
:func:`die_with_parent`, called first thing in the worker, prevents that.

"First thing" has to come before the heavy imports: a spawned worker
unpickles its pool initializer, importing the initializer's module (torch,
Drake: seconds), before calling it. Give the pool :func:`start_worker`, which
lives in this light module and imports the real initializer by name only
after :func:`die_with_parent`::

    ProcessPoolExecutor(..., initializer=start_worker,
                        initargs=(os.getpid(), "package.module:init", *init_args))

:class:`WorkerPool` does that, with spawned processes, and can replace its
processes every so many jobs.
"""

from __future__ import annotations

import ctypes
import importlib
import multiprocessing
import os
import signal
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Iterable, Iterator

__all__ = ["WorkerPool", "die_with_parent", "exit_if_orphaned", "start_worker"]

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_POLL_SECONDS = 0.1
_parent: int | None = None


def die_with_parent(parent_pid: int) -> None:
    """Makes this process exit as soon as ``parent_pid`` (its parent) does.

    On Linux the kernel sends SIGKILL on the parent's death
    (``prctl(PR_SET_PDEATHSIG)``); everywhere, and as a backstop, a daemon
    thread polls ``os.getppid()`` every 0.1 s and calls ``os._exit``. If the
    parent is already gone, the process exits at once.
    """
    global _parent
    _parent = parent_pid
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the polling thread still works
    exit_if_orphaned()
    threading.Thread(target=_watch, name="die-with-parent", daemon=True).start()


def start_worker(parent_pid: int, initializer: str | None = None, *args) -> None:
    """A pool initializer: :func:`die_with_parent` (``parent_pid``), then
    ``initializer`` (``"module:function"``, imported only now) with ``args``.

    A worker whose parent is killed while it is still importing is killed
    with it, instead of living on until its imports end.
    """
    die_with_parent(parent_pid)
    if initializer is not None:
        module, _, name = initializer.partition(":")
        getattr(importlib.import_module(module), name)(*args)


def exit_if_orphaned() -> None:
    """Exits at once (status 1) if :func:`die_with_parent` was called and the
    parent is gone; call it before each write. A no-op elsewhere."""
    if _parent is not None and os.getppid() != _parent:
        os._exit(1)


def _watch() -> None:
    while True:
        exit_if_orphaned()
        threading.Event().wait(_POLL_SECONDS)


class WorkerPool:
    """Spawned processes that die with their parent (:func:`start_worker`),
    started at the first job and replaced by fresh ones after
    ``jobs_per_worker * workers`` jobs.

    The pool is replaced between batches of jobs rather than with
    ``max_tasks_per_child``, which deadlocks on Python 3.11-3.13 once a worker
    exits with jobs still queued (CPython gh-115634).

    Args:
        workers: processes.
        initializer: ``"module:function"`` each process runs first, with
            ``initargs`` (None: none).
        initargs: its arguments (picklable).
        jobs_per_worker: jobs per process of one pool, on average (None: one
            pool for every job).

    Use as a context manager (the processes end on exit).
    """

    shares_files = True
    """The workers see this machine's files (:mod:`ikap_drake._backends`)."""

    def __init__(self, workers: int, initializer: str | None = None, initargs: tuple = (),
                 jobs_per_worker: int | None = None):
        self.workers, self.initializer, self.initargs = workers, initializer, tuple(initargs)
        self.jobs_per_worker = jobs_per_worker
        self._pool, self._jobs = None, 0  # the pool and the jobs given to it

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        """Ends the processes, cancelling the jobs not started."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._jobs = 0

    def map_unordered(self, function: Callable, jobs: Iterable, *,
                      idle: Callable[[], None] | None = None) -> Iterator[tuple]:
        """Yields ``(job, function(job))`` for each job as it finishes; a job's
        exception (or a worker's death) is raised here, and the jobs not
        started yet are cancelled when the iteration stops.

        Args:
            function: a picklable function of one job.
            jobs: picklable jobs.
            idle: called again and again while no job is finished (it should
                wait a little); None: block until one is.
        """
        jobs = list(jobs)
        while jobs:
            quota = None if self.jobs_per_worker is None else self.jobs_per_worker * self.workers
            if self._pool is None or (quota is not None and self._jobs >= quota):
                self.close()
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=start_worker,
                    initargs=(os.getpid(), self.initializer, *self.initargs))
            take = len(jobs) if quota is None else quota - self._jobs
            batch, jobs = jobs[:take], jobs[take:]
            self._jobs += len(batch)
            pending = {self._pool.submit(function, job): job for job in batch}
            try:
                while pending:
                    if idle is None:
                        done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    else:
                        idle()
                        done = [future for future in pending if future.done()]
                    for future in done:
                        job = pending.pop(future)
                        yield job, future.result()
            finally:
                for future in pending:
                    future.cancel()
