"""Carving one frame: :func:`carve` for cameras and masks, :func:`carve_frame` for a take's frame
with the per-frame policy (the checks, the severed-part fallback), and :func:`masks_with_holes`,
the take-level choice of one miss for holed masks.
"""

from __future__ import annotations

import time
import warnings
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError, HullcapWarning, TakeError
from ..maskio import check_silhouettes
from ..rigcheck import check_rig
from ..volume import VoxelGrid
from .box import capture_box_from_cameras, resolve_grid
from .checks import (
    border_cut_cameras,
    check_coverage,
    check_grid_memory,
    check_max_misses,
    check_take_rig,
)
from .components import remove_small_components
from .hierarchy import CamPack, auto_levels, carve_volume
from .hull import Hull
from .masks import MaskPack, check_masks
from .options import DEFAULT_TOLERANCE_PX, SCENE_DEFAULTS, CarveOptions
from .render import render_hull_masks, uncovered_by
from .scene import clip_volume, keep_subject

__all__ = ["carve", "carve_frame", "masks_with_holes", "SEVERED_FRACTION", "SEVERED_MIN_CAMERAS",
           "SEVERED_UNCOVERED", "HOLES_UNCOVERED"]


# =========================================================================== cameras and masks

def carve(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, options: CarveOptions | None = None,
          bbox: np.ndarray | VoxelGrid | None = None, frame=None, **settings) -> Hull:
    """Visual hull of one frame, coarse to fine (same voxels as
    :func:`hullcap.carve.reference.carve_reference`).

    Parameters
    ----------
    cameras : sequence of Camera
        C cameras.
    masks : sequence of ndarray
        C bool (height, width) silhouettes.
    options : CarveOptions, optional
        The rule and its settings (default ``CarveOptions()``: 1 cm voxels, the strict rule).
    bbox : ndarray or VoxelGrid, optional
        (2, 3) world box ``[min, max]`` in metres to carve (the grid is snapped to multiples of
        the voxel size), a :class:`VoxelGrid`, or None for
        :func:`hullcap.carve.box.bounding_box_from_cameras` (within ``options.z_range``).
    frame : optional
        Only names the frame in error messages.
    **settings
        :class:`CarveOptions` fields that override ``options`` (e.g. ``voxel_size=0.02``).

    Returns
    -------
    Hull
        ``info`` holds the settings, the top block, the voxel count before blob removal, the
        per-level cell counts and the seconds of each step.

    Raises
    ------
    CalibrationError
        An implausible rig (:func:`hullcap.rigcheck.check_rig`, whose warnings only the
        take-level callers issue).
    HullcapError
        Settings out of range, ``max_misses`` that leaves fewer than 2 cameras to agree, or a grid
        too large for the available memory, before carving.

    References
    ----------
    The volumetric models of the paper's Section 2 (volume intersection [6], 1 cm voxels).
    """
    check_rig(cameras, warn=False)
    return _carve(cameras, masks, CarveOptions.resolve(options, settings), bbox=bbox, frame=frame)[0]


def _carve(cameras, masks, opts: CarveOptions, *, bbox, frame, remove=None) -> tuple[Hull, np.ndarray]:
    """:func:`carve` and the occupancy (X, Y, Z) before blob removal (after the capture volume,
    the floor and ``remove``, a :class:`~hullcap.carve.scene.StaticScene`)."""
    t0 = time.perf_counter()
    masks = check_masks(cameras, masks, frame)
    check_max_misses(opts.max_misses, len(cameras))
    cams = CamPack(cameras)
    mp = MaskPack(masks, opts.tolerance_px)
    grid = resolve_grid(cameras, cams, mp, bbox, opts)
    check_grid_memory(grid)
    t1 = time.perf_counter()
    L = auto_levels(grid.voxel_size) if opts.levels is None else int(opts.levels)
    stats: dict = {}
    vol = carve_volume(grid, cams, mp, levels=L, max_misses=opts.max_misses, min_views=opts.min_views,
                       carve_unseen=opts.carve_unseen, conservative=False, stats=stats)
    t2 = time.perf_counter()
    scene = {"outside_volume_or_floor": clip_volume(vol, grid, opts.volume_box,
                                                    opts.floor_margin if opts.floor else None)}
    if remove is not None:
        scene["static_removed"] = remove.remove_from(vol, grid)
    found = remove_small_components(vol, min_component_fraction=opts.min_component_fraction,
                                    min_component_voxels=opts.min_component_voxels, return_labels=opts.single_subject)
    ijk = found
    if opts.single_subject:
        support = remove.support(grid, cameras, masks) if remove is not None and remove.n_voxels else None
        ijk, dropped, gone = keep_subject(*found, grid, opts.subject_gap, support)
        if dropped["components"]:
            scene["other_subjects_dropped"] = dropped
            # not blob removal's: the severed-part fallback looks at what blob removal took
            vol[tuple(gone.T)] = False
    t3 = time.perf_counter()
    info = dict(method="hierarchical", voxel_size=grid.voxel_size, max_misses=opts.max_misses, unseen=opts.unseen,
                min_views=opts.min_views, min_component_fraction=opts.min_component_fraction,
                min_component_voxels=opts.min_component_voxels, top_block=1 << L,
                tolerance_px=float(opts.tolerance_px), voxels_before_blob_removal=int(np.count_nonzero(vol)),
                seconds={"prepare_and_bbox": t1 - t0, "carve": t2 - t1, "components": t3 - t2,
                         "total": t3 - t0}, **stats)
    if any(scene.values()):
        info["scene"] = scene
    if frame is not None:
        info["frame"] = frame
    return Hull(grid, ijk, info), vol


# =========================================================================== a take's frame

#: A capture volume whose bottom lies at most this high (metres) stands on the floor: a hull that
#: reaches it is not named as cut there.
FLOOR_FACE = 0.05
#: :func:`carve_frame` checks for a severed part when the strict hull's blob removal drops more
#: than this fraction of its voxels (about half a hand; measurements: docs/design-notes/carve.md).
SEVERED_FRACTION = 0.006
#: With fewer cameras one miss leaves too much phantom volume: the strict hull is kept.
SEVERED_MIN_CAMERAS = 6
#: A removed part counts as severed subject when, in at least 2 cameras, it covers more than this
#: fraction of the silhouette that the kept hull does not (ghosts cover far less).
SEVERED_UNCOVERED = 0.002


def carve_frame(take, frame: int, *, masks: list | None = None, severed_fallback: bool = True,
                options: CarveOptions | None = None, bbox: np.ndarray | VoxelGrid | None = None,
                remove=None, **settings) -> Hull:
    """Visual hull of one frame of a take; cameras whose mask is declared missing for that frame
    are left out.

    ``severed_fallback``: a hole or cut in one camera's mask severs a hand or a foot from the
    strict hull, blob removal then deletes it, and the tracker cannot get it back. So when the
    strict rule (``max_misses`` 0) loses more than :data:`SEVERED_FRACTION` of the voxels to
    blob removal, at least :data:`SEVERED_MIN_CAMERAS` cameras see the frame, and the removed
    parts cover silhouette pixels that the kept hull does not (more than
    :data:`SEVERED_UNCOVERED` of the silhouette in 2 cameras or more: real subject, not a
    ghost), the frame is carved again with one miss allowed; ``info["severed_fallback"]`` then
    gives the voxels removed and the uncovered fractions. Clean synthetic frames keep the
    strict hull.

    Before the first frame, :func:`hullcap.carve.checks.check_take_rig` checks the take's rig and
    ``max_misses`` (warnings once per take). After carving (on the take's first carved frame and
    every :data:`~hullcap.carve.checks.COVERAGE_EVERY`-th), the hull's coverage of the
    silhouettes is checked (:func:`hullcap.carve.checks.check_coverage`).

    Parameters
    ----------
    take : hullcap.take.Take
    frame : int
        Take frame number.
    masks : list, optional
        The frame's ``take.masks(frame)`` when the caller has read them already (the tracker
        reads the next frame's while it tracks this one).
    severed_fallback : bool
        See above.
    options : CarveOptions, optional
        Default: ``CarveOptions(tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS)``, the
        pipeline's tolerance and scene.
    bbox : ndarray or VoxelGrid, optional
        As for :func:`carve`.
    remove : hullcap.carve.scene.StaticScene, optional
        Static scenery removed from the occupancy before blob removal
        (:func:`hullcap.carve.scene.static_scene`).
    **settings
        :class:`CarveOptions` fields that override ``options``.

    Returns
    -------
    Hull

    Raises
    ------
    TakeError
        Naming the take and the frame when the frame cannot be carved: settings out of range,
        fewer than 2 cameras, an empty silhouette, a full or inverted one
        (:func:`hullcap.maskio.check_silhouettes`), silhouettes that meet nowhere (the subject
        outside the cameras' common view, or a wrong calibration), an empty hull, a hull that
        leaves every camera's silhouette mostly uncovered (the calibration does not fit the masks).
    CalibrationError, HullcapError
        From :func:`hullcap.carve.checks.check_take_rig`.

    Warns
    -----
    HullcapWarning
        When the subject is cut by the image border of some camera or the hull reaches the edge
        of the carving volume (the hull is then cut there too), and for cameras whose silhouette
        the hull mostly leaves uncovered.

    References
    ----------
    The volumetric model of the paper's Section 2, by :func:`carve`.
    """
    where = f"{take.root}: frame {frame}"
    try:
        opts = CarveOptions.resolve(options, settings, tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS)
    except HullcapError as exc:
        raise _frame_error(where, frame, exc) from None
    check_take_rig(take, opts.max_misses)
    if masks is None:
        masks = take.masks(frame)
    keep = _frame_cameras(take, frame, masks, where)
    cams, ms = [take.cameras[i] for i in keep], [masks[i] for i in keep]
    cut = border_cut_cameras(cams, ms)
    if cut:
        warnings.warn(f"{where}: the subject is cut by the image border in camera(s) {', '.join(cut)}: it is "
                      "partly outside those views and the hull loses what they cannot see", HullcapWarning,
                      stacklevel=2)
    try:
        hull, before = _carve(cams, ms, opts, bbox=bbox, frame=frame, remove=remove)
        if severed_fallback and opts.max_misses == 0 and len(cams) >= SEVERED_MIN_CAMERAS:
            hull = _severed_fallback(hull, before, cams, ms, opts, bbox=bbox, frame=frame, remove=remove)
    except HullcapError as exc:
        raise _frame_error(where, frame, exc) from None
    if hull.n_voxels == 0:
        raise TakeError(f"{where}: the visual hull is empty (silhouettes do not agree with "
                        f"the calibration, or the subject left the carving volume)")
    faces = [] if bbox is not None else _faces_reached(hull, cams, opts)
    if faces:
        warnings.warn(f"{where}: the hull reaches the edge of the carving volume at {', '.join(faces)}: the "
                      "subject leaves it and is cut there", HullcapWarning, stacklevel=2)
    if not cut and not faces:  # a subject cut by a border or the box loses coverage for that reason
        # the removed scenery is in the silhouettes too
        check_coverage(take, hull if remove is None else remove.joined(hull), cams, ms, where)
    return hull


def _frame_cameras(take, frame: int, masks: list, where: str) -> list[int]:
    """Indices of the cameras with a mask for ``frame``, checked: at least 2, none empty, none full
    or inverted (:class:`TakeError` naming the camera and what to do)."""
    from ..take import mask_path

    keep = [i for i, m in enumerate(masks) if m is not None]
    if len(keep) < 2:
        raise TakeError(f"{where}: masks in {len(keep)} camera(s) only (the others are declared missing); "
                        "carving needs at least 2")
    empty = {i: not masks[i].any() for i in keep}  # one scan of each mask
    if all(empty.values()):
        raise TakeError(f"{where}: every silhouette is empty (no subject in this frame?)")
    for i in keep:
        if empty[i]:
            raise TakeError(f"{where}: the silhouette of camera {take.cameras[i].name!r} is empty (the subject is "
                            f"outside its view, or the mask is blank); declare frame {frame} missing for "
                            f"{take.cameras[i].name!r} in take.json to carve it without that camera")
    cams = [take.cameras[i] for i in keep]
    check_silhouettes([c.name for c in cams], [masks[i] for i in keep], where, frame,
                      [mask_path(take.root, c.name, frame) for c in cams])
    return keep


def _frame_error(where: str, frame: int, exc: HullcapError) -> TakeError:
    """``exc`` as a :class:`TakeError` naming the take and the frame (a frame's own prefix dropped;
    "no volume" gets the likely cause)."""
    msg = str(exc)
    if msg.startswith(f"frame {frame}: "):
        msg = msg[len(f"frame {frame}: "):]
    if "no volume" in msg:
        msg = (msg[:-2] + ", or" if msg.endswith("?)") else msg + " (") + \
            " is the subject outside the cameras' common view?)"
    return TakeError(f"{where}: {msg}")


def _severed_fallback(hull: Hull, before: np.ndarray, cams, masks, opts: CarveOptions, *, bbox, frame,
                      remove=None) -> Hull:
    """The strict ``hull``, or the one-miss hull when blob removal severed subject from it (see
    :func:`carve_frame`); ``before``: the strict occupancy before blob removal."""
    lost = hull.info["voxels_before_blob_removal"] - hull.n_voxels
    if not lost > SEVERED_FRACTION * hull.info["voxels_before_blob_removal"]:
        return hull
    gone_vol = before.copy()
    gone_vol[tuple(hull.ijk.T)] = False
    gone = Hull(hull.grid, np.argwhere(gone_vol))
    unc = uncovered_by(hull, gone, cams, masks)
    if np.count_nonzero(unc > SEVERED_UNCOVERED) >= 2:
        # the removed parts held silhouette pixels that the rest of the hull does not
        # explain: a part cut off in one view, which the other views still see (a ghost,
        # a blob where the cones meet in empty space, projects onto the body's own
        # pixels and stays removed). One miss keeps it
        hull = _carve(cams, masks, opts.replace(max_misses=1), bbox=bbox, frame=frame, remove=remove)[0]
        hull.info["severed_fallback"] = {"strict_voxels_removed": int(lost),
                                         "uncovered_fraction": [round(float(u), 5) for u in unc]}
    return hull


def _faces_reached(hull: Hull, cams, opts: CarveOptions) -> list[str]:
    """The faces of the searched box (:func:`capture_box_from_cameras`, or the capture volume) that
    the hull reaches, as ``"x = 1.00 m"``."""
    box = capture_box_from_cameras(cams, z_range=opts.z_range) if opts.volume is None else opts.volume_box
    lo, hi = hull.bounds()
    tol = 1.5 * hull.grid.voxel_size
    # the box search snaps outwards to coarse cells, so a cut hull can end a little beyond the box
    # a volume whose bottom is the floor: feet on the floor are not cut by it
    floor = opts.volume is not None and box[0, 2] <= FLOOR_FACE
    faces = [f"{'xyz'[a]} = {box[0, a]:.2f} m" for a in range(3) if lo[a] < box[0, a] + tol
             and not (a == 2 and floor)]
    faces += [f"{'xyz'[a]} = {box[1, a]:.2f} m" for a in range(3) if hi[a] > box[1, a] - tol]
    return faces


# =========================================================================== a take's masks

#: :func:`masks_with_holes` calls a frame's masks holed when, in at least 2 cameras, more than
#: this fraction of the silhouette (pixels at least 2 px inside its edge) is not covered by the
#: strict hull and the one-miss hull covers at least half of that. One miss costs accuracy on
#: clean takes, so only clear holes switch (measurements: docs/design-notes/carve.md).
HOLES_UNCOVERED = 0.005


def masks_with_holes(take, frames=None, *, options: CarveOptions | None = None, n_check: int = 3,
                     **settings) -> dict:
    """Whether a take's masks have holes (background inside the subject).

    A hole in one camera's mask carves a tunnel through the strict hull (every camera must agree),
    and the other cameras' silhouettes then show body inside them that the hull lacks; the
    template built from such a hull and the tracker's targets have the tunnels too. One miss
    allowed closes them (at the cost of some phantom volume where the cones meet), so it is
    chosen for the whole take, every frame alike, when a checked frame is holed
    (:data:`HOLES_UNCOVERED`). Only pixels 2 px inside a silhouette's edge count: at the edge the
    voxels' discretization leaves a few uncovered on clean frames. False-positive blobs leave
    their own pixels uncovered, but the one-miss hull does not cover them either, so they do not
    count. A calibration off by more than the carving tolerance looks the same (one camera's
    cone misses part of the body), and one miss is the remedy there too. With fewer than
    :data:`SEVERED_MIN_CAMERAS` cameras one miss leaves too much phantom volume and the answer
    is always no.

    Parameters
    ----------
    take : hullcap.take.Take
    frames : sequence of int, optional
        Take frame numbers to choose from (default all).
    options : CarveOptions, optional
        Default: ``CarveOptions(tolerance_px=DEFAULT_TOLERANCE_PX)``; the strict hull is carved
        with ``max_misses`` 0, the loose one with 1.
    n_check : int
        Frames checked, spread evenly, the first included.
    **settings
        :class:`CarveOptions` fields that override ``options`` (e.g. ``voxel_size``).

    Returns
    -------
    dict
        ``{"max_misses": 0 or 1, "frames": [checked frames], "uncovered": [per frame (C,) inner
        fractions the strict hull leaves], "uncovered_one_miss": [the same for the one-miss hull,
        where it was carved]}``.
    """
    import cv2

    opts = CarveOptions.resolve(options, settings, tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    sel = list(take.frames if frames is None else frames)
    pick = sorted({sel[int(round(k))] for k in np.linspace(0, len(sel) - 1, max(1, min(n_check, len(sel))))})
    out = {"max_misses": 0, "frames": pick, "uncovered": [], "uncovered_one_miss": []}
    for f in pick:
        masks = take.masks(f)
        keep = [i for i, m in enumerate(masks) if m is not None]
        if len(keep) < SEVERED_MIN_CAMERAS:
            continue
        cams, ms = [take.cameras[i] for i in keep], [masks[i] for i in keep]
        inner = [cv2.erode(m.view(np.uint8), disc).astype(bool) for m in ms]
        n_sil = [np.count_nonzero(m) for m in ms]
        strict = carve_frame(take, f, masks=masks, options=opts.replace(max_misses=0), severed_fallback=False)
        u0 = _uncovered_inside(strict, cams, inner, n_sil)
        out["uncovered"].append([round(float(u), 5) for u in u0])
        if np.count_nonzero(u0 > HOLES_UNCOVERED) < 2:
            continue
        loose = carve_frame(take, f, masks=masks, options=opts.replace(max_misses=1))
        u1 = _uncovered_inside(loose, cams, inner, n_sil)
        out["uncovered_one_miss"].append([round(float(u), 5) for u in u1])
        # holes, not blobs: one miss explains what the strict hull left uncovered
        if np.count_nonzero((u0 > HOLES_UNCOVERED) & (u1 <= 0.5 * u0)) >= 2:
            out["max_misses"] = 1
    return out


def _shell(h: Hull) -> Hull:
    """The boundary voxels of ``h``: a solid's silhouette is theirs (a ray through it enters by one)."""
    from scipy import ndimage

    occ, lo = h.occupancy_box()
    return Hull(h.grid, np.argwhere(occ & ~ndimage.binary_erosion(occ)) + lo)


def _uncovered_inside(h: Hull, cams, inner, n_sil) -> np.ndarray:
    """(C,) fraction of each silhouette (``n_sil`` pixels) whose ``inner`` pixels ``h`` does not cover."""
    seen = render_hull_masks(_shell(h), cams)
    return np.array([np.count_nonzero(i & ~r) / max(n, 1) for i, r, n in zip(inner, seen, n_sil)])
