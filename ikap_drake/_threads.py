"""Torch's intra-op thread count, set for a block of work."""

from __future__ import annotations

from contextlib import contextmanager

import torch

__all__ = ["torch_threads"]


@contextmanager
def torch_threads(count: int | None):
    """Torch's intra-op threads set to ``count`` inside the block and restored
    after it (None: left as they are)."""
    previous = torch.get_num_threads()
    if count is None or count == previous:
        yield
        return
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
