"""Candidate records of a scattered point set: an exact bounded sweep (:func:`knn_kernel`).

Every node of the grid gets the ``K`` points nearest to it. Points are z-sorted; a node's search
is bounded by its neighbours' k-th distance plus one node step (triangle inequality), so each
node looks only at the few points that can still be among its nearest. Used for sets that are
not solids (:mod:`hullcap.spatial.solid`): sample sets and small dense sets.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .records import node_record_scale, store_record

__all__ = ["knn_kernel"]

# Sentinel for "no point yet": fastmath kernels may not compare against inf.
_BIG = np.float32(3e38)


@njit(inline="always")
def _insert(bd, bi, k, d, p):
    """Insert distance d of point p into the ascending k-list (bd, bi) (d < bd[k-1])."""
    t = k - 1
    while t > 0 and bd[t - 1] > d:
        bd[t] = bd[t - 1]
        bi[t] = bi[t - 1]
        t -= 1
    bd[t] = d
    bi[t] = p


@njit(inline="always")
def _sweep(sel, m, dxy, qz, mid, fl, bd, bi, k, bound):
    """Fill (bd, bi) with the k nearest of the points sel[0:m] (z-sorted, squared xy distances dxy)
    whose squared distance is below ``bound``: a sweep outwards in z from index ``mid`` that stops
    when the z gap alone reaches the current k-th distance."""
    for t in range(k):
        bd[t] = bound
        bi[t] = -1
    worst = bound
    up, dn = mid, mid - 1
    while up < m or dn >= 0:
        if up < m:
            dz2 = (qz[sel[up]] - fl) * (qz[sel[up]] - fl)
            if dz2 >= worst:
                up = m
            else:
                d = dxy[up] + dz2
                if d < worst:
                    _insert(bd, bi, k, d, sel[up])
                    worst = bd[k - 1]
                up += 1
        if dn >= 0:
            dz2 = (fl - qz[sel[dn]]) * (fl - qz[sel[dn]])
            if dz2 >= worst:
                dn = -1
            else:
                d = dxy[dn] + dz2
                if d < worst:
                    _insert(bd, bi, k, d, sel[dn])
                    worst = bd[k - 1]
                dn -= 1


@njit(inline="always")
def _grow(r):
    """Squared bound (grid units) for a node one step from a node whose k-th distance is r."""
    return (r + np.float32(1.0)) * (r + np.float32(1.0)) * np.float32(1.0001) + np.float32(1e-4)

@njit(parallel=True, fastmath=True, cache=True)
def knn_kernel(qx, qy, qz, nx, ny, nz, k, rec):
    """Record g (:func:`store_record`) holds the 4 nearest of the points q to node g = (i·ny + j)·nz + l
    (grid units; q sorted by z), nearest first. Exact: the search of a node is bounded by
    its neighbours' k-th distance + 1 (triangle inequality), a row (i, j, ·) only looks at the
    points within its largest bound, and a node that finds fewer than k points under its bound
    (float rounding at the bound) is searched again unbounded."""
    n = len(qx)
    kk = min(k, n)
    scale = node_record_scale(nx, ny, nz)
    for i in prange(nx):
        cx, cy, cz = np.empty(k), np.empty(k), np.empty(k)
        fi = np.float32(i)
        dxy = np.empty(n, np.float32)
        sel = np.empty(n, np.int64)
        allx = np.empty(n, np.float32)
        every = np.arange(n)
        prev = np.full(nz, _BIG, np.float32)  # k-th distance (grid units) along the row j − 1
        bd = np.empty(k, np.float32)
        bi = np.empty(k, np.int64)
        for j in range(ny):
            fj = np.float32(j)
            reach = np.float32(0.0)
            for l in range(nz):
                reach = max(reach, prev[l])
            reach = _grow(reach) if reach < _BIG else _BIG
            m = 0
            for p in range(n):
                d = (fi - qx[p]) * (fi - qx[p]) + (fj - qy[p]) * (fj - qy[p])
                allx[p] = d
                if d <= reach:
                    sel[m] = p
                    dxy[m] = d
                    m += 1
            mid = 0
            last = _BIG
            for l in range(nz):
                fl = np.float32(l)
                while mid < m and qz[sel[mid]] < fl:
                    mid += 1
                g = (i * ny + j) * nz + l
                b = min(last, prev[l])
                bound = _grow(b) if b < _BIG else _BIG
                _sweep(sel, m, dxy, qz, mid, fl, bd, bi, k, bound)
                if bi[kk - 1] < 0:
                    _sweep(every, n, allx, qz, np.searchsorted(qz, fl), fl, bd, bi, k, _BIG)
                for t in range(k):
                    p = bi[t] if bi[t] >= 0 else bi[0]  # fewer than k points: repeat the nearest
                    cx[t], cy[t], cz[t] = qx[p], qy[p], qz[p]
                store_record(rec, g, cx, cy, cz, scale)
                last = np.sqrt(bd[kk - 1])
                prev[l] = last
