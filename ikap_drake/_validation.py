"""Checks of settings, shared by the configuration dataclasses.

Each raises ``ValueError("<owner>: <name> must be ..., got <value!r>")`` for
the first value that fails. A number is a finite int or float (numpy floats
included), not a bool; a count is an int, not a bool.
"""

from __future__ import annotations

import math

__all__ = ["check_choice", "check_count", "check_non_negative", "check_positive", "fail"]


def fail(owner: str, message: str):
    """Raises ``ValueError("<owner>: <message>")``."""
    raise ValueError(f"{owner}: {message}")


def _is_number(value) -> bool:
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(value))


def check_positive(owner: str, *, optional: bool = False, **values) -> None:
    """Checks that every value (name=value) is a number > 0 (or None where
    ``optional``)."""
    for name, value in values.items():
        if not (optional and value is None) and not (_is_number(value) and value > 0):
            fail(owner, f"{name} must be a positive number{' or None' if optional else ''}, "
                        f"got {value!r}")


def check_non_negative(owner: str, **values) -> None:
    """Checks that every value (name=value) is a number >= 0."""
    for name, value in values.items():
        if not (_is_number(value) and value >= 0):
            fail(owner, f"{name} must be a non-negative number, got {value!r}")


def check_count(owner: str, *, minimum: int = 1, optional: bool = False, **values) -> None:
    """Checks that every value (name=value) is an integer >= ``minimum`` (or
    None where ``optional``)."""
    for name, value in values.items():
        if optional and value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            fail(owner, f"{name} must be an integer >= {minimum}"
                        f"{' or None' if optional else ''}, got {value!r}")


def check_choice(owner: str, name: str, value, choices) -> None:
    """Checks that ``value`` is one of ``choices``."""
    if value not in choices:
        fail(owner, f"{name} must be one of {', '.join(map(str, choices))}, got {value!r}")
