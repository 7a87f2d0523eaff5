"""Projection as the rasterizer does it: OpenCV distortion, extended linearly beyond its fold radius.

:func:`project_vertices` and :func:`project_reference` (numpy) and :func:`project_nb` (numba)
do the same arithmetic; :func:`project_kernel` projects every vertex into every camera.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numba import njit, prange

from ..cameras import Camera
from ..errors import HullcapError

SUBPIXEL_BITS = 8  # the kernels spell out 256 = 2**SUBPIXEL_BITS and shifts by 8
#: Guard band (pixels, absolute): vertices beyond ``GUARD_TEST`` trigger clipping at ``±GUARD``.
GUARD = float(1 << 20)
GUARD_TEST = float(1 << 21)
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


def camera_arrays(cameras: Sequence[Camera]):
    """The cameras stacked for the kernels: R (C, 3, 3), t (C, 3), K (C, 3, 3), dist (C, 5), the
    squared fold radius (C,) (inf without distortion) and (height, width) (C, 2) int64."""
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
        u, v = project_reference(xc, yc, zc, K, d, rmax2, camera.has_distortion)
    bad = ~(zc > 0)
    u[bad] = np.nan
    v[bad] = np.nan
    return np.stack([u, v], axis=1), zc


def project_reference(xc, yc, zc, K, d, rmax2, has_dist):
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
def project_nb(xc, yc, zc, K, d, rmax2, has_dist):
    """Camera coordinates to pixels, same arithmetic as :func:`project_reference` (and ``project_point_nb``)."""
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
def project_kernel(V, Rs, ts, Ks, ds, rmax2, has_dist, near, nchunks):
    """Every vertex in every camera: (C, N, 3) pixel u, v and inverse depth 1/z.

    A vertex behind the near plane gets ``1/z = -1`` (u = v = 0). Also returns (C * nchunks,)
    counts of vertices that force clipping (behind ``near`` or beyond the guard band).
    """
    C = Rs.shape[0]
    N = V.shape[0]
    P = np.empty((C, N, 3))
    nbad = np.zeros(C * nchunks, dtype=np.int64)
    g = 2097152.0  # GUARD_TEST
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
                u, v = project_nb(xc, yc, zc, K, d, r2max, hd)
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
