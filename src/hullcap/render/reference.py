"""Plain numpy/Python twins of the renderer (slow; for tests): the same triangles, coverage and z-test.
"""

from __future__ import annotations

import numpy as np

from ..cameras import Camera
from .api import check_mesh, check_near
from .project import GUARD, GUARD_TEST, distortion_fold_radius, project_reference


# =============================================================================== numpy reference
def clip_poly_reference(poly, axis, sign, level, npos):
    out = []
    n = len(poly)
    for k in range(n):
        P, Q = poly[k], poly[(k + 1) % n]
        dP, dQ = sign * (P[axis] - level), sign * (Q[axis] - level)
        if dP >= 0.0:
            out.append(P)
        if (dP >= 0.0) != (dQ >= 0.0):
            if tuple(Q[:npos]) < tuple(P[:npos]):
                A, B, dA, dB = Q, P, dQ, dP
            else:
                A, B, dA, dB = P, Q, dP, dQ
            tt = dA / (dA - dB)
            pt = [A[col] + tt * (B[col] - A[col]) for col in range(len(A))]
            pt[axis] = level
            out.append(pt)
    return out


def _reference_triangles(vertices, faces, camera, near=0.01):
    """The screen triangles the rasterizer draws for one camera, in drawing order (numpy / Python).

    Returns a list of ``(X (3,), Y (3,), iz (3,), bz (3, 3), face)``: fixed-point int64 vertices,
    1/z per vertex and barycentric/z per vertex, counter-clockwise (positive area).
    """
    V, Fc = check_mesh(vertices, faces)
    near = check_near(near)
    R, t, K, d = camera.as_arrays()
    H, W = camera.height, camera.width
    rmax2 = distortion_fold_radius(d) ** 2 if camera.has_distortion else np.inf
    xc = R[0, 0] * V[:, 0] + R[0, 1] * V[:, 1] + R[0, 2] * V[:, 2] + t[0]
    yc = R[1, 0] * V[:, 0] + R[1, 1] * V[:, 1] + R[1, 2] * V[:, 2] + t[1]
    zc = R[2, 0] * V[:, 0] + R[2, 1] * V[:, 1] + R[2, 2] * V[:, 2] + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = project_reference(xc, yc, zc, K, d, rmax2, camera.has_distortion)

    def snap(x):
        return np.floor(np.asarray(x, dtype=np.float64) * 256.0 + 0.5).astype(np.int64)

    def emit(Xt, Yt, iz, bz, f, out):
        area = (Xt[1] - Xt[0]) * (Yt[2] - Yt[0]) - (Yt[1] - Yt[0]) * (Xt[2] - Xt[0])
        if area == 0:
            return
        if area < 0:
            order = [0, 2, 1]
            Xt, Yt, iz, bz = Xt[order], Yt[order], iz[order], bz[order]
        if (max(-((-Xt.min()) >> 8), 0) > min(Xt.max() >> 8, W - 1)
                or max(-((-Yt.min()) >> 8), 0) > min(Yt.max() >> 8, H - 1)):
            return
        out.append((Xt, Yt, iz, bz, f))

    main, extra = [], []
    for f, (a, b, e) in enumerate(Fc):
        idx = [a, b, e]
        z3 = zc[idx]
        if np.all(z3 < near):
            continue
        if np.all(z3 >= near):
            uu, vv = u[idx], v[idx]
            if uu.max() < -0.5 or uu.min() > W - 0.5 or vv.max() < -0.5 or vv.min() > H - 0.5:
                continue
            if np.abs(uu).max() <= GUARD_TEST and np.abs(vv).max() <= GUARD_TEST:
                emit(snap(uu), snap(vv), 1.0 / z3, np.eye(3) / z3[:, None], f, main)
                continue
        poly = [[xc[i], yc[i], zc[i], *np.eye(3)[k]] for k, i in enumerate(idx)]
        poly = clip_poly_reference(poly, 2, 1.0, near, 3)
        if len(poly) < 3:
            continue
        p2 = []
        for P in poly:
            pu, pv = project_reference(np.array([P[0]]), np.array([P[1]]), np.array([P[2]]), K, d, rmax2,
                                 camera.has_distortion)
            iz = 1.0 / P[2]
            p2.append([float(pu[0]), float(pv[0]), iz, P[3] * iz, P[4] * iz, P[5] * iz])
        for axis, sign, level in ((0, 1.0, -GUARD), (0, -1.0, GUARD), (1, 1.0, -GUARD), (1, -1.0, GUARD)):
            p2 = clip_poly_reference(p2, axis, sign, level, 2)
        p2 = np.array(p2)
        for k in range(1, len(p2) - 1):
            tri = p2[[0, k, k + 1]]
            emit(snap(tri[:, 0]), snap(tri[:, 1]), tri[:, 2].copy(), tri[:, 3:6].copy(), f, extra)
    return main + extra


def _reference_coverage(X, Y, H, W):
    """Pixels covered by one fixed-point triangle (counter-clockwise): (jj, ii) index arrays and weights (3, n)."""
    X = np.asarray(X, dtype=np.int64)
    Y = np.asarray(Y, dtype=np.int64)
    xmin = max(-((-X.min()) >> 8), 0)
    xmax = min(X.max() >> 8, W - 1)
    ymin = max(-((-Y.min()) >> 8), 0)
    ymax = min(Y.max() >> 8, H - 1)
    if xmin > xmax or ymin > ymax:
        return np.empty(0, np.int64), np.empty(0, np.int64), np.empty((3, 0), np.int64)
    jj, ii = np.mgrid[ymin:ymax + 1, xmin:xmax + 1]
    px, py = ii.ravel().astype(np.int64) * 256, jj.ravel().astype(np.int64) * 256
    w = []
    inside = np.ones(px.shape, dtype=bool)
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        A = Y[a] - Y[b]
        B = X[b] - X[a]
        Cc = -(A * X[a] + B * Y[a])
        wk = A * px + B * py + Cc
        tl = A > 0 or (A == 0 and B > 0)
        inside &= (wk >= 0) if tl else (wk > 0)
        w.append(wk)
    w = np.array(w)
    return jj.ravel()[inside], ii.ravel()[inside], w[:, inside]


def render_silhouette_reference(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *,
                                near: float = 0.01) -> np.ndarray:
    """Plain numpy twin of :func:`render_silhouette` (slow; for tests): (height, width) bool."""
    H, W = camera.height, camera.width
    mask = np.zeros((H, W), dtype=bool)
    for X, Y, _, _, _ in _reference_triangles(vertices, faces, camera, near):
        jj, ii, _ = _reference_coverage(X, Y, H, W)
        mask[jj, ii] = True
    return mask


def render_ids_reference(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 0.01):
    """Plain numpy twin of :func:`render_ids` with ``barycentric=True`` (slow; for tests)."""
    H, W = camera.height, camera.width
    izbuf = np.zeros((H, W), dtype=np.float32)
    tri = np.full((H, W), -1, dtype=np.int32)
    bary = np.zeros((H, W, 3))
    for X, Y, iz, bz, f in _reference_triangles(vertices, faces, camera, near):
        jj, ii, w = _reference_coverage(X, Y, H, W)
        if jj.size == 0:
            continue
        inv = 1.0 / float(w[0, 0] + w[1, 0] + w[2, 0])
        wf = w.astype(np.float64)
        z = ((wf[0] * iz[0] + wf[1] * iz[1] + wf[2] * iz[2]) * inv).astype(np.float32)
        win = z > izbuf[jj, ii]
        jj, ii, wf, z = jj[win], ii[win], wf[:, win], z[win]
        izbuf[jj, ii] = z
        tri[jj, ii] = f
        den = wf[0] * iz[0] + wf[1] * iz[1] + wf[2] * iz[2]
        bary[jj, ii] = (wf.T @ bz) / den[:, None]
    with np.errstate(divide="ignore"):
        depth = np.where(tri >= 0, 1.0 / izbuf.astype(np.float64), np.inf).astype(np.float32)
    return tri, depth, bary.astype(np.float32)
