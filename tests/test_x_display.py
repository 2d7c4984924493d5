"""The private Xvfb behind RenderEngineGl cameras (no GL drawn here: this
process may run RenderEngineVtk; GL in child processes: test_camera.py)."""

import os
import shutil

import pytest

from ikap_drake.systems import _x_display
from ikap_drake.systems._x_display import start_xvfb, x_display


def test_a_set_display_is_used_as_it_is(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":42")
    monkeypatch.setattr(_x_display, "_private_server", None)
    assert x_display() == ":42" and _x_display._private_server is None


def test_an_xvfb_that_fails_to_start_is_a_clear_error(monkeypatch, tmp_path):
    fake = tmp_path / "Xvfb"
    fake.write_text("#!/bin/sh\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(ValueError, match=r"Xvfb did not report a display within 5 s "
                                         r"\(exit status 3\)"):
        start_xvfb(timeout=5)


@pytest.mark.skipif(shutil.which("Xvfb") is None, reason="no Xvfb (Debian: apt-get install xvfb)")
def test_the_private_server_is_started_once_and_again_when_it_has_exited(monkeypatch):
    monkeypatch.setenv("DISPLAY", "")  # unset for x_display; restored afterwards
    monkeypatch.setattr(_x_display, "_private_server", None)
    servers = []
    try:
        first = x_display()
        servers.append(_x_display._private_server[1])
        assert os.environ["DISPLAY"] == first and x_display() == first
        assert _x_display._private_server[1] is servers[0]
        servers[0].kill()
        servers[0].wait()
        second = x_display()
        servers.append(_x_display._private_server[1])
        assert servers[1] is not servers[0] and servers[1].poll() is None
        assert os.environ["DISPLAY"] == second
        # A process forked from the starter uses its server as it finds it.
        servers[1].kill()
        servers[1].wait()
        monkeypatch.setattr(_x_display, "_private_server",
                            (second, servers[1], os.getpid() + 1))
        assert x_display() == second and _x_display._private_server[1] is servers[1]
    finally:
        for server in servers:
            server.kill()
            server.wait()
