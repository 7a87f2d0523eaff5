"""The visual hull of a frame (:class:`Hull`) and its ``.npz`` file format."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import HullcapError
from ..volume import VoxelGrid, row_bounds

__all__ = ["Hull"]


@dataclass
class Hull:
    """A visual hull: the occupied voxels of ``grid``.

    Parameters
    ----------
    grid : VoxelGrid
        The carving grid (:mod:`hullcap.volume`'s convention).
    ijk : ndarray
        (N, 3) int64 occupied voxel indices, in C order of the dense volume (x slowest).
    info : dict
        The parameters and measurements of the carve (JSON-serializable).

    Notes
    -----
    File format (:meth:`save_npz`): ``format`` "hullcap-hull", ``version`` 1, ``origin`` (3,)
    metres, ``voxel_size`` metres, ``shape`` (3,), ``ijk`` (N, 3) int32 (int64 for grids of
    2^31 voxels a side or more) and ``info`` as a JSON string.

    References
    ----------
    The paper's volumetric model of a frame (Section 2.2, 1 cm voxels).
    """

    grid: VoxelGrid
    ijk: np.ndarray
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.ijk = np.asarray(self.ijk, dtype=np.int64).reshape(-1, 3)

    @property
    def n_voxels(self) -> int:
        return len(self.ijk)

    def _cached(self, key: str, make):
        # per-hull results the tracker asks for several times a frame; recomputed if ijk is
        # replaced. Read-only, so that no caller changes them under the others
        hit = self.__dict__.get(key)
        if hit is None or hit[0] is not self.ijk:
            value = make()
            for a in value if isinstance(value, tuple) else (value,):
                a.flags.writeable = False
            hit = (self.ijk, value)
            self.__dict__[key] = hit
        return hit[1]

    @property
    def centers(self) -> np.ndarray:
        """(N, 3) float64 world centres of the occupied voxels, metres (read-only)."""
        return self._cached("_centers", lambda: self.grid.centers(self.ijk))

    def occupancy_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(occ, lo)``: the voxels as a dense bool volume over their bounding box and the box's
        minimum corner (3,) in voxel indices (read-only; at least one voxel)."""
        def make():
            lo, hi = row_bounds(self.ijk)
            occ = np.zeros(tuple(hi - lo + 1), dtype=bool)
            occ[tuple((self.ijk - lo).T)] = True
            return occ, lo

        return self._cached("_occupancy", make)

    @property
    def volume(self) -> float:
        """Occupied volume in cubic metres."""
        return self.n_voxels * self.grid.voxel_size ** 3

    def dense(self) -> np.ndarray:
        """(X, Y, Z) bool occupancy volume of ``grid``."""
        vol = np.zeros(tuple(self.grid.shape), dtype=bool)
        if len(self.ijk):
            vol[self.ijk[:, 0], self.ijk[:, 1], self.ijk[:, 2]] = True
        return vol

    def bounds(self) -> np.ndarray:
        """(2, 3) world box of the occupied voxels (their outer faces); NaN if empty."""
        if not len(self.ijk):
            return np.full((2, 3), np.nan)
        g = self.grid
        lo, hi = row_bounds(self.ijk)
        return np.stack([g.origin + lo * g.voxel_size, g.origin + (hi + 1) * g.voxel_size])

    def save_npz(self, path: str | Path) -> None:
        """Write ``path`` (.npz) atomically: a reader sees the old file or the complete new one."""
        from ..io_utils import atomic_path, json_default

        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(
                tmp, format=np.array("hullcap-hull"), version=np.array(1),
                origin=self.grid.origin, voxel_size=np.array(self.grid.voxel_size),
                shape=self.grid.shape, ijk=self.ijk.astype(np.int32 if self._fits32() else np.int64),
                info=np.array(json.dumps(self.info, default=json_default)),
            )

    def _fits32(self) -> bool:
        return bool(np.all(self.grid.shape < 2 ** 31))

    @classmethod
    def load_npz(cls, path: str | Path) -> Hull:
        """Read a hull written by :meth:`save_npz`; raise :class:`HullcapError` naming the file if bad."""
        from ..io_utils import load_npz

        path = Path(path)
        z = load_npz(path, "hull file", [], optional=["format", "origin", "voxel_size", "shape", "ijk", "info"])
        if "format" not in z or str(z["format"]) != "hullcap-hull":
            raise HullcapError(f"{path}: not a hullcap hull file (no format tag)")
        try:
            grid = VoxelGrid(z["origin"], float(z["voxel_size"]), z["shape"])
            ijk = np.asarray(z["ijk"], dtype=np.int64).reshape(-1, 3)
            info = json.loads(str(z["info"])) if "info" in z else {}
        except HullcapError:
            raise
        except Exception as exc:  # a missing or ill-typed array, nested JSON: a foreign or damaged file
            raise HullcapError(f"{path}: cannot be read as a hull ({type(exc).__name__}: {exc})") from exc
        if len(ijk) and (ijk.min() < 0 or np.any(ijk.max(0) >= grid.shape)):
            raise HullcapError(f"{path}: voxel indices fall outside the grid {grid.shape.tolist()}")
        return cls(grid, ijk, info)
