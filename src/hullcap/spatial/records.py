"""Candidate records: how a grid node stores its ``K`` nearest points (two formats).

A node's record is one row of a uint32 array, in one of two formats (a pack of grids shares one):

- *fine*: ``FINE_WORDS`` (8) words, 32 bytes, half a cache line. Words 0-1 hold the 4 candidates'
  x, words 2-3 their y, words 4-5 their z, each as a uint16 (candidate t in word t // 2, its low
  half for even t) counting 1/q grid units, q = :func:`node_record_scale`; words 6-7 are padding.
  Half the bytes and half the gathers of float32 coordinates (the lookups are bound by the
  gathers).
- *lattice*: ``LATTICE_WORDS`` (4) words, 16 bytes, for points on the grid's node lattice (voxel
  centres: every grid of the tracker) and grids of up to ``LATTICE_MAX`` (1024) nodes an axis.
  Word t holds candidate t's integer node coordinates, x in bits 0-9, y in 10-19, z in 20-29.
  The same numbers as the fine format (integers are exact in both) in half the memory, with 4
  gathers a lookup.

Measured figures of both formats: docs/design-notes/geometry.md.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["FINE_WORDS", "K", "LATTICE_MAX", "LATTICE_WORDS", "MASK10", "MASK16", "SHIFT10", "SHIFT16",
           "SHIFT20", "aligned_records", "candidate", "decode_records", "encode_fine", "fine_word",
           "inverse_scales", "lattice_word", "node_record_scale", "record_scale", "store_record"]

#: Points kept per node (the lookup kernels' unrolled loops are written for this many).
K = 4
#: Words (uint32) of a fine record.
FINE_WORDS = 8
#: Words of a lattice record, and the most nodes an axis of a grid with lattice records.
LATTICE_WORDS = 4
LATTICE_MAX = 1024
#: Bit masks and shifts of the packed coordinates (uint32 constants: the kernels stay unsigned).
MASK10 = np.uint32(1023)
SHIFT10, SHIFT20 = np.uint32(10), np.uint32(20)
MASK16 = np.uint32(0xFFFF)
SHIFT16 = np.uint32(16)


@njit(inline="always")
def node_record_scale(nx, ny, nz):
    """Record units per grid unit of a grid of nx × ny × nz nodes: the largest power of two up
    to 1024 at which its farthest node (every candidate lies in the grid) still fits a uint16.
    Integers (the nodes of a solid) are exact; other points are rounded to 1/q grid units."""
    m = max(max(nx, ny), nz) - 1
    q = 1024.0
    while q * m > 65535.0:
        q *= 0.5
    return q


@njit(inline="always")
def encode_fine(v, q):
    """Grid units ``v`` as a record's uint16 (in a uint32)."""
    return np.uint32(min(max(np.floor(v * q + 0.5), 0.0), 65535.0))


@njit(inline="always")
def lattice_word(x, y, z):
    """A lattice record's word of integer node coordinates x, y, z (each 0..1023)."""
    return np.uint32(x) | (np.uint32(y) << SHIFT10) | (np.uint32(z) << SHIFT20)


@njit(inline="always")
def store_record(rec, g, cx, cy, cz, q):
    """Node g's record from its 4 candidates ``cx``, ``cy``, ``cz`` (4,) grid units (lattice
    records: rounded to the nearest node, which they are on to float rounding)."""
    if rec.shape[1] == LATTICE_WORDS:
        for t in range(4):
            rec[g, t] = lattice_word(np.int64(np.rint(cx[t])), np.int64(np.rint(cy[t])),
                                      np.int64(np.rint(cz[t])))
        return
    for w in range(2):
        rec[g, w] = encode_fine(cx[2 * w], q) | (encode_fine(cx[2 * w + 1], q) << SHIFT16)
        rec[g, 2 + w] = encode_fine(cy[2 * w], q) | (encode_fine(cy[2 * w + 1], q) << SHIFT16)
        rec[g, 4 + w] = encode_fine(cz[2 * w], q) | (encode_fine(cz[2 * w + 1], q) << SHIFT16)
    rec[g, 6] = 0
    rec[g, 7] = 0


@njit(inline="always")
def candidate(rec, g, t, iq):
    """Candidate t (0..3) of node g's record: ``(x, y, z)`` grid units (``iq`` = 1 / the grid's
    :func:`node_record_scale`; lattice records hold integers and ignore it)."""
    if rec.shape[1] == LATTICE_WORDS:
        w = rec[g, t]
        return np.float64(w & MASK10), np.float64((w >> SHIFT10) & MASK10), np.float64((w >> SHIFT20) & MASK10)
    w = t >> 1
    sh = np.uint32(16 * (t & 1))
    return (np.float64((rec[g, w] >> sh) & MASK16) * iq, np.float64((rec[g, 2 + w] >> sh) & MASK16) * iq,
            np.float64((rec[g, 4 + w] >> sh) & MASK16) * iq)


@njit(inline="always")
def inverse_scales(shape):
    """1 / :func:`node_record_scale` of each grid of a pack (shape (S, 3)): the ``iq`` that
    :func:`candidate` takes (lattice records ignore it)."""
    out = np.empty(shape.shape[0])
    for s in range(shape.shape[0]):
        out[s] = 1.0 / node_record_scale(shape[s, 0], shape[s, 1], shape[s, 2])
    return out


def record_scale(shape) -> float:
    """Record units per grid unit of a grid's fine records (:func:`node_record_scale`, in Python).

    Parameters
    ----------
    shape : (3,) array_like of int
        Node counts of the grid.

    Returns
    -------
    float
        A power of two, at most 1024.
    """
    return float(node_record_scale(int(shape[0]), int(shape[1]), int(shape[2])))


def decode_records(records: np.ndarray, scale: float) -> np.ndarray:
    """The candidates stored in records (the numpy twins' view of them).

    Parameters
    ----------
    records : (n, 8) or (n, 4) uint32 ndarray
        Fine or lattice records.
    scale : float
        The fine records' :func:`record_scale` (ignored by lattice records).

    Returns
    -------
    (n, 4, 3) float64 ndarray
        Each record's 4 candidates, grid units.
    """
    r = np.asarray(records)
    if r.shape[1] == LATTICE_WORDS:
        return np.stack([r & 1023, (r >> 10) & 1023, (r >> 20) & 1023], axis=-1).astype(np.float64)
    w = np.stack([r[:, 0:2], r[:, 2:4], r[:, 4:6]], axis=-1)  # (n, 2, 3)
    halves = np.stack([w & 0xFFFF, w >> 16], axis=2)  # (n, 2 words, 2 halves, 3)
    return halves.reshape(len(r), 4, 3).astype(np.float64) / scale


@njit(inline="always")
def fine_word(a, b, q):
    """Two integer coordinates (grid units) as a record word, at scale q (an integer ≥ 1)."""
    return np.uint32(a) * q | (np.uint32(b) * q) << SHIFT16


def aligned_records(n: int, zero: bool = True, words: int = FINE_WORDS) -> np.ndarray:
    """Record memory whose rows start on their own size's boundaries (no record straddles a cache line).

    Parameters
    ----------
    n : int
        Records (nodes).
    zero : bool
        Zero them (False: records that the builders overwrite whole).
    words : int
        ``FINE_WORDS`` (8) or ``LATTICE_WORDS`` (4).

    Returns
    -------
    (n, words) uint32 ndarray
    """
    raw = (np.zeros if zero else np.empty)(n * words + 16, np.uint32)
    shift = (-raw.ctypes.data % 64) // 4
    return raw[shift:shift + n * words].reshape(n, words)
