"""Rasterization of triangle meshes into calibrated cameras: silhouettes and triangle-id/depth buffers.

Coverage rule (the same everywhere, numba kernels and numpy reference):

- projected vertices are snapped to a fixed-point grid of 1/256 pixel (:data:`SUBPIXEL_BITS`), so the
  edge functions are exact 64-bit integers;
- pixel ``(i, j)`` (``mask[j, i]``) is covered by a triangle iff its centre ``(u, v) = (i, j)`` lies
  strictly inside the projected triangle, or on a *top* or *left* edge (the Direct3D / OpenGL rule,
  with v pointing down). Two triangles sharing an edge therefore never both cover a pixel centre on
  that edge, and never both miss it: a closed mesh has no pinholes and an edge-to-edge tiling covers
  each pixel exactly once. Both orientations of a triangle are drawn, unless a silhouette call
  says the mesh is ``closed`` (then only faces turned to the camera: same mask, about half the work).

Projection: vertices go through the camera's OpenCV distortion and the edges *between projected
vertices* are rasterized as straight lines. A distorted straight 3D edge is a curve; the error is
about ``|curvature| * length**2 / 8`` and vanishes for small triangles (a 2 cm edge 3 m from a
f = 1000 px camera with k1 = -0.3 bows by under 0.005 px near the image corner). The distortion polynomial folds back for
large radii; beyond the radius where the radial map stops increasing (and beyond
:data:`DISTORTION_RADIUS_CAP`), the model is extended linearly along each ray
(:func:`project_vertices`), so points far outside the field of view cannot fold back into the
image. Inside that radius it is exactly :meth:`hullcap.cameras.Camera.project`.

Near plane: triangles are clipped in camera space against ``z = near`` (Sutherland–Hodgman; a vertex
with ``z >= near`` is in front), projected, then clipped in the image against a guard band of
``±2**20`` px so that the fixed-point arithmetic cannot overflow; the clipped polygon is fanned into
triangles. Clip points on an edge shared by two faces are computed from the edge's endpoints in a
canonical order, so clipped neighbours stay watertight. Fully hidden triangles (behind the near
plane, off the image, zero area) are dropped.

Depth is perspective-correct: ``1/z`` is interpolated linearly in the image (exact for a pinhole
camera, and as approximate as the straight edges under distortion) and z-tested as float32; the
nearest triangle wins, a tie goes to the one drawn first (face order; clipped faces after the
rest). Barycentrics are perspective-correct, with respect to ``faces[tri]``, also for clipped
triangles.

Parallelism: the kernels run over (camera, band) tasks; a band is an interleaved set of 8-row blocks,
so each output pixel is written by one thread (deterministic z-buffer, no atomics); results do not
depend on the thread count. Jobs of a few milliseconds (one camera, a small mesh) run on fewer
threads, since a parallel region costs more than that when another process holds a core. All
kernels release the GIL, so calls from several Python threads overlap.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numba import njit, prange

from .cameras import Camera
from .errors import HullcapError
from .threads import numba_threads

__all__ = [
    "DISTORTION_RADIUS_CAP",
    "SUBPIXEL_BITS",
    "distortion_fold_radius",
    "project_vertices",
    "render_ids",
    "render_ids_many",
    "render_ids_reference",
    "render_silhouette",
    "render_silhouette_reference",
    "render_silhouettes",
]

SUBPIXEL_BITS = 8  # the kernels spell out 256 = 2**SUBPIXEL_BITS and shifts by 8
#: Guard band (pixels, absolute): vertices beyond ``_GUARD_TEST`` trigger clipping at ``±_GUARD``.
_GUARD = float(1 << 20)
_GUARD_TEST = float(1 << 21)
_MAX_IMAGE = 1 << 19
#: Normalized radius (tan of the off-axis angle, ~84°) beyond which the distortion model is extended linearly.
DISTORTION_RADIUS_CAP = 10.0



# =============================================================================== projection
def distortion_fold_radius(dist: np.ndarray, cap: float = DISTORTION_RADIUS_CAP) -> float:
    """Normalized radius where the radial distortion ``r * (1 + k1 r² + k2 r⁴ + k3 r⁶)`` stops increasing.

    dist: (5,) OpenCV ``k1, k2, p1, p2, k3``. Returns a radius in normalized (``x/z``) units, at most ``cap``.
    """
    d = np.asarray(dist, dtype=np.float64).ravel()
    return _fold_radius(float(d[0]), float(d[1]), float(d[4]), float(cap))


@lru_cache(maxsize=256)
def _fold_radius(k1: float, k2: float, k3: float, cap: float) -> float:
    def dfdr(r):
        r2 = r * r
        return 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))

    r = np.linspace(0.0, cap, 100_001)
    bad = np.nonzero(dfdr(r) <= 0.0)[0]
    if bad.size == 0:
        return float(cap)
    lo, hi = r[bad[0] - 1], r[bad[0]]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if dfdr(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return float(lo)


def _camera_arrays(cameras: Sequence[Camera]):
    C = len(cameras)
    Rs = np.empty((C, 3, 3))
    ts = np.empty((C, 3))
    Ks = np.empty((C, 3, 3))
    ds = np.empty((C, 5))
    rmax2 = np.empty(C)
    sizes = np.empty((C, 2), dtype=np.int64)  # (height, width)
    for c, cam in enumerate(cameras):
        if not isinstance(cam, Camera):
            raise HullcapError(f"render: cameras[{c}] is a {type(cam).__name__}, not a hullcap Camera")
        if cam.width > _MAX_IMAGE or cam.height > _MAX_IMAGE:
            raise HullcapError(f"camera {cam.name!r}: image {cam.width}x{cam.height} is larger than the "
                               f"rasterizer's limit of {_MAX_IMAGE} px per side")
        Rs[c], ts[c], Ks[c], ds[c] = cam.R, cam.t, cam.K, cam.dist
        rmax2[c] = distortion_fold_radius(cam.dist) ** 2 if cam.has_distortion else np.inf
        sizes[c] = cam.height, cam.width
    return Rs, ts, Ks, ds, rmax2, sizes


def project_vertices(vertices: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) as the rasterizer does: pixels (N, 2) and camera depth z (N,) in metres.

    Equal to :meth:`Camera.project_with_depth` inside the distortion's monotonic radius
    (:func:`distortion_fold_radius`); beyond it, linear along each ray. Points with z ≤ 0 give NaN.
    """
    X = np.atleast_2d(np.asarray(vertices, dtype=np.float64))
    R, t, K, d = camera.as_arrays()
    # written out (not X @ R.T) so the result is bitwise that of the numba kernels
    xc = R[0, 0] * X[:, 0] + R[0, 1] * X[:, 1] + R[0, 2] * X[:, 2] + t[0]
    yc = R[1, 0] * X[:, 0] + R[1, 1] * X[:, 1] + R[1, 2] * X[:, 2] + t[1]
    zc = R[2, 0] * X[:, 0] + R[2, 1] * X[:, 1] + R[2, 2] * X[:, 2] + t[2]
    rmax2 = distortion_fold_radius(d) ** 2 if camera.has_distortion else np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = _project_np(xc, yc, zc, K, d, rmax2, camera.has_distortion)
    bad = ~(zc > 0)
    u[bad] = np.nan
    v[bad] = np.nan
    return np.stack([u, v], axis=1), zc


def _project_np(xc, yc, zc, K, d, rmax2, has_dist):
    x = xc / zc
    y = yc / zc
    if has_dist:
        r2 = x * x + y * y
        far = r2 > rmax2
        s = np.ones_like(r2)
        s[far] = np.sqrt(rmax2 / r2[far])
        xs = np.where(far, x * s, x)
        ys = np.where(far, y * s, y)
        r2s = np.where(far, rmax2, r2)
        radial = 1.0 + r2s * (d[0] + r2s * (d[1] + r2s * d[4]))
        xd = xs * radial + 2.0 * d[2] * xs * ys + d[3] * (r2s + 2.0 * xs * xs)
        yd = ys * radial + d[2] * (r2s + 2.0 * ys * ys) + 2.0 * d[3] * xs * ys
        xd = np.where(far, xd / s, xd)
        yd = np.where(far, yd / s, yd)
    else:
        xd, yd = x, y
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return u, v


@njit(cache=True, inline="always")
def _project_nb(xc, yc, zc, K, d, rmax2, has_dist):
    """Camera coordinates to pixels, same arithmetic as :func:`_project_np` (and ``project_point_nb``)."""
    x = xc / zc
    y = yc / zc
    if has_dist:
        r2 = x * x + y * y
        if r2 > rmax2:
            s = np.sqrt(rmax2 / r2)
            xs = x * s
            ys = y * s
            r2s = rmax2
        else:
            s = 1.0
            xs = x
            ys = y
            r2s = r2
        radial = 1.0 + r2s * (d[0] + r2s * (d[1] + r2s * d[4]))
        xd = xs * radial + 2.0 * d[2] * xs * ys + d[3] * (r2s + 2.0 * xs * xs)
        yd = ys * radial + d[2] * (r2s + 2.0 * ys * ys) + 2.0 * d[3] * xs * ys
        if r2 > rmax2:
            xd = xd / s
            yd = yd / s
    else:
        xd = x
        yd = y
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return u, v


@njit(cache=True, inline="always")
def _chunk(task, nchunks, n):
    """Task ``task`` of ``C * nchunks`` (camera-major) to (camera, first, last) over ``n`` items."""
    c = task // nchunks
    k = task - c * nchunks
    step = (n + nchunks - 1) // nchunks
    return c, min(n, k * step), min(n, (k + 1) * step)


@njit(cache=True, parallel=True, nogil=True)
def _project_kernel(V, Rs, ts, Ks, ds, rmax2, has_dist, near, nchunks):
    """Every vertex in every camera: (C, N, 3) pixel u, v and inverse depth 1/z.

    A vertex behind the near plane gets ``1/z = -1`` (u = v = 0). Also returns (C * nchunks,)
    counts of vertices that force clipping (behind ``near`` or beyond the guard band).
    """
    C = Rs.shape[0]
    N = V.shape[0]
    P = np.empty((C, N, 3))
    nbad = np.zeros(C * nchunks, dtype=np.int64)
    g = 2097152.0  # _GUARD_TEST
    for task in prange(C * nchunks):
        c, n0, n1 = _chunk(task, nchunks, N)
        R = Rs[c]
        t = ts[c]
        K = Ks[c]
        d = ds[c]
        r2max = rmax2[c]
        hd = has_dist[c]
        cnt = 0
        for n in range(n0, n1):
            X = V[n, 0]
            Y = V[n, 1]
            W = V[n, 2]
            xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * W + t[0]
            yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * W + t[1]
            zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * W + t[2]
            if zc >= near:
                u, v = _project_nb(xc, yc, zc, K, d, r2max, hd)
                P[c, n, 0] = u
                P[c, n, 1] = v
                P[c, n, 2] = 1.0 / zc
                if abs(u) > g or abs(v) > g:
                    cnt += 1
            else:
                P[c, n, 0] = 0.0
                P[c, n, 1] = 0.0
                P[c, n, 2] = -1.0
                cnt += 1
        nbad[task] = cnt
    return P, nbad


# =============================================================================== triangle setup
@njit(cache=True, inline="always")
def _snap(x):
    return np.int64(np.floor(x * 256.0 + 0.5))


@njit(cache=True, inline="always")
def _bbox(x0, x1, x2, y0, y1, y2, H, W):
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
def _tri_setup(faces, f, P, c, H, W):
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
    g = 2097152.0  # _GUARD_TEST
    if abs(ua) > g or abs(ub) > g or abs(ue) > g or abs(va) > g or abs(vb) > g or abs(ve) > g:
        return 3, False, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0
    x0 = _snap(ua)
    x1 = _snap(ub)
    x2 = _snap(ue)
    y0 = _snap(va)
    y1 = _snap(vb)
    y2 = _snap(ve)
    area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
    xmin, xmax, ymin, ymax = _bbox(x0, x1, x2, y0, y1, y2, H, W)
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
def _clip_poly(src, n, dst, axis, sign, level, npos):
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


@njit(cache=True, nogil=True)
def _clip_kernel(V, faces, P, clip_cams, Rs, ts, Ks, ds, rmax2, has_dist, sizes, near):
    """Faces that cross the near plane or the guard band, clipped and fanned into triangles.

    Only cameras with ``clip_cams[c]`` are scanned. Returns per extra triangle: fixed-point X, Y
    (E, 3) int32 (counter-clockwise), bbox (E, 4) int32, 1/z (E, 3), barycentric/z with respect to the
    source face (E, 3, 3), source face (E,); and per-camera offsets (C + 1,), in drawing order.
    """
    C = Rs.shape[0]
    F = faces.shape[0]
    cap = 0
    for c in range(C):
        if clip_cams[c]:
            for f in range(F):
                if _tri_setup(faces, f, P, c, sizes[c, 0], sizes[c, 1])[0] == 3:
                    cap += 6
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
    g = 1048576.0  # _GUARD
    for c in range(C):
        eoff[c] = E
        if not clip_cams[c]:
            continue
        R = Rs[c]
        t = ts[c]
        H = sizes[c, 0]
        W = sizes[c, 1]
        for f in range(F):
            if _tri_setup(faces, f, P, c, H, W)[0] != 3:
                continue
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
            n = _clip_poly(p3a, 3, p3b, 2, 1.0, near, 3)
            if n < 3:
                continue
            for k in range(n):
                zc = p3b[k, 2]
                u, v = _project_nb(p3b[k, 0], p3b[k, 1], zc, Ks[c], ds[c], rmax2[c], has_dist[c])
                iz = 1.0 / zc
                p2a[k, 0] = u
                p2a[k, 1] = v
                p2a[k, 2] = iz
                p2a[k, 3] = p3b[k, 3] * iz
                p2a[k, 4] = p3b[k, 4] * iz
                p2a[k, 5] = p3b[k, 5] * iz
            n = _clip_poly(p2a, n, p2b, 0, 1.0, -g, 2)
            n = _clip_poly(p2b, n, p2a, 0, -1.0, g, 2)
            n = _clip_poly(p2a, n, p2b, 1, 1.0, -g, 2)
            n = _clip_poly(p2b, n, p2a, 1, -1.0, g, 2)
            for k in range(1, n - 1):
                i0 = 0
                i1 = k
                i2 = k + 1
                x0 = _snap(p2a[i0, 0])
                x1 = _snap(p2a[i1, 0])
                x2 = _snap(p2a[i2, 0])
                y0 = _snap(p2a[i0, 1])
                y1 = _snap(p2a[i1, 1])
                y2 = _snap(p2a[i2, 1])
                area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
                if area == 0:
                    continue
                if area < 0:
                    x1, x2 = x2, x1
                    y1, y2 = y2, y1
                    i1, i2 = i2, i1
                xmin, xmax, ymin, ymax = _bbox(x0, x1, x2, y0, y1, y2, H, W)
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
    eoff[C] = E
    return eX[:E].copy(), eY[:E].copy(), ebb[:E].copy(), eIZ[:E].copy(), eBZ[:E].copy(), eface[:E].copy(), eoff


# =============================================================================== rasterization
@njit(cache=True, inline="always")
def _edges(x0, x1, x2, y0, y1, y2):
    """Edge-function coefficients ``w_k = A_k u + B_k v + C_k`` (fixed point) and top-left biases.

    w_0 is the edge v1→v2 (weight of v0), w_1 v2→v0, w_2 v0→v1. A pixel is inside iff every
    ``w_k + bias_k >= 0``: bias 0 on a top or left edge (tie goes in), -1 otherwise. Reversing an
    edge negates A, B, C exactly and flips its top-left status, hence the watertightness.
    """
    A0 = y1 - y2
    B0 = x2 - x1
    C0 = -(A0 * x1 + B0 * y1)
    A1 = y2 - y0
    B1 = x0 - x2
    C1 = -(A1 * x2 + B1 * y2)
    A2 = y0 - y1
    B2 = x1 - x0
    C2 = -(A2 * x0 + B2 * y0)
    b0 = 0 if (A0 > 0 or (A0 == 0 and B0 > 0)) else -1
    b1 = 0 if (A1 > 0 or (A1 == 0 and B1 > 0)) else -1
    b2 = 0 if (A2 > 0 or (A2 == 0 and B2 > 0)) else -1
    return A0, B0, C0, A1, B1, C1, A2, B2, C2, b0, b1, b2


@njit(cache=True, inline="always")
def _in_band(j, nb, band):
    return nb == 1 or ((j >> 3) % nb) == band


@njit(cache=True, inline="always")
def _fill_mask(x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, out, base, W, nb, band):
    A0, B0, C0, A1, B1, C1, A2, B2, C2, b0, b1, b2 = _edges(x0, x1, x2, y0, y1, y2)
    px0 = np.int64(xmin) * 256
    sA0 = A0 * 256
    sA1 = A1 * 256
    sA2 = A2 * 256
    dx = xmax - xmin
    for j in range(ymin, ymax + 1):
        if not _in_band(j, nb, band):
            continue
        py = np.int64(j) * 256
        w0 = A0 * px0 + B0 * py + C0 + b0
        w1 = A1 * px0 + B1 * py + C1 + b1
        w2 = A2 * px0 + B2 * py + C2 + b2
        row = base + j * W + xmin
        for q in range(dx + 1):
            out[row + q] = out[row + q] | ((w0 | w1 | w2) >= 0)  # branchless: the test is unpredictable
            w0 += sA0
            w1 += sA1
            w2 += sA2


@njit(cache=True, parallel=True, nogil=True)
def _raster_mask_kernel(faces, P, eX, eY, ebb, eoff, sizes, offs, nb, front_only, out):
    """Silhouettes into ``out`` (flat bool); ``front_only`` skips faces wound clockwise as seen from the
    camera (outward-oriented faces turned away: projected counter-clockwise in (u, v-down))."""
    C = sizes.shape[0]
    F = faces.shape[0]
    for task in prange(C * nb):
        c = task // nb
        band = task - c * nb
        H = sizes[c, 0]
        W = sizes[c, 1]
        base = offs[c]
        for f in range(F):
            (st, sw, x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax,
             _iz0, _iz1, _iz2) = _tri_setup(faces, f, P, c, H, W)
            if st == 1 and (sw or not front_only):
                _fill_mask(x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, out, base, W, nb, band)
        for e in range(eoff[c], eoff[c + 1]):
            _fill_mask(np.int64(eX[e, 0]), np.int64(eX[e, 1]), np.int64(eX[e, 2]),
                       np.int64(eY[e, 0]), np.int64(eY[e, 1]), np.int64(eY[e, 2]),
                       np.int64(ebb[e, 0]), np.int64(ebb[e, 1]), np.int64(ebb[e, 2]), np.int64(ebb[e, 3]),
                       out, base, W, nb, band)


@njit(cache=True, inline="always")
def _fill_depth(x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, iz0, iz1, iz2, slot, zbuf, tbuf,
                base, W, nb, band):
    """Z-test into ``zbuf`` (float32 1/z, larger is nearer; read only where ``tbuf`` >= 0) and ``tbuf`` (slot ids, -1)."""
    A0, B0, C0, A1, B1, C1, A2, B2, C2, b0, b1, b2 = _edges(x0, x1, x2, y0, y1, y2)
    px0 = np.int64(xmin) * 256
    sA0 = A0 * 256
    sA1 = A1 * 256
    sA2 = A2 * 256
    inv = 1.0 / float(A0 * x0 + B0 * y0 + C0)  # w_0 at v0 = twice the area
    for j in range(ymin, ymax + 1):
        if not _in_band(j, nb, band):
            continue
        py = np.int64(j) * 256
        w0 = A0 * px0 + B0 * py + C0
        w1 = A1 * px0 + B1 * py + C1
        w2 = A2 * px0 + B2 * py + C2
        row = base + j * W
        for i in range(xmin, xmax + 1):
            if ((w0 + b0) | (w1 + b1) | (w2 + b2)) >= 0:
                iz = np.float32((float(w0) * iz0 + float(w1) * iz1 + float(w2) * iz2) * inv)
                if tbuf[row + i] < 0 or iz > zbuf[row + i]:
                    zbuf[row + i] = iz
                    tbuf[row + i] = slot
            w0 += sA0
            w1 += sA1
            w2 += sA2


@njit(cache=True, parallel=True, nogil=True)
def _raster_depth_kernel(faces, P, eX, eY, ebb, eIZ, eoff, sizes, offs, nb, zbuf, tbuf):
    C = sizes.shape[0]
    F = faces.shape[0]
    for task in prange(C * nb):
        c = task // nb
        band = task - c * nb
        H = sizes[c, 0]
        W = sizes[c, 1]
        base = offs[c]
        for f in range(F):
            (st, _sw, x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax,
             iz0, iz1, iz2) = _tri_setup(faces, f, P, c, H, W)
            if st == 1:
                _fill_depth(x0, x1, x2, y0, y1, y2, xmin, xmax, ymin, ymax, iz0, iz1, iz2, f, zbuf, tbuf,
                            base, W, nb, band)
        for e in range(eoff[c], eoff[c + 1]):
            _fill_depth(np.int64(eX[e, 0]), np.int64(eX[e, 1]), np.int64(eX[e, 2]),
                        np.int64(eY[e, 0]), np.int64(eY[e, 1]), np.int64(eY[e, 2]),
                        np.int64(ebb[e, 0]), np.int64(ebb[e, 1]), np.int64(ebb[e, 2]), np.int64(ebb[e, 3]),
                        eIZ[e, 0], eIZ[e, 1], eIZ[e, 2], F + e, zbuf, tbuf, base, W, nb, band)


@njit(cache=True, inline="always")
def _weights_at(x0, x1, x2, y0, y1, y2, i, j):
    px = np.int64(i) * 256
    py = np.int64(j) * 256
    w0 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
    w1 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
    w2 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
    return float(w0), float(w1), float(w2)


@njit(cache=True, parallel=True, nogil=True)
def _finish_kernel(faces, P, sizes, offs, eX, eY, eIZ, eBZ, eface, want_bary, tri, depth, bary):
    """In place: slot ids to face ids, 1/z to depth (inf = empty), and perspective-correct barycentrics."""
    C = sizes.shape[0]
    F = faces.shape[0]
    row_start = np.zeros(C + 1, dtype=np.int64)
    for c in range(C):
        row_start[c + 1] = row_start[c] + sizes[c, 0]
    for r in prange(row_start[C]):
        c = np.searchsorted(row_start, r, side="right") - 1
        j = r - row_start[c]
        H = sizes[c, 0]
        W = sizes[c, 1]
        row = offs[c] + j * W
        for i in range(W):
            k = row + i
            s = tri[k]
            if s < 0:
                depth[k] = np.inf
                if want_bary:
                    bary[k, 0] = 0.0
                    bary[k, 1] = 0.0
                    bary[k, 2] = 0.0
                continue
            depth[k] = np.float32(1.0 / float(depth[k]))
            if s < F:
                if want_bary:
                    (_st, sw, x0, x1, x2, y0, y1, y2, _xmin, _xmax, _ymin, _ymax,
                     iz0, iz1, iz2) = _tri_setup(faces, s, P, c, H, W)
                    w0, w1, w2 = _weights_at(x0, x1, x2, y0, y1, y2, i, j)
                    a0 = w0 * iz0
                    a1 = w1 * iz1
                    a2 = w2 * iz2
                    den = a0 + a1 + a2
                    bary[k, 0] = a0 / den
                    if sw:
                        bary[k, 1] = a2 / den
                        bary[k, 2] = a1 / den
                    else:
                        bary[k, 1] = a1 / den
                        bary[k, 2] = a2 / den
            else:
                e = s - F
                tri[k] = eface[e]
                if want_bary:
                    w0, w1, w2 = _weights_at(np.int64(eX[e, 0]), np.int64(eX[e, 1]), np.int64(eX[e, 2]),
                                             np.int64(eY[e, 0]), np.int64(eY[e, 1]), np.int64(eY[e, 2]), i, j)
                    den = w0 * eIZ[e, 0] + w1 * eIZ[e, 1] + w2 * eIZ[e, 2]
                    for col in range(3):
                        bary[k, col] = (w0 * eBZ[e, 0, col] + w1 * eBZ[e, 1, col] + w2 * eBZ[e, 2, col]) / den


# =============================================================================== public API
def _check_mesh(vertices, faces):
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise HullcapError(f"render: vertices must have shape (V, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise HullcapError("render: vertices contain non-finite values")
    Fc = np.asarray(faces)
    if Fc.size == 0:
        Fc = Fc.reshape(0, 3)
    if Fc.ndim != 2 or Fc.shape[1] != 3 or not np.issubdtype(Fc.dtype, np.integer):
        raise HullcapError(f"render: faces must be an integer array of shape (F, 3), got {Fc.dtype} {Fc.shape}")
    Fc = np.ascontiguousarray(Fc, dtype=np.int64)
    if Fc.size and (Fc.min() < 0 or Fc.max() >= len(V)):
        raise HullcapError(f"render: face indices must lie in [0, {len(V)}), got [{Fc.min()}, {Fc.max()}]")
    return V, Fc


def _check_near(near):
    near = float(near)
    if not near > 0.0 or not np.isfinite(near):
        raise HullcapError(f"render: near must be a positive distance in metres, got {near}")
    return near


# Work (items) per thread below which a kernel runs on fewer threads: a parallel region costs
# milliseconds when another process holds a core, more than these few-millisecond jobs.
_PROJECT_PER_THREAD = 400_000  # vertices × cameras
_RASTER_PER_THREAD = 60_000  # faces × cameras
_FINISH_PER_THREAD = 2_000_000  # pixels


def _threads_for(work, per_thread):
    """Run numba kernels on ``min(all, work / per_thread)`` threads (at least one); yields the count."""
    return numba_threads(int(work // per_thread))


def _prepare(vertices, faces, cameras, near):
    V, Fc = _check_mesh(vertices, faces)
    near = _check_near(near)
    Rs, ts, Ks, ds, rmax2, sizes = _camera_arrays(cameras)
    has_dist = np.array([cam.has_distortion for cam in cameras], dtype=np.bool_)
    C = len(cameras)
    offs = np.zeros(C + 1, dtype=np.int64)
    offs[1:] = np.cumsum(sizes[:, 0] * sizes[:, 1])
    with _threads_for(C * len(V), _PROJECT_PER_THREAD) as nt:
        nchunks = max(1, -(-2 * nt // C)) if nt > 1 else 1
        P, nbad = _project_kernel(V, Rs, ts, Ks, ds, rmax2, has_dist, near, nchunks)
    clip_cams = nbad.reshape(C, nchunks).sum(axis=1) > 0
    extras = _clip_kernel(V, Fc, P, clip_cams, Rs, ts, Ks, ds, rmax2, has_dist, sizes, near)
    return {"faces": Fc, "P": P, "sizes": sizes, "offs": offs, "extras": extras}


def _bands(nt, C):
    """Bands per camera: a task per thread at least; each band re-does the setup of every triangle."""
    return max(1, -(-nt // C)) if nt > 1 else 1


def render_silhouettes(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], *,
                       near: float = 0.01, closed: bool = False) -> list[np.ndarray]:
    """Silhouette masks of a triangle mesh in every camera.

    vertices: (V, 3) world points in metres; faces: (F, 3) vertex indices; cameras: C cameras;
    near: near-plane distance in metres (geometry closer than this to a camera is clipped away);
    closed: the mesh is closed with outward (counter-clockwise) faces and no camera is inside it or
    cuts it with its near plane: then only the faces turned towards a camera are drawn, which gives
    the same silhouette (a ray into a closed surface enters it through a front face; on a contour
    edge the front and back face agree under the tie rule) in about half the time.
    Returns C bool masks of shape (height, width) of each camera (views of one buffer).
    """
    cameras = list(cameras)
    if not cameras:
        return []
    p = _prepare(vertices, faces, cameras, near)
    eX, eY, ebb, _, _, eface, eoff = p["extras"]
    out = np.zeros(int(p["offs"][-1]), dtype=np.bool_)
    if len(p["faces"]):
        with _threads_for(len(cameras) * len(p["faces"]), _RASTER_PER_THREAD) as nt:
            _raster_mask_kernel(p["faces"], p["P"], eX, eY, ebb, eoff, p["sizes"], p["offs"],
                                _bands(nt, len(cameras)), bool(closed) and not len(eface), out)
    o = p["offs"]
    return [out[o[c]:o[c + 1]].reshape(cam.height, cam.width) for c, cam in enumerate(cameras)]


def render_silhouette(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 0.01,
                      closed: bool = False) -> np.ndarray:
    """Silhouette mask (height, width) bool of a mesh (V, 3) / (F, 3) in one camera; see :func:`render_silhouettes`."""
    return render_silhouettes(vertices, faces, [camera], near=near, closed=closed)[0]


def render_ids_many(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], *, near: float = 0.01,
                    barycentric: bool = False) -> list[tuple[np.ndarray, ...]]:
    """Triangle-id and depth buffers in every camera; per camera the tuple of :func:`render_ids`."""
    cameras = list(cameras)
    if not cameras:
        return []
    p = _prepare(vertices, faces, cameras, near)
    eX, eY, ebb, eIZ, eBZ, eface, eoff = p["extras"]
    F = len(p["faces"])
    if F + len(eface) >= 2**31:
        raise HullcapError(f"render: {F} faces is too many for an int32 id buffer")
    n = int(p["offs"][-1])
    tri = np.full(n, -1, dtype=np.int32)
    depth = np.empty(n, dtype=np.float32)  # holds 1/z where tri >= 0 until _finish_kernel
    bary = np.empty((n if barycentric else 0, 3), dtype=np.float32)
    if F:
        with _threads_for(len(cameras) * F, _RASTER_PER_THREAD) as nt:
            _raster_depth_kernel(p["faces"], p["P"], eX, eY, ebb, eIZ, eoff, p["sizes"], p["offs"],
                                 _bands(nt, len(cameras)), depth, tri)
    with _threads_for(n * (4 if barycentric else 1), _FINISH_PER_THREAD):
        _finish_kernel(p["faces"], p["P"], p["sizes"], p["offs"], eX, eY, eIZ, eBZ, eface,
                       bool(barycentric), tri, depth, bary)
    o = p["offs"]
    res = []
    for c, cam in enumerate(cameras):
        sh = (cam.height, cam.width)
        item = (tri[o[c]:o[c + 1]].reshape(sh), depth[o[c]:o[c + 1]].reshape(sh))
        if barycentric:
            item = item + (bary[o[c]:o[c + 1]].reshape(sh + (3,)),)
        res.append(item)
    return res


def render_ids(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 0.01,
               barycentric: bool = False) -> tuple[np.ndarray, ...]:
    """Z-buffer of a mesh in one camera.

    vertices: (V, 3) metres; faces: (F, 3). Returns ``tri`` (H, W) int32, the face index seen at each
    pixel centre (-1 = empty), and ``depth`` (H, W) float32, its camera z in metres (inf = empty);
    with ``barycentric=True`` also ``bary`` (H, W, 3) float32, perspective-correct barycentric
    coordinates of the seen point with respect to ``faces[tri]`` (zeros where empty), so the
    3D point is ``bary @ vertices[faces[tri]]``.
    """
    return render_ids_many(vertices, faces, [camera], near=near, barycentric=barycentric)[0]


# =============================================================================== numpy reference
def _ref_clip(poly, axis, sign, level, npos):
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
    V, Fc = _check_mesh(vertices, faces)
    near = _check_near(near)
    R, t, K, d = camera.as_arrays()
    H, W = camera.height, camera.width
    rmax2 = distortion_fold_radius(d) ** 2 if camera.has_distortion else np.inf
    xc = R[0, 0] * V[:, 0] + R[0, 1] * V[:, 1] + R[0, 2] * V[:, 2] + t[0]
    yc = R[1, 0] * V[:, 0] + R[1, 1] * V[:, 1] + R[1, 2] * V[:, 2] + t[1]
    zc = R[2, 0] * V[:, 0] + R[2, 1] * V[:, 1] + R[2, 2] * V[:, 2] + t[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = _project_np(xc, yc, zc, K, d, rmax2, camera.has_distortion)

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
            if np.abs(uu).max() <= _GUARD_TEST and np.abs(vv).max() <= _GUARD_TEST:
                emit(snap(uu), snap(vv), 1.0 / z3, np.eye(3) / z3[:, None], f, main)
                continue
        poly = [[xc[i], yc[i], zc[i], *np.eye(3)[k]] for k, i in enumerate(idx)]
        poly = _ref_clip(poly, 2, 1.0, near, 3)
        if len(poly) < 3:
            continue
        p2 = []
        for P in poly:
            pu, pv = _project_np(np.array([P[0]]), np.array([P[1]]), np.array([P[2]]), K, d, rmax2,
                                 camera.has_distortion)
            iz = 1.0 / P[2]
            p2.append([float(pu[0]), float(pv[0]), iz, P[3] * iz, P[4] * iz, P[5] * iz])
        for axis, sign, level in ((0, 1.0, -_GUARD), (0, -1.0, _GUARD), (1, 1.0, -_GUARD), (1, -1.0, _GUARD)):
            p2 = _ref_clip(p2, axis, sign, level, 2)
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
