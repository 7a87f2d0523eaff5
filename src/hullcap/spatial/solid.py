"""Candidate records of a solid: a dense point set on the node lattice (hull or template voxels).

Built from an exact feature transform (:func:`hullcap.distance.feature_transform`) instead of a
search: an occupied node holds itself (the exact answer for every query in its cell); any other
node holds its own nearest occupied node and those of its 6 face neighbours
(:func:`solid_records`). A pack of grids builds all its solids in one parallel region
(:func:`solid_pack_kernel`, sets grouped by :func:`balanced_bins`).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..distance import feature_words
from .records import LATTICE_WORDS, fine_word, lattice_word, node_record_scale

__all__ = ["balanced_bins", "solid_from_points", "solid_pack_kernel", "solid_records"]

# feature keys: x | y << 21 | z << 42
_K21 = np.uint64(0x1FFFFF)
_S21, _S42 = np.uint64(21), np.uint64(42)


@njit(inline="always")
def _add_key(w, w0, cw, m):
    """Candidate key w added to the m distinct keys cw[0:m] (cw[0] = w0) unless already there;
    returns the new count."""
    if w == w0:
        return m
    for u in range(1, m):
        if cw[u] == w:
            return m
    cw[m] = w
    return m + 1


@njit(inline="always")
def _key_xyz(w):
    """Node coordinates (x, y, z) int64 of a feature key ``x | y << 21 | z << 42``."""
    return np.int64(w & _K21), np.int64((w >> _S21) & _K21), np.int64(w >> _S42)


@njit(nogil=True, cache=True)
def solid_records(occ, fw, k, rec):
    """Candidate records (fine or lattice, by ``rec``'s width) of a dense set on the node lattice
    from its feature transform as keys ``fw`` (flat, :func:`hullcap.distance.feature_words`): an
    occupied node holds itself (the exact answer for every query in its cell); any other node
    the ``k`` nearest (to it) distinct nearest-occupied-nodes of itself and its 6 face
    neighbours (−x, +x, −y, +y, −z, +z, in that order; where the nearest point changes inside a
    node's cell, it is usually one of those: the 26 neighbours gain little for several times the
    build time, docs/design-notes/geometry.md). One comparison per neighbour (keys, not coordinate triples),
    the bounds tests per row, and most nodes (every neighbour's nearest its own) write their
    record without a selection."""
    nx, ny, nz = occ.shape
    lattice = rec.shape[1] == LATTICE_WORDS
    q = np.uint32(node_record_scale(nx, ny, nz))  # ≥ 1: KnnGrid.layout caps the node counts
    sx, sy = ny * nz, nz
    cw = np.empty(7, np.uint64)
    cd = np.empty(7, np.int64)
    cx = np.empty(k, np.int64)
    cy = np.empty(k, np.int64)
    cz = np.empty(k, np.int64)
    for i in range(nx):
        im, ip = i > 0, i < nx - 1
        for j in range(ny):
            jm, jp = j > 0, j < ny - 1
            base = (i * ny + j) * nz
            for l in range(nz):
                g = base + l
                w0 = fw[g]
                m = 1
                if not occ[i, j, l]:
                    cw[0] = w0
                    if im:
                        m = _add_key(fw[g - sx], w0, cw, m)
                    if ip:
                        m = _add_key(fw[g + sx], w0, cw, m)
                    if jm:
                        m = _add_key(fw[g - sy], w0, cw, m)
                    if jp:
                        m = _add_key(fw[g + sy], w0, cw, m)
                    if l > 0:
                        m = _add_key(fw[g - 1], w0, cw, m)
                    if l < nz - 1:
                        m = _add_key(fw[g + 1], w0, cw, m)
                if m > 1:
                    for u in range(m):
                        x, y, z = _key_xyz(cw[u])
                        cd[u] = (x - i) * (x - i) + (y - j) * (y - j) + (z - l) * (z - l)
                    # the k nearest of the m distinct candidates to this node (partial selection)
                    for t in range(min(k, m)):
                        b = t
                        for u in range(t + 1, m):
                            if cd[u] < cd[b]:
                                b = u
                        if b != t:
                            cw[t], cw[b] = cw[b], cw[t]
                            cd[t], cd[b] = cd[b], cd[t]
                    for t in range(m, k):  # fewer than k: repeat the nearest
                        cw[t] = cw[0]
                else:
                    for t in range(k):
                        cw[t] = w0
                if lattice:
                    for t in range(4):
                        x, y, z = _key_xyz(cw[t])
                        rec[g, t] = lattice_word(x, y, z)
                    continue
                for t in range(4):
                    cx[t], cy[t], cz[t] = _key_xyz(cw[t])
                rec[g, 0], rec[g, 1] = fine_word(cx[0], cx[1], q), fine_word(cx[2], cx[3], q)
                rec[g, 2], rec[g, 3] = fine_word(cy[0], cy[1], q), fine_word(cy[2], cy[3], q)
                rec[g, 4], rec[g, 5] = fine_word(cz[0], cz[1], q), fine_word(cz[2], cz[3], q)
                rec[g, 6], rec[g, 7] = 0, 0


@njit(nogil=True, cache=True)
def solid_from_points(P, lo, h, nx, ny, nz, k, rec):
    """:func:`solid_records` of lattice points P (M, 3) metres on the grid (origin ``lo``, spacing
    ``h``, nx × ny × nz nodes): occupancy, feature transform and records in one serial call (a
    pack runs several side by side: :func:`solid_pack_kernel`)."""
    occ = np.zeros((nx, ny, nz), np.bool_)
    for q in range(P.shape[0]):
        i = int(np.rint((P[q, 0] - lo[0]) / h))
        j = int(np.rint((P[q, 1] - lo[1]) / h))
        l = int(np.rint((P[q, 2] - lo[2]) / h))
        occ[i, j, l] = True
    solid_records(occ, feature_words(occ), k, rec)


@njit(parallel=True, cache=True)
def solid_pack_kernel(P, start, lo, h, shape, offset, order, bin_start, k, rec):
    """The solids of a pack in one parallel region: set t (points ``P[start[t]:start[t + 1]]``,
    grid origin ``lo[t]``, spacing ``h[t]``, ``shape[t]``, records from row ``offset[t]``) is
    built by :func:`solid_from_points`; the bins ``order[bin_start[b]:bin_start[b + 1]]`` (sets
    balanced by node count) run side by side, one per thread: one barrier for the whole pack
    instead of one per volume, and no extra threads beside numba's (against a thread pool:
    docs/design-notes/geometry.md)."""
    for b in prange(len(bin_start) - 1):
        for e in range(bin_start[b], bin_start[b + 1]):
            t = order[e]
            n = shape[t, 0] * shape[t, 1] * shape[t, 2]
            solid_from_points(P[start[t]:start[t + 1]], lo[t], h[t], shape[t, 0], shape[t, 1], shape[t, 2], k,
                               rec[offset[t]:offset[t] + n])


def balanced_bins(sizes: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of ``sizes`` grouped into ``n_bins`` bins of about equal total (largest first to
    the lightest bin): ``(order, bin_start)`` as :func:`solid_pack_kernel` takes them."""
    bins = [[] for _ in range(max(1, n_bins))]
    load = np.zeros(len(bins))
    for t in np.argsort(-np.asarray(sizes), kind="stable"):
        b = int(np.argmin(load))
        bins[b].append(int(t))
        load[b] += sizes[t]
    order = np.array([t for b in bins for t in b], np.int64)
    return order, np.concatenate([[0], np.cumsum([len(b) for b in bins])]).astype(np.int64)
