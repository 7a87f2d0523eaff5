"""Pose refinement by ICP of the segmented template against the labelled target (paper section 6.3).

After the particle search, the pose is refined by registering each segment's template points to
the frame's target voxels of the same label (iterative closest points). Two variants:

- ``method="segments"`` (the paper's reading): per segment ``s``, from the search's transform
  ``T_s``, rigid ICP of its template points against the target points labelled ``s``
  (:meth:`SegmentICP.register`); then every segment's proximal joint, distal points and marker
  (a point off its bone, :meth:`hullcap.skeleton.Skeleton.markers`, so that the segment's twist
  about its bone is fitted too) moved by its registered transform (:func:`joint_targets`: each
  joint gets one estimate from each side) and the pose fitted to them by
  ``skeleton.fit_points(..., robust=False)``. Repeated ``rounds``
  times (each round from the previous fit), because the segments' independent answers disagree
  at the joints and the fit only meets them half way.
- ``method="articulated"`` (the default): the same closest-point pairs, but the pose ``chi`` itself
  is the unknown: a bounded Gauss–Newton / Levenberg–Marquardt step on all 42 DOFs per pairing,
  ``iterations`` pairings. Each segment's pairs constrain only its rigid motion ``T_s``, so the
  normal equations are assembled per segment in twist coordinates (a 6 × 6 block) and chained to
  the DOFs by the segment's twist Jacobian ``B_s`` (6 × 42, from a batched finite difference of
  ``skeleton.fk``): ``H = Σ_s B_sᵀ H_s B_s``. It converges in a few pairings where the joint fit
  of the segment variant needs several rounds (measured: docs/design-notes/track.md).

Pairs: both ways, as in symmetric ICP. Each template query point (posed) is paired with its
nearest target point of the same label, and each target query point with its nearest posed
template point; pairs longer than ``max(min_reject, reject_factor × median)`` of the segment are
dropped (mislabelled voxels, a hand against the thigh). The two-way pairing keeps a limb whose
labelled target is shorter or longer than the template segment from sliding along the bone. Every
segment contributes at most ``max_points`` query points per direction, so small segments (hands,
feet) weigh as much as the torso, as they do in the likelihood's ``D``.

Nearest points come from the likelihood's candidate grids (:class:`hullcap.spatial.grid.KnnGrid`):
the template grid of each segment in its rest frame and the frame's target grid, both already
built; with dense voxel sets these lookups are exact (:mod:`hullcap.spatial.lookup`). The rigid
solves are :func:`hullcap.rigid.kabsch` (inline in the numba kernel). Queries beyond a grid's margin get a
real but not necessarily nearest point; the pair rejection then drops them.

:func:`refine_pose` keeps the refinement only when the likelihood's ``D`` improves.
Units: metres, radians; transforms (4, 4) rigid, rest-pose template coordinates → posed world.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import njit, prange

from ..errors import HullcapError
from ..labelling import label_runs
from ..rigid import kabsch, rigid_inverse
from ..spatial.lookup import grid_nearest, nearest_of, nodes_of
from ..spatial.records import inverse_scales


__all__ = [
    "METHODS",
    "ICPResult",
    "SegmentICP",
    "joint_targets",
    "refine_pose",
    "segment_twist_jacobian",
]

METHODS = ("articulated", "segments")


@njit(parallel=True, cache=True)
def _register_kernel(T, active, A, a_start, Q, q_start, ga_rec, ga_off, ga_shape, ga_origin, ga_h,
                     gb_rec, gb_off, gb_shape, gb_origin, gb_h, iterations, reject_factor, min_reject,
                     tolerance, rms, inl, iters):
    """:meth:`SegmentICP.register_reference`'s loop for all active segments at once:
    T (S, 4, 4) updated in place; A / Q the template / target query points by
    segment (start offsets a_start / q_start); ga_* the target grids (world), gb_* the template
    grids (rest frames), as packed by the likelihood. Parallel over the segments. The pairs are
    kept as coordinate rows (3, n) and each lookup runs as two loops
    (:func:`hullcap.spatial.lookup.nodes_of`, :func:`~hullcap.spatial.lookup.nearest_of`): the
    same numbers as one :func:`~hullcap.spatial.lookup.pack_lookup` a point, faster (timings:
    docs/design-notes/geometry.md). Kabsch is written out here (numba cannot call
    :func:`hullcap.rigid.kabsch`); :meth:`SegmentICP.register_reference` calls it and is tested
    against this kernel. One kernel of 99 lines: the pairing, trimming and solve share the
    per-segment scratch arrays of one parallel iteration."""
    S = T.shape[0]
    iqa, iqb = inverse_scales(ga_shape), inverse_scales(gb_shape)
    for s in prange(S):
        if not active[s]:
            continue
        a0, a1 = a_start[s], a_start[s + 1]
        q0, q1 = q_start[s], q_start[s + 1]
        na, nq = a1 - a0, q1 - q0
        n = na + nq
        # pair j: src (rest frame) and dst (world); rows 0..na-1 template points and their
        # nearest target points, then target points and their nearest template points
        src = np.empty((3, n))
        dst = np.empty((3, n))
        d = np.empty(n)
        nmax = max(na, nq)
        w = np.empty((3, nmax))
        u = np.empty((3, nmax))
        g = np.empty(nmax, np.int64)
        for j in range(na):
            src[0, j], src[1, j], src[2, j] = A[a0 + j, 0], A[a0 + j, 1], A[a0 + j, 2]
        for j in range(nq):
            dst[0, na + j], dst[1, na + j], dst[2, na + j] = Q[q0 + j, 0], Q[q0 + j, 1], Q[q0 + j, 2]
        M = T[s].copy()
        for it in range(1, iterations + 1):
            for j in range(na):
                x, y, z = src[0, j], src[1, j], src[2, j]
                w[0, j] = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
                w[1, j] = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
                w[2, j] = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
            nodes_of(w[0], w[1], w[2], na, ga_off[s], ga_shape[s, 0], ga_shape[s, 1], ga_shape[s, 2],
                      ga_origin[s, 0], ga_origin[s, 1], ga_origin[s, 2], ga_h[s], u[0], u[1], u[2], g)
            nearest_of(ga_rec, na, u[0], u[1], u[2], g, iqa[s], ga_origin[s, 0], ga_origin[s, 1],
                        ga_origin[s, 2], ga_h[s], dst[0], dst[1], dst[2], d)
            for j in range(nq):
                # into the rest frame: Mᵀ (q − t)
                vx, vy, vz = dst[0, na + j] - M[0, 3], dst[1, na + j] - M[1, 3], dst[2, na + j] - M[2, 3]
                w[0, j] = M[0, 0] * vx + M[1, 0] * vy + M[2, 0] * vz
                w[1, j] = M[0, 1] * vx + M[1, 1] * vy + M[2, 1] * vz
                w[2, j] = M[0, 2] * vx + M[1, 2] * vy + M[2, 2] * vz
            nodes_of(w[0], w[1], w[2], nq, gb_off[s], gb_shape[s, 0], gb_shape[s, 1], gb_shape[s, 2],
                      gb_origin[s, 0], gb_origin[s, 1], gb_origin[s, 2], gb_h[s], u[0], u[1], u[2], g)
            nearest_of(gb_rec, nq, u[0], u[1], u[2], g, iqb[s], gb_origin[s, 0], gb_origin[s, 1],
                        gb_origin[s, 2], gb_h[s], src[0, na:], src[1, na:], src[2, na:], d[na:])
            tau = max(min_reject, reject_factor * np.median(d))
            m = 0
            ca = np.zeros(3)
            cb = np.zeros(3)
            ss = 0.0
            for j in range(n):
                if d[j] <= tau:
                    m += 1
                    ss += d[j] * d[j]
                    for e in range(3):
                        ca[e] += src[e, j]
                        cb[e] += dst[e, j]
            if m < 3:
                break
            ca /= m
            cb /= m
            H = np.zeros((3, 3))
            for j in range(n):
                if d[j] <= tau:
                    for e in range(3):
                        for f in range(3):
                            H[e, f] += (src[e, j] - ca[e]) * (dst[f, j] - cb[f])
            U, _, Vt = np.linalg.svd(H)
            R = Vt.T @ U.T
            if np.linalg.det(R) < 0:
                Dm = np.eye(3)
                Dm[2, 2] = -1.0
                R = Vt.T @ Dm @ U.T
            tn = cb - R @ ca
            rms[s] = np.sqrt(ss / m)
            inl[s] = m / n
            move = 0.0
            for j in range(na):
                for e in range(3):
                    v = ((R[e, 0] - M[e, 0]) * src[0, j] + (R[e, 1] - M[e, 1]) * src[1, j]
                         + (R[e, 2] - M[e, 2]) * src[2, j] + (tn[e] - M[e, 3]))
                    move = max(move, abs(v))
            M[:3, :3] = R
            M[:3, 3] = tn
            iters[s] = it
            if move < tolerance:
                break
        T[s] = M


# --------------------------------------------------------------------------- small geometry

@lru_cache(maxsize=4096)
def _spread(n: int, k: int) -> np.ndarray:
    """Indices (read-only) of at most k of n items, evenly spread (deterministic; cached: every
    ICP call asks for each segment's)."""
    out = np.arange(n) if n <= k else np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))
    out.flags.writeable = False
    return out


def segment_twist_jacobian(skeleton, chi: np.ndarray, eps: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Segment transforms ``T`` (S, 4, 4) at ``chi`` (42,) and their twist Jacobian ``B``
    (S, 6, 42): a change ``dchi`` moves segment s by the spatial twist ``(ω, v) = B[s] @ dchi``
    (``dp = ω × p + v`` for a posed point p). Central finite differences of one batched
    ``skeleton.fk`` call (85 poses)."""
    chi = np.asarray(chi, dtype=np.float64)
    n = skeleton.n_dofs
    X = np.repeat(chi[None], 2 * n + 1, axis=0)
    X[1:n + 1] += eps * np.eye(n)
    X[n + 1:] -= eps * np.eye(n)
    Tall, _ = skeleton.fk(X)
    T = Tall[0]
    dT = (Tall[1:n + 1] - Tall[n + 1:]) / (2 * eps)  # (n, S, 4, 4)
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)  # (S, 3, 3)
    W = np.einsum("ksij,sjl->ksil", dT[:, :, :3, :3], Rt)  # dR Rᵀ: skew(ω)
    om = np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                   W[..., 1, 0] - W[..., 0, 1]], axis=-1) * 0.5  # (n, S, 3)
    v = dT[:, :, :3, 3] - np.cross(om, T[None, :, :3, 3])  # dt − ω × t
    B = np.concatenate([om, v], axis=-1).transpose(1, 2, 0)  # (S, 6, n)
    return T, B


# --------------------------------------------------------------------------- the registration

@dataclass
class ICPResult:
    """What one registration did: ``T`` (S, 4, 4) final segment transforms, per segment the RMS
    pair distance ``rms`` (S,) metres (nan: not registered) and the fraction of pairs kept
    ``inliers`` (S,); ``chi`` (42,) the pose (articulated method or after the joint fit),
    ``iterations`` pairings run."""

    T: np.ndarray
    rms: np.ndarray
    inliers: np.ndarray
    chi: np.ndarray | None = None
    iterations: int = 0


class SegmentICP:
    """Per-segment closest-point registration of the take's template against a frame's target.

    tpl_points (M, 3) metres: rest-pose template points to query with (e.g. the template's
    labelled voxels), tpl_labels (M,) their segments. Settings: ``max_points`` query points per
    segment and direction, ``iterations`` pairings, ``reject_factor`` / ``min_reject`` (metres)
    for the pair rejection, ``tolerance`` (metres: stop when no query point moves more),
    ``min_points`` (fewer template or target points: the segment is left alone), ``damping``
    (the LM damping of the articulated step, relative to the diagonal).
    """

    def __init__(self, tpl_points, tpl_labels, *, n_segments: int = 15, iterations: int = 10,
                 max_points: int = 300, reject_factor: float = 2.5, min_reject: float = 0.02,
                 tolerance: float = 2e-4, min_points: int = 12, damping: float = 1e-3):
        P = np.asarray(tpl_points, dtype=np.float64).reshape(-1, 3)
        L = np.asarray(tpl_labels).astype(np.int64).reshape(-1)
        if len(L) != len(P):
            raise HullcapError(f"ICP: {len(L)} labels for {len(P)} template points")
        self.n_segments = int(n_segments)
        self.iterations, self.max_points = int(iterations), int(max_points)
        self.reject_factor, self.min_reject = float(reject_factor), float(min_reject)
        self.tolerance, self.min_points, self.damping = float(tolerance), int(min_points), float(damping)
        self.tpl_query = []
        for s in range(self.n_segments):
            a = P[L == s]
            self.tpl_query.append(a[_spread(len(a), self.max_points)])
        self._A = np.ascontiguousarray(np.concatenate(self.tpl_query) if self.tpl_query else np.zeros((0, 3)))
        self._a_start = np.concatenate([[0], np.cumsum([len(a) for a in self.tpl_query])]).astype(np.int64)

    # -- pairs
    def target_queries(self, tgt_points, tgt_labels) -> list[np.ndarray]:
        """Per segment, at most ``max_points`` of its target points, evenly spread in input order."""
        Q = np.asarray(tgt_points, dtype=np.float64).reshape(-1, 3)
        QL = np.asarray(tgt_labels).reshape(-1)
        if len(QL) != len(Q):
            raise HullcapError(f"ICP: {len(QL)} labels for {len(Q)} target points")
        # one stable sort (radix on small ints) instead of a mask per segment
        order, cut = label_runs(QL, self.n_segments)
        return [Q[order[cut[s] + _spread(int(cut[s + 1] - cut[s]), self.max_points)]] for s in range(self.n_segments)]

    def _active(self, likelihood, tq) -> list[int]:
        tg, gg = likelihood.template_grids, likelihood.target_grids
        return [s for s in range(self.n_segments)
                if tg[s] is not None and gg[s] is not None and len(self.tpl_query[s]) >= self.min_points
                and len(tq[s]) >= self.min_points]

    def _pairs(self, s: int, T: np.ndarray, likelihood, tq_s: np.ndarray):
        """Trimmed two-way pairs of segment s at its transform T: (src rest (K, 3), dst world
        (K, 3), distance (K,), kept fraction)."""
        A = self.tpl_query[s]
        b_near, d1 = grid_nearest(likelihood.target_grids[s], A, T)
        a_near, d2 = grid_nearest(likelihood.template_grids[s], tq_s, rigid_inverse(T))
        src = np.concatenate([A, a_near])
        dst = np.concatenate([b_near, tq_s])
        d = np.concatenate([d1, d2])
        tau = max(self.min_reject, self.reject_factor * float(np.median(d)))
        keep = d <= tau
        return src[keep], dst[keep], d[keep], float(keep.mean())

    # -- the two methods
    def register(self, T0: np.ndarray, likelihood, tgt_points, tgt_labels, *, queries=None) -> ICPResult:
        """Independent rigid ICP per segment from ``T0`` (S, 4, 4); ``likelihood`` after its
        ``set_target`` (its grids answer the nearest-point queries); target points (K, 3) and
        labels (K,) of the frame to query with (or ``queries``, what :meth:`target_queries` made
        of them, to reuse across calls). Returns an :class:`ICPResult` (``chi`` None).
        One numba kernel over all segments (:meth:`register_reference` is its plain twin)."""
        T0 = np.asarray(T0, dtype=np.float64)
        S = self.n_segments
        if T0.shape != (S, 4, 4):
            raise HullcapError(f"ICP: start transforms must have shape ({S}, 4, 4), got {T0.shape}")
        tq = self.target_queries(tgt_points, tgt_labels) if queries is None else queries
        active = np.zeros(S, np.bool_)
        active[self._active(likelihood, tq)] = True
        Q = np.concatenate(tq) if S else np.zeros((0, 3))
        q_start = np.concatenate([[0], np.cumsum([len(x) for x in tq])]).astype(np.int64)
        T = np.ascontiguousarray(T0.copy())
        rms = np.full(S, np.nan)
        inl = np.full(S, np.nan)
        iters = np.zeros(S, np.int64)
        ga, gb = likelihood.target_pack, likelihood.template_pack
        _register_kernel(T, active, self._A, self._a_start, np.ascontiguousarray(Q, dtype=np.float64), q_start,
                         ga.records, ga.offset, ga.shape, ga.origin, ga.spacing,
                         gb.records, gb.offset, gb.shape, gb.origin, gb.spacing,
                         self.iterations, self.reject_factor, self.min_reject, self.tolerance, rms, inl, iters)
        return ICPResult(T, rms, inl, None, int(iters.max()) if S else 0)

    def register_reference(self, T0: np.ndarray, likelihood, tgt_points, tgt_labels) -> ICPResult:
        """Independent rigid ICP per segment from ``T0`` (S, 4, 4); ``likelihood`` after its
        ``set_target`` (its grids answer the nearest-point queries); target points (K, 3) and
        labels (K,) of the frame to query with. Returns an :class:`ICPResult` (``chi`` None).
        Plain numpy/Python: the reference :meth:`register` (one numba kernel) is tested against."""
        T0 = np.asarray(T0, dtype=np.float64)
        S = self.n_segments
        if T0.shape != (S, 4, 4):
            raise HullcapError(f"ICP: start transforms must have shape ({S}, 4, 4), got {T0.shape}")
        tq = self.target_queries(tgt_points, tgt_labels)
        T = T0.copy()
        rms = np.full(S, np.nan)
        inl = np.full(S, np.nan)
        it_max = 0
        for s in self._active(likelihood, tq):
            A = self.tpl_query[s]
            for it in range(1, self.iterations + 1):
                src, dst, d, frac = self._pairs(s, T[s], likelihood, tq[s])
                if len(src) < 3:
                    break
                Tn = kabsch(src, dst)
                rms[s], inl[s] = float(np.sqrt(np.mean(d ** 2))), frac
                move = np.abs(A @ (Tn[:3, :3] - T[s, :3, :3]).T + (Tn[:3, 3] - T[s, :3, 3])).max()
                T[s] = Tn
                it_max = max(it_max, it)
                if move < self.tolerance:
                    break
        return ICPResult(T, rms, inl, None, it_max)

    def register_articulated(self, skeleton, chi0: np.ndarray, likelihood, tgt_points, tgt_labels) -> ICPResult:
        """ICP over the pose: ``iterations`` pairings from ``chi0`` (42,), each followed by one
        bounded Levenberg–Marquardt step on all DOFs (see the module docstring).
        Posing is written out as ``src @ Rᵀ + t`` (matmul), not :func:`hullcap.rigid.pose_points`
        (einsum): the two round differently."""
        chi = skeleton.clip(np.asarray(chi0, dtype=np.float64))
        S = self.n_segments
        tq = self.target_queries(tgt_points, tgt_labels)
        active = self._active(likelihood, tq)
        rms = np.full(S, np.nan)
        inl = np.full(S, np.nan)
        lo, hi = skeleton._solve_lower, skeleton._solve_upper
        lam = self.damping
        it = 0
        T = skeleton.fk(chi)[0]
        for it in range(1, self.iterations + 1):
            T, B = segment_twist_jacobian(skeleton, chi)
            H = np.zeros((skeleton.n_dofs, skeleton.n_dofs))
            g = np.zeros(skeleton.n_dofs)
            pairs = {}
            cost0 = 0.0
            for s in active:
                src, dst, d, frac = self._pairs(s, T[s], likelihood, tq[s])
                if len(src) < 3:
                    continue
                # weight: each segment's pairs as one mean, as D averages segments
                w = 1.0 / len(src)
                p = src @ T[s, :3, :3].T + T[s, :3, 3]
                r = p - dst
                rms[s], inl[s] = float(np.sqrt(np.mean(d ** 2))), frac
                pairs[s] = (src, dst, w)
                cost0 += w * float((r * r).sum())
                # twist block: dp = ω × p + v = −[p]× ω + v
                Hs = np.zeros((6, 6))
                sx = p.sum(0)
                # Σ [p]×ᵀ[p]× = Σ (|p|² I − p pᵀ)
                Hs[:3, :3] = np.eye(3) * float((p * p).sum()) - p.T @ p
                Hs[:3, 3:] = _skew(sx)  # Σ [p]×ᵀ I = −Σ [p]× = [Σ p]×ᵀ ... sign below
                Hs[3:, :3] = Hs[:3, 3:].T
                Hs[3:, 3:] = np.eye(3) * len(p)
                gs = np.concatenate([np.cross(p, r).sum(0), r.sum(0)])
                H += w * (B[s].T @ Hs @ B[s])
                g += w * (B[s].T @ gs)
            if not pairs:
                break
            # LM step with the bounds: a few damping tries against the same pairs
            diag = np.maximum(np.diag(H), 1e-12)
            improved = False
            for _ in range(8):
                A = H + lam * np.diag(diag) + 1e-12 * np.eye(len(g))
                step = np.linalg.solve(A, -g)
                cand = skeleton.clip(np.clip(chi + step, lo, hi))
                Tc = skeleton.fk(cand)[0]
                cost = sum(w * float(((src @ Tc[s, :3, :3].T + Tc[s, :3, 3] - dst) ** 2).sum())
                           for s, (src, dst, w) in pairs.items())
                if cost < cost0:
                    improved = True
                    lam = max(lam / 3.0, 1e-7)
                    break
                lam *= 4.0
            if not improved:
                break
            move = float(np.abs(skeleton.points(cand) - skeleton.points(chi)).max())
            chi = cand
            T = Tc
            if move < self.tolerance:
                break
        return ICPResult(T, rms, inl, chi, it)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def joint_targets(skeleton, T: np.ndarray, segments=None, markers: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Named points placed by per-segment transforms ``T`` (S, 4, 4): for each segment (or the
    given ones) its proximal joint and distal points (children's joints, or its end point), moved
    by its own transform, and with ``markers`` its marker (:meth:`hullcap.skeleton.Skeleton.markers`:
    the segment's twist about its bone, which none of its joints shows). Returns
    ``(targets (P, 3), point_idx (P,))`` for ``skeleton.fit_points`` (markers: its quick path);
    a joint appears once per segment that touches it. Posing is written out as ``p @ Rᵀ + t``
    (matmul), not :func:`hullcap.rigid.pose_points` (einsum): the two round differently."""
    wanted = set(range(len(skeleton.segment_names)) if segments is None else segments)
    X, idx = [], []
    rest = skeleton.rest_points
    for s, pts in enumerate(skeleton.segment_point_index):
        if s not in wanted:
            continue
        X.append(rest[pts] @ T[s, :3, :3].T + T[s, :3, 3])
        idx.append(pts)
        if markers:
            X.append((T[s, :3, :3] @ skeleton.marker_rest[s] + T[s, :3, 3])[None])
            idx.append(np.array([len(skeleton.point_names) + s], np.int64))
    if not X:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(X), np.concatenate(idx)


def refine_pose(skeleton, chi, icp: SegmentICP, likelihood, tgt_points, tgt_labels, *,
                method: str = "articulated", D0: float | None = None, rounds: int = 3,
                max_iter: int = 30):
    """The search's pose ``chi`` (42,) refined by ICP (see the module docstring).

    icp: a :class:`SegmentICP` for the take's template; likelihood: a
    :class:`hullcap.track.likelihood.Likelihood` after ``set_target`` (its grids answer the
    nearest-point queries, its ``D`` decides whether the refinement is kept); tgt_points (K, 3),
    tgt_labels (K,): the frame's labelled target voxels to query with; method: "articulated" or
    "segments"; D0: ``D`` of ``chi`` (None: evaluated); rounds: ICP + joint-fit repetitions of
    the "segments" method (the best D of them is kept). Returns ``(chi (42,), D, Dst (S,),
    info)``, ``info = {"accepted": bool, "D_before": m, "D_after": m, "icp_rms": (S,) m}``.
    """
    if method not in METHODS:
        raise HullcapError(f"ICP: method {method!r} is not one of {METHODS}")
    chi = np.asarray(chi, dtype=np.float64)
    if D0 is None:
        D, Dst = likelihood(skeleton.fk(chi)[0][None])
        D0, Dst0 = float(D[0]), Dst[0]
    else:
        Dst0 = None
    best = [chi, float(D0), Dst0]
    rms = np.full(len(skeleton.segment_names), np.nan)
    accepted = False
    cands = []
    if method == "articulated":
        res = icp.register_articulated(skeleton, chi, likelihood, tgt_points, tgt_labels)
        cands.append(res.chi)
        rms = res.rms
    else:
        cur = chi
        tq = icp.target_queries(tgt_points, tgt_labels)
        for _ in range(max(1, rounds)):
            res = icp.register(skeleton.fk(cur)[0], likelihood, tgt_points, tgt_labels, queries=tq)
            rms = res.rms
            X, idx = joint_targets(skeleton, res.T, markers=True)
            cur = skeleton.fit_points(X, idx, chi0=cur, robust=False, max_iter=max_iter)
            cands.append(cur)
    if cands:
        Dc, Dstc = likelihood(skeleton.fk(np.array(cands))[0])
        k = int(np.argmin(Dc))
        if float(Dc[k]) < best[1]:
            best = [cands[k], float(Dc[k]), Dstc[k]]
            accepted = True
    if best[2] is None:
        best[2] = likelihood(skeleton.fk(chi)[0][None])[1][0]
    return best[0], best[1], best[2], {"accepted": accepted, "D_before": float(D0),
                                       "D_after": best[1], "icp_rms": rms}
