"""The tests' subprocesses import this checkout's package, also where the
interpreter has another checkout installed in editable mode (a script run by
path puts its own folder first on sys.path, not the checkout).

``x_display`` gives tests an X display for RenderEngineGl: the session's own
``DISPLAY`` if set, else a virtual one (Xvfb) started for the test session;
without either the test is skipped with the reason."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = str(Path(__file__).resolve().parents[1])
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")]))


@pytest.fixture(scope="session")
def x_display():
    """The value of DISPLAY for child processes that render with RenderEngineGl."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    if shutil.which("Xvfb") is None:
        pytest.skip("no X display and no Xvfb for RenderEngineGl (Debian: apt-get install xvfb)")
    read, write = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "640x480x24",
                               "-nolisten", "tcp"], pass_fds=(write,),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as pipe:
        number = pipe.readline().strip()
    if not number:
        server.kill()
        pytest.skip("Xvfb did not start")
    try:
        yield f":{number}"
    finally:
        server.terminate()
        server.wait(timeout=10)
