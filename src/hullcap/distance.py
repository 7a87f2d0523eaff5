"""Exact Euclidean distance and feature transforms of voxel volumes (numba).

Felzenszwalb and Huttenlocher's separable algorithm: three passes of the exact 1-D squared
distance transform (the lower envelope of parabolas), along z, y and x. The feature transform's
kernel is serial and releases the GIL: the tracker builds its 15 segment grids per frame with
it inside one parallel region, a balanced bin of segments per thread
(:func:`hullcap.track.likelihood._solid_pack_kernel`), rather than one parallel region per
volume, which waits for every core at each of its barriers (measured: 70 ms per frame alone,
570 ms with two other processes running, for the 15 grids). :func:`distance_transform` (no
feature indices) is parallel over the lines of each pass.
Distances are in voxels (multiply by the voxel size for metres). The results equal
``scipy.ndimage.distance_transform_edt(~occ, return_indices=True)`` (distances exactly; where two
voxels are equally near, the index may be either), at a fraction of its cost on the volumes of
the tracker (measured in tests/test_distance.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .errors import HullcapError

__all__ = ["capped_distance", "distance_transform", "feature_transform"]

_INF = 3e38


@njit(inline="always")
def _envelope_1d(f, n, v, z, out_d, out_a):
    """Lower envelope of the parabolas ``(q − i)² + f[i]`` over the finite f[i] (Felzenszwalb and
    Huttenlocher's exact 1-D squared distance transform): out_d[q] the minimum, out_a[q] the
    minimizing i (−1 and _INF when no f[i] is finite). v (n,) int, z (n + 1,) scratch."""
    k = -1
    for q in range(n):
        fq = f[q]
        if fq >= _INF:
            continue
        if k < 0:
            k = 0
            v[0] = q
            z[0] = -_INF
            z[1] = _INF
            continue
        s = ((fq + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        while s <= z[k]:
            k -= 1
            s = ((fq + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = _INF
    if k < 0:
        for q in range(n):
            out_d[q] = _INF
            out_a[q] = -1
        return
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out_d[q] = (q - v[k]) * (q - v[k]) + f[v[k]]
        out_a[q] = v[k]


@njit(inline="always")
def _scratch(n):
    """The 1-D transform's buffers for lines of n nodes: f, v, z, out_d, out_a."""
    return np.empty(n), np.empty(n, np.int64), np.empty(n + 1), np.empty(n), np.empty(n, np.int64)


_NONE = np.int64(1) << np.int64(60)  # "no occupied node on this line" in the integer passes

#: the largest axis of a feature transform: its integer passes' products stay below 2^53
FEATURE_MAX_AXIS = 65536


@njit(inline="always")
def _envelope_int(f, n, v, zn, zd, out_d, out_a):
    """:func:`_envelope_1d` on integer f (n,) int64 (``_NONE``: no parabola), with each
    breakpoint kept as the exact fraction ``zn[k] / zd[k]`` (``zd`` 0: ±∞) and compared by
    cross-multiplication, not division. The same minima and the same minimizers, ties
    included: two breakpoints that differ as fractions differ as floats too (numerators below
    2^35, denominators below 2^18), so every comparison goes the same way. No division in the
    loop (with the z pass as two scans: the feature transform of a walk frame's 15 segment
    solids, 358 k nodes, 12-20 -> 10-14 ms on one thread, the same keys)."""
    k = -1
    for q in range(n):
        fq = f[q]
        if fq >= _NONE:
            continue
        Fq = fq + q * q
        if k < 0:
            k = 0
            v[0] = q
            zd[0] = 0  # z[0] = −∞
            zn[1], zd[1] = 1, 0  # z[1] = +∞
            continue
        vk = v[k]
        num = Fq - (f[vk] + vk * vk)
        den = 2 * (q - vk)
        while k > 0 and num * zd[k] <= zn[k] * den:  # s <= z[k] (never below z[0] = −∞)
            k -= 1
            vk = v[k]
            num = Fq - (f[vk] + vk * vk)
            den = 2 * (q - vk)
        k += 1
        v[k] = q
        zn[k], zd[k] = num, den
        zn[k + 1], zd[k + 1] = 1, 0
    if k < 0:
        for q in range(n):
            out_d[q] = _NONE
            out_a[q] = -1
        return
    k = 0
    for q in range(n):
        while zd[k + 1] != 0 and zn[k + 1] < q * zd[k + 1]:  # z[k + 1] < q
            k += 1
        vk = v[k]
        out_d[q] = (q - vk) * (q - vk) + f[vk]
        out_a[q] = vk


@njit(nogil=True, cache=True)
def _feature_core(occ, as_words):
    """Exact nearest occupied node of every node of ``occ`` (nx, ny, nz) bool (at least one
    occupied, at most :data:`FEATURE_MAX_AXIS` nodes an axis), by three separable passes (z, y,
    x) in integers: along z the nearest occupied node of each line by two scans, then the lower
    envelopes (:func:`_envelope_int`); ties go to the lower index, as in :func:`_envelope_1d`.
    Returns ``(indices, keys)``: the (nx, ny, nz, 3) int32 node indices, or with ``as_words``
    each node's nearest as one uint64 key ``x | y << 21 | z << 42`` in a flat (nx·ny·nz,) array
    (the other one empty)."""
    nx, ny, nz = occ.shape
    d = np.empty((nx, ny, nz), np.int64)  # squared distances, −1: none on the line yet
    fz = np.empty((nx, ny, nz), np.int32)
    fy = np.empty((nx, ny, nz), np.int32)
    for i in range(nx):
        for j in range(ny):
            last = -1
            for l in range(nz):
                if occ[i, j, l]:
                    last = l
                fz[i, j, l] = last
            nxt = -1
            for l in range(nz - 1, -1, -1):
                if occ[i, j, l]:
                    nxt = l
                a = fz[i, j, l]
                if nxt >= 0 and (a < 0 or nxt - l < l - a):
                    a = nxt
                fz[i, j, l] = a
                d[i, j, l] = -1 if a < 0 else (l - a) * (l - a)
    m = max(nx, ny, nz)
    f = np.empty(m, np.int64)
    v = np.empty(m, np.int64)
    zn = np.empty(m + 1, np.int64)
    zd = np.empty(m + 1, np.int64)
    od = np.empty(m, np.int64)
    oa = np.empty(m, np.int64)
    col = np.empty(ny, np.int32)
    for i in range(nx):
        for l in range(nz):
            for j in range(ny):
                x = d[i, j, l]
                f[j] = _NONE if x < 0 else x
                col[j] = fz[i, j, l]
            _envelope_int(f, ny, v, zn, zd, od, oa)
            for j in range(ny):
                d[i, j, l] = -1 if od[j] >= _NONE else od[j]
                fy[i, j, l] = oa[j]
                fz[i, j, l] = col[oa[j]] if oa[j] >= 0 else -1
    n3 = 0 if as_words else nx
    out = np.empty((n3, ny, nz, 3), np.int32)
    words = np.empty(nx * ny * nz if as_words else 0, np.uint64)
    for j in range(ny):
        for l in range(nz):
            for i in range(nx):
                x = d[i, j, l]
                f[i] = _NONE if x < 0 else x
            _envelope_int(f, nx, v, zn, zd, od, oa)
            for i in range(nx):
                a = oa[i]
                if as_words:
                    words[(i * ny + j) * nz + l] = (np.uint64(a) | (np.uint64(fy[a, j, l]) << np.uint64(21))
                                                    | (np.uint64(fz[a, j, l]) << np.uint64(42)))
                else:
                    out[i, j, l, 0] = a
                    out[i, j, l, 1] = fy[a, j, l]
                    out[i, j, l, 2] = fz[a, j, l]
    return out, words


@njit(nogil=True, cache=True)
def _feature_kernel(occ):
    """:func:`_feature_core`'s (nx, ny, nz, 3) int32 nearest-node indices."""
    return _feature_core(occ, False)[0]


@njit(nogil=True, cache=True)
def _feature_words(occ):
    """:func:`_feature_core`'s nearest nodes as packed uint64 keys (one comparison tells two
    apart: the likelihood's solid grids compare each node's with its neighbours')."""
    return _feature_core(occ, True)[1]


def _check(occ) -> np.ndarray:
    occ = np.ascontiguousarray(occ, dtype=np.bool_)
    if occ.ndim != 3:
        raise HullcapError(f"distance transform: need a 3-D volume, got shape {occ.shape}")
    if not occ.any():
        raise HullcapError("distance transform: the volume has no occupied voxel")
    return occ


def feature_transform(occ) -> np.ndarray:
    """Nearest occupied voxel of every voxel of ``occ`` (X, Y, Z) bool (at least one occupied,
    at most :data:`FEATURE_MAX_AXIS` voxels an axis): (X, Y, Z, 3) int32 voxel indices (an
    occupied voxel is its own)."""
    occ = _check(occ)
    if max(occ.shape) > FEATURE_MAX_AXIS:
        raise HullcapError(f"feature transform: {occ.shape} voxels, at most {FEATURE_MAX_AXIS} an axis")
    return _feature_kernel(occ)


@njit(parallel=True, cache=True)
def _edt_kernel(occ, d):
    """d (nx, ny, nz) = the distance (voxels) to the nearest occupied node of ``occ``: the
    squared 1-D transforms along z, y and x, each pass parallel over its lines, without feature
    indices (13 ms against 45 ms for :func:`_feature_kernel` on an 82 × 72 × 202 volume)."""
    nx, ny, nz = occ.shape
    for i in prange(nx):
        f, v, z, od, oa = _scratch(nz)
        for j in range(ny):
            for l in range(nz):
                f[l] = 0.0 if occ[i, j, l] else _INF
            _envelope_1d(f, nz, v, z, od, oa)
            for l in range(nz):
                d[i, j, l] = od[l]
    for i in prange(nx):
        _, v, z, od, oa = _scratch(ny)
        for l in range(nz):
            _envelope_1d(d[i, :, l], ny, v, z, od, oa)
            d[i, :, l] = od
    for j in prange(ny):
        _, v, z, od, oa = _scratch(nx)
        for l in range(nz):
            _envelope_1d(d[:, j, l], nx, v, z, od, oa)
            d[:, j, l] = np.sqrt(od)


def distance_transform(occ) -> np.ndarray:
    """Distance (X, Y, Z) float64, in voxels, from every voxel centre to the nearest occupied
    voxel centre of ``occ`` (0 on occupied voxels)."""
    occ = _check(occ)
    out = np.empty(occ.shape)
    _edt_kernel(occ, out)
    return out


@njit(inline="always")
def _outward(e):
    """The e-th offset of an outward scan: 0, −1, +1, −2, +2, ..."""
    return (e + 1) // 2 * (1 if e % 2 else -1) if e else 0


@njit(cache=True)
def _capped_kernel(occ, ijk, r, out):
    """Each query scans its cube of half-side r outwards from its own voxel (offsets 0, −1, +1,
    −2, ...), so the best distance drops early and every further offset along an axis that can
    no longer beat it is skipped."""
    nx, ny, nz = occ.shape
    cap2 = r * r
    for q in range(ijk.shape[0]):
        i, j, l = ijk[q, 0], ijk[q, 1], ijk[q, 2]
        if 0 <= i < nx and 0 <= j < ny and 0 <= l < nz and occ[i, j, l]:
            out[q] = 0.0
            continue
        best = cap2
        for ea in range(2 * r + 1):
            da_ = _outward(ea)
            da = da_ * da_
            if da >= best:
                break
            a = i + da_
            if a < 0 or a >= nx:
                continue
            for eb in range(2 * r + 1):
                db_ = _outward(eb)
                db = da + db_ * db_
                if db >= best:
                    break
                b = j + db_
                if b < 0 or b >= ny:
                    continue
                for ec in range(2 * r + 1):
                    dc_ = _outward(ec)
                    dc = db + dc_ * dc_
                    if dc >= best:
                        break
                    c = l + dc_
                    if 0 <= c < nz and occ[a, b, c]:
                        best = dc
                        break
        out[q] = np.sqrt(np.float64(best))


def capped_distance(occ, ijk, cap: int) -> np.ndarray:
    """Distance (N,) in voxels from voxel centres ``ijk`` (N, 3) int (may lie outside the volume)
    to the nearest occupied voxel centre of ``occ``, capped at ``cap`` voxels: the same numbers as
    ``np.minimum(distance_transform(occ)[ijk], cap)`` for voxels inside, found by searching only
    the ``cap`` neighbourhood of each voxel (cheap when a few thousand points need it)."""
    occ = np.ascontiguousarray(occ, dtype=np.bool_)
    ijk = np.ascontiguousarray(np.asarray(ijk, dtype=np.int64).reshape(-1, 3))
    if occ.ndim != 3:
        raise HullcapError(f"capped distance: need a 3-D volume, got shape {occ.shape}")
    out = np.empty(len(ijk))
    _capped_kernel(occ, ijk, int(cap), out)
    return out
