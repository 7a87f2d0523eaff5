"""Rasterization kernels: edge functions with the top-left rule, silhouettes, z-buffer, barycentrics.

Work is split into (camera, band) tasks; a band is an interleaved set of 8-row blocks, so each
pixel is written by one thread.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .triangles import tri_setup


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
def raster_mask_kernel(faces, P, eX, eY, ebb, eoff, sizes, offs, nb, front_only, out):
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
             _iz0, _iz1, _iz2) = tri_setup(faces, f, P, c, H, W)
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
def raster_depth_kernel(faces, P, eX, eY, ebb, eIZ, eoff, sizes, offs, nb, zbuf, tbuf):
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
             iz0, iz1, iz2) = tri_setup(faces, f, P, c, H, W)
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
def finish_kernel(faces, P, sizes, offs, eX, eY, eIZ, eBZ, eface, want_bary, tri, depth, bary):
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
                     iz0, iz1, iz2) = tri_setup(faces, s, P, c, H, W)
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
