"""Numba's thread count for a block of code (it is process-wide: set and restored around kernels).

A parallel numba region costs more than a small job it splits when another process holds a
core, so callers run small kernels on fewer threads (:func:`numba_threads`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numba

__all__ = ["numba_threads"]


@contextmanager
def numba_threads(n: int) -> Iterator[int]:
    """Run the enclosed numba kernels on ``n`` threads, then restore the previous count.

    Parameters
    ----------
    n : int
        Threads wanted, clamped to ``1 .. numba.get_num_threads()`` (the count is never raised).

    Yields
    ------
    int
        The count in effect inside the block. When it equals the current one nothing is set.
    """
    nt = numba.get_num_threads()
    want = int(max(1, min(nt, n)))
    if want == nt:
        yield nt
        return
    numba.set_num_threads(want)
    try:
        yield want
    finally:
        numba.set_num_threads(nt)
