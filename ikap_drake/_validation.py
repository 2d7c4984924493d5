"""Checks of numeric settings, shared by the configuration dataclasses.

Each raises ``ValueError("<owner>: <name> must be ..., got <value!r>")`` for
the first value that fails. A number is a finite int or float (numpy floats
included), not a bool.
"""

from __future__ import annotations

import math

__all__ = ["check_non_negative", "check_positive"]


def _is_number(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(value))


def check_positive(owner: str, **values) -> None:
    """Checks that every value (name=value) is a number > 0."""
    for name, value in values.items():
        if not (_is_number(value) and value > 0):
            raise ValueError(f"{owner}: {name} must be a positive number, got {value!r}")


def check_non_negative(owner: str, **values) -> None:
    """Checks that every value (name=value) is a number >= 0."""
    for name, value in values.items():
        if not (_is_number(value) and value >= 0):
            raise ValueError(f"{owner}: {name} must be a non-negative number, got {value!r}")
