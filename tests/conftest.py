"""The tests' subprocesses import this checkout's package, also where the
interpreter has another checkout installed in editable mode (a script run by
path puts its own folder first on sys.path, not the checkout).

``x_display`` gives tests an X display for RenderEngineGl: the session's own
``DISPLAY`` if set, else a virtual one (Xvfb, the package's
``start_xvfb``) kept for the test session; without either the test is
skipped with the reason."""

import os
from pathlib import Path

import pytest

from ikap_drake.systems._x_display import start_xvfb

ROOT = str(Path(__file__).resolve().parents[1])
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")]))


@pytest.fixture(scope="session")
def x_display():
    """The value of DISPLAY for child processes that render with RenderEngineGl."""
    if os.environ.get("DISPLAY"):
        yield os.environ["DISPLAY"]
        return
    try:
        display, server = start_xvfb(exit_with_last_client=False)
    except ValueError as error:
        pytest.skip(str(error))
    try:
        yield display
    finally:
        server.terminate()
        server.wait(timeout=10)


def pytest_terminal_summary(terminalreporter):
    """The damaged-file tests' tally by file kind (``tests/_damage.py``)."""
    from _damage import OUTCOMES, TALLY

    if not TALLY:
        return
    header = ("file kind", "variants", *OUTCOMES)
    rows = [(kind, *(str(TALLY[kind][column]) for column in ("variants", *OUTCOMES)))
            for kind in sorted(TALLY)]
    totals = ("all", *(str(sum(TALLY[kind][column] for kind in TALLY))
                       for column in ("variants", *OUTCOMES)))
    widths = [max(len(row[i]) for row in (header, *rows, totals)) for i in range(len(header))]
    terminalreporter.section("damaged files")
    for row in (header, *rows, totals):
        terminalreporter.write_line("  ".join(cell.rjust(width) if i else cell.ljust(width)
                                              for i, (cell, width) in
                                              enumerate(zip(row, widths))))
