"""The tests' subprocesses import this checkout's package, also where the
interpreter has another checkout installed in editable mode (a script run by
path puts its own folder first on sys.path, not the checkout)."""

import os
from pathlib import Path

ROOT = str(Path(__file__).resolve().parents[1])
os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")]))
