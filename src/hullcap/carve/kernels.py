"""The numba kernels of the coarse-to-fine carve (:func:`hullcap.carve.hierarchy.carve_volume`).

A cell (a box of voxel centres) is bounded in each camera by :func:`_footprint`: the exact
perspective box of its 8 corners, then interval arithmetic through the distortion polynomial, a
pixel rectangle padded against rounding, and the summed-area table of the mask over it.
:func:`classify` settles cells from those bounds, :func:`subdivide` splits the mixed ones and
:func:`leaf_test` applies the per-voxel rule (:func:`hullcap.carve.reference.carve_reference`'s)
to the last level. Each kernel keeps ``cache=True``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..cameras import project_point_nb

__all__ = ["EMPTY", "FULL", "MIXED", "classify", "subdivide", "leaf_test"]

#: Cell states written by :func:`classify`.
EMPTY = np.int8(0)
FULL = np.int8(1)
MIXED = np.int8(2)

# Cells whose nearest point is closer to a camera's plane than this (metres) are not bounded
# in that camera (their footprint is unbounded); they are split until they are not.
_Z_EPS = 1e-6
# Footprint bounds are widened by this many pixels (plus a relative term) so that rounding in
# the per-voxel projection can never put a centre outside its cell's bound.
_PAD_ABS = 1e-6
_PAD_REL = 1e-10


# =========================================================================== interval arithmetic and mask lookups

@njit(cache=True, inline="always")
def _imul(al, ah, bl, bh):
    p1 = al * bl
    p2 = al * bh
    p3 = ah * bl
    p4 = ah * bh
    return min(min(p1, p2), min(p3, p4)), max(max(p1, p2), max(p3, p4))


@njit(cache=True, inline="always")
def _isq(al, ah):
    if al >= 0.0:
        return al * al, ah * ah
    if ah <= 0.0:
        return ah * ah, al * al
    m = max(-al, ah)
    return 0.0, m * m


@njit(cache=True, inline="always")
def _iscale(s, al, ah):
    if s >= 0.0:
        return s * al, s * ah
    return s * ah, s * al


@njit(cache=True, inline="always")
def _count_true(box, sat, sat_off, c, i0, i1, j0, j1):
    """True pixels in image rect [i0, i1] x [j0, j1] (inclusive, already clipped to the image)."""
    x0 = box[c, 0]
    y0 = box[c, 1]
    cw = box[c, 2]
    ch = box[c, 3]
    a0 = max(i0 - x0, 0)
    a1 = min(i1 - x0 + 1, cw)
    b0 = max(j0 - y0, 0)
    b1 = min(j1 - y0 + 1, ch)
    if a0 >= a1 or b0 >= b1:
        return 0
    W = cw + 1
    s = sat_off[c]
    return sat[s + b1 * W + a1] - sat[s + b0 * W + a1] - sat[s + b1 * W + a0] + sat[s + b0 * W + a0]


@njit(cache=True, inline="always")
def _mask_at(box, crop, crop_off, c, i, j):
    x = i - box[c, 0]
    y = j - box[c, 1]
    cw = box[c, 2]
    if x < 0 or y < 0 or x >= cw or y >= box[c, 3]:
        return False
    return crop[crop_off[c] + y * cw + x] != 0




# =========================================================================== a cell's footprint

@njit(cache=True, inline="always")
def _camera_box(R, t, lx, ly, lz, hx, hy, hz):
    """Camera coordinates of the world box [l, h]: corner l, then the three edge vectors (the
    corners are p0 plus any subset of them)."""
    p0x = R[0, 0] * lx + R[0, 1] * ly + R[0, 2] * lz + t[0]
    p0y = R[1, 0] * lx + R[1, 1] * ly + R[1, 2] * lz + t[1]
    p0z = R[2, 0] * lx + R[2, 1] * ly + R[2, 2] * lz + t[2]
    dx = hx - lx
    dy = hy - ly
    dz = hz - lz
    ex0 = R[0, 0] * dx
    ex1 = R[1, 0] * dx
    ex2 = R[2, 0] * dx
    ey0 = R[0, 1] * dy
    ey1 = R[1, 1] * dy
    ey2 = R[2, 1] * dy
    ez0 = R[0, 2] * dz
    ez1 = R[1, 2] * dz
    ez2 = R[2, 2] * dz
    return p0x, p0y, p0z, ex0, ex1, ex2, ey0, ey1, ey2, ez0, ez1, ez2


@njit(cache=True, inline="always")
def _perspective_bounds(p0x, p0y, p0z, ex0, ex1, ex2, ey0, ey1, ey2, ez0, ez1, ez2):
    """``(xmin, xmax, ymin, ymax)`` of the 8 corners' undistorted normalized coordinates (every
    corner in front of the camera)."""
    xmin = np.inf
    xmax = -np.inf
    ymin = np.inf
    ymax = -np.inf
    for corner in range(8):
        xc = p0x
        yc = p0y
        zc = p0z
        if corner & 1:
            xc += ex0
            yc += ex1
            zc += ex2
        if corner & 2:
            xc += ey0
            yc += ey1
            zc += ey2
        if corner & 4:
            xc += ez0
            yc += ez1
            zc += ez2
        iz = 1.0 / zc
        x = xc * iz
        y = yc * iz
        xmin = min(xmin, x)
        xmax = max(xmax, x)
        ymin = min(ymin, y)
        ymax = max(ymax, y)
    return xmin, xmax, ymin, ymax


@njit(cache=True, inline="always")
def _distorted_bounds(d, xmin, xmax, ymin, ymax, ax, ay):
    """``(xdl, xdh, ydl, ydh, magx, magy)``: interval bounds of the distorted coordinates over
    ``[xmin, xmax] x [ymin, ymax]`` (``d``: k1, k2, p1, p2, k3) and the magnitude of their terms,
    which sizes the rounding pad (``ax``, ``ay``: the largest ``|x|``, ``|y|``)."""
    if d[0] != 0.0 or d[1] != 0.0 or d[2] != 0.0 or d[3] != 0.0 or d[4] != 0.0:
        x2l, x2h = _isq(xmin, xmax)
        y2l, y2h = _isq(ymin, ymax)
        r2l = x2l + y2l
        r2h = x2h + y2h
        pl, ph = _iscale(d[4], r2l, r2h)
        pl, ph = _imul(r2l, r2h, d[1] + pl, d[1] + ph)
        pl, ph = _imul(r2l, r2h, d[0] + pl, d[0] + ph)
        radl = 1.0 + pl
        radh = 1.0 + ph
        xyl, xyh = _imul(xmin, xmax, ymin, ymax)
        al, ah = _imul(xmin, xmax, radl, radh)
        bl, bh = _iscale(2.0 * d[2], xyl, xyh)
        cl, ch = _iscale(d[3], r2l + 2.0 * x2l, r2h + 2.0 * x2h)
        xdl = al + bl + cl
        xdh = ah + bh + ch
        al, ah = _imul(ymin, ymax, radl, radh)
        bl, bh = _iscale(d[2], r2l + 2.0 * y2l, r2h + 2.0 * y2h)
        cl, ch = _iscale(2.0 * d[3], xyl, xyh)
        ydl = al + bl + cl
        ydh = ah + bh + ch
        # magnitude of the terms, to size the rounding pad
        rad_mag = 1.0 + r2h * (abs(d[0]) + r2h * (abs(d[1]) + r2h * abs(d[4])))
        magx = ax * rad_mag + 2.0 * abs(d[2]) * ax * ay + abs(d[3]) * 3.0 * r2h
        magy = ay * rad_mag + abs(d[2]) * 3.0 * r2h + 2.0 * abs(d[3]) * ax * ay
    else:
        xdl, xdh, ydl, ydh = xmin, xmax, ymin, ymax
        magx = ax
        magy = ay
    return xdl, xdh, ydl, ydh, magx, magy


@njit(cache=True, inline="always")
def _pixel_rect(K, w, h, xdl, xdh, ydl, ydh, magx, magy):
    """``(ok, i0, i1, j0, j1)``: the padded range of pixel indices ``floor(u + 0.5)``,
    ``floor(v + 0.5)`` of the distorted box through ``K`` in a ``w`` x ``h`` image (clamped to
    two pixels beyond it); ``ok`` False when overflow left no bound (NaN)."""
    ul, uh = _iscale(K[0, 0], xdl, xdh)
    sl, sh = _iscale(K[0, 1], ydl, ydh)
    ul += sl + K[0, 2]
    uh += sh + K[0, 2]
    vl, vh = _iscale(K[1, 1], ydl, ydh)
    vl += K[1, 2]
    vh += K[1, 2]
    padu = _PAD_ABS + _PAD_REL * (abs(K[0, 0]) * magx + abs(K[0, 1]) * magy + abs(K[0, 2]))
    padv = _PAD_ABS + _PAD_REL * (abs(K[1, 1]) * magy + abs(K[1, 2]))
    if not (ul == ul and uh == uh and vl == vl and vh == vh):  # NaN from overflow: no bound
        return False, 0, 0, 0, 0
    # pixel index is floor(u + 0.5); clamp before converting so huge bounds cannot overflow
    fi0 = min(max(ul + 0.5 - padu, -2.0), w + 2.0)
    fi1 = min(max(uh + 0.5 + padu, -2.0), w + 2.0)
    fj0 = min(max(vl + 0.5 - padv, -2.0), h + 2.0)
    fj1 = min(max(vh + 0.5 + padv, -2.0), h + 2.0)
    i0 = int(math.floor(fi0))
    i1 = int(math.floor(fi1))
    j0 = int(math.floor(fj0))
    j1 = int(math.floor(fj1))
    return True, i0, i1, j0, j1


@njit(cache=True, inline="always")
def _rect_verdict(box, sat, sat_off, c, w, h, i0, i1, j0, j1, carve_unseen):
    """Camera c's ``(seen_certain, seen_possible, miss_certain, miss_possible)`` for a footprint
    within pixel rectangle [i0, i1] x [j0, j1] of its ``w`` x ``h`` image."""
    seen_possible = i1 >= 0 and i0 <= w - 1 and j1 >= 0 and j0 <= h - 1
    if not seen_possible:
        if carve_unseen:
            return False, False, True, True
        return False, False, False, False
    seen_certain = i0 >= 0 and i1 <= w - 1 and j0 >= 0 and j1 <= h - 1
    ci0 = max(i0, 0)
    ci1 = min(i1, w - 1)
    cj0 = max(j0, 0)
    cj1 = min(j1, h - 1)
    area = (ci1 - ci0 + 1) * (cj1 - cj0 + 1)
    n_true = _count_true(box, sat, sat_off, c, ci0, ci1, cj0, cj1)
    if carve_unseen:
        return seen_certain, True, n_true == 0, (not seen_certain) or n_true < area
    return seen_certain, True, seen_certain and n_true == 0, n_true < area


@njit(cache=True, inline="always")
def _footprint(c, lx, ly, lz, hx, hy, hz, Rs, ts, Ks, dists, wh, box, sat, sat_off, carve_unseen):
    """Bounds for camera c over every point of the world box [l, h]: (seen_certain, seen_possible,
    miss_certain, miss_possible)."""
    p0x, p0y, p0z, ex0, ex1, ex2, ey0, ey1, ey2, ez0, ez1, ez2 = _camera_box(Rs[c], ts[c], lx, ly, lz, hx, hy, hz)
    # z is linear: its extremes over the box come from the signs of the edge components
    zmin = p0z + min(ex2, 0.0) + min(ey2, 0.0) + min(ez2, 0.0)
    zmax = p0z + max(ex2, 0.0) + max(ey2, 0.0) + max(ez2, 0.0)
    zslack = 1e-12 * (abs(p0z) + abs(ex2) + abs(ey2) + abs(ez2))
    if zmax + zslack <= -_Z_EPS:  # wholly behind the camera
        if carve_unseen:
            return False, False, True, True
        return False, False, False, False
    if zmin - zslack <= _Z_EPS:  # crosses the camera plane: unbounded footprint
        return False, True, False, True
    xmin, xmax, ymin, ymax = _perspective_bounds(p0x, p0y, p0z, ex0, ex1, ex2, ey0, ey1, ey2, ez0, ez1, ez2)
    # With every corner in front, the box's perspective image is the hull of its corners' images,
    # so [xmin, xmax] x [ymin, ymax] bounds the undistorted normalized coordinates exactly.
    ax = max(abs(xmin), abs(xmax))
    ay = max(abs(ymin), abs(ymax))
    if ax > 1e6 or ay > 1e6:  # grazing the camera plane: keep the polynomial far from overflow
        return False, True, False, True
    xdl, xdh, ydl, ydh, magx, magy = _distorted_bounds(dists[c], xmin, xmax, ymin, ymax, ax, ay)
    ok, i0, i1, j0, j1 = _pixel_rect(Ks[c], wh[c, 0], wh[c, 1], xdl, xdh, ydl, ydh, magx, magy)
    if not ok:
        return False, True, False, True
    return _rect_verdict(box, sat, sat_off, c, wh[c, 0], wh[c, 1], i0, i1, j0, j1, carve_unseen)


# =========================================================================== cells and leaves

@njit(cache=True, parallel=True)
def classify(cells, base, pending, B, half, origin, vs, shape, Rs, ts, Ks, dists, wh, box, sat, sat_off,
             max_misses, min_views, carve_unseen, mark_mixed, state, vol):
    """Classify cells of ``B`` voxels a side (cells (M, 3) in cell units) as EMPTY, FULL or MIXED.

    ``base`` (M, 2) [misses, views] already settled by ancestors and ``pending`` (M, W) uint64
    bits of the cameras still unsettled are updated in place for the cells' children. FULL cells
    (and MIXED ones when ``mark_mixed``) are written into ``vol``. The box tested is that of the
    cell's voxel centres (``half`` = 0.5) or of the whole cells (``half`` = 0).
    """
    C = Rs.shape[0]
    for m in prange(cells.shape[0]):
        lo0 = cells[m, 0] * B
        lo1 = cells[m, 1] * B
        lo2 = cells[m, 2] * B
        hi0 = min(lo0 + B, shape[0])
        hi1 = min(lo1 + B, shape[1])
        hi2 = min(lo2 + B, shape[2])
        lx = origin[0] + (lo0 + half) * vs
        ly = origin[1] + (lo1 + half) * vs
        lz = origin[2] + (lo2 + half) * vs
        hx = origin[0] + (hi0 - half) * vs
        hy = origin[1] + (hi1 - half) * vs
        hz = origin[2] + (hi2 - half) * vs
        miss_base = base[m, 0]
        seen_base = base[m, 1]
        mmin = 0
        mmax = 0
        smin = 0
        smax = 0
        empty = False
        for c in range(C):
            word = c >> 6
            bit = np.uint64(1) << np.uint64(c & 63)
            if (pending[m, word] & bit) == 0:
                continue
            sc, sp, mc, mp = _footprint(c, lx, ly, lz, hx, hy, hz, Rs, ts, Ks, dists, wh, box, sat, sat_off,
                                        carve_unseen)
            if sc == sp and mc == mp:  # settled for every voxel of the cell
                pending[m, word] &= ~bit
                if mc:
                    miss_base += 1
                if sc:
                    seen_base += 1
            else:
                if mc:
                    mmin += 1
                if mp:
                    mmax += 1
                if sc:
                    smin += 1
                if sp:
                    smax += 1
            if miss_base + mmin > max_misses:
                empty = True
                break
        base[m, 0] = miss_base
        base[m, 1] = seen_base
        if empty or seen_base + smax < min_views:
            state[m] = EMPTY
            continue
        if miss_base + mmax <= max_misses and seen_base + smin >= min_views:
            state[m] = FULL
        else:
            state[m] = MIXED
            if not mark_mixed:
                continue
        for i in range(lo0, hi0):
            for j in range(lo1, hi1):
                for k in range(lo2, hi2):
                    vol[i, j, k] = 1


@njit(cache=True)
def subdivide(cells, state, base, pending, B, shape):
    """Children (at block B // 2) of the MIXED cells, with their parents' settled counts and pending bits."""
    M = cells.shape[0]
    W = pending.shape[1]
    hb = B // 2
    n = 0
    for m in range(M):
        if state[m] == MIXED:
            for d in range(8):
                c0 = cells[m, 0] * 2 + (d & 1)
                c1 = cells[m, 1] * 2 + ((d >> 1) & 1)
                c2 = cells[m, 2] * 2 + ((d >> 2) & 1)
                if c0 * hb < shape[0] and c1 * hb < shape[1] and c2 * hb < shape[2]:
                    n += 1
    out = np.empty((n, 3), np.int64)
    ob = np.empty((n, 2), np.int64)
    op = np.empty((n, W), np.uint64)
    n = 0
    for m in range(M):
        if state[m] == MIXED:
            for d in range(8):
                c0 = cells[m, 0] * 2 + (d & 1)
                c1 = cells[m, 1] * 2 + ((d >> 1) & 1)
                c2 = cells[m, 2] * 2 + ((d >> 2) & 1)
                if c0 * hb < shape[0] and c1 * hb < shape[1] and c2 * hb < shape[2]:
                    out[n, 0] = c0
                    out[n, 1] = c1
                    out[n, 2] = c2
                    ob[n, 0] = base[m, 0]
                    ob[n, 1] = base[m, 1]
                    for w in range(W):
                        op[n, w] = pending[m, w]
                    n += 1
    return out, ob, op


@njit(cache=True, parallel=True)
def leaf_test(vox, base, pending, origin, vs, Rs, ts, Ks, dists, wh, box, crop, crop_off,
              max_misses, min_views, carve_unseen, vol):
    """The reference rule on single voxels ``vox`` (M, 3), for their still-pending cameras only."""
    C = Rs.shape[0]
    for m in prange(vox.shape[0]):
        i = vox[m, 0]
        j = vox[m, 1]
        k = vox[m, 2]
        X = origin[0] + (i + 0.5) * vs
        Y = origin[1] + (j + 0.5) * vs
        Z = origin[2] + (k + 0.5) * vs
        misses = base[m, 0]
        seen = base[m, 1]
        for c in range(C):
            if ((pending[m, c >> 6] >> np.uint64(c & 63)) & np.uint64(1)) == 0:
                continue
            u, v, z = project_point_nb(X, Y, Z, Rs[c], ts[c], Ks[c], dists[c])
            a = u + 0.5
            b = v + 0.5
            if z > 0.0 and a >= 0.0 and a < wh[c, 0] and b >= 0.0 and b < wh[c, 1]:
                seen += 1
                if not _mask_at(box, crop, crop_off, c, int(a), int(b)):
                    misses += 1
            elif carve_unseen:
                misses += 1
            if misses > max_misses:
                break
        if misses <= max_misses and seen >= min_views:
            vol[i, j, k] = 1
