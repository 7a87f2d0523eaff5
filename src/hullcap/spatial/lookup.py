"""Nearest-candidate lookups in candidate grids (the ICP's and the recovery's nearest points).

The rule, on one grid or one grid of a :class:`hullcap.spatial.grid.GridPack`: map the query into
grid units, take its nearest node (clamped to the grid), return the nearest of that node's ``K``
candidates and its distance. :func:`grid_nearest` runs it for a point set (numba),
:func:`grid_nearest_reference` is its numpy twin; :func:`pack_lookup`, :func:`nodes_of` and
:func:`nearest_of` are the inlined pieces other kernels call.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .records import LATTICE_WORDS, MASK10, SHIFT10, SHIFT20, candidate, node_record_scale

__all__ = ["grid_nearest", "grid_nearest_reference", "nearest_of", "nodes_of", "pack_lookup"]


def grid_nearest(grid, points: np.ndarray, M: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The nearest candidate of each point in a grid (numba; :func:`grid_nearest_reference` the twin).

    Parameters
    ----------
    grid : hullcap.spatial.grid.KnnGrid
        The grid (its frame: metres).
    points : (K, 3) ndarray
        Query points, metres, first mapped by ``M``.
    M : (3, 4) or (4, 4) ndarray, optional
        Rigid map into the grid's frame (None: identity).

    Returns
    -------
    nearest : (K, 3) ndarray
        The candidate found for each point, metres in the grid's frame.
    distance : (K,) ndarray
        Its distance to the mapped point, metres.
    """
    P = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    Mx = np.eye(4)[:3] if M is None else np.ascontiguousarray(np.asarray(M, dtype=np.float64)[:3, :4])
    out_p = np.empty((len(P), 3))
    out_d = np.empty(len(P))
    sh = grid.shape
    _grid_nearest_kernel(P, Mx, grid.records, np.asarray(grid.origin, np.float64), float(grid.spacing),
                         int(sh[0]), int(sh[1]), int(sh[2]), out_p, out_d)
    return out_p, out_d


def grid_nearest_reference(grid, points: np.ndarray, M: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy twin of :func:`grid_nearest` (the tests' reference).

    Parameters
    ----------
    grid : hullcap.spatial.grid.KnnGrid
        The grid.
    points : (K, 3) ndarray
        Query points, metres.
    M : (3, 4) or (4, 4) ndarray, optional
        Rigid map into the grid's frame (None: identity).

    Returns
    -------
    nearest : (K, 3) ndarray
        Metres in the grid's frame (the first of equally near candidates, as the kernel).
    distance : (K,) ndarray
        Metres.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    Mx = np.eye(4)[:3] if M is None else np.asarray(M, dtype=np.float64)[:3, :4]
    W = P @ Mx[:, :3].T + Mx[:, 3]
    u = (W - grid.origin) / grid.spacing
    node = np.floor(np.clip(u, 0, grid.shape - 1) + 0.5).astype(np.int64)
    g = (node[:, 0] * grid.shape[1] + node[:, 1]) * grid.shape[2] + node[:, 2]
    cand = grid.candidates(g)  # (K, 4, 3)
    d2 = ((cand - u[:, None, :]) ** 2).sum(-1)
    k = np.argmin(d2, axis=1)  # first of equals, as the kernel
    best = cand[np.arange(len(P)), k]
    return grid.origin + best * grid.spacing, np.sqrt(d2[np.arange(len(P)), k]) * grid.spacing


@njit(inline="always")
def pack_lookup(rec, off, nx, ny, nz, ox, oy, oz, h, iq, wx, wy, wz):
    """The grids' lookup rule on one grid of a pack (records from row ``off``, fine or lattice:
    ``iq`` = 1 / a fine grid's record scale, :func:`hullcap.track.likelihood.record_scale`,
    ignored by lattice records): the query's
    nearest node (clamped to the grid), the nearest of that node's 4 candidates; returns
    ``(x, y, z, d)``, that candidate (metres, the grid's frame) and its distance."""
    ux = (wx - ox) / h
    uy = (wy - oy) / h
    uz = (wz - oz) / h
    ix = int(np.floor(min(max(ux, 0.0), nx - 1.0) + 0.5))
    iy = int(np.floor(min(max(uy, 0.0), ny - 1.0) + 0.5))
    iz = int(np.floor(min(max(uz, 0.0), nz - 1.0) + 0.5))
    g = off + (ix * ny + iy) * nz + iz
    best = 1e300
    bx, by, bz = 0.0, 0.0, 0.0
    for t in range(4):
        cx, cy, cz = candidate(rec, g, t, iq)
        d = (cx - ux) ** 2 + (cy - uy) ** 2 + (cz - uz) ** 2
        if d < best:
            best, bx, by, bz = d, cx, cy, cz
    return ox + bx * h, oy + by * h, oz + bz * h, np.sqrt(best) * h


@njit(cache=True, fastmath=False)
def _grid_nearest_kernel(P, M, rec, origin, h, nx, ny, nz, out_p, out_d):
    """For each row p of P (K, 3): u = (M[:, :3] p + M[:, 3] − origin) / h, its nearest node
    (clamped to the grid), the nearest of that node's 4 candidates; out_p (K, 3) the candidate in
    world metres (the grid's frame), out_d (K,) its distance to the mapped point."""
    iq = 1.0 / node_record_scale(nx, ny, nz)
    for q in range(P.shape[0]):
        x, y, z = P[q, 0], P[q, 1], P[q, 2]
        wx = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
        wy = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
        wz = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
        out_p[q, 0], out_p[q, 1], out_p[q, 2], out_d[q] = pack_lookup(
            rec, 0, nx, ny, nz, origin[0], origin[1], origin[2], h, iq, wx, wy, wz)


@njit(inline="always")
def nodes_of(wx, wy, wz, n, off, nx, ny, nz, ox, oy, oz, h, ux, uy, uz, g):
    """:func:`pack_lookup`'s first half for n query points (wx, wy, wz) in the grid's frame: grid
    units (ux, uy, uz) and the nearest node's record row g (clamped to the grid). A loop of its
    own, so that LLVM vectorizes it."""
    for k in range(n):
        a = (wx[k] - ox) / h
        b = (wy[k] - oy) / h
        c = (wz[k] - oz) / h
        ux[k], uy[k], uz[k] = a, b, c
        ix = np.int64(np.floor(min(max(a, 0.0), nx - 1.0) + 0.5))
        iy = np.int64(np.floor(min(max(b, 0.0), ny - 1.0) + 0.5))
        iz = np.int64(np.floor(min(max(c, 0.0), nz - 1.0) + 0.5))
        g[k] = off + (ix * ny + iy) * nz + iz


@njit(inline="always")
def nearest_of(rec, n, ux, uy, uz, g, iq, ox, oy, oz, h, bx_out, by_out, bz_out, d_out):
    """:func:`pack_lookup`'s second half for n points from :func:`nodes_of`: the nearest of
    each node's 4 candidates (metres, the grid's frame) and its distance; the record format is
    tested once per call, not per candidate."""
    lattice = rec.shape[1] == LATTICE_WORDS
    for k in range(n):
        best = 1e300
        bx, by, bz = 0.0, 0.0, 0.0
        for t in range(4):
            if lattice:
                w = rec[g[k], t]
                cx, cy, cz = np.float64(w & MASK10), np.float64((w >> SHIFT10) & MASK10), np.float64((w >> SHIFT20) & MASK10)
            else:
                cx, cy, cz = candidate(rec, g[k], t, iq)
            d = (cx - ux[k]) ** 2 + (cy - uy[k]) ** 2 + (cz - uz[k]) ** 2
            if d < best:
                best, bx, by, bz = d, cx, cy, cz
        bx_out[k], by_out[k], bz_out[k], d_out[k] = ox + bx * h, oy + by * h, oz + bz * h, np.sqrt(best) * h
