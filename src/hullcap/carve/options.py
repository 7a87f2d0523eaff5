"""The carving settings: one validated value that travels from the command line to the kernels."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from ..errors import HullcapError

__all__ = ["CarveOptions", "DEFAULT_TOLERANCE_PX", "SCENE_DEFAULTS", "check_volume"]

#: The pipeline's silhouette tolerance (see :func:`hullcap.carve.masks.dilate_masks`): one pixel.
DEFAULT_TOLERANCE_PX = 1.0
#: The take-level callers' scene around the subject (:mod:`hullcap.carve.scene`): the floor, one
#: subject and static scenery removal, which :func:`hullcap.carve.carve` (the bare rule, the
#: dense reference's) leaves off.
SCENE_DEFAULTS = {"floor": True, "single_subject": True, "static": True}


def check_volume(volume) -> tuple:
    """A capture volume ``(x0, y0, z0, x1, y1, z1)`` (metres) checked: six finite numbers with
    ``x0 < x1``, ``y0 < y1``, ``z0 < z1``; returned as a tuple of floats.

    Raises
    ------
    HullcapError
        Naming what is wrong (count, a non-number, an empty or inverted side).
    """
    try:
        v = tuple(float(x) for x in np.asarray(volume, dtype=object).ravel())
    except (TypeError, ValueError):
        raise HullcapError(f"volume {volume!r}: expected six numbers x0,y0,z0,x1,y1,z1 (metres)") from None
    if len(v) != 6 or not all(np.isfinite(v)):
        raise HullcapError(f"volume {volume!r}: expected six finite numbers x0,y0,z0,x1,y1,z1 (metres)")
    bad = [f"{a}0 = {v[i]:g} >= {a}1 = {v[i + 3]:g}" for i, a in enumerate("xyz") if not v[i] < v[i + 3]]
    if bad:
        raise HullcapError(f"volume {list(v)}: the box is empty ({', '.join(bad)}); give the min corner first, "
                           "then the max corner (metres)")
    return v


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
    volume : tuple of 6 floats or None
        The capture volume ``(x0, y0, z0, x1, y1, z1)``, world metres: the subject is searched
        for inside it and voxels whose centre lies outside it are dropped (None: where the
        cameras' cones meet, :func:`hullcap.carve.box.capture_box_from_cameras`).
    floor : bool
        Drop voxels whose centre lies more than ``floor_margin`` below the calibration's z = 0
        (the cones below a foot on the floor meet there too). This and ``single_subject`` and
        ``static`` are off here and on for the take-level callers (:data:`SCENE_DEFAULTS`).
    floor_margin : float
        Metres below z = 0 still kept (>= 0; calibration error and the voxel staircase).
    single_subject : bool
        Keep the largest 26-connected component (the person every camera's silhouette supports)
        and the components within ``subject_gap`` of it; drop the others (another person, a
        ghost where the cones of two views' other silhouettes cross).
    subject_gap : float
        Metres (> 0) from the largest component within which another component counts as a
        part of the same subject (a hand severed by a hole in one mask).
    static : bool
        Take-level (``carve_take``, ``track_take``): remove static scenery, the voxels that stay
        occupied across the take apart from the moving subject
        (:func:`hullcap.carve.scene.find_static`), from every frame before the template.
    static_fraction : float
        A voxel is static when occupied in at least this fraction of the sampled frames (0, 1].
    static_frames : int
        Frames sampled across the take for the static scenery (>= 2).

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
    volume: tuple | None = None
    floor: bool = False
    floor_margin: float = 0.02
    single_subject: bool = False
    subject_gap: float = 0.1
    static: bool = False
    static_fraction: float = 0.9
    static_frames: int = 12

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
        if self.volume is not None:
            object.__setattr__(self, "volume", check_volume(self.volume))
        if not (np.isfinite(self.floor_margin) and self.floor_margin >= 0):
            raise HullcapError(f"floor_margin must be >= 0 metres, got {self.floor_margin}")
        if not (np.isfinite(self.subject_gap) and self.subject_gap > 0):
            raise HullcapError(f"subject_gap must be > 0 metres, got {self.subject_gap}")
        if not 0 < float(self.static_fraction) <= 1:
            raise HullcapError(f"static_fraction must be in (0, 1], got {self.static_fraction}")
        if int(self.static_frames) < 2:
            raise HullcapError(f"static_frames must be >= 2, got {self.static_frames}")
        object.__setattr__(self, "max_misses", int(self.max_misses))
        object.__setattr__(self, "min_views", int(self.min_views))

    @property
    def volume_box(self) -> np.ndarray | None:
        """The capture volume as a (2, 3) ``[min, max]`` box in metres (None: not given)."""
        return None if self.volume is None else np.asarray(self.volume, float).reshape(2, 3)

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
