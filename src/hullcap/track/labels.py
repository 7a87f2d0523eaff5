"""Labelling a frame's hull by the posed template (paper sections 2.2 and 5).

Each hull voxel takes the segment of the nearest template voxel moved rigidly by its segment's
transform, looked up in the template's per-segment candidate grids (:class:`GridLabeller`, a
numba kernel: :func:`label_reference` is its numpy twin).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import HullcapError
from ..rigid import rigid_inverse
from ..spatial.lookup import grid_nearest_reference
from ..spatial.records import candidate, inverse_scales

__all__ = ["GridLabeller", "label_reference"]


@njit(inline="always")
def _label_try(s, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach):
    """Squared distance (metres²) from world point (x, y, z) to segment s's nearest candidate
    (``iq[s]``: 1 / its grid's record scale), or 2e300 when s's bounding sphere (world centre
    ``wc[s]``) shows it cannot be nearer than the best so far, ``reach`` its square root: the
    test needs no transform into s's rest frame, no square root."""
    ex, ey, ez = x - wc[s, 0], y - wc[s, 1], z - wc[s, 2]
    dd = ex * ex + ey * ey + ez * ez
    far = radius[s] + reach
    if dd >= far * far and dd > radius[s] * radius[s]:
        return 2e300
    rx = M[s, 0, 0] * x + M[s, 0, 1] * y + M[s, 0, 2] * z + M[s, 0, 3]
    ry = M[s, 1, 0] * x + M[s, 1, 1] * y + M[s, 1, 2] * z + M[s, 1, 3]
    rz = M[s, 2, 0] * x + M[s, 2, 1] * y + M[s, 2, 2] * z + M[s, 2, 3]
    ux = (rx - origin[s, 0]) / h[s]
    uy = (ry - origin[s, 1]) / h[s]
    uz = (rz - origin[s, 2]) / h[s]
    nx, ny, nz = shape[s, 0], shape[s, 1], shape[s, 2]
    ix = int(np.floor(min(max(ux, 0.0), nx - 1.0) + 0.5))
    iy = int(np.floor(min(max(uy, 0.0), ny - 1.0) + 0.5))
    iz = int(np.floor(min(max(uz, 0.0), nz - 1.0) + 0.5))
    g = off[s] + (ix * ny + iy) * nz + iz
    out = 2e300
    for t in range(4):
        cx, cy, cz = candidate(rec, g, t, iq[s])
        out = min(out, ((cx - ux) ** 2 + (cy - uy) ** 2 + (cz - uz) ** 2) * h[s] * h[s])
    return out


@njit(parallel=True, cache=True)
def _label_kernel(X, M, rec, off, shape, origin, h, active, centre, radius, out_lab, out_d):
    """For each point X[q] (N, 3): per active segment s, the point mapped into s's rest frame by
    M[s] (3, 4), looked up in s's candidate grid (records ``rec[off[s]:]``, ``shape[s]``,
    ``origin[s]``, spacing ``h[s]``); out_lab[q] the segment with the nearest candidate,
    out_d[q] that distance (metres). A segment whose bounding sphere (rest ``centre[s]``,
    ``radius[s]``, posed once per call) is further than the best distance so far is skipped (it
    cannot be nearer), tested in world space. Points come in chunks, and each point first tries
    the label of the point before it: hull voxels arrive in scan order, neighbours mostly share a
    segment, and a near first answer lets the spheres skip most others. Ties go to the lowest segment index, as in a plain scan."""
    S = M.shape[0]
    N = X.shape[0]
    iq = inverse_scales(shape)
    wc = np.empty((S, 3))  # the spheres' centres posed: M⁻¹ c = Rᵀ (c − t) for M = [R | t]
    for s in range(S):
        for e in range(3):
            wc[s, e] = ((centre[s, 0] - M[s, 0, 3]) * M[s, 0, e] + (centre[s, 1] - M[s, 1, 3]) * M[s, 1, e]
                        + (centre[s, 2] - M[s, 2, 3]) * M[s, 2, e])
    chunk = 256
    for c in prange((N + chunk - 1) // chunk):
        hint = -1
        for q in range(c * chunk, min(N, (c + 1) * chunk)):
            x, y, z = X[q, 0], X[q, 1], X[q, 2]
            best = 1e300
            reach = 1e150
            bl = -1
            if hint >= 0:
                d = _label_try(hint, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach)
                if d < best:
                    best = d
                    reach = np.sqrt(d)
                    bl = hint
            for s in range(S):
                if not active[s] or s == hint:
                    continue
                d = _label_try(s, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach)
                if d < best or (d == best and s < bl):
                    best = d
                    reach = np.sqrt(d)
                    bl = s
            out_lab[q] = bl
            out_d[q] = np.sqrt(best)
            hint = bl



class GridLabeller:
    """Nearest posed template voxel through the template's candidate grids (one per segment, in
    its rest frame: :attr:`hullcap.track.likelihood.Likelihood.template_grids`): a hull voxel is
    mapped into every segment's rest frame and looked up there, and takes the segment whose
    candidate is nearest. With the likelihood's dense template grids this is the nearest
    template voxel moved rigidly by its segment (exact inside each grid's 2 cm margin, the
    distance to a real voxel of the segment beyond it), without building a search tree per
    frame. grids: per segment a :class:`~hullcap.track.likelihood.KnnGrid` or None; points
    (M, 3), labels (M,): the rest-pose points the grids were built from (bounding spheres).
    :func:`label_reference` is the plain numpy twin (no pruning: the same answer).

    Parameters
    ----------
    grids : list
        Per segment a :class:`~hullcap.track.likelihood.KnnGrid` in its rest frame, or None.
    points : ndarray, shape (M, 3)
        Metres: the rest-pose points the grids were built from (for the bounding spheres).
    labels : ndarray, shape (M,)
        Their segment indices.

    References
    ----------
    Paper section 2.2 (visual hull segmentation by the nearest template voxel), section 5.
    """

    def __init__(self, grids: list, points: np.ndarray, labels: np.ndarray):
        S = len(grids)
        self.grids = grids
        self.active = np.array([g is not None for g in grids])
        if not self.active.any():
            raise HullcapError("labelling: the template has no segment grids")
        sizes = np.array([g.n_nodes if g is not None else 0 for g in grids], np.int64)
        self.off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        words = {g.records.shape[1] for g in grids if g is not None}
        if len(words) != 1:
            raise HullcapError("labelling: the segment grids must share one record format")
        self.rec = np.zeros((max(int(sizes.sum()), 1), words.pop()), np.uint32)
        self.shape = np.full((S, 3), 2, np.int64)
        self.origin = np.zeros((S, 3))
        self.h = np.ones(S)
        for s, g in enumerate(grids):
            if g is not None:
                self.rec[self.off[s]:self.off[s] + sizes[s]] = g.records
                self.shape[s], self.origin[s], self.h[s] = g.shape, g.origin, g.spacing
        # bounding spheres of the segments' points (rest frame), for pruning
        P = np.asarray(points, dtype=np.float64)
        L = np.asarray(labels)
        self.centre = np.zeros((S, 3))
        self.radius = np.full(S, 1e9)
        for s in range(S):
            own = P[L == s]
            if len(own):
                self.centre[s] = 0.5 * (own.min(axis=0) + own.max(axis=0))
                self.radius[s] = float(np.linalg.norm(own - self.centre[s], axis=1).max())

    @staticmethod
    def inverse(T: np.ndarray) -> np.ndarray:
        """The inverses (S, 3, 4) of rigid transforms T (S, 4, 4) (posed → rest): the top rows of
        :func:`hullcap.rigid.rigid_inverse`, C-contiguous for the kernel."""
        return np.ascontiguousarray(rigid_inverse(T)[:, :3, :])

    def label(self, points: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Label world points by the nearest posed template voxel.

        Parameters
        ----------
        points : ndarray, shape (N, 3)
            World points, metres.
        T : ndarray, shape (S, 4, 4)
            Segment transforms (rest → posed).

        Returns
        -------
        labels : ndarray, shape (N,), int64
            The segment of each point's nearest candidate.
        distances : ndarray, shape (N,)
            Metres to it.
        """
        X = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3)).view()
        X.flags.writeable = False  # always read-only (hull points are): one kernel specialisation
        lab = np.empty(len(X), np.int64)
        d = np.empty(len(X))
        _label_kernel(X, self.inverse(np.asarray(T, dtype=np.float64)), self.rec, self.off, self.shape,
                      self.origin, self.h, self.active, self.centre, self.radius, lab, d)
        return lab, d


def label_reference(labeller: GridLabeller, points: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy twin of :meth:`GridLabeller.label` (of :func:`_label_kernel`): every segment's
    grid looked up for every point, no pruning; the same ``(labels (N,), distances (N,))``."""

    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    Minv = labeller.inverse(np.asarray(T, dtype=np.float64))
    D = np.full((len(X), len(labeller.grids)), np.inf)
    for s, g in enumerate(labeller.grids):
        if g is not None:
            D[:, s] = grid_nearest_reference(g, X, Minv[s])[1]
    lab = np.argmin(D, axis=1).astype(np.int64)
    return lab, D[np.arange(len(X)), lab]
