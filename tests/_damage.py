"""Damaged variants of files and the checks the damaged-file tests share.

A damaged-file test builds a variant (truncated, bit-flipped, wrong types,
missing keys, foreign parts), hands it to an entry point with
:func:`expect_error` or :func:`expect_result` and so asserts one of two
outcomes: a one-line error naming the problem, or a correct result; and that
nothing already written changed (the folders given as ``guard``). Each call
is tallied by file kind; the test session ends with the table (see
``tests/conftest.py``):

    damaged files | variants | clean errors | correct results | tracebacks | silent | files lost
"""

from __future__ import annotations

import hashlib
import io
import subprocess
import sys
import traceback
from collections import Counter, defaultdict
from pathlib import Path

__all__ = ["OUTCOMES", "TALLY", "bit_flipped", "expect_cli_error", "expect_error",
           "expect_result", "folder_digest", "raw", "torch_edited", "truncated"]

OUTCOMES = ("clean error", "correct result", "traceback", "silent", "files lost")
TALLY: dict[str, Counter] = defaultdict(Counter)
"""file kind -> outcome -> count, over the session."""


def truncated(data: bytes, fraction: float = 0.5) -> bytes:
    """The first ``fraction`` of ``data``."""
    return data[:int(len(data) * fraction)]


def bit_flipped(data: bytes, offset: int, bit: int = 0) -> bytes:
    """``data`` with bit ``bit`` of byte ``offset`` (negative: from the end) flipped."""
    flipped = bytearray(data)
    flipped[offset] ^= 1 << bit
    return bytes(flipped)


def raw(damage):
    """A variant writer ``(path, data) -> None`` of the file's bytes ``damage(data)``."""
    return lambda path, data: Path(path).write_bytes(damage(data))


def torch_edited(change, seal=None):
    """A variant writer ``(path, data) -> None`` of a torch file: loads
    ``data``, applies ``change`` (edits in place or returns a new object),
    then ``seal`` (e.g. recomputes a checksum; None: none) and saves."""
    import torch

    def write(path, data: bytes) -> None:
        payload = torch.load(io.BytesIO(data), weights_only=True)
        payload = change(payload) or payload
        torch.save(seal(payload) if seal else payload, path)
    return write


def folder_digest(*folders: Path | None) -> dict[str, str]:
    """{path: SHA-256} of every file under ``folders`` (None is skipped)."""
    digests = {}
    for folder in filter(None, folders):
        for path in sorted(Path(folder).rglob("*")):
            if path.is_file():
                digests[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return digests


def _tally(kind: str, outcome: str, detail: str) -> None:
    TALLY[kind][outcome] += 1
    TALLY[kind]["variants"] += 1
    wanted = {"clean error", "correct result"}
    assert outcome in wanted, f"{kind}: {outcome}: {detail}"


def _guarded(kind: str, guard, before: dict) -> bool:
    after = folder_digest(*guard)
    lost = {path for path in before if before[path] != after.get(path)}
    if lost:
        _tally(kind, "files lost", f"changed or removed: {sorted(lost)}")
    return not lost


def expect_error(kind: str, call, *names: str, errors=(ValueError,), guard=()) -> str:
    """Calls ``call()`` and asserts it raises one of ``errors`` with a one-line
    message holding every string of ``names`` (case-sensitive), and that no
    file under the ``guard`` folders changed. Returns the message."""
    before = folder_digest(*guard)
    try:
        call()
    except errors as error:
        message = str(error)
        one_line = message.strip() and "\n" not in message.strip()
        missing = [name for name in names if name not in message]
        if _guarded(kind, guard, before):
            _tally(kind, "clean error" if one_line and not missing else "traceback",
                   f"{message!r} should be one line naming {missing}")
        return message
    except Exception:  # noqa: BLE001 - any other exception is the failure counted here
        _tally(kind, "traceback", traceback.format_exc(limit=-3))
    else:
        _tally(kind, "silent", "accepted without an error")
    return ""


def expect_result(kind: str, call, check, *, guard=()):
    """Calls ``call()`` and asserts it returns a value for which ``check``
    returns True (the damage was repaired or did not matter), and that no file
    under the ``guard`` folders changed. Returns the value."""
    before = folder_digest(*guard)
    try:
        value = call()
    except Exception:  # noqa: BLE001 - counted, then the assertion fails
        _tally(kind, "traceback", traceback.format_exc(limit=-3))
        return None
    if _guarded(kind, guard, before):
        _tally(kind, "correct result" if check(value) else "silent", f"wrong result {value!r}")
    return value


def expect_cli_error(kind: str, args: list[str], *names: str, cwd=None, env=None,
                     guard=(), timeout: float = 300) -> str:
    """Runs ``python ARGS`` and asserts it exits 1 or 2 with a last stderr line
    holding every string of ``names`` and no traceback, and that no file under
    the ``guard`` folders changed. Returns that line."""
    before = folder_digest(*guard)
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                            text=True, timeout=timeout)
    lines = result.stderr.strip().splitlines()
    line = lines[-1] if lines else ""
    if not _guarded(kind, guard, before):
        return line
    if result.returncode == 0:
        _tally(kind, "silent", f"exit 0: {result.stdout[-500:]}")
    elif (result.returncode not in (1, 2) or "Traceback" in result.stderr
          or any(name not in line for name in names)):
        _tally(kind, "traceback", f"exit {result.returncode}: {result.stderr[-2000:]}")
    else:
        _tally(kind, "clean error", line)
    return line
