"""Worker processes that die with their parent.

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
"""

from __future__ import annotations

import ctypes
import importlib
import os
import signal
import sys
import threading

__all__ = ["die_with_parent", "exit_if_orphaned", "start_worker"]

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
