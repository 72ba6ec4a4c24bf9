"""numba's thread count for a block of code (the integrator's parallel batches use it)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["numba_threads"]


@contextmanager
def numba_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` numba threads in the calling thread, restoring the count after.

    Single-sample simulations run faster on one thread (no parallel wake-up, no waiting for a
    second core on a busy machine)."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(before)
