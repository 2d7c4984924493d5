"""The X display RenderEngineGl draws through: the process's ``DISPLAY``, or
else a private virtual one (Xvfb, Debian package ``xvfb``).

:func:`x_display` is what a ``render_engine="gl"`` camera calls. Where
``DISPLAY`` is not set and ``Xvfb`` is on the ``PATH``, it starts one server
for the process on a free display number (``-displayfd``), reachable only
through its local socket (``-nolisten tcp``), and sets ``DISPLAY`` so that
the process and the children it starts later draw on it. The server exits
when its last client disconnects (``-terminate``): RenderEngineGl
connects when it is made, so the server ends with the processes that draw
on it, also when they are killed.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import threading

__all__ = ["start_xvfb", "x_display"]

_STARTUP_TIMEOUT_S = 10.0
# The private server started here: (display, process, pid of the starter).
_private_server: tuple[str, subprocess.Popen, int] | None = None
_lock = threading.Lock()


def start_xvfb(*, exit_with_last_client: bool = True,
               timeout: float = _STARTUP_TIMEOUT_S) -> tuple[str, subprocess.Popen]:
    """Starts Xvfb on a free display number.

    Args:
        exit_with_last_client: pass ``-terminate``: the server exits when its
            last client disconnects (False: it runs until stopped).
        timeout: seconds to wait for the server to report its display.

    Returns:
        the display (``":N"``) and the server process (the caller stops it).

    Raises:
        ValueError: Xvfb is not installed, or did not start within ``timeout``.
    """
    if shutil.which("Xvfb") is None:
        raise ValueError("RenderEngineGl draws through an X display: DISPLAY is not set and "
                         "Xvfb, Debian's virtual X server, is not installed (apt-get install "
                         "xvfb); set DISPLAY, install xvfb, or use render_engine='vtk'")
    read, write = os.pipe()
    command = ["Xvfb", "-displayfd", str(write), "-screen", "0", "640x480x24",
               "-nolisten", "tcp", *(["-terminate"] if exit_with_last_client else [])]
    server = subprocess.Popen(command, pass_fds=(write,), stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as pipe:
        ready, _, _ = select.select([pipe], [], [], timeout)
        number = pipe.readline().strip() if ready else ""
    if not number.isdigit():
        server.kill()
        server.wait()
        raise ValueError(f"Xvfb did not report a display within {timeout:g} s (exit status "
                         f"{server.returncode}); set DISPLAY or use render_engine='vtk'")
    return f":{number}", server


def _has_exited(server: tuple[str, subprocess.Popen, int] | None, display: str) -> bool:
    """Whether ``display`` is a private server this process started (not a
    parent it was forked from) that has exited."""
    return (server is not None and server[0] == display and server[2] == os.getpid()
            and server[1].poll() is not None)


def x_display() -> str:
    """``DISPLAY`` if set (and not a private server of this process that has
    exited); else starts a private Xvfb (module docstring), sets ``DISPLAY``
    and returns it. Thread-safe: concurrent first calls start one server.

    Raises:
        ValueError: no ``DISPLAY`` and no Xvfb that starts.
    """
    global _private_server
    with _lock:
        display = os.environ.get("DISPLAY")
        if display and not _has_exited(_private_server, display):
            return display
        display, server = start_xvfb()
        _private_server = display, server, os.getpid()
        os.environ["DISPLAY"] = display
        return display
