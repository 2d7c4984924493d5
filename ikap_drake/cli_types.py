"""``argparse`` argument types shared by the package's commands, the
benchmarks and the examples.

Each parses one command-line string or raises
``argparse.ArgumentTypeError`` naming what is valid, so that argparse
prints a one-line usage error instead of a traceback.

Example:
    >>> import argparse
    >>> from ikap_drake.cli_types import resolution
    >>> parser = argparse.ArgumentParser()
    >>> _ = parser.add_argument("--camera", type=resolution, default=(160, 90))
    >>> parser.parse_args(["--camera", "640x360"]).camera
    (640, 360)
"""

from __future__ import annotations

import argparse
import math
import json
import re
import tempfile
import typing
from pathlib import Path

from ikap_drake.configs import Config
from ikap_drake.worlds import WORLD_FAMILIES

__all__ = ["env_names", "int_in", "float_in", "non_negative_int", "output_dir", "parse_value",
           "positive_float", "positive_int", "resolution", "torch_device"]

_NONE = ("none", "null")
_BOOLS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def _number(text: str, kind, what: str):
    try:
        return kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (counts, workers, threads)."""
    value = _number(text, int, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds)."""
    value = _number(text, int, "a non-negative integer")
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (lengths in meters, durations in seconds)."""
    value = _number(text, float, "a positive number")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def resolution(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in pixels -> (width, height)."""
    match = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not match or min(int(match[1]), int(match[2])) < 1:
        raise argparse.ArgumentTypeError(f"resolution must be WIDTHxHEIGHT, e.g. 160x90 or "
                                         f"640x360, got {text!r}")
    return int(match[1]), int(match[2])


def env_names(text: str) -> tuple[str, ...]:
    """Comma-separated distinct world families, e.g. ``forest,indoor``."""
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    if not names or len(set(names)) != len(names) \
            or any(name not in WORLD_FAMILIES for name in names):
        raise argparse.ArgumentTypeError(f"envs must be distinct names among "
                                         f"{', '.join(WORLD_FAMILIES)}, got {text!r}")
    return names


def int_in(low: int, high: int):
    """The type of an integer in [low, high] (bounded counts and sizes)."""
    what = f"{'a positive integer' if low == 1 else 'an integer'} in [{low}, {high}]"

    def parse(text: str) -> int:
        value = _number(text, int, what)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value
    parse.__name__ = f"integer in [{low}, {high}]"
    return parse


def float_in(low: float, high: float):
    """The type of a finite number in [low, high] (bounded lengths, durations)."""
    def parse(text: str) -> float:
        value = _number(text, float, f"a number in [{low:g}, {high:g}]")
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"must be a number in [{low:g}, {high:g}], "
                                             f"got {text!r}")
        return value
    parse.__name__ = f"number in [{low:g}, {high:g}]"
    return parse


def torch_device(text: str) -> str:
    """A torch device this machine has: ``cpu``, ``cuda``, ``cuda:N`` or ``mps``."""
    import torch

    cuda = torch.cuda.device_count() if torch.cuda.is_available() else 0
    mps = getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available()
    valid = ["cpu"] + (["cuda", f"cuda:0..{cuda - 1}"] if cuda else []) + (["mps"] if mps else [])
    try:
        device = torch.device(text)
    except (RuntimeError, TypeError, ValueError):
        device = None
    if device is None or not (
            device.type == "cpu" and device.index in (None, 0)
            or device.type == "cuda" and cuda and (device.index or 0) < cuda
            or device.type == "mps" and mps):
        raise argparse.ArgumentTypeError(f"device must be one this machine has: "
                                         f"{', '.join(valid)}; got {text!r}")
    return text


def output_dir(text: str) -> Path:
    """A folder to write into: created if missing, checked by writing a probe."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; give a folder to write into")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write_probe."):
            pass
    except OSError as error:
        raise argparse.ArgumentTypeError(f"cannot write into {text!r} "
                                         f"({error.strerror or error}); give a writable "
                                         f"folder") from None
    return path


def parse_value(text: str, annotation):
    """One command-line string as a value of the type ``annotation`` (int, float,
    str, bool, dict or a Config as JSON, tuples comma-separated, Optional with
    none/null);
    raises ``argparse.ArgumentTypeError`` saying what is valid."""
    members = typing.get_args(annotation)
    if type(None) in members:
        if text.strip().lower() in _NONE:
            return None
        (annotation,) = (member for member in members if member is not type(None))
        members = typing.get_args(annotation)
    if typing.get_origin(annotation) is tuple:
        items = text.split(",") if text.strip() else []
        kinds = [members[0]] * len(items) if members[-1] is Ellipsis else members
        if not items or len(items) != len(kinds):
            count = "one or more" if members[-1] is Ellipsis else len(kinds)
            raise argparse.ArgumentTypeError(
                f"expected {count} comma-separated {_what(members[0], plural=True)}, "
                f"got {text!r}")
        return tuple(parse_value(item, kind) for item, kind in zip(items, kinds))
    if annotation is bool:
        if text.strip().lower() not in _BOOLS:
            raise argparse.ArgumentTypeError(f"expected true/false, yes/no or 1/0, "
                                             f"got {text!r}")
        return _BOOLS[text.strip().lower()]
    if isinstance(annotation, type) and issubclass(annotation, Config):
        try:
            return annotation.from_dict(json.loads(text))
        except (json.JSONDecodeError, ValueError) as error:
            raise argparse.ArgumentTypeError(f"expected a JSON object of {annotation.__name__} "
                                             f"fields ({error}), got {text!r}") from None
    if annotation is dict:
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = None
        if not isinstance(value, dict):
            raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
        return value
    if annotation in (int, float):
        try:
            return annotation(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {_what(annotation)}, "
                                             f"got {text!r}") from None
    return text


def _what(kind, plural=False) -> str:
    if kind is int:
        return "integers" if plural else "an integer"
    return "numbers" if plural else "a number"
