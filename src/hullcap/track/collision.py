"""Self-intersection test of particles (paper section 4.2, eq. 4 in its "worst segment" reading).

Each segment ``i`` gets a cylinder ``C_i`` in its rest frame, built once per take from the
skeleton and the labelled template points:

- axis: from the segment's proximal joint towards the mean of its distal points (children's
  joints, or its end point for a leaf); when that is shorter than 3 cm (the pelvis: its children
  sit around it) the skeleton's up axis (``R_body[:, 2]``);
- axial extent: the 2nd–98th percentile of the segment's points along the axis, but starting no
  closer than ``joint_margin`` (3 cm) beyond the proximal joint for every segment but the root
  (siblings meet there: the thighs at the crotch, the upper arms beside the neck);
- radius: the ``radius_quantile`` quantile (median by default) of the segment's points' distance
  to the axis, so the cylinder sits inside the segment and touching skins do not count.

A particle's score (eq. 4)::

    w(χ) = max_i  #{ points j of segments not adjacent to i : T_i⁻¹ T_{l_j} p_j ∈ C_i }
                  / #{ points of segment i inside C_i at rest }

i.e. how much of segment ``i``'s own core is filled by other body parts, for the worst segment
(the paper writes ``min_i``; the text means the worst). Adjacent means parent and child: they
overlap at their joint by construction. Normalization differs from the paper's ``1/N`` over the
whole model on purpose: a forearm is a small part of the body, so a whole-model fraction cannot tell
a forearm buried in the torso from noise, while a per-cylinder fraction reads the same for every
segment. A particle is rejected when ``w`` exceeds a threshold (0.2 by default in the tracker).

Points: any labelled rest-pose set works; the detector counts points, so it wants a few hundred
per limb at least for a meaningful fraction (e.g. a 5–10 % octree sample of the template voxels,
denser than the likelihood's 2 %). The hot path is a numba kernel, parallel over particles, with
a bounding-sphere test per (cylinder, segment) pair and then per 10 cm chunk of the segment's
points (the same scores, far fewer point tests); :func:`scores_reference` is its plain numpy
twin. The chunk size trades chunk tests (every chunk of a segment whose sphere reaches the
cylinder, and the torso's reaches most) against point tests (timings per chunk size:
docs/design-notes/track.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..errors import HullcapError

__all__ = ["SelfIntersection", "scores_reference"]


class SelfIntersection:
    """Per-segment cylinders and the eq. 4 score of batches of poses.

    Parameters
    ----------
    skeleton : hullcap.skeleton.Skeleton
        The skeleton (rest pose).
    points, labels : (M, 3) ndarray, (M,) int ndarray
        Rest-pose template points, metres, and their segments (0..S-1).
    radius_quantile : float
        The quantile of a segment's points' distance to its axis that is the cylinder's radius.
    joint_margin : float
        Metres beyond the proximal joint where a non-root cylinder starts.
    chunk_size : float
        Metres: the cells the points are grouped in for culling (no effect on scores).

    Attributes
    ----------
    base, axis : (S, 3) ndarray
        A point on each axis and its unit direction (rest frame, metres).
    t_lo, t_hi, radius : (S,) ndarray
        Axial extent from ``base`` and radius, metres.
    capacity : (S,) ndarray
        Own points inside the cylinder at rest.
    excluded : (S, S) bool ndarray
        Pairs that are never counted (self, parent, child).

    References
    ----------
    Paper section 4.2, eq. 4 (the cylinders ``C_i``; see the module docstring for its reading).
    """

    def __init__(self, skeleton, points, labels, *, radius_quantile: float = 0.5,
                 joint_margin: float = 0.03, chunk_size: float = 0.10):
        P = np.asarray(points, dtype=np.float64)
        L = np.asarray(labels)
        S = len(skeleton.segment_names)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
            raise HullcapError(f"self-intersection: points must have shape (M ≥ 1, 3), got {P.shape}")
        if L.shape != (len(P),):
            raise HullcapError(f"self-intersection: labels must have shape ({len(P)},), got {L.shape}")
        L = L.astype(np.int64)
        if L.min() < 0 or L.max() >= S:
            raise HullcapError(f"self-intersection: labels must lie in 0..{S - 1}")
        if not 0.0 < radius_quantile <= 1.0:
            raise HullcapError(f"self-intersection: radius_quantile {radius_quantile} not in (0, 1]")
        self.n_segments = S
        self.radius_quantile, self.joint_margin = float(radius_quantile), float(joint_margin)
        up = skeleton.R_body[:, 2]
        base = np.zeros((S, 3))
        axis = np.zeros((S, 3))
        t_lo, t_hi, radius = np.zeros(S), np.zeros(S), np.zeros(S)
        segs = skeleton.segment_points_rest()
        for s in range(S):
            prox = segs[s].proximal
            d = segs[s].distal.mean(axis=0) - prox
            u = d / np.linalg.norm(d) if np.linalg.norm(d) >= 0.03 else up
            base[s], axis[s] = prox, u
            own = P[L == s]
            if len(own) < 4:
                t_lo[s], t_hi[s], radius[s] = 0.0, -1.0, 0.0  # empty: contains nothing
                continue
            t = (own - prox) @ u
            radial = np.linalg.norm(own - prox - np.outer(t, u), axis=1)
            lo, hi = np.quantile(t, [0.02, 0.98])
            t_lo[s] = max(lo, self.joint_margin) if skeleton.parents[s] >= 0 else lo
            t_hi[s] = hi
            inside = (t >= t_lo[s]) & (t <= t_hi[s])
            radius[s] = np.quantile(radial[inside] if inside.any() else radial, radius_quantile)
        self.base, self.axis, self.t_lo, self.t_hi, self.radius = base, axis, t_lo, t_hi, radius
        excl = np.eye(S, dtype=bool)
        for s in range(S):
            p = skeleton.parents[s]
            if p >= 0:
                excl[s, p] = excl[p, s] = True
        self.excluded = excl
        # points sorted by segment, and within a segment by cells of ``chunk_size``: each cell
        # is a chunk with its own bounding sphere, so the kernel skips whole chunks that cannot
        # reach a cylinder (most of them: the cylinders sit inside their segments)
        cell = np.floor(P / chunk_size).astype(np.int64)
        cell -= cell.min(axis=0)
        dims = cell.max(axis=0) + 1
        key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        order = np.lexsort((key, L))
        self.points, self.labels = P[order], L[order]
        self.start = np.concatenate([[0], np.cumsum(np.bincount(L, minlength=S))]).astype(np.int64)
        ks = key[order]
        brk = np.flatnonzero((np.diff(ks) != 0) | (np.diff(self.labels) != 0)) + 1
        cstart = np.concatenate([[0], brk, [len(P)]]).astype(np.int64)
        self.chunk_start = cstart
        # chunk range of each segment: chunks never straddle segments
        self.seg_chunks = np.searchsorted(cstart, self.start).astype(np.int64)
        nc = len(cstart) - 1
        self.chunk_centre = np.zeros((nc, 3))
        self.chunk_radius = np.zeros(nc)
        for c in range(nc):
            pc = self.points[cstart[c]:cstart[c + 1]]
            cen = 0.5 * (pc.min(axis=0) + pc.max(axis=0))
            self.chunk_centre[c] = cen
            self.chunk_radius[c] = np.sqrt(((pc - cen) ** 2).sum(axis=1).max())
        # bounding spheres (rest frame): each segment's points, each cylinder
        self.seg_centre = np.zeros((S, 3))
        self.seg_radius = np.zeros(S)
        for s in range(S):
            own = self.points[self.start[s]:self.start[s + 1]]
            if len(own):
                c = 0.5 * (own.min(axis=0) + own.max(axis=0))
                self.seg_centre[s] = c
                self.seg_radius[s] = np.linalg.norm(own - c, axis=1).max()
        mid = 0.5 * (t_lo + t_hi)
        self.cyl_centre = base + mid[:, None] * axis
        self.cyl_radius = np.where(t_hi >= t_lo, np.hypot(0.5 * (t_hi - t_lo), radius), 0.0)
        # capacity: own points inside the cylinder at rest (the score's denominator)
        cap = np.zeros(S)
        for s in range(S):
            own = self.points[self.start[s]:self.start[s + 1]]
            cap[s] = self._inside(s, own).sum() if len(own) else 0
        self.capacity = np.maximum(cap, 1.0)

    def _inside(self, s: int, y: np.ndarray) -> np.ndarray:
        """(K,) bool: rest-frame points y (K, 3) inside cylinder s."""
        v = y - self.base[s]
        t = v @ self.axis[s]
        r2 = np.einsum("ij,ij->i", v, v) - t * t
        return (t >= self.t_lo[s]) & (t <= self.t_hi[s]) & (r2 <= self.radius[s] ** 2)

    def scores(self, T) -> tuple[np.ndarray, np.ndarray]:
        """The self-intersection scores of N poses (numba kernel).

        Parameters
        ----------
        T : (N, S, 4, 4) ndarray
            Segment transforms (rest → posed world, rigid).

        Returns
        -------
        w : (N,) ndarray
            The score (fraction, ≥ 0).
        worst : (N,) int ndarray
            The segment whose cylinder gives it (-1 when nothing intrudes anywhere).

        References
        ----------
        Paper section 4.2, eq. 4.
        """
        T = np.ascontiguousarray(np.asarray(T, dtype=np.float64))
        if T.ndim == 3:
            T = T[None]
        if T.ndim != 4 or T.shape[1:] != (self.n_segments, 4, 4):
            raise HullcapError(f"self-intersection: transforms must have shape (N, {self.n_segments}, 4, 4), "
                               f"got {T.shape}")
        N = len(T)
        w = np.zeros(N)
        worst = np.full(N, -1, np.int64)
        _scores_kernel(T, self.points, self.start, self.base, self.axis, self.t_lo, self.t_hi,
                       self.radius, self.capacity, self.excluded, self.seg_centre, self.seg_radius,
                       self.cyl_centre, self.cyl_radius, self.chunk_start, self.seg_chunks, self.chunk_centre,
                       self.chunk_radius, w, worst)
        return w, worst

    def reference(self, T) -> tuple[np.ndarray, np.ndarray]:
        """:func:`scores_reference` on this detector (the kernel's twin)."""
        return scores_reference(self, T)


def scores_reference(model: SelfIntersection, T) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy eq. 4 (no sphere culling): ``(w (N,), worst (N,))`` as :meth:`SelfIntersection.scores`.

    References
    ----------
    Paper section 4.2, eq. 4.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.ndim == 3:
        T = T[None]
    N, S = len(T), model.n_segments
    R, t = T[..., :3, :3], T[..., :3, 3]
    posed = np.einsum("nmij,mj->nmi", R[:, model.labels], model.points) + t[:, model.labels]
    counts = np.zeros((N, S))
    for i in range(S):
        sel = ~model.excluded[i, model.labels]
        if not sel.any() or model.t_hi[i] < model.t_lo[i]:
            continue
        y = np.einsum("nji,nmj->nmi", R[:, i], posed[:, sel] - t[:, i, None, :])  # into i's rest frame
        v = y - model.base[i]
        ax = v @ model.axis[i]
        r2 = np.einsum("nmj,nmj->nm", v, v) - ax * ax
        inside = (ax >= model.t_lo[i]) & (ax <= model.t_hi[i]) & (r2 <= model.radius[i] ** 2)
        counts[:, i] = inside.sum(axis=1)
    frac = counts / model.capacity
    worst = np.where(counts.max(axis=1) > 0, np.argmax(frac, axis=1), -1)
    return frac.max(axis=1), worst


@njit(parallel=True, cache=True)
def _scores_kernel(T, pts, start, base, axis, t_lo, t_hi, radius, capacity, excluded,
                   seg_centre, seg_radius, cyl_centre, cyl_radius, chunk_start, seg_chunks, chunk_centre,
                   chunk_radius, w_out, worst_out):
    N = T.shape[0]
    S = start.shape[0] - 1
    for n in prange(N):
        # posed bounding-sphere centres of segments and cylinders
        sc = np.empty((S, 3))
        cc = np.empty((S, 3))
        for s in range(S):
            for a in range(3):
                sc[s, a] = (T[n, s, a, 0] * seg_centre[s, 0] + T[n, s, a, 1] * seg_centre[s, 1]
                            + T[n, s, a, 2] * seg_centre[s, 2] + T[n, s, a, 3])
                cc[s, a] = (T[n, s, a, 0] * cyl_centre[s, 0] + T[n, s, a, 1] * cyl_centre[s, 1]
                            + T[n, s, a, 2] * cyl_centre[s, 2] + T[n, s, a, 3])
        m = np.empty((3, 4))
        best = 0.0
        best_i = -1
        for i in range(S):
            if t_hi[i] < t_lo[i]:
                continue
            cnt = 0
            r2max = radius[i] * radius[i]
            for g in range(S):
                if excluded[i, g] or start[g + 1] == start[g]:
                    continue
                dx = sc[g, 0] - cc[i, 0]
                dy = sc[g, 1] - cc[i, 1]
                dz = sc[g, 2] - cc[i, 2]
                reach = seg_radius[g] + cyl_radius[i]
                if dx * dx + dy * dy + dz * dz > reach * reach:
                    continue
                # m = T_i^-1 T_g, then shifted to the cylinder base: y = m p - base_i
                for a in range(3):
                    for b in range(4):
                        acc = 0.0
                        for k in range(3):
                            acc += T[n, i, k, a] * T[n, g, k, b]
                        if b == 3:
                            for k in range(3):
                                acc -= T[n, i, k, a] * T[n, i, k, 3]
                            acc -= base[i, a]
                        m[a, b] = acc
                ux, uy, uz = axis[i, 0], axis[i, 1], axis[i, 2]
                for c in range(seg_chunks[g], seg_chunks[g + 1]):
                    x, y, z = chunk_centre[c, 0], chunk_centre[c, 1], chunk_centre[c, 2]
                    vx = m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3]
                    vy = m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3]
                    vz = m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + m[2, 3]
                    ta = vx * ux + vy * uy + vz * uz
                    rc = chunk_radius[c]
                    if ta < t_lo[i] - rc or ta > t_hi[i] + rc:
                        continue
                    rr = radius[i] + rc
                    if vx * vx + vy * vy + vz * vz - ta * ta > rr * rr:
                        continue
                    for j in range(chunk_start[c], chunk_start[c + 1]):
                        x, y, z = pts[j, 0], pts[j, 1], pts[j, 2]
                        vx = m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3]
                        vy = m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3]
                        vz = m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + m[2, 3]
                        ta = vx * ux + vy * uy + vz * uz
                        if ta < t_lo[i] or ta > t_hi[i]:
                            continue
                        if vx * vx + vy * vy + vz * vz - ta * ta <= r2max:
                            cnt += 1
            if cnt > 0:
                f = cnt / capacity[i]
                if f > best or best_i < 0:
                    best = f
                    best_i = i
        w_out[n] = best
        worst_out[n] = best_i
