"""The silhouette term of the tracker's likelihood on a sparse rig (``[tracking] silhouette``).

With few cameras the visual hull is a loose fit: its phantom volume (:mod:`hullcap.track.views`)
lets a wrong pose sit inside it as well as the right one, often better (a torso yawed into the
hull's polygonal cross-section, an arm laid in a lobe between the limbs), and the hull distance
``D`` of eq. 7 then rewards the drift. The silhouettes tell the two apart: the right pose covers
every camera's mask, a drifted one leaves mask cells uncovered. The tracker therefore ranks
particles by

    D'(χ) = D(χ) + λ m(χ),
    m(χ)  = (1 / K) Σ_cameras #{ mask cells c : no posed sample point within ``margin`` cells of c }

where the K mask cells are the frame's masks pooled to cells of about the template sample's
spacing (:func:`~hullcap.track.views.pool_mask`, a cell's majority), the model's silhouette is
its tracking sample posed by χ and projected (a square of ``margin`` cells around each point's
cell, so that the sample's spacing and its boundary error are not evidence), and λ is metres per
unit share (1 % of the mask uncovered costs λ/100 metres of ``D``). Every particle's ``m``
comes from one numba kernel, parallel over particles, that projects the sample into every camera:
a few times the cost of ``D``, which is why the term is for sparse rigs only.
:func:`miss_reference` is the plain numpy twin.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from ..cameras import camera_arrays, project_point_nb
from .views import cell_grid, pool_mask, pose_point_nb

__all__ = ["SilhouetteLikelihood", "SilhouetteTerm", "miss_reference", "sample_spacing"]


@njit(parallel=True, cache=True, nogil=True)
def _miss_kernel(T, lab, P, Rs, ts, Ks, ds, pool, margin, cam, cv, cu, h, w, nch, out):
    """out[p]: share of the K mask cells (camera cam[k], row cv[k], column cu[k]) that no point of
    P (M, 3) posed by T[p, lab] (N, S, 4, 4) covers within ``margin`` cells in camera cam[k]
    (Rs, ts, Ks, ds: (C, 3, 3), (C, 3), (C, 3, 3), (C, 5); cells of pool × pool pixels, h × w),
    the particles in ``nch`` interleaved chunks, one grid each."""
    N, C, M, K = T.shape[0], Rs.shape[0], P.shape[0], cam.shape[0]
    grids = np.zeros((nch, C, h + 2 * margin, w + 2 * margin), np.int32)
    for ch in prange(nch):
        g = grids[ch]
        for p in range(ch, N, nch):
            stamp = p + 1  # cells stamped by this particle: the grid is never cleared
            for i in range(M):
                X, Y, Z = pose_point_nb(T[p, lab[i]], P, i)
                for c in range(C):
                    u, v, zc = project_point_nb(X, Y, Z, Rs[c], ts[c], Ks[c], ds[c])
                    if zc <= 0.0 or not (u >= 0.0 and v >= 0.0):
                        continue
                    iu, iv = int(u) // pool + margin, int(v) // pool + margin  # the grid's border
                    if iu < w + 2 * margin and iv < h + 2 * margin:
                        g[c, iv, iu] = stamp
            n = 0
            for k in range(K):  # covered: a stamped cell within margin (the dilation, read side)
                c, y0, x0 = cam[k], cv[k], cu[k]
                hit = False
                for y in range(y0, y0 + 2 * margin + 1):
                    for x in range(x0, x0 + 2 * margin + 1):
                        if g[c, y, x] == stamp:
                            hit = True
                            break
                    if hit:
                        break
                if not hit:
                    n += 1
            out[p] = n / K if K else 0.0


def miss_reference(T, lab, P, cameras, pool: int, margin: int, masks: np.ndarray) -> np.ndarray:
    """Plain numpy twin of the kernel: m (N,) for transforms T (N, S, 4, 4), rest points P (M, 3)
    with segment labels ``lab`` (M,), the cameras and their pooled masks (C, h, w) bool."""
    import cv2

    from ..rigid import pose_points

    C, h, w = masks.shape
    kernel = np.ones((2 * margin + 1,) * 2, np.uint8)
    out = np.empty(len(T))
    for p in range(len(T)):
        X = pose_points(T[p], lab, P)
        uncovered = 0
        for c, cam in enumerate(cameras):
            uv = cam.project(X)
            zc = X @ cam.R[2] + cam.t[2]
            ok = (zc > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0)
            iu, iv = uv[ok, 0].astype(np.int64) // pool, uv[ok, 1].astype(np.int64) // pool
            inside = (iu < w + margin) & (iv < h + margin)
            img = np.zeros((h + 2 * margin + 1, w + 2 * margin + 1), np.uint8)
            img[iv[inside], iu[inside]] = 1
            cover = cv2.dilate(img, kernel)[:h, :w].astype(bool)
            uncovered += int((masks[c] & ~cover).sum())
        out[p] = uncovered / max(1, int(masks.sum()))
    return out


def sample_spacing(points: np.ndarray) -> float:
    """Metres: the median distance from each point (M, 3) to its nearest other point."""
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=np.float64)
    if len(P) < 2:
        return 0.0
    return float(np.median(cKDTree(P).query(P, k=2)[0][:, 1]))


class SilhouetteTerm:
    """One frame's silhouette term ``m(χ)`` (module docstring) for a template sample.

    Parameters
    ----------
    cameras : list of hullcap.cameras.Camera
        The cameras with a mask this frame.
    masks : list of (H, W) bool ndarray
        Their silhouettes, in the same order.
    points, labels : (M, 3) ndarray, (M,) int
        The template's tracking sample at rest (metres) and its segments.
    cell_m : float
        Metres: the pooled cell is about this at the subject (the sample's spacing,
        :func:`sample_spacing`).
    centre : (3,) array_like
        World point the cell size is measured at (the subject).
    margin : int
        Cells around each projected point that it covers.
    """

    def __init__(self, cameras, masks, points, labels, cell_m: float, centre, margin: int = 1):
        self.cams = list(cameras)
        self.P = np.ascontiguousarray(points, dtype=np.float64)
        self.lab = np.ascontiguousarray(labels, dtype=np.int64)
        self.margin = int(margin)
        self.pool, self.h, self.w = cell_grid(self.cams, float(cell_m), centre)
        self.masks = np.stack([pool_mask(np.asarray(m, bool), self.pool, self.h, self.w) for m in masks])
        cam, cv, cu = np.nonzero(self.masks)
        self._cells = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (cam, cv, cu))
        self._rig = camera_arrays(self.cams)

    def __call__(self, T: np.ndarray) -> np.ndarray:
        """m (N,) of the particles' segment transforms T (N, S, 4, 4)."""
        T = np.ascontiguousarray(T, dtype=np.float64)
        out = np.empty(len(T))
        nch = max(1, min(len(T), numba.get_num_threads()))
        _miss_kernel(T, self.lab, self.P, *self._rig, self.pool, self.margin, *self._cells, self.h, self.w, nch, out)
        return out

    def reference(self, T: np.ndarray) -> np.ndarray:
        """:func:`miss_reference` of T (N, S, 4, 4) for this frame."""
        return miss_reference(np.asarray(T, dtype=np.float64), self.lab, self.P, self.cams, self.pool,
                              self.margin, self.masks)


class SilhouetteLikelihood:
    """A likelihood ``(D, Dst)`` with the silhouette term added: ``D + λ m`` and ``Dst + λ m``
    (every segment's, so that eq. 7's mean and the local memorization's per-segment choice both
    see it).

    Parameters
    ----------
    base : callable
        T (N, S, 4, 4) -> (D (N,), Dst (N, S)), metres (:class:`hullcap.track.likelihood.Likelihood`).
    term : SilhouetteTerm
    weight : float
        λ, metres per unit share of the mask uncovered.
    """

    def __init__(self, base, term: SilhouetteTerm, weight: float):
        self.base, self.term, self.weight = base, term, float(weight)

    def __getattr__(self, name: str):
        # the rest is the base's: its target and grids (set_target, the ICP's grid packs)
        if name in ("base", "term", "weight"):
            raise AttributeError(name)
        return getattr(self.base, name)

    def __call__(self, T) -> tuple[np.ndarray, np.ndarray]:
        D, Dst = self.base(T)
        extra = self.weight * self.term(T)
        return D + extra, Dst + extra[:, None]
