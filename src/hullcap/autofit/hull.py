"""The hull side of the fit: coarse volume, its voxel graph, geodesic extremities, distance field.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from ..errors import HullcapError

FIT_VOXEL = 0.02  # m: the fit's working resolution
# 26-neighbour offsets with positive lexicographic order (each undirected edge once)
_OFFS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                  if (i, j, k) > (0, 0, 0)], dtype=np.int64)


def coarse_volume(hull, voxel_size: float = FIT_VOXEL):
    """The hull at about ``voxel_size``: ``(occ (X, Y, Z) bool, origin (3,), vs)``.

    A coarse voxel (``f`` fine voxels a side, ``f = round(voxel_size / hull voxel)``) is occupied
    when at least half of its fine voxels are. The box is the hull's, not the carve grid's.
    """
    ijk = np.asarray(hull.ijk, dtype=np.int64)
    if len(ijk) == 0:
        raise HullcapError("autofit: the hull is empty")
    vs0 = float(hull.grid.voxel_size)
    f = max(1, round(voxel_size / vs0))
    lo = ijk.min(0)
    rel = ijk - lo
    big = rel // f
    shape = big.max(0) + 1
    cnt = np.zeros(tuple(shape), dtype=np.int32)
    np.add.at(cnt, tuple(big.T), 1)
    occ = cnt * 2 >= f ** 3
    if not occ.any():
        occ = cnt > 0
    origin = hull.grid.origin + lo * vs0
    return occ, origin, vs0 * f


def voxel_graph(occ: np.ndarray, vs: float):
    """26-neighbour graph of the occupied voxels: (csr (N, N) weights m, ijk (N, 3))."""
    import scipy.sparse as sp

    ijk = np.argwhere(occ)
    index = np.full(occ.shape, -1, dtype=np.int64)
    index[tuple(ijk.T)] = np.arange(len(ijk))
    rows, cols, w = [], [], []
    shape = np.array(occ.shape)
    for o in _OFFS:
        nb = ijk + o
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        j = np.full(len(ijk), -1)
        j[ok] = index[tuple(nb[ok].T)]
        m = j >= 0
        rows.append(np.flatnonzero(m))
        cols.append(j[m])
        w.append(np.full(int(m.sum()), vs * float(np.linalg.norm(o))))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    g = sp.coo_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(len(ijk), len(ijk))).tocsr()
    return g, ijk


def _dijkstra(g, src, pred: bool = False):
    from scipy.sparse.csgraph import dijkstra

    return dijkstra(g, directed=False, indices=int(src), return_predecessors=pred)


def find_extremities(g, centers: np.ndarray, root: int, height: float, *, max_tries: int = 30,
                     min_branch: float = 0.1, cover: float = 0.1):
    """Tips of the body's branches, farthest first (geodesic from ``root``).

    g: voxel graph; centers (N, 3) m; root: node index; height m. A voxel is covered by tip e
    when it lies within ``cover`` m of excess path length of a shortest root → e path
    (``d_e(v) + d_root(v) - d_root(e) < cover``); the next tip is the farthest uncovered voxel,
    kept when its branch (half its excess to the nearest tip so far) is at least
    ``min_branch * height`` long. Returns ``(tips list[int], d_root (N,), pred (N,), d_tips
    list of (N,))``, ``d_tips[i]`` the geodesic distance from ``tips[i]``.
    """
    d_root, pred = _dijkstra(g, root, pred=True)
    reach = np.isfinite(d_root)
    covered = ~reach
    covered[root] = True
    tips: list[int] = []
    d_tips: list[np.ndarray] = []
    for _ in range(max_tries):
        cand = np.where(covered, -np.inf, d_root)
        e = int(np.argmax(cand))
        if not np.isfinite(cand[e]) or cand[e] < 2 * min_branch * height:
            break
        d_e = _dijkstra(g, e)
        if d_tips:
            branch = min(0.5 * float(dt[e] + d_root[e] - d_root[t]) for t, dt in zip(tips, d_tips))
        else:
            branch = float(d_root[e])
        covered |= (d_e + d_root - d_root[e]) < cover
        if branch < min_branch * height:
            # a bump (a heel, an elbow next to the hip): cover it and look further
            covered |= d_e < max(cover, branch)
            continue
        tips.append(e)
        d_tips.append(d_e)
        if len(tips) == 5:
            break
    return tips, d_root, pred, d_tips


def tree_path(pred: np.ndarray, tip: int) -> np.ndarray:
    """Node indices from ``tip`` back to the Dijkstra source."""
    out = [tip]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return np.asarray(out, dtype=np.int64)


def along_path(points: np.ndarray, dist: float) -> np.ndarray:
    """The point at arc length ``dist`` along a polyline (clamped to its ends)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    if dist >= s[-1]:
        return points[-1].copy()
    return np.array([np.interp(dist, s, points[:, d]) for d in range(3)])


class HullField:
    """Distance (m) to the hull from outside, trilinear on the coarse grid, with its gradient."""

    def __init__(self, occ: np.ndarray, origin: np.ndarray, vs: float, pad: int = 20):
        big = np.pad(occ, pad)
        d = ndi.distance_transform_edt(~big) * vs
        self.d = np.maximum(d - 0.5 * vs, 0.0)
        self.g = np.stack(np.gradient(self.d, vs))
        self.origin = origin - pad * vs
        self.vs = vs
        self.hi = np.array(big.shape) - 1.0

    def __call__(self, y: np.ndarray):
        u = (y - self.origin) / self.vs - 0.5
        uc = np.clip(u, 0.0, self.hi)
        # beyond the padded box: add the straight-line excess (a loose but monotone bound)
        extra = np.linalg.norm((u - uc) * self.vs, axis=1)
        val = ndi.map_coordinates(self.d, uc.T, order=1, mode="nearest") + extra
        grad = np.stack([ndi.map_coordinates(self.g[k], uc.T, order=1, mode="nearest")
                         for k in range(3)], axis=1)
        out = extra > 0
        if out.any():
            grad[out] = (u - uc)[out] * self.vs / extra[out, None]
        return val, grad
