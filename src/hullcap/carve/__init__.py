"""Visual hull carving: occupancy of a voxel grid from calibrated silhouettes.

The rule (the reference, :func:`~hullcap.carve.reference.carve_reference`, applies it literally to
every voxel; the settings are :class:`~hullcap.carve.options.CarveOptions`):

- a voxel's centre is projected into each camera with its lens distortion; the camera *sees* it
  when the centre is in front of the camera (``z_cam > 0``) and rounds to a pixel of the image
  (pixel-centre rule: pixel ``i = floor(u + 0.5)``, seen iff ``0 <= u + 0.5 < width``, same in v);
- a camera that sees the voxel *misses* it when that pixel is background;
- with ``unseen="keep"`` a camera that does not see the voxel says nothing; with
  ``unseen="carve"`` it counts as a miss;
- the voxel is kept when it has at most ``max_misses`` misses and is seen by at least
  ``min_views`` cameras (a point seen by one camera has no depth, hence the default of 2);
- then connected components (26-neighbourhood) smaller than ``min_component_fraction`` × the
  largest one, or than ``min_component_voxels``, are removed.

:func:`carve` gives the same voxel set, coarse to fine (:mod:`~hullcap.carve.hierarchy`, with the
footprint bounds of :mod:`~hullcap.carve.kernels` against the summed-area tables of
:mod:`~hullcap.carve.masks`). Without an explicit ``bbox`` the grid covers the subject's box
(:mod:`~hullcap.carve.box`). Projection is :meth:`hullcap.cameras.Camera.project` exactly
(:func:`hullcap.cameras.project_point_nb`), including the distortion polynomial's fold-back far
outside the field of view.

Where things are:

- ``options``: :class:`CarveOptions`, the settings, validated;
- ``hull``: :class:`Hull`, the result, and its ``.npz`` format;
- ``masks``: mask checks, the tolerance dilation, the packed crops and summed-area tables;
- ``kernels``: the numba footprint, classification and leaf kernels;
- ``hierarchy``: the coarse-to-fine driver;
- ``components``: union-find components and blob removal;
- ``box``: the subject's box;
- ``render``: a hull rendered into the cameras, coverage;
- ``checks``: rig, ``max_misses``, memory, border and coverage checks;
- ``reference``: the dense numpy twin of :func:`carve`;
- ``frame``: :func:`carve`, :func:`carve_frame` and its policy (severed fallback, holes);
- ``scene``: the capture volume, the floor, one subject, static scenery (:class:`StaticScene`);
- ``take``: :func:`carve_take` (``hullcap carve``, :mod:`hullcap.cli.carve`).

Around the rule (:mod:`~hullcap.carve.scene`): voxels outside the capture volume
(``CarveOptions.volume``) or below the floor (z = 0 less ``floor_margin``) are dropped before
blob removal, and so is static scenery found across the take; after it, only the subject (the
largest component and those near it) is kept. :func:`carve` leaves them off (the bare rule);
the take-level callers turn them on (``SCENE_DEFAULTS``).
"""

from .box import bounding_box_from_cameras, capture_box_from_cameras
from .checks import check_grid_memory, check_max_misses, check_take_rig
from .components import remove_small_components
from .frame import (
    HOLES_UNCOVERED,
    SEVERED_FRACTION,
    carve,
    carve_frame,
    masks_with_holes,
)
from .hull import Hull
from .options import DEFAULT_TOLERANCE_PX, SCENE_DEFAULTS, CarveOptions, check_volume
from .reference import carve_reference
from .render import coverage_estimate, render_hull_masks, silhouette_coverage
from .scene import StaticScene, find_static, static_scene
from .take import carve_take

__all__ = [
    "CarveOptions",
    "check_volume",
    "StaticScene",
    "find_static",
    "static_scene",
    "DEFAULT_TOLERANCE_PX",
    "SCENE_DEFAULTS",
    "Hull",
    "carve",
    "carve_frame",
    "carve_take",
    "carve_reference",
    "masks_with_holes",
    "bounding_box_from_cameras",
    "capture_box_from_cameras",
    "render_hull_masks",
    "silhouette_coverage",
    "coverage_estimate",
    "check_max_misses",
    "check_grid_memory",
    "check_take_rig",
    "remove_small_components",
    "SEVERED_FRACTION",
    "HOLES_UNCOVERED",
]
