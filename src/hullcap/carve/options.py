"""The carving settings: one validated value that travels from the command line to the kernels."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import HullcapError

__all__ = ["CarveOptions", "DEFAULT_TOLERANCE_PX"]

#: The pipeline's silhouette tolerance (see :func:`hullcap.carve.masks.dilate_masks`): one pixel.
DEFAULT_TOLERANCE_PX = 1.0


@dataclass(frozen=True)
class CarveOptions:
    """How a frame is carved (the rule of :mod:`hullcap.carve`), checked when made.

    Parameters
    ----------
    voxel_size : float
        Voxel edge in metres (> 0); ignored when the grid is given.
    max_misses : int
        Silhouettes a voxel may miss and still be kept (>= 0; at most the camera count - 2, checked
        against the cameras when carving, :func:`hullcap.carve.checks.check_max_misses`).
    unseen : {"keep", "carve"}
        What a camera that does not see a voxel does to it: nothing, or count a miss.
    min_views : int
        Cameras that must see a kept voxel (>= 0; a point seen by one camera has no depth).
    min_component_fraction : float
        Connected components smaller than this × the largest are removed.
    min_component_voxels : int
        And those smaller than this many voxels.
    levels : int or None
        Top cells of ``2^levels`` voxels, 0..12 (None: about 16 cm,
        :func:`hullcap.carve.hierarchy.auto_levels`).
    z_range : (float, float)
        Heights in metres (``lo < hi``) of the box searched for the subject when no box is given.
    tolerance_px : float
        A camera counts a voxel as inside when its centre projects within that many pixels of the
        silhouette (>= 0; 0 is the strict centre rule; the take-level callers default to
        :data:`DEFAULT_TOLERANCE_PX`).

    Raises
    ------
    HullcapError
        A value out of its range, with the messages of the checks it gathers.

    References
    ----------
    The paper carves its volumetric models from multi-view silhouettes [6] at 1 cm voxels
    (Section 2.2).
    """

    voxel_size: float = 0.01
    max_misses: int = 0
    unseen: str = "keep"
    min_views: int = 2
    min_component_fraction: float = 0.05
    min_component_voxels: int = 0
    levels: int | None = None
    z_range: tuple = (-0.5, 3.0)
    tolerance_px: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(float(self.voxel_size)) and float(self.voxel_size) > 0):
            raise HullcapError(f"voxel size {self.voxel_size!r} m must be positive")
        if self.unseen not in ("keep", "carve"):
            raise HullcapError(f"unseen must be 'keep' or 'carve', got {self.unseen!r}")
        if int(self.max_misses) < 0:
            raise HullcapError(f"max_misses must be >= 0, got {self.max_misses}")
        if int(self.min_views) < 0:
            raise HullcapError(f"min_views must be >= 0, got {self.min_views}")
        if self.tolerance_px < 0 or not np.isfinite(self.tolerance_px):
            raise HullcapError(f"tolerance_px must be >= 0, got {self.tolerance_px}")
        if self.levels is not None and not 0 <= int(self.levels) <= 12:
            raise HullcapError(f"levels must be in 0..12, got {self.levels}")
        if not float(self.z_range[1]) > float(self.z_range[0]):
            raise HullcapError(f"z_range {tuple(self.z_range)} is empty")
        object.__setattr__(self, "max_misses", int(self.max_misses))
        object.__setattr__(self, "min_views", int(self.min_views))

    @property
    def carve_unseen(self) -> bool:
        """A camera that does not see a voxel counts as a miss (``unseen == "carve"``)."""
        return self.unseen == "carve"

    def replace(self, **settings) -> CarveOptions:
        """These options with ``settings`` (field names) changed, checked again."""
        return dataclasses.replace(self, **settings) if settings else self

    @classmethod
    def resolve(cls, options: CarveOptions | None = None, settings: Mapping | None = None,
                **defaults) -> CarveOptions:
        """``options`` (or, when None, ``CarveOptions(**defaults)``) with ``settings`` changed.

        Parameters
        ----------
        options : CarveOptions or None
            The caller's options.
        settings : mapping, optional
            Field names and values that override them (a public function's keyword arguments).
        **defaults
            The caller's defaults where it differs from this class's (e.g. ``tolerance_px``).

        Returns
        -------
        CarveOptions
        """
        base = cls(**defaults) if options is None else options
        return base.replace(**dict(settings or {}))
