"""Spatial grids: candidate grids of point sets and their nearest-point lookups.

- :mod:`~hullcap.spatial.records`: how a node stores its ``K`` (4) nearest points (fine and
  lattice records, their scales, decoding);
- :mod:`~hullcap.spatial.sweep`: records of a scattered point set (exact bounded sweep);
- :mod:`~hullcap.spatial.solid`: records of a solid (voxels on the node lattice), from a feature
  transform;
- :mod:`~hullcap.spatial.grid`: :class:`KnnGrid` (one grid) and :class:`GridPack` (one grid per
  segment in one record array);
- :mod:`~hullcap.spatial.lookup`: the nearest-candidate lookup kernels and their numpy twin.

Used by the tracker's likelihood (:mod:`hullcap.track.likelihood`, paper eqs. 5-8), its ICP
(:mod:`hullcap.track.icp`) and limb recovery (:mod:`hullcap.track.recover`).
"""

from .grid import DEFAULT_MARGIN, DEFAULT_SPACING, GridPack, KnnGrid
from .lookup import grid_nearest, grid_nearest_reference
from .records import K, decode_records, record_scale

__all__ = ["DEFAULT_MARGIN", "DEFAULT_SPACING", "GridPack", "K", "KnnGrid", "decode_records", "grid_nearest",
           "grid_nearest_reference", "record_scale"]
