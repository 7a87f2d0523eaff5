"""Exact Euclidean distance and feature transforms of voxel volumes (numba).

Felzenszwalb and Huttenlocher's separable algorithm: three passes of the exact 1-D squared
distance transform, along z (a binary line: two scans), y and x (the lower envelope of
parabolas, in integers: :func:`_envelope_int`). The feature transform's
kernel is serial and releases the GIL: the tracker builds its 15 segment grids per frame with
it inside one parallel region, a balanced bin of segments per thread
(:func:`hullcap.track.likelihood._solid_pack_kernel`), rather than one parallel region per
volume, which waits for every core at each of its barriers (measured: docs/design-notes/template.md).
:func:`distance_transform` (no feature indices) is parallel over the lines of each pass.
Distances are in voxels (multiply by the voxel size for metres). The results equal
``scipy.ndimage.distance_transform_edt(~occ, return_indices=True)`` (distances exactly; where two
voxels are equally near, the index may be either), at a fraction of its cost on the volumes of
the tracker (measured in tests/test_distance.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .errors import HullcapError

__all__ = ["capped_distance", "distance_transform", "feature_transform", "feature_words"]

_NONE = np.int64(1) << np.int64(60)  # "no occupied node on this line" in the integer passes

#: the largest axis of a feature or distance transform: the integer passes' products stay
#: below 2^53
FEATURE_MAX_AXIS = 65536


@njit(inline="always")
def _envelope_int(f, n, v, zn, zd, out_d, out_a):
    """Lower envelope of the parabolas ``(q − i)² + f[i]`` over the f[i] < ``_NONE`` (Felzenszwalb
    and Huttenlocher's exact 1-D squared distance transform) of integer f (n,) int64: out_d[q]
    the minimum, out_a[q] the minimizing i, the lowest on a tie (``_NONE`` and −1 when there is
    no parabola). v (n,), zn, zd (n + 1,) int64 scratch: each breakpoint is kept as the exact
    fraction ``zn[k] / zd[k]`` (``zd`` 0: ±∞) and compared by cross-multiplication (numerators
    below 2^35, denominators below 2^18 for lines of up to :data:`FEATURE_MAX_AXIS` nodes).
    No division in the loop: faster than the float envelope's divisions, with the same keys
    (docs/design-notes/template.md)."""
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


@njit(inline="always")
def _nearest_along(occ, i, j, nz, out_a):
    """out_a[l] (nz,) = the nearest occupied l' of the line occ[i, j, :] (the lower on a tie, as
    the envelope's), −1 when the line has none: the exact 1-D transform of a binary line, by a
    scan each way."""
    last = -1
    for l in range(nz):
        if occ[i, j, l]:
            last = l
        out_a[l] = last
    nxt = -1
    for l in range(nz - 1, -1, -1):
        if occ[i, j, l]:
            nxt = l
        a = out_a[l]
        if nxt >= 0 and (a < 0 or nxt - l < l - a):
            out_a[l] = nxt


@njit(inline="always")
def _scratch(n):
    """The integer envelope's buffers for lines of up to n nodes: f, v, zn, zd, out_d, out_a."""
    return (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n + 1, np.int64), np.empty(n + 1, np.int64),
            np.empty(n, np.int64), np.empty(n, np.int64))


@njit(nogil=True, cache=True)
def _feature_core(occ, as_words):
    """Exact nearest occupied node of every node of ``occ`` (nx, ny, nz) bool (at least one
    occupied, at most :data:`FEATURE_MAX_AXIS` nodes an axis), by three separable passes (z, y,
    x) in integers: along z the nearest occupied node of each line by two scans, then the lower
    envelopes (:func:`_envelope_int`); ties go to the lower index.
    Returns ``(indices, keys)``: the (nx, ny, nz, 3) int32 node indices, or with ``as_words``
    each node's nearest as one uint64 key ``x | y << 21 | z << 42`` in a flat (nx·ny·nz,) array
    (the other one empty)."""
    nx, ny, nz = occ.shape
    d = np.empty((nx, ny, nz), np.int64)  # squared distances, _NONE: none on the line yet
    fz = np.empty((nx, ny, nz), np.int32)
    fy = np.empty((nx, ny, nz), np.int32)
    f, v, zn, zd, od, oa = _scratch(max(nx, ny, nz))
    for i in range(nx):
        for j in range(ny):
            _nearest_along(occ, i, j, nz, oa)
            for l in range(nz):
                a = oa[l]
                fz[i, j, l] = a
                d[i, j, l] = _NONE if a < 0 else (l - a) * (l - a)
    col = np.empty(ny, np.int32)
    for i in range(nx):
        for l in range(nz):
            for j in range(ny):
                f[j] = d[i, j, l]
                col[j] = fz[i, j, l]
            _envelope_int(f, ny, v, zn, zd, od, oa)
            for j in range(ny):
                d[i, j, l] = od[j]
                fy[i, j, l] = oa[j]
                fz[i, j, l] = col[oa[j]] if oa[j] >= 0 else -1
    n3 = 0 if as_words else nx
    out = np.empty((n3, ny, nz, 3), np.int32)
    words = np.empty(nx * ny * nz if as_words else 0, np.uint64)
    for j in range(ny):
        for l in range(nz):
            for i in range(nx):
                f[i] = d[i, j, l]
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
def feature_words(occ):
    """:func:`_feature_core`'s nearest nodes as packed uint64 keys (one comparison tells two
    apart: the likelihood's solid grids compare each node's with its neighbours').

    Parameters
    ----------
    occ : (nx, ny, nz) bool
        The occupied nodes.

    Returns
    -------
    (nx * ny * nz,) uint64
        Per node (flat, C order), the key of its nearest occupied node.
    """
    return _feature_core(occ, True)[1]


def _check(occ) -> np.ndarray:
    occ = np.ascontiguousarray(occ, dtype=np.bool_)
    if occ.ndim != 3:
        raise HullcapError(f"distance transform: need a 3-D volume, got shape {occ.shape}")
    if not occ.any():
        raise HullcapError("distance transform: the volume has no occupied voxel")
    if max(occ.shape) > FEATURE_MAX_AXIS:
        raise HullcapError(f"distance transform: {occ.shape} voxels, at most {FEATURE_MAX_AXIS} an axis")
    return occ


def feature_transform(occ) -> np.ndarray:
    """Nearest occupied voxel of every voxel of ``occ`` (X, Y, Z) bool (at least one occupied,
    at most :data:`FEATURE_MAX_AXIS` voxels an axis): (X, Y, Z, 3) int32 voxel indices (an
    occupied voxel is its own)."""
    return _feature_kernel(_check(occ))


@njit(parallel=True, cache=True)
def _edt_kernel(occ, d):
    """d (nx, ny, nz) = the distance (voxels) to the nearest occupied node of ``occ``: the
    squared 1-D transforms along z (scans), y and x (:func:`_envelope_int`), each pass
    parallel over its lines, without feature indices."""
    nx, ny, nz = occ.shape
    g = np.empty((nx, ny, nz), np.int64)
    for i in prange(nx):
        oa = np.empty(nz, np.int64)
        for j in range(ny):
            _nearest_along(occ, i, j, nz, oa)
            for l in range(nz):
                g[i, j, l] = _NONE if oa[l] < 0 else (l - oa[l]) * (l - oa[l])
    for i in prange(nx):
        f, v, zn, zd, od, oa = _scratch(ny)
        for l in range(nz):
            for j in range(ny):
                f[j] = g[i, j, l]
            _envelope_int(f, ny, v, zn, zd, od, oa)
            for j in range(ny):
                g[i, j, l] = od[j]
    for j in prange(ny):
        f, v, zn, zd, od, oa = _scratch(nx)
        for l in range(nz):
            for i in range(nx):
                f[i] = g[i, j, l]
            _envelope_int(f, nx, v, zn, zd, od, oa)
            for i in range(nx):
                d[i, j, l] = np.sqrt(np.float64(od[i]))


def distance_transform(occ) -> np.ndarray:
    """Distance (X, Y, Z) float64, in voxels, from every voxel centre to the nearest occupied
    voxel centre of ``occ`` (0 on occupied voxels; at most :data:`FEATURE_MAX_AXIS` voxels an
    axis)."""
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
