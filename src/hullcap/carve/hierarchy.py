"""The coarse-to-fine driver: cells of ``2^L`` voxels classified, split and tested level by level.

:func:`carve_volume` starts from cells of ``2^L`` voxels and classifies each from a conservative
bound on the footprint of its voxel centres in every camera (:mod:`hullcap.carve.kernels`). A
cell whose footprint is all silhouette (or all background, or all off-image) in a camera settles
that camera for every voxel inside it; a cell settled in every camera is filled or dropped
whole, and only the cells the silhouette boundaries cross are split, down to single voxels
tested as the reference does. Cost follows the hull's surface, not its volume.
"""

from __future__ import annotations

import math
from typing import Sequence

import numba
import numpy as np

from ..cameras import Camera
from ..threads import numba_threads
from ..volume import VoxelGrid
from .kernels import FULL, MIXED, classify, leaf_test, subdivide
from .masks import MaskPack

__all__ = ["CamPack", "auto_levels", "PARALLEL_MIN_CELLS", "carve_volume"]


class CamPack:
    """Cameras as stacked float64 arrays for the kernels.

    Attributes
    ----------
    R, t, K, dist : ndarray
        (C, 3, 3), (C, 3), (C, 3, 3), (C, 5) float64: rotations, translations (metres),
        intrinsics (pixels) and distortion (k1, k2, p1, p2, k3).
    wh : ndarray
        (C, 2) int64 image width and height in pixels.
    n : int
        C.
    """

    def __init__(self, cameras: Sequence[Camera]):
        self.R = np.ascontiguousarray(np.stack([c.R for c in cameras]))
        self.t = np.ascontiguousarray(np.stack([c.t for c in cameras]))
        self.K = np.ascontiguousarray(np.stack([c.K for c in cameras]))
        self.dist = np.ascontiguousarray(np.stack([c.dist for c in cameras]))
        self.wh = np.array([[c.width, c.height] for c in cameras], dtype=np.int64)
        self.n = len(cameras)


def auto_levels(voxel_size: float, target: float = 0.16) -> int:
    """Top cells of ``2^L`` voxels about ``target`` metres wide (8–16 voxels at 1 cm), 1 ≤ L ≤ 7."""
    return int(min(7, max(1, math.floor(math.log2(max(target / voxel_size, 1.0))))))


#: Levels with fewer cells than this run serially: a parallel launch (and, on a busy machine,
#: waiting for every worker thread to be scheduled) costs more than the work it splits.
PARALLEL_MIN_CELLS = 8192


def _threads(n_cells: int):
    """Run the enclosed kernel on one thread when the level is small."""
    return numba_threads(1 if n_cells < PARALLEL_MIN_CELLS else numba.get_num_threads())


def carve_volume(grid: VoxelGrid, cams: CamPack, mp: MaskPack, *, levels: int, max_misses: int,
                 min_views: int, carve_unseen: bool, conservative: bool, stats: dict) -> np.ndarray:
    """Occupancy of ``grid`` by the coarse-to-fine rule (before blob removal).

    Parameters
    ----------
    grid : VoxelGrid
        The voxels to classify.
    cams : CamPack
    mp : MaskPack
        The cameras and their packed masks.
    levels : int
        Top cells of ``2^levels`` voxels a side.
    max_misses, min_views : int
        The rule (:class:`hullcap.carve.options.CarveOptions`).
    carve_unseen : bool
        A camera that does not see a voxel counts as a miss.
    conservative : bool
        Whole-cell boxes and no final point test: a voxel is set unless it is certainly empty for
        *every* point inside it (used to bound the subject).
    stats : dict
        Receives ``"levels"``: per level, its block size and cell counts.

    Returns
    -------
    ndarray
        (X, Y, Z) uint8, 1 where kept.
    """
    shape = grid.shape.astype(np.int64)
    vol = np.zeros(tuple(shape), np.uint8)
    if grid.n_voxels == 0:
        return vol
    W = (cams.n + 63) // 64
    full_bits = np.full(W, np.uint64(0xFFFFFFFFFFFFFFFF), np.uint64)
    if cams.n % 64:
        full_bits[-1] = np.uint64((1 << (cams.n % 64)) - 1)
    half = 0.0 if conservative else 0.5
    B = 1 << levels
    top = -(-shape // B)
    cells = np.stack(np.meshgrid(*[np.arange(n, dtype=np.int64) for n in top], indexing="ij"), -1).reshape(-1, 3)
    base = np.zeros((len(cells), 2), np.int64)
    pending = np.tile(full_bits, (len(cells), 1))
    per_level = []
    while True:
        if B == 1 and not conservative:
            with _threads(len(cells)):
                leaf_test(cells, base, pending, grid.origin, grid.voxel_size, cams.R, cams.t, cams.K, cams.dist,
                          cams.wh, mp.box, mp.crop, mp.crop_off, max_misses, min_views, carve_unseen, vol)
            per_level.append({"block": 1, "cells": int(len(cells))})
            break
        state = np.empty(len(cells), np.int8)
        with _threads(len(cells)):
            classify(cells, base, pending, B, half, grid.origin, grid.voxel_size, shape, cams.R, cams.t, cams.K,
                     cams.dist, cams.wh, mp.box, mp.sat, mp.sat_off, max_misses, min_views, carve_unseen,
                     conservative and B == 1, state, vol)
        per_level.append({"block": int(B), "cells": int(len(cells)),
                          "full": int(np.count_nonzero(state == FULL)),
                          "mixed": int(np.count_nonzero(state == MIXED))})
        if B == 1 or len(cells) == 0:
            break
        cells, base, pending = subdivide(cells, state, base, pending, B, shape)
        B //= 2
        if len(cells) == 0:
            break
    stats["levels"] = per_level
    return vol
