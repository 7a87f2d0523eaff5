"""Voxel grids.

Convention (the only one in the package): a grid is ``origin`` (3,) — the world position in
metres of the min corner of voxel ``(0, 0, 0)`` — a cubic ``voxel_size`` in metres and a
``shape`` (3,) of voxel counts along x, y, z. The centre of voxel ``ijk`` is
``origin + (ijk + 0.5) * voxel_size``; voxel ``ijk`` spans ``[origin + ijk * voxel_size,
origin + (ijk + 1) * voxel_size)``. Dense volumes are indexed ``volume[i, j, k]`` (x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .errors import HullcapError

__all__ = ["VoxelGrid", "grid_covering", "row_bounds"]


@dataclass
class VoxelGrid:
    """A regular grid of cubic voxels.

    Attributes: ``origin`` (3,) float64 metres (min corner), ``voxel_size`` metres,
    ``shape`` (3,) int64 voxel counts along x, y, z.
    """

    origin: np.ndarray
    voxel_size: float
    shape: np.ndarray

    def __post_init__(self) -> None:
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.voxel_size = float(self.voxel_size)
        self.shape = np.asarray(self.shape, dtype=np.int64).reshape(3)
        if not np.all(np.isfinite(self.origin)):
            raise HullcapError(f"voxel grid origin {self.origin.tolist()} is not finite")
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise HullcapError(f"voxel size {self.voxel_size!r} m must be positive")
        if np.any(self.shape < 0):
            raise HullcapError(f"voxel grid shape {self.shape.tolist()} has negative sizes")

    @property
    def n_voxels(self) -> int:
        return int(np.prod(self.shape))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) world box ``[min corner, max corner]`` in metres."""
        return np.stack([self.origin, self.origin + self.shape * self.voxel_size])

    def centers(self, ijk: np.ndarray) -> np.ndarray:
        """World centres (N, 3) float64 of voxel indices ``ijk`` (N, 3) int."""
        ijk = np.asarray(ijk)
        return self.origin + (ijk + 0.5) * self.voxel_size

    def index(self, points: np.ndarray) -> np.ndarray:
        """Index (N, 3) int64 of the voxel holding each world point (N, 3); may lie outside the grid."""
        p = np.asarray(points, dtype=np.float64)
        return np.floor((p - self.origin) / self.voxel_size).astype(np.int64)

    def contains(self, ijk: np.ndarray) -> np.ndarray:
        """(N,) bool: index ``ijk`` (N, 3) lies inside the grid."""
        ijk = np.asarray(ijk)
        return np.all((ijk >= 0) & (ijk < self.shape), axis=-1)

    def all_centers(self) -> np.ndarray:
        """(X, Y, Z, 3) centres of every voxel (float64; mind the memory on big grids)."""
        axes = [self.origin[d] + (np.arange(self.shape[d]) + 0.5) * self.voxel_size for d in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, VoxelGrid):
            return NotImplemented
        return (self.voxel_size == other.voxel_size and np.array_equal(self.origin, other.origin)
                and np.array_equal(self.shape, other.shape))


def grid_covering(box: np.ndarray, voxel_size: float, *, snap: bool = True) -> VoxelGrid:
    """The smallest grid of ``voxel_size`` (metres) voxels covering ``box`` (2, 3) ``[min, max]``.

    With ``snap`` the origin lies on the world lattice of multiples of ``voxel_size``, so grids of
    different frames (or of boxes that differ) share voxel boundaries and indices differ by an
    integer offset.
    """
    box = np.asarray(box, dtype=np.float64).reshape(2, 3)
    if not np.all(np.isfinite(box)):
        raise HullcapError(f"box {box.tolist()} is not finite")
    if np.any(box[1] < box[0]):
        raise HullcapError(f"box {box.tolist()} has max < min")
    vs = float(voxel_size)
    if not (np.isfinite(vs) and vs > 0):
        raise HullcapError(f"voxel size {voxel_size!r} m must be positive")
    if snap:
        lo = np.floor(box[0] / vs) * vs
        hi_idx = np.ceil(box[1] / vs - 1e-9)
        shape = np.maximum(hi_idx - np.floor(box[0] / vs), 1).astype(np.int64)
    else:
        lo = box[0].copy()
        shape = np.maximum(np.ceil((box[1] - box[0]) / vs - 1e-9), 1).astype(np.int64)
    return VoxelGrid(lo, vs, shape)


@njit(cache=True, nogil=True)
def row_bounds(P):
    """Per-column minimum and maximum of the rows of ``P``, in one pass (faster than numpy's
    ``min(axis=0)`` and ``max(axis=0)``: docs/design-notes/carve.md).

    Parameters
    ----------
    P : ndarray
        (N, 3), N >= 1, any number type (voxel indices, points).

    Returns
    -------
    lo, hi : ndarray
        (3,) each, of ``P``'s type.
    """
    lo = P[0].copy()
    hi = P[0].copy()
    for q in range(1, P.shape[0]):
        for e in range(3):
            v = P[q, e]
            if v < lo[e]:
                lo[e] = v
            if v > hi[e]:
                hi[e] = v
    return lo, hi
