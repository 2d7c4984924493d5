"""Atomic file writes, run-folder locks and safe torch loads, shared by every
module that saves results or reads checkpoints."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import tempfile
from pathlib import Path

import torch

__all__ = ["LOCK_NAME", "FolderInUse", "load_weights_only", "lock_folder",
           "remove_stale_temporaries", "tensor_digest", "write_atomic"]

LOCK_NAME = ".ikap_drake.lock"
"""The lock file a command holds in the folder it writes (see :func:`lock_folder`)."""

# Where torch's weights-only errors say what is wrong, and the paragraphs that
# only advise (one advises weights_only=False, which is not for untrusted files).
_UNPICKLER_REASON = "WeightsUnpickler error:"
_TORCH_ADVICE = ("Weights only load failed", "Check the documentation")


def write_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Writes ``data`` to ``path`` through a temporary file in the same
    directory, fsync and a rename, so a reader (or a crash) never sees a
    partial file; creates missing parent directories. Returns the path.

    The temporary file is ``.<name>.<pid>.<random>.tmp``: one left by a
    process killed mid-write is removed by :func:`remove_stale_temporaries`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.",
                                        suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as file:
            file.write(data)
            file.flush()
            os.fsync(file.fileno())
        os.chmod(temp, 0o644)  # mkstemp makes it private; these are shared results
        os.replace(temp, path)
    except BaseException:
        Path(temp).unlink(missing_ok=True)
        raise
    return path


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Deletes the temporary files of :func:`write_atomic` (and other
    ``.<name>.<pid>.<random>.tmp`` files) in ``folder`` whose writing process
    is gone: what a kill -9 in the middle of a write leaves. A live process's
    files are kept, so a resumed command may call this while another one
    writes there. Not recursive; a missing folder is fine. Returns the paths
    removed."""
    removed = []
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for entry in entries:
        parts = entry.name[1:-len(".tmp")].rsplit(".", 2)
        if not (entry.name.startswith(".") and entry.name.endswith(".tmp") and len(parts) == 3
                and parts[1].isdigit() and entry.is_file(follow_symlinks=False)):
            continue
        if _process_exists(int(parts[1])):
            continue
        try:
            os.unlink(entry.path)
        except FileNotFoundError:
            continue
        removed.append(Path(entry.path))
    return removed


class FolderInUse(ValueError):
    """Another live process holds the folder's lock."""


@contextlib.contextmanager
def lock_folder(folder: str | os.PathLike, what: str = "command"):
    """Holds ``folder``'s exclusive lock for the ``with`` block: creates the
    folder and its :data:`LOCK_NAME` file, locks it (``flock``), writes this
    process's pid and ``what`` into it, and removes it at the end. The kernel drops the
    lock of a process that dies (kill -9 included), so a lock file left by a
    dead owner is taken over, never obeyed.

    Args:
        folder: the run folder.
        what: what holds it, for another's message (e.g. ``"training"``).

    Raises:
        FolderInUse: a live process holds the lock (the message names its pid).
        ValueError: the folder or its lock file cannot be created.
    """
    folder = Path(folder)
    path = folder / LOCK_NAME
    while True:
        try:
            folder.mkdir(parents=True, exist_ok=True)
            descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as error:
            raise ValueError(f"cannot write the folder {folder}: "
                             f"{error.strerror or error}") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            os.close(descriptor)
            if error.errno not in (errno.EAGAIN, errno.EACCES):
                raise ValueError(f"cannot lock the folder {folder}: {error.strerror}") from None
            raise FolderInUse(f"{folder} is in use: {_lock_owner(path)} holds its lock file "
                              f"{path}; wait for it to end or choose another folder") from None
        try:
            same = os.fstat(descriptor).st_ino == os.stat(path).st_ino
        except FileNotFoundError:  # its last holder removed it as we opened it
            same = False
        if same:
            break
        os.close(descriptor)
    try:
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"{os.getpid()} {what}\n".encode())
        yield path
    finally:
        path.unlink(missing_ok=True)
        os.close(descriptor)


def _lock_owner(path: Path) -> str:
    """Who holds a lock, from its file: ``"process 12 (training)"``."""
    try:
        pid, _, what = path.read_text().strip().partition(" ")
    except OSError:
        pid = what = ""
    return f"process {pid} ({what})" if pid.isdigit() and what else "another process"


def _process_exists(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return pid > 0  # another user's process (an impossible pid is none)
    return True


def tensor_digest(state) -> str:
    """SHA-256 (hex) of a nested state: dicts (in sorted key order), lists,
    tuples, tensors (dtype, shape and raw bytes) and plain scalars (their repr),
    e.g. a state_dict or a whole checkpoint. Equal states give equal digests
    on any machine of the same byte order; a flipped byte changes it."""
    digest = hashlib.sha256()

    def visit(value, path: str) -> None:
        if isinstance(value, dict):
            digest.update(f"{path}:dict:{len(value)};".encode())
            for key in sorted(value, key=repr):
                visit(value[key], f"{path}/{key!r}")
        elif isinstance(value, (list, tuple)):
            digest.update(f"{path}:{type(value).__name__}:{len(value)};".encode())
            for index, item in enumerate(value):
                visit(item, f"{path}/{index}")
        elif torch.is_tensor(value):
            tensor = value.detach().cpu().contiguous()
            digest.update(f"{path}:tensor:{tensor.dtype}:{tuple(tensor.shape)};".encode())
            digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
        else:
            digest.update(f"{path}:{type(value).__name__}:{value!r};".encode())

    visit(state, "")
    return digest.hexdigest()


def load_weights_only(path: str | os.PathLike):
    """``torch.load(path, weights_only=True)`` onto the CPU.

    Raises:
        OSError: as ``open`` does (e.g. FileNotFoundError).
        ValueError: torch cannot read the file (truncated, corrupted, not a
            torch file, or holding pickled code), with torch's specific reason.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except OSError:
        raise
    except Exception as error:  # torch raises many types for damaged files
        raise ValueError(_torch_load_reason(str(error)) or type(error).__name__) from None


def _torch_load_reason(message: str) -> str:
    """The first sentence of what torch says is wrong with a file."""
    message = message.partition(_UNPICKLER_REASON)[2] or message
    paragraphs = [part.strip() for part in message.split("\n\n")
                  if part.strip() and not part.strip().startswith(_TORCH_ADVICE)]
    return paragraphs[0].split("\n")[0].split(". ")[0].rstrip(".") if paragraphs else ""
