"""Triangle setup in fixed point, and clipping against the near plane and the guard band.

:func:`tri_setup` gives the screen triangle of a face (or says it needs clipping);
:func:`clip_kernel` clips those faces (Sutherland–Hodgman, canonical edge order so clipped
neighbours stay watertight) and fans the polygons into extra triangles.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .project import project_nb


# =============================================================================== triangle setup
@njit(cache=True, inline="always")
def snap(x):
    return np.int64(np.floor(x * 256.0 + 0.5))


@njit(cache=True, inline="always")
def bbox(x0, x1, x2, y0, y1, y2, H, W):
    """Pixel-centre bounding box (inclusive) clipped to the image; empty when xmin > xmax or ymin > ymax."""
    mnx = min(x0, min(x1, x2))
    mxx = max(x0, max(x1, x2))
    mny = min(y0, min(y1, y2))
    mxy = max(y0, max(y1, y2))
    xmin = max(-((-mnx) >> 8), 0)  # ceil(mnx / 256)
    xmax = min(mxx >> 8, W - 1)
    ymin = max(-((-mny) >> 8), 0)
    ymax = min(mxy >> 8, H - 1)
    return xmin, xmax, ymin, ymax


@njit(cache=True, inline="always")
def tri_setup(faces, f, P, c, H, W):
    """Screen setup of face ``f`` in camera ``c``.

    Returns ``(status, swapped, x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, iz0, iz1, iz2)``:
    status 1 = draw (fixed-point vertices, counter-clockwise, i.e. v1 and v2 swapped when
    ``swapped``; bbox; 1/z per vertex in the same order), 0 = nothing to draw, 3 = needs clipping.
    """
    a = faces[f, 0]
    b = faces[f, 1]
    e = faces[f, 2]
    ia = P[c, a, 2]
    ib = P[c, b, 2]
    ie = P[c, e, 2]
    if ia < 0.0 or ib < 0.0 or ie < 0.0:
        st = 0 if (ia < 0.0 and ib < 0.0 and ie < 0.0) else 3
        return st, False, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0
    ua = P[c, a, 0]
    ub = P[c, b, 0]
    ue = P[c, e, 0]
    va = P[c, a, 1]
    vb = P[c, b, 1]
    ve = P[c, e, 1]
    # off the image on one side: nothing to draw, even before any clipping
    if (max(ua, max(ub, ue)) < -0.5 or min(ua, min(ub, ue)) > W - 0.5
            or max(va, max(vb, ve)) < -0.5 or min(va, min(vb, ve)) > H - 0.5):
        return 0, False, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0
    g = 2097152.0  # GUARD_TEST
    if abs(ua) > g or abs(ub) > g or abs(ue) > g or abs(va) > g or abs(vb) > g or abs(ve) > g:
        return 3, False, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0
    x0 = snap(ua)
    x1 = snap(ub)
    x2 = snap(ue)
    y0 = snap(va)
    y1 = snap(vb)
    y2 = snap(ve)
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    xmin, xmax, ymin, ymax = bbox(x0, x1, x2, y0, y1, y2, H, W)
    if area == 0 or xmin > xmax or ymin > ymax:
        return 0, False, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0
    if area < 0:  # counter-clockwise in (u, v-down) makes the edge functions positive inside
        return 1, True, x0, x2, x1, y0, y2, y1, xmin, xmax, ymin, ymax, ia, ie, ib
    return 1, False, x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, ia, ib, ie


@njit(cache=True, inline="always")
def _lex_less(P, Q, n):
    for k in range(n):
        if P[k] < Q[k]:
            return True
        if P[k] > Q[k]:
            return False
    return False


@njit(cache=True)
def clip_poly(src, n, dst, axis, sign, level, npos):
    """Sutherland–Hodgman against ``sign * (p[axis] - level) >= 0``; rows of src are vertex records.

    Intersections use the edge's endpoints in lexicographic order of their first ``npos`` columns
    (the position), so an edge shared by two faces gives the same point in both. Returns the new
    vertex count (≤ n + 1).
    """
    m = 0
    for k in range(n):
        P = src[k]
        Q = src[(k + 1) % n]
        dP = sign * (P[axis] - level)
        dQ = sign * (Q[axis] - level)
        if dP >= 0.0:
            dst[m, :] = P
            m += 1
        if (dP >= 0.0) != (dQ >= 0.0):
            if _lex_less(Q, P, npos):
                A = Q
                B = P
                dA = dQ
                dB = dP
            else:
                A = P
                B = Q
                dA = dP
                dB = dQ
            tt = dA / (dA - dB)
            for col in range(src.shape[1]):
                dst[m, col] = A[col] + tt * (B[col] - A[col])
            dst[m, axis] = level
            m += 1
    return m


@njit(cache=True)
def _clip_capacity(faces, P, clip_cams, sizes):
    """Room for the extra triangles: 6 per face that needs clipping in a scanned camera."""
    C = sizes.shape[0]
    F = faces.shape[0]
    cap = 0
    for c in range(C):
        if clip_cams[c]:
            for f in range(F):
                if tri_setup(faces, f, P, c, sizes[c, 0], sizes[c, 1])[0] == 3:
                    cap += 6
    return cap


@njit(cache=True)
def _clip_face(V, faces, f, R, t, K, d, r2max, hd, near, p3a, p3b, p2a, p2b):
    """Face ``f`` clipped against the near plane in camera space, projected, then clipped against
    the guard band; the polygon is left in ``p2a`` (rows u, v, 1/z, b0/z, b1/z, b2/z). Returns its
    vertex count (< 3: nothing to draw)."""
    g = 1048576.0  # GUARD
    for k in range(3):
        vi = faces[f, k]
        X = V[vi, 0]
        Y = V[vi, 1]
        Zw = V[vi, 2]
        p3a[k, 0] = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Zw + t[0]
        p3a[k, 1] = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Zw + t[1]
        p3a[k, 2] = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Zw + t[2]
        p3a[k, 3] = 0.0
        p3a[k, 4] = 0.0
        p3a[k, 5] = 0.0
        p3a[k, 3 + k] = 1.0
    n = clip_poly(p3a, 3, p3b, 2, 1.0, near, 3)
    if n < 3:
        return n
    for k in range(n):
        zc = p3b[k, 2]
        u, v = project_nb(p3b[k, 0], p3b[k, 1], zc, K, d, r2max, hd)
        iz = 1.0 / zc
        p2a[k, 0] = u
        p2a[k, 1] = v
        p2a[k, 2] = iz
        p2a[k, 3] = p3b[k, 3] * iz
        p2a[k, 4] = p3b[k, 4] * iz
        p2a[k, 5] = p3b[k, 5] * iz
    n = clip_poly(p2a, n, p2b, 0, 1.0, -g, 2)
    n = clip_poly(p2b, n, p2a, 0, -1.0, g, 2)
    n = clip_poly(p2a, n, p2b, 1, 1.0, -g, 2)
    n = clip_poly(p2b, n, p2a, 1, -1.0, g, 2)
    return n


@njit(cache=True)
def _emit_fan(p2a, n, f, H, W, eX, eY, ebb, eIZ, eBZ, eface, E):
    """The clipped polygon ``p2a[:n]`` of face ``f`` fanned into triangles from its first vertex,
    stored from row ``E`` on (counter-clockwise; zero-area and off-image ones dropped). Returns the
    next free row."""
    for k in range(1, n - 1):
        i0 = 0
        i1 = k
        i2 = k + 1
        x0 = snap(p2a[i0, 0])
        x1 = snap(p2a[i1, 0])
        x2 = snap(p2a[i2, 0])
        y0 = snap(p2a[i0, 1])
        y1 = snap(p2a[i1, 1])
        y2 = snap(p2a[i2, 1])
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        if area == 0:
            continue
        if area < 0:
            x1, x2 = x2, x1
            y1, y2 = y2, y1
            i1, i2 = i2, i1
        xmin, xmax, ymin, ymax = bbox(x0, x1, x2, y0, y1, y2, H, W)
        if xmin > xmax or ymin > ymax:
            continue
        eX[E, 0] = x0
        eX[E, 1] = x1
        eX[E, 2] = x2
        eY[E, 0] = y0
        eY[E, 1] = y1
        eY[E, 2] = y2
        ebb[E, 0] = xmin
        ebb[E, 1] = xmax
        ebb[E, 2] = ymin
        ebb[E, 3] = ymax
        ii = (i0, i1, i2)
        for r in range(3):
            eIZ[E, r] = p2a[ii[r], 2]
            for col in range(3):
                eBZ[E, r, col] = p2a[ii[r], 3 + col]
        eface[E] = f
        E += 1
    return E


@njit(cache=True, nogil=True)
def clip_kernel(V, faces, P, clip_cams, Rs, ts, Ks, ds, rmax2, has_dist, sizes, near):
    """Faces that cross the near plane or the guard band, clipped and fanned into triangles.

    Only cameras with ``clip_cams[c]`` are scanned. Returns per extra triangle: fixed-point X, Y
    (E, 3) int32 (counter-clockwise), bbox (E, 4) int32, 1/z (E, 3), barycentric/z with respect to the
    source face (E, 3, 3), source face (E,); and per-camera offsets (C + 1,), in drawing order.
    """
    C = Rs.shape[0]
    F = faces.shape[0]
    cap = _clip_capacity(faces, P, clip_cams, sizes)
    eX = np.empty((cap, 3), dtype=np.int32)
    eY = np.empty((cap, 3), dtype=np.int32)
    ebb = np.empty((cap, 4), dtype=np.int32)
    eIZ = np.empty((cap, 3))
    eBZ = np.empty((cap, 3, 3))
    eface = np.empty(cap, dtype=np.int64)
    eoff = np.zeros(C + 1, dtype=np.int64)
    p3a = np.zeros((4, 6))  # x, y, z (camera), b0, b1, b2
    p3b = np.zeros((4, 6))
    p2a = np.zeros((10, 6))  # u, v, 1/z, b0/z, b1/z, b2/z
    p2b = np.zeros((10, 6))
    E = 0
    for c in range(C):
        eoff[c] = E
        if not clip_cams[c]:
            continue
        H = sizes[c, 0]
        W = sizes[c, 1]
        for f in range(F):
            if tri_setup(faces, f, P, c, H, W)[0] != 3:
                continue
            n = _clip_face(V, faces, f, Rs[c], ts[c], Ks[c], ds[c], rmax2[c], has_dist[c], near,
                           p3a, p3b, p2a, p2b)
            if n < 3:
                continue
            E = _emit_fan(p2a, n, f, H, W, eX, eY, ebb, eIZ, eBZ, eface, E)
    eoff[C] = E
    return eX[:E].copy(), eY[:E].copy(), ebb[:E].copy(), eIZ[:E].copy(), eBZ[:E].copy(), eface[:E].copy(), eoff
