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
import re

from ikap_drake.worlds import WORLD_FAMILIES

__all__ = ["env_names", "non_negative_int", "positive_float", "positive_int", "resolution"]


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
