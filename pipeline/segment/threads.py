"""Torch's intra-op threads for one block of a learned backend's CPU work (`segmentation.cpu_threads`).

Torch's thread count is process-wide: `cpu_threads(n)` sets it for the block and puts it back afterwards,
one block at a time (nested blocks allowed). On a cell PC whose two cores also run the camera, the executor
and the dashboard, two threads that wait for each other at every operation's barrier run far slower than
one (docs/models.md: 824 against 82 ms for the U-Net's forward pass with one other busy process).
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import torch

_LOCK = threading.RLock()


@contextlib.contextmanager
def cpu_threads(n: int) -> Iterator[None]:
    """Run the block with `n` torch intra-op threads; n = 0 leaves torch's setting alone."""
    if n <= 0:
        yield
        return
    with _LOCK:
        before = torch.get_num_threads()
        torch.set_num_threads(n)
        try:
            yield
        finally:
            torch.set_num_threads(before)
