"""The subject's box: where the silhouette cones meet, found before the grid is made.

Without an explicit box the carving grid covers :func:`bounding_box_from_cameras`: the box of the
region that every camera sees inside its silhouette (up to ``max_misses``), found by conservative
coarse carves of a generous box around the cameras (:func:`capture_box_from_cameras`), so no
voxel the rule keeps there is cut off.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError
from ..rigcheck import check_rig
from ..volume import VoxelGrid, grid_covering, row_bounds
from .checks import check_grid_memory, check_max_misses
from .components import remove_small_components
from .hierarchy import CamPack, auto_levels, carve_volume
from .masks import MaskPack, check_masks
from .options import CarveOptions

__all__ = ["capture_box_from_cameras", "bounding_box_from_cameras", "search_box", "resolve_grid"]


def capture_box_from_cameras(cameras: Sequence[Camera], *, z_range=(-0.5, 3.0), margin: float = 1.0) -> np.ndarray:
    """A generous world box where a subject can be.

    Parameters
    ----------
    cameras : sequence of Camera
    z_range : (float, float)
        The box's heights in metres.
    margin : float
        Metres added in x and y around the cameras' centres and the point nearest all their
        optical axes.

    Returns
    -------
    ndarray
        (2, 3) ``[min, max]`` in metres.
    """
    centres = np.stack([c.center for c in cameras])
    pts = [centres[:, :2]]
    if len(cameras) >= 2:
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for c in cameras:
            d = c.R[2]
            M = np.eye(3) - np.outer(d, d)
            A += M
            b += M @ c.center
        if np.linalg.cond(A) < 1e8:
            p = np.linalg.solve(A, b)
            spread = np.linalg.norm(centres - centres.mean(0), axis=1).max()
            if np.linalg.norm(p - centres.mean(0)) < 5 * spread + 5.0:
                pts.append(p[None, :2])
    xy = np.vstack(pts)
    lo = np.r_[xy.min(0) - margin, float(z_range[0])]
    hi = np.r_[xy.max(0) + margin, float(z_range[1])]
    if not hi[2] > lo[2]:
        raise HullcapError(f"z_range {tuple(z_range)} is empty")
    return np.stack([lo, hi])


def bounding_box_from_cameras(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *,
                              z_range=(-0.5, 3.0), cell: float = 0.04, max_misses: int = 0,
                              unseen: str = "carve", min_views: int = 2, min_component_fraction: float = 0.05,
                              box: np.ndarray | None = None, pad: float = 0.0) -> np.ndarray:
    """The world box of the subject: where the silhouette cones meet.

    Conservative carves (at 16 and 4 cell widths over ``box``, then at ``cell`` metres, each over
    what the previous one kept) keep every cell that *some* point inside could survive with
    ``max_misses``, ``unseen`` and ``min_views`` (see :func:`hullcap.carve.carve`); the box of
    the components of at least ``min_component_fraction`` × the largest, plus ``pad``, is
    returned. The default ``unseen="carve"`` asks for the region every camera sees inside its
    silhouette (up to ``max_misses``): with ``"keep"`` the volumes seen by only a few cameras,
    which real rigs have around the shared field of view, would survive and swell the box.

    Parameters
    ----------
    cameras : sequence of Camera
        C cameras.
    masks : sequence of ndarray
        C (height, width) silhouettes.
    z_range : (float, float)
        Heights in metres of the default ``box`` (:func:`capture_box_from_cameras`).
    cell : float
        The finest search cell, metres.
    max_misses, unseen, min_views, min_component_fraction
        The rule (:class:`hullcap.carve.options.CarveOptions`).
    box : ndarray, optional
        (2, 3) world box to search.
    pad : float
        Metres added on every side.

    Returns
    -------
    ndarray
        (2, 3) ``[min, max]`` in metres.

    Raises
    ------
    HullcapError
        When nothing survives (empty masks, disjoint cones).
    """
    masks = check_masks(cameras, masks)
    rule = CarveOptions(max_misses=max_misses, unseen=unseen, min_views=min_views)
    check_max_misses(rule.max_misses, len(cameras))
    check_rig(cameras, warn=False)
    return search_box(cameras, CamPack(cameras), MaskPack(masks), z_range=z_range, cell=cell,
                      max_misses=rule.max_misses, carve_unseen=rule.carve_unseen, min_views=rule.min_views,
                      min_component_fraction=min_component_fraction, box=box, pad=pad)


def search_box(cameras, cams, mp, *, z_range, cell, max_misses, carve_unseen, min_views,
               min_component_fraction, box, pad) -> np.ndarray:
    """:func:`bounding_box_from_cameras` on packed, checked inputs (``cams`` a
    :class:`~hullcap.carve.hierarchy.CamPack`, ``mp`` a :class:`~hullcap.carve.masks.MaskPack`;
    ``carve_unseen``: ``unseen == "carve"``)."""
    cell = float(cell)
    if not cell > 0:
        raise HullcapError(f"bounding-box cell size must be positive, got {cell}")
    big = capture_box_from_cameras(cameras, z_range=z_range) if box is None else np.asarray(box, float).reshape(2, 3)
    region = big
    for size in (16 * cell, 4 * cell, cell):
        grid = grid_covering(region, size)
        check_grid_memory(grid, f"the box search's grid ({size:g} m cells)")
        stats: dict = {}
        vol = carve_volume(grid, cams, mp, levels=auto_levels(size, 16 * size), max_misses=max_misses,
                            min_views=min_views, carve_unseen=carve_unseen, conservative=True, stats=stats)
        ijk = remove_small_components(vol, min_component_fraction=min_component_fraction)
        if len(ijk) == 0:
            raise HullcapError(
                f"no volume where the silhouettes of the {len(cameras)} cameras meet inside the box "
                f"{np.round(big, 3).tolist()} (empty masks, wrong calibration, or max_misses={max_misses} "
                f"too strict?)")
        lo, hi = row_bounds(ijk)
        region = np.stack([grid.origin + lo * size, grid.origin + (hi + 1) * size])
    return np.stack([region[0] - pad, region[1] + pad])


def resolve_grid(cameras, cams, mp, bbox, options: CarveOptions) -> VoxelGrid:
    """The carving grid: ``bbox`` itself when it is a :class:`VoxelGrid`, else the grid of
    ``options.voxel_size`` covering ``bbox`` ((2, 3) metres) or, when None, the subject's box
    (:func:`search_box` at twice the voxel size, 4 cm at least) searched inside the capture
    volume (``options.volume``, else :func:`capture_box_from_cameras`) and cut to it."""
    if isinstance(bbox, VoxelGrid):
        return bbox
    if bbox is None:
        # where all cones meet, up to max_misses (see bounding_box_from_cameras for why not "keep")
        volume = options.volume_box
        try:
            bbox = search_box(cameras, cams, mp, z_range=options.z_range, cell=max(2 * options.voxel_size, 0.04),
                              max_misses=options.max_misses, carve_unseen=True, min_views=options.min_views,
                              min_component_fraction=options.min_component_fraction, box=volume, pad=0.0)
        except HullcapError as exc:
            if volume is None or "no volume" not in str(exc):
                raise
            raise HullcapError(f"the capture volume {list(options.volume)} m (--volume, [carve] volume) holds "
                               f"no part of the subject: the silhouettes of the {len(cameras)} cameras meet "
                               "nowhere inside it; check its corners (world metres, z up)") from None
        if volume is not None:  # the search snaps outwards to its cells
            bbox = np.stack([np.maximum(bbox[0], volume[0]), np.minimum(bbox[1], volume[1])])
    return grid_covering(np.asarray(bbox, float), options.voxel_size)
