"""Wall-clock accounting of where a simulation spends its time."""

from __future__ import annotations

import time

__all__ = ["WallTimer"]


class WallTimer:
    """Accumulates the wall time of the blocks it wraps (``with timer:``).

    Attributes:
        seconds: total wall time inside the blocks, seconds.
        count: how many blocks were timed.
    """

    def __init__(self):
        self.seconds, self.count = 0.0, 0
        self._start = None

    def __enter__(self):
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds += time.perf_counter() - self._start
        self.count += 1
        return False

    def reset(self) -> None:
        self.seconds, self.count = 0.0, 0
