"""The carving rule applied literally: every voxel centre tested in every camera with numpy.

:func:`carve_reference` is the plain twin of :func:`hullcap.carve.carve` (the same voxels, by the
same float operations in the same order as the kernels): the tests compare the two, and it is
the definition to read.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..volume import VoxelGrid, grid_covering
from .box import resolve_grid
from .checks import check_max_misses
from .components import blob_rule_active, keep_sizes
from .hierarchy import CamPack
from .hull import Hull
from .masks import MaskPack, check_masks, dilate_masks
from .options import CarveOptions

__all__ = ["carve_reference"]


def carve_reference(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, options: CarveOptions | None = None,
                    bbox: np.ndarray | VoxelGrid | None = None, chunk: int = 1 << 18, frame=None,
                    **settings) -> Hull:
    """Reference carve: every voxel centre tested in every camera with plain numpy (slow).

    Parameters
    ----------
    cameras, masks, options, bbox, frame, **settings
        As for :func:`hullcap.carve.carve` (``levels`` is ignored).
    chunk : int
        Voxels tested at a time.

    Returns
    -------
    Hull
        The same voxels as :func:`hullcap.carve.carve`'s; blob removal by ``scipy.ndimage.label``.
    """
    from scipy import ndimage

    opts = CarveOptions.resolve(options, settings)
    masks = dilate_masks(check_masks(cameras, masks, frame), opts.tolerance_px)
    check_max_misses(opts.max_misses, len(cameras))
    max_misses, carve_unseen, min_views = opts.max_misses, opts.carve_unseen, opts.min_views
    if isinstance(bbox, VoxelGrid):
        grid = bbox
    elif bbox is None:  # the box is an input of the rule, not part of it: share carve's
        grid = resolve_grid(cameras, CamPack(cameras), MaskPack(masks), None, opts)
    else:
        grid = grid_covering(np.asarray(bbox, float), opts.voxel_size)
    shape = tuple(int(s) for s in grid.shape)
    n = grid.n_voxels
    occ = np.zeros(n, bool)
    o, vs = grid.origin, grid.voxel_size
    for s in range(0, n, chunk):
        lin = np.arange(s, min(n, s + chunk))
        i, j, k = np.unravel_index(lin, shape)
        # the same float operations, in the same order, as the kernels
        X = o[0] + (i + 0.5) * vs
        Y = o[1] + (j + 0.5) * vs
        Z = o[2] + (k + 0.5) * vs
        misses = np.zeros(len(lin), np.int64)
        seen = np.zeros(len(lin), np.int64)
        for cam, m in zip(cameras, masks):
            R, t, K, d = cam.R, cam.t, cam.K, cam.dist
            xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
            yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
            zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                x = xc / zc
                y = yc / zc
                r2 = x * x + y * y
                radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
                xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x)
                yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y
                a = (K[0, 0] * xd + K[0, 1] * yd + K[0, 2]) + 0.5
                b = (K[1, 1] * yd + K[1, 2]) + 0.5
                vis = (zc > 0.0) & (a >= 0.0) & (a < cam.width) & (b >= 0.0) & (b < cam.height)
            hit = np.zeros(len(lin), bool)
            hit[vis] = m[b[vis].astype(np.int64), a[vis].astype(np.int64)]
            seen += vis
            misses += vis & ~hit
            if carve_unseen:
                misses += ~vis
        occ[lin] = (misses <= max_misses) & (seen >= min_views)
    vol = occ.reshape(shape)
    if blob_rule_active(opts.min_component_fraction, opts.min_component_voxels):
        lab, nlab = ndimage.label(vol, structure=np.ones((3, 3, 3), bool))
        sizes = np.bincount(lab.ravel(), minlength=nlab + 1)
        sizes[0] = 0
        vol = keep_sizes(sizes, opts.min_component_fraction, opts.min_component_voxels)[lab]
    ijk = np.argwhere(vol).astype(np.int64)
    info = dict(method="dense-numpy", voxel_size=grid.voxel_size, max_misses=max_misses, unseen=opts.unseen,
                min_views=min_views, min_component_fraction=opts.min_component_fraction,
                min_component_voxels=opts.min_component_voxels, voxels_before_blob_removal=int(occ.sum()))
    return Hull(grid, ijk, info)
