"""A hull rendered into the cameras: its silhouettes, and how much of the masks they cover.

:func:`render_hull_masks` rasterizes each voxel cube's projection (the convex hull of its 8
distorted corner projections); :func:`coverage_estimate` is a cheaper stand-in that marks voxel
centres and dilates them; :func:`uncovered_by` measures what one hull covers of the silhouettes
that another does not (the severed-part test of :func:`hullcap.carve.frame.carve_frame`).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numba import njit

from ..cameras import Camera, project_point_nb
from .hull import Hull
from .masks import check_masks, tight_crop

__all__ = ["render_voxels", "render_hull_masks", "silhouette_coverage", "coverage_estimate", "uncovered_by"]


@njit(cache=True)
def render_voxels(ijk, origin, vs, R, t, K, dist, w, h, out):
    """Rasterize each voxel cube's projection (convex hull of its 8 projected corners) into ``out``.

    ``ijk`` (N, 3) int64 voxels of the grid ``origin`` (3,), ``vs`` metres; one camera's ``R``,
    ``t``, ``K``, ``dist``; ``out`` (h, w) bool image of ``w`` x ``h`` pixels, set where a pixel
    centre falls inside a cube's projection (cubes with a corner behind the camera are skipped).
    """
    px = np.empty(8)
    py = np.empty(8)
    hx = np.empty(17)
    hy = np.empty(17)
    for m in range(ijk.shape[0]):
        behind = False
        for c in range(8):
            X = origin[0] + (ijk[m, 0] + (c & 1)) * vs
            Y = origin[1] + (ijk[m, 1] + ((c >> 1) & 1)) * vs
            Z = origin[2] + (ijk[m, 2] + ((c >> 2) & 1)) * vs
            u, v, z = project_point_nb(X, Y, Z, R, t, K, dist)
            if z <= 0.0:
                behind = True
                break
            px[c] = u
            py[c] = v
        if behind:
            continue
        # Andrew's monotone chain (counter-clockwise in (u, v))
        order = np.argsort(px + 1e-9 * py)
        nh = 0
        for s in range(8):
            q = order[s]
            while nh >= 2 and ((hx[nh - 1] - hx[nh - 2]) * (py[q] - hy[nh - 2])
                               - (hy[nh - 1] - hy[nh - 2]) * (px[q] - hx[nh - 2])) <= 0.0:
                nh -= 1
            hx[nh] = px[q]
            hy[nh] = py[q]
            nh += 1
        lower = nh + 1
        for s in range(6, -1, -1):
            q = order[s]
            while nh >= lower and ((hx[nh - 1] - hx[nh - 2]) * (py[q] - hy[nh - 2])
                                   - (hy[nh - 1] - hy[nh - 2]) * (px[q] - hx[nh - 2])) <= 0.0:
                nh -= 1
            hx[nh] = px[q]
            hy[nh] = py[q]
            nh += 1
        nh -= 1  # last point repeats the first
        i0 = max(int(math.ceil(px.min())), 0)
        i1 = min(int(math.floor(px.max())), w - 1)
        j0 = max(int(math.ceil(py.min())), 0)
        j1 = min(int(math.floor(py.max())), h - 1)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if out[j, i]:
                    continue
                inside = True
                for e in range(nh):
                    ax = hx[e]
                    ay = hy[e]
                    bx = hx[e + 1] if e + 1 < nh else hx[0]
                    by = hy[e + 1] if e + 1 < nh else hy[0]
                    if (bx - ax) * (j - ay) - (by - ay) * (i - ax) < 0.0:
                        inside = False
                        break
                if inside:
                    out[j, i] = True


def render_hull_masks(hull: Hull, cameras: Sequence[Camera]) -> list[np.ndarray]:
    """The hull's silhouette in each camera.

    Parameters
    ----------
    hull : Hull
    cameras : sequence of Camera

    Returns
    -------
    list of ndarray
        Per camera, a bool (height, width) mask of the pixels whose centre falls inside the
        projection of some voxel cube (cube edges taken straight between the distorted
        projections of its corners).
    """
    out = []
    for cam in cameras:
        img = np.zeros((cam.height, cam.width), np.bool_)
        if hull.n_voxels:
            R, t, K, d = cam.as_arrays()
            render_voxels(hull.ijk, hull.grid.origin, hull.grid.voxel_size, R, t, K, d, cam.width, cam.height, img)
        out.append(img)
    return out


def silhouette_coverage(hull: Hull, cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> np.ndarray:
    """The fraction of each mask's silhouette pixels that the hull's projection covers.

    Parameters
    ----------
    hull : Hull
    cameras : sequence of Camera
        C cameras.
    masks : sequence of ndarray
        Their (height, width) silhouettes.

    Returns
    -------
    ndarray
        (C,) float64 in [0, 1] (1 for an empty silhouette).
    """
    masks = check_masks(cameras, masks)
    cov = []
    for m, r in zip(masks, render_hull_masks(hull, cameras)):
        n = np.count_nonzero(m)
        cov.append(1.0 if n == 0 else np.count_nonzero(m & r) / n)
    return np.array(cov)


@njit(cache=True)
def _mark_centres(ijk, origin, vs, R, t, K, dist, x0, y0, out):
    """Set ``out[v - y0, u - x0]`` for the pixel of each voxel centre in front of the camera
    (``out`` (h, w) uint8: the window of the image at ``(x0, y0)``)."""
    h, w = out.shape
    for m in range(ijk.shape[0]):
        X = origin[0] + (ijk[m, 0] + 0.5) * vs
        Y = origin[1] + (ijk[m, 1] + 0.5) * vs
        Z = origin[2] + (ijk[m, 2] + 0.5) * vs
        u, v, z = project_point_nb(X, Y, Z, R, t, K, dist)
        if z <= 0.0:
            continue
        i = int(math.floor(u + 0.5)) - x0
        j = int(math.floor(v + 0.5)) - y0
        if 0 <= i < w and 0 <= j < h:
            out[j, i] = 1


def coverage_estimate(hull: Hull, cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> np.ndarray:
    """A cheap stand-in for :func:`silhouette_coverage` (it reads only the window of the
    silhouette's box).

    Parameters
    ----------
    hull : Hull
    cameras : sequence of Camera
        C cameras.
    masks : sequence of ndarray
        Their (height, width) silhouettes.

    Returns
    -------
    ndarray
        (C,) fraction of each camera's silhouette pixels near the projection of a hull voxel's
        centre (within the projected half-diagonal of a voxel at the hull's nearest depth); 1
        where a silhouette is empty, 0 everywhere when the hull is.
    """
    import cv2

    out = np.ones(len(cameras))
    if hull.n_voxels == 0:
        return np.zeros(len(cameras))
    centres = hull.centers
    vs = hull.grid.voxel_size
    for c, (cam, m) in enumerate(zip(cameras, masks)):
        crop, x0, y0 = tight_crop(np.asarray(m, dtype=bool))
        n_sil = np.count_nonzero(crop)
        if n_sil == 0:
            continue
        z = cam.to_camera(centres[:: max(1, len(centres) // 256)])[:, 2]
        z = z[z > 0]
        if len(z) == 0:
            out[c] = 0.0
            continue
        r = max(1, int(math.ceil(0.9 * vs * float(max(cam.K[0, 0], cam.K[1, 1])) / float(z.min()))))
        img = np.zeros((crop.shape[0] + 2 * r, crop.shape[1] + 2 * r), np.uint8)
        R, t, K, d = cam.as_arrays()
        _mark_centres(hull.ijk, hull.grid.origin, vs, R, t, K, d, x0 - r, y0 - r, img)
        img = cv2.dilate(img, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        out[c] = np.count_nonzero(crop & (img[r:r + crop.shape[0], r:r + crop.shape[1]] != 0)) / n_sil
    return out


def uncovered_by(kept: Hull, gone: Hull, cameras, masks) -> np.ndarray:
    """What ``gone`` covers of the silhouettes that ``kept`` does not.

    In the window around ``gone``'s projection: ``gone`` rendered (:func:`render_voxels`),
    ``kept`` as a disc of its voxels' projected size around each centre that projects there.

    Parameters
    ----------
    kept, gone : Hull
        On grids of the same voxel size.
    cameras : sequence of Camera
        C cameras.
    masks : sequence of ndarray
        Their bool (height, width) silhouettes.

    Returns
    -------
    ndarray
        (C,) fraction of each silhouette's pixels.
    """
    import cv2

    out = np.zeros(len(cameras))
    if gone.n_voxels == 0:
        return out
    vs = kept.grid.voxel_size
    for c, (cam, m) in enumerate(zip(cameras, masks)):
        n_sil = np.count_nonzero(m)
        uv_g, z_g = cam.project_with_depth(gone.centers)
        ok = z_g > 0
        if not ok.any() or n_sil == 0:
            continue
        f = float(max(cam.K[0, 0], cam.K[1, 1]))
        reach = 2.0 + f * vs / float(z_g[ok].min())  # a voxel's projection about its centre's
        lo = np.floor(uv_g[ok].min(axis=0) - reach).astype(int).clip(0, [cam.width, cam.height])
        hi = np.ceil(uv_g[ok].max(axis=0) + reach + 1).astype(int).clip(0, [cam.width, cam.height])
        w, h = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        if w <= 0 or h <= 0:
            continue
        R, t, K, d = cam.as_arrays()
        K = K.copy()
        K[0, 2] -= lo[0]
        K[1, 2] -= lo[1]
        img_g = np.zeros((h, w), np.bool_)
        render_voxels(gone.ijk, gone.grid.origin, vs, R, t, K, d, w, h, img_g)
        want = img_g & m[lo[1]:hi[1], lo[0]:hi[0]]  # silhouette pixels the removed parts cover
        if not want.any():
            continue
        # the kept voxels' footprints there as discs around their centres' pixels: rendering the
        # thousands of voxels behind a ghost is slow, and the test needs no exact edge
        uv_k, z_k = cam.project_with_depth(kept.centers)
        near = (z_k > 0) & np.all((uv_k > lo - reach) & (uv_k < hi + reach), axis=1)
        img_k = np.zeros((h, w), np.uint8)
        if near.any():
            px = np.rint(uv_k[near] - lo).astype(np.int64)
            inside = np.all((px >= 0) & (px < [w, h]), axis=1)
            img_k[px[inside, 1], px[inside, 0]] = 1
            r = int(np.ceil(0.9 * vs * f / float(z_k[near].min())))  # √3/2 voxel: the cube's reach
            img_k = cv2.dilate(img_k, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        out[c] = np.count_nonzero(want & (img_k == 0)) / n_sil
    return out
