"""Refinement: the two-sided chamfer between the model sample and the hull, minimized by
Levenberg–Marquardt over the 42 DOFs and a global scale (with the joint limits as bounds), and
the per-arm restarts.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .body import BodyModel
from .hull import HullField

#: The global scale's bounds when the subject's height is read from the hull: the hull's extent
#: is the subject's height only when standing upright, within about this much.
SCALE_RANGE = (0.7, 1.3)


@njit(cache=True)
def normal_equations(J, r):
    """``(J^T J, J^T r)`` for ``J`` (n, m), ``r`` (n,): a single-threaded kernel that skips the
    Jacobian's many zeros (a point depends only on the DOFs above its segment); faster than
    multi-threaded BLAS on a busy machine (docs/design-notes/template.md)."""
    n, m = J.shape
    A = np.zeros((m, m))
    g = np.zeros(m)
    for k in range(n):
        rk = r[k]
        for i in range(m):
            a = J[k, i]
            if a == 0.0:
                continue
            g[i] += a * rk
            for j in range(i, m):
                A[i, j] += a * J[k, j]
    for i in range(m):
        for j in range(i):
            A[i, j] = A[j, i]
    return A, g


def normal_equations_reference(J, r):
    """Plain numpy twin of :func:`normal_equations` (the reference in tests)."""
    return J.T @ J, J.T @ r


def refine(model: BodyModel, q0: np.ndarray, field: HullField, hull_pts: np.ndarray, *,
            targets=None, w_target: float = 0.2, iters: int = 25, cap: float = 0.12,
            prior: float = 0.02, free: np.ndarray | None = None, scale: tuple = SCALE_RANGE,
            w_hull: float = 1.0):
    """Damped Gauss–Newton (Levenberg–Marquardt, bounds by projection) on

    ``mean_i D(y_i)^2 + w_hull^2 mean_j min(|x_j - y_c(j)|, cap)^2 + w_target^2 sum_k w_k
    |P_k - X_k|^2 + prior^2 |θ - θ0|^2``: model points ``y`` outside the hull, hull points ``x``
    far from their nearest model point, named points ``P`` far from their targets ``(idx, X,
    w)``. ``free``: (43,) bool, the parameters to move (default all); ``scale``: the global
    scale's bounds; ``w_hull``: the hull side's weight (below 1: less pull from the hull's
    phantom volume, see :data:`hullcap.autofit.fit.POLISH_HULL_WEIGHT`). Returns ``(q, cost)``.
    """
    # scipy's tree on one thread: these trees are small and rebuilt every step, where
    # pykdtree's OpenMP threads cost more than they give on a busy machine
    from scipy.spatial import cKDTree

    skel = model.skel
    lo = np.r_[skel.lower, scale[0]]
    hi = np.r_[skel.upper, scale[1]]
    na, nb = len(model.p), len(hull_pts)
    wa, wb = np.sqrt(1.0 / na), w_hull * np.sqrt(1.0 / nb)
    x = np.ascontiguousarray(hull_pts)
    cols = np.flatnonzero(np.ones(43, bool) if free is None else free)
    if targets is not None:
        t_idx, t_X, t_w = targets
        t_sw = w_target * np.sqrt(np.asarray(t_w, float))[:, None]

    def cost_of(q):
        y, y0 = model.pose(q)
        da, ga = field(y)
        dist, nn = cKDTree(y).query(x, k=1, workers=1)
        dist = np.minimum(dist, cap)
        pr = prior * (q[3:42] - q0[3:42])
        c = wa ** 2 * float(da @ da) + wb ** 2 * float(dist @ dist) + float(pr @ pr)
        if targets is not None:
            rt = (model.points(q)[t_idx] - t_X) * t_sw
            c += float(np.sum(rt * rt))
        return c, (y, y0, da, ga, nn.astype(np.int64))

    q = np.clip(q0.copy(), lo, hi)
    cost, st = cost_of(q)
    mu = 1e-3
    n = len(cols)
    for _ in range(iters):
        y, y0, da, ga, nn = st
        J = model.jacobian(q, y0, cols)
        Ja = np.einsum("nk,nkq->nq", ga, J) * wa
        ra = da * wa
        res_b = y[nn] - x
        keep = np.linalg.norm(res_b, axis=1) < cap
        Jb = (J[nn[keep]] * wb).reshape(-1, n)
        rb = (res_b[keep] * wb).reshape(-1)
        A, g = normal_equations(np.ascontiguousarray(np.vstack([Ja, Jb])), np.r_[ra, rb])
        rot = (cols >= 3) & (cols < 42)
        A[rot, rot] += prior ** 2
        g[rot] += prior ** 2 * (q[cols[rot]] - q0[cols[rot]])
        if targets is not None:
            Pq, JP = model.points_jacobian(q)
            Jt = (JP[t_idx][:, :, cols] * t_sw[:, :, None]).reshape(-1, n)
            rt = ((Pq[t_idx] - t_X) * t_sw).reshape(-1)
            At, gt = normal_equations(np.ascontiguousarray(Jt), rt)
            A += At
            g += gt
        improved = False
        for _ in range(6):
            H = A + mu * (np.diag(np.diag(A)) + 1e-9 * np.eye(n))
            step = -np.linalg.solve(H, g)
            qn = q.copy()
            qn[cols] += step
            qn = np.clip(qn, lo, hi)
            cn, stn = cost_of(qn)
            if cn < cost:
                q, cost, st = qn, cn, stn
                mu = max(mu / 3.0, 1e-6)
                improved = True
                break
            mu *= 4.0
        if not improved or np.max(np.abs(step)) < 1e-5:
            break
    return q, cost


def data_cost(model, q, field, hull_pts, scale: tuple = SCALE_RANGE, **chamfer) -> float:
    """The two-sided chamfer of :func:`refine` at ``q``, without the prior or targets
    (``chamfer``: its ``w_hull`` and ``cap``, default :func:`refine`'s)."""
    return refine(model, q, field, hull_pts, iters=0, prior=0.0, scale=scale, **chamfer)[1]


def arm_restarts(model: BodyModel, q: np.ndarray, field: HullField, hull_pts: np.ndarray,
                  rng: np.random.Generator, targets_for, arm_tip: dict, n_starts: int,
                  scale: tuple = SCALE_RANGE, **chamfer):
    """Arms fall into local minima most (a hand on the body leaves no tip; a forearm in front
    of the chest gives a short path): per arm, refit its DOFs from the other reading of its tip
    (hand <-> elbow) and from ``n_starts`` random in-limit starts, keep the lowest data cost,
    then polish everything; ``scale``: the global scale's bounds, ``chamfer``: the cost's
    ``w_hull`` and ``cap`` (:func:`refine`)."""
    skel = model.skel
    best_cost = data_cost(model, q, field, hull_pts, scale, **chamfer)
    for side in ("left", "right"):
        segs = [skel.segment_index[f"{side}_{n}"] for n in ("upper_arm", "forearm", "hand")]
        cols = np.concatenate([skel.segment_dofs(sg) for sg in segs])
        free = np.zeros(43, bool)
        free[cols] = True
        cands = []
        t = arm_tip.get(side)
        if t is not None:
            idx, X, w, _ = targets_for(frozenset([t]))
            sel = np.isin(idx, [skel.point_index[f"{side}_{n}"] for n in ("elbow", "wrist", "hand_end")])
            if sel.any():
                qa, _ = refine(model, q, field, hull_pts, targets=(idx[sel], X[sel], w[sel]),
                                free=free, iters=15, scale=scale, **chamfer)
                cands.append(qa)
        lo = np.maximum(skel.lower[cols], np.radians(-100.0))
        hi = np.minimum(skel.upper[cols], np.radians(100.0))
        for _ in range(n_starts):
            qr = q.copy()
            qr[cols] = rng.uniform(lo, hi)
            cands.append(qr)
        for qc in cands:
            qc, _ = refine(model, qc, field, hull_pts, free=free, iters=15, prior=0.0, scale=scale, **chamfer)
            c = data_cost(model, qc, field, hull_pts, scale, **chamfer)
            if c < best_cost:
                q, best_cost = qc, c
    return refine(model, q, field, hull_pts, scale=scale, **chamfer)


#: The chains :func:`chain_restarts` perturbs (segments whose rotation DOFs are perturbed); every
#: DOF is refined from each perturbed start, so that what hangs below the chain follows it.
CHAINS = (("upper_torso",), ("head",), ("lower_torso",))


def chain_restarts(model: BodyModel, q: np.ndarray, field: HullField, hull_pts: np.ndarray,
                   rng: np.random.Generator, n_starts: int, scale: tuple = SCALE_RANGE,
                   spread: float = np.radians(15.0), iters: int = 20, **chamfer):
    """Basin hopping over the trunk and head (:data:`CHAINS`): ``n_starts`` times per chain, its
    rotation DOFs perturbed by a normal of ``spread`` rad about the current fit (within the
    limits), all DOFs refined, kept when the chamfer (:func:`data_cost`) drops. Why: a torso
    rolled a few degrees with the head tilted back against it is a minimum of its own."""
    skel = model.skel
    best = data_cost(model, q, field, hull_pts, scale, **chamfer)
    for segs in CHAINS:
        cols = np.concatenate([skel.segment_dofs(skel.segment_index[s]) for s in segs])
        cols = cols[cols >= 3]
        for _ in range(n_starts):
            qc = q.copy()
            qc[cols] = np.clip(q[cols] + rng.normal(0.0, spread, len(cols)), skel.lower[cols], skel.upper[cols])
            qc, c = refine(model, qc, field, hull_pts, iters=iters, prior=0.0, scale=scale, **chamfer)
            if c < best:
                q, best = qc, c
    return q, best
