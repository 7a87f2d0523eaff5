"""Numba kernels of the skeleton: forward kinematics, clipping, the Levenberg–Marquardt point fit.

Their numpy twins are :meth:`Skeleton.fk_reference <hullcap.skeleton.Skeleton.fk_reference>` and
:meth:`Skeleton.clip_reference <hullcap.skeleton.Skeleton.clip_reference>` (tests compare them bit
for bit or to rounding); the fit's reference solver is scipy's ``least_squares``
(:meth:`Skeleton.fit_points <hullcap.skeleton.Skeleton.fit_points>`, ``solver="scipy"``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["clip_kernel", "fk_axes_kernel", "fk_kernel", "lm_kernel"]


@njit(cache=True)
def _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               R, t, W, Q, want_axes):
    """One pose: segment rotations R (S, 3, 3) and translations t (S, 3); with want_axes, each
    rotational DOF's world axis W (K, 3) and pivot Q (K, 3) after the transforms before it.
    The running transform lives in scalars (registers), not arrays: faster."""
    for oi in range(order.shape[0]):
        s = order[oi]
        p = parents[s]
        # start from the parent's transform (the root: the global translation)
        if p < 0:
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
            b0, b1, b2 = chi[0], chi[1], chi[2]
        else:
            a00, a01, a02 = R[p, 0, 0], R[p, 0, 1], R[p, 0, 2]
            a10, a11, a12 = R[p, 1, 0], R[p, 1, 1], R[p, 1, 2]
            a20, a21, a22 = R[p, 2, 0], R[p, 2, 1], R[p, 2, 2]
            b0, b1, b2 = t[p, 0], t[p, 1], t[p, 2]
        for k in range(seg_start[s], seg_start[s] + seg_count[s]):
            w0 = k_axes[k, 0]
            w1 = k_axes[k, 1]
            w2 = k_axes[k, 2]
            J0 = k_pivot[k, 0]
            J1 = k_pivot[k, 1]
            J2 = k_pivot[k, 2]
            if want_axes:
                W[k, 0] = a00 * w0 + a01 * w1 + a02 * w2
                W[k, 1] = a10 * w0 + a11 * w1 + a12 * w2
                W[k, 2] = a20 * w0 + a21 * w1 + a22 * w2
                Q[k, 0] = a00 * J0 + a01 * J1 + a02 * J2 + b0
                Q[k, 1] = a10 * J0 + a11 * J1 + a12 * J2 + b1
                Q[k, 2] = a20 * J0 + a21 * J1 + a22 * J2 + b2
            th = chi[rot_col[k]]
            c = np.cos(th)
            sn = np.sin(th)
            v = 1.0 - c
            # Rodrigues: exp(w^ th) = c I + sn w^ + v w w^T
            d00 = c + w0 * w0 * v
            d01 = w0 * w1 * v - w2 * sn
            d02 = w0 * w2 * v + w1 * sn
            d10 = w1 * w0 * v + w2 * sn
            d11 = c + w1 * w1 * v
            d12 = w1 * w2 * v - w0 * sn
            d20 = w2 * w0 * v - w1 * sn
            d21 = w2 * w1 * v + w0 * sn
            d22 = c + w2 * w2 * v
            # twist translation (I - D) J, composed: b <- A (J - D J) + b; A <- A D
            e0 = J0 - (d00 * J0 + d01 * J1 + d02 * J2)
            e1 = J1 - (d10 * J0 + d11 * J1 + d12 * J2)
            e2 = J2 - (d20 * J0 + d21 * J1 + d22 * J2)
            b0 += a00 * e0 + a01 * e1 + a02 * e2
            b1 += a10 * e0 + a11 * e1 + a12 * e2
            b2 += a20 * e0 + a21 * e1 + a22 * e2
            n00 = a00 * d00 + a01 * d10 + a02 * d20
            n01 = a00 * d01 + a01 * d11 + a02 * d21
            n02 = a00 * d02 + a01 * d12 + a02 * d22
            n10 = a10 * d00 + a11 * d10 + a12 * d20
            n11 = a10 * d01 + a11 * d11 + a12 * d21
            n12 = a10 * d02 + a11 * d12 + a12 * d22
            n20 = a20 * d00 + a21 * d10 + a22 * d20
            n21 = a20 * d01 + a21 * d11 + a22 * d21
            n22 = a20 * d02 + a21 * d12 + a22 * d22
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
        R[s, 0, 0], R[s, 0, 1], R[s, 0, 2] = a00, a01, a02
        R[s, 1, 0], R[s, 1, 1], R[s, 1, 2] = a10, a11, a12
        R[s, 2, 0], R[s, 2, 1], R[s, 2, 2] = a20, a21, a22
        t[s, 0], t[s, 1], t[s, 2] = b0, b1, b2


@njit(cache=True)
def clip_kernel(chi, periodic, lower, upper, out):
    """:meth:`Skeleton.clip_reference` of chi (N, D): the same float operations, so the same bits."""
    for n in range(chi.shape[0]):
        for c in range(chi.shape[1]):
            v = chi[n, c]
            lo, hi = lower[c], upper[c]
            if periodic[c] and (v < lo or v > hi):
                v = (v + np.pi) % (2 * np.pi) - np.pi
            if v < lo:  # np.clip: NaN stays NaN
                v = lo
            elif v > hi:
                v = hi
            out[n, c] = v


@njit(cache=True)
def fk_kernel(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, T, P):
    N = chi.shape[0]
    S = parents.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    W = np.empty((1, 3))
    for n in range(N):
        _chain_one(chi[n], rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                   R, t, W, W, False)
        for s in range(S):
            for i in range(3):
                for j in range(3):
                    T[n, s, i, j] = R[s, i, j]
                T[n, s, i, 3] = t[s, i]
                T[n, s, 3, i] = 0.0
            T[n, s, 3, 3] = 1.0
        for q in range(point_segment.shape[0]):
            s = point_segment[q]
            x = rest_points[q, 0]
            y = rest_points[q, 1]
            z = rest_points[q, 2]
            for i in range(3):
                P[n, q, i] = R[s, i, 0] * x + R[s, i, 1] * y + R[s, i, 2] * z + t[s, i]


@njit(cache=True)
def fk_axes_kernel(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                    point_segment, rest_points, P, W, Q):
    S = parents.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count, R, t, W, Q, True)
    for q in range(point_segment.shape[0]):
        s = point_segment[q]
        x = rest_points[q, 0]
        y = rest_points[q, 1]
        z = rest_points[q, 2]
        for i in range(3):
            P[q, i] = R[s, i, 0] * x + R[s, i, 1] * y + R[s, i, 2] * z + t[s, i]


@njit(cache=True)
def _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, point_dof_mask, r, Jac, want_jac):
    """Weighted residuals r (3P,) of chi's points idx against X; with want_jac, Jac (3P, 42)."""
    S = parents.shape[0]
    K = rot_col.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    W = np.empty((K, 3))
    Q = np.empty((K, 3))
    _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               R, t, W, Q, want_jac)
    for i in range(idx.shape[0]):
        q = idx[i]
        s = point_segment[q]
        x = rest_points[q, 0]
        y = rest_points[q, 1]
        z = rest_points[q, 2]
        p0 = R[s, 0, 0] * x + R[s, 0, 1] * y + R[s, 0, 2] * z + t[s, 0]
        p1 = R[s, 1, 0] * x + R[s, 1, 1] * y + R[s, 1, 2] * z + t[s, 1]
        p2 = R[s, 2, 0] * x + R[s, 2, 1] * y + R[s, 2, 2] * z + t[s, 2]
        w = sw[i]
        r[3 * i] = w * (p0 - X[i, 0])
        r[3 * i + 1] = w * (p1 - X[i, 1])
        r[3 * i + 2] = w * (p2 - X[i, 2])
        if want_jac:
            for c in range(Jac.shape[1]):
                Jac[3 * i, c] = 0.0
                Jac[3 * i + 1, c] = 0.0
                Jac[3 * i + 2, c] = 0.0
            Jac[3 * i, 0] = w
            Jac[3 * i + 1, 1] = w
            Jac[3 * i + 2, 2] = w
            for k in range(K):
                if point_dof_mask[q, k]:
                    c = rot_col[k]
                    v0 = p0 - Q[k, 0]
                    v1 = p1 - Q[k, 1]
                    v2 = p2 - Q[k, 2]
                    Jac[3 * i, c] = w * (W[k, 1] * v2 - W[k, 2] * v1)
                    Jac[3 * i + 1, c] = w * (W[k, 2] * v0 - W[k, 0] * v2)
                    Jac[3 * i + 2, c] = w * (W[k, 0] * v1 - W[k, 1] * v0)


@njit(cache=True)
def lm_kernel(chi, free, idx, X, sw, lower, upper, max_iter, rot_col, k_axes, k_pivot, order,
               parents, seg_start, seg_count, point_segment, rest_points, point_dof_mask):
    """Projected Levenberg–Marquardt over the free columns of chi (updated in place).

    Columns at a bound whose gradient pushes outward are held (an active set, refreshed every
    iteration); trial steps are clipped to the box. Marquardt damping λ·diag(JᵀJ) (plus a tiny
    absolute term for columns no target depends on). Returns (cost ½‖r‖², evaluations).
    """
    m = chi.shape[0]
    n = 3 * idx.shape[0]
    r = np.empty(n)
    r2 = np.empty(n)
    Jac = np.empty((n, m))
    cand = chi.copy()
    _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, point_dof_mask, r, Jac, True)
    nev = 1
    cost = 0.5 * np.dot(r, r)
    lam = 1e-3
    act = np.empty(m, dtype=np.int64)
    for it in range(max_iter):
        if cost < 1e-24:
            break
        g = Jac.T @ r
        na = 0
        for c in range(m):
            if not free[c]:
                continue
            if chi[c] <= lower[c] and g[c] > 0.0:
                continue
            if chi[c] >= upper[c] and g[c] < 0.0:
                continue
            act[na] = c
            na += 1
        if na == 0:
            break
        Ja = np.empty((n, na))
        ga = np.empty(na)
        gmax = 0.0
        for j in range(na):
            ga[j] = g[act[j]]
            gmax = max(gmax, abs(ga[j]))
            for i in range(n):
                Ja[i, j] = Jac[i, act[j]]
        if gmax < 1e-14:
            break
        H = Ja.T @ Ja
        accepted = False
        while lam < 1e12:
            A = H.copy()
            for j in range(na):
                A[j, j] += lam * H[j, j] + 1e-12
            d = np.linalg.solve(A, -ga)
            step = 0.0
            for c in range(m):
                cand[c] = chi[c]
            for j in range(na):
                c = act[j]
                v = chi[c] + d[j]
                if v < lower[c]:
                    v = lower[c]
                elif v > upper[c]:
                    v = upper[c]
                step = max(step, abs(v - chi[c]))
                cand[c] = v
            _residuals(cand, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start,
                       seg_count, point_segment, rest_points, point_dof_mask, r2, Jac, False)
            nev += 1
            c2 = 0.5 * np.dot(r2, r2)
            if c2 < cost:
                accepted = True
                break
            if step < 1e-13:
                break
            lam *= 4.0
        if not accepted:
            break
        gain = cost - c2
        for c in range(m):
            chi[c] = cand[c]
        cost = c2
        lam = max(lam / 3.0, 1e-12)
        _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                   point_segment, rest_points, point_dof_mask, r, Jac, True)
        if gain <= 1e-12 * cost or step < 1e-12:
            break
    return cost, nev
