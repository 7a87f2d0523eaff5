"""The checks around carving: the rule against the rig, the grid against the memory, the
silhouettes against the image borders and the hull against the silhouettes.

They raise or warn before anything is allocated (:func:`check_max_misses`,
:func:`check_grid_memory`, :func:`check_take_rig`) or after a frame is carved
(:func:`check_coverage`: a calibration that does not fit the masks).
"""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError, HullcapWarning, TakeError
from ..rigcheck import check_rig, rig_fingerprint
from ..volume import VoxelGrid
from .hull import Hull
from .render import coverage_estimate

__all__ = ["check_max_misses", "BYTES_PER_VOXEL", "MEMORY_FRACTION", "check_grid_memory", "check_take_rig",
           "border_cut_cameras", "COVERAGE_MIN", "COVERAGE_EVERY", "UNEXPLAINED_NOTE", "check_coverage"]


def check_max_misses(max_misses: int, n_cameras: int, what: str = "cameras") -> None:
    """Check that ``max_misses`` leaves at least 2 of ``n_cameras`` that must agree.

    With ``n_cameras - 1`` misses or more a voxel needs one silhouette or none, and the hull fills
    the cones of single cameras (the whole box).

    Parameters
    ----------
    max_misses, n_cameras : int
    what : str
        Names the cameras in the message.

    Raises
    ------
    HullcapError
        ``max_misses > max(n_cameras - 2, 0)``.
    """
    m, n = int(max_misses), int(n_cameras)
    if m > max(n - 2, 0):
        need = n - m
        most = f"at most {n - 2}" if n >= 2 else "0"
        raise HullcapError(
            f"max_misses (--max-misses) {m} with {n} {what}: a voxel would need {max(need, 0)} silhouette(s) to "
            f"agree and the hull would fill the volume; at least 2 cameras must agree, so use {most}")


#: Bytes :func:`carve` may allocate per voxel of its grid, at worst (a grid the hull fills): the
#: occupancy (1), the hull's int64 indices (24) and their copy when saved or cropped.
BYTES_PER_VOXEL = 40
#: Fraction of the machine's available memory a carve may plan to use.
MEMORY_FRACTION = 0.5


def check_grid_memory(grid: VoxelGrid, what: str = "the carving grid") -> None:
    """Check, before anything is allocated, that carving ``grid`` fits in memory.

    A grid under 256 MB (:data:`BYTES_PER_VOXEL` per voxel) is never refused (no memory query).

    Parameters
    ----------
    grid : VoxelGrid
    what : str
        Names the grid in the message.

    Raises
    ------
    HullcapError
        With the estimate, when the grid could need more than :data:`MEMORY_FRACTION` of the
        available memory.
    """
    need = float(np.prod(grid.shape.astype(np.float64))) * BYTES_PER_VOXEL
    if need < 256e6:
        return
    import psutil

    avail = float(psutil.virtual_memory().available)
    if need <= MEMORY_FRACTION * avail:
        return
    ext = grid.shape * grid.voxel_size
    raise HullcapError(
        f"{what} is {ext[0]:.3g} x {ext[1]:.3g} x {ext[2]:.3g} m at {grid.voxel_size:g} m voxels: "
        f"{need / BYTES_PER_VOXEL:.3g} voxels, up to {need / 1e9:.3g} GB, more than {MEMORY_FRACTION:g} of the "
        f"{avail / 1e9:.3g} GB available; use a larger --voxel-size or a smaller volume (bbox / z_range), "
        "or check the calibration's units")


def check_take_rig(take, max_misses: int = 0) -> None:
    """The checks a take's carving needs once, before any frame.

    Parameters
    ----------
    take : hullcap.take.Take
    max_misses : int
        Checked against the take's camera count (:func:`check_max_misses`).

    Raises
    ------
    HullcapError
        ``max_misses`` too large, naming ``take.root``.
    CalibrationError
        An implausible rig (:func:`hullcap.rigcheck.check_rig`, whose warnings are issued once per
        take and rig), naming ``take.root``'s cameras.json.
    """
    try:
        check_max_misses(max_misses, len(take.cameras), "cameras in the take")
    except HullcapError as exc:
        raise HullcapError(f"{take.root}: {exc}") from None
    key = rig_fingerprint(take.cameras)
    if take.__dict__.get("_rig_checked") == key:
        return
    check_rig(take.cameras, where=str(take.root / "cameras.json"))
    take.__dict__["_rig_checked"] = key


def border_cut_cameras(cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> list[str]:
    """The cameras whose silhouette is cut by their image border.

    A silhouette counts as cut when a connected part of it at least a tenth the size of its largest
    part touches the outermost pixel rows or columns; small specks there (segmentation noise, as
    in the INRIA dancer's silhouettes) do not count. Only cameras whose border holds subject pixels
    are labelled, so the usual case costs four edge reads per mask.

    Parameters
    ----------
    cameras : sequence of Camera
    masks : sequence of ndarray
        Their bool (height, width) silhouettes.

    Returns
    -------
    list of str
        ``"cam (left edge, N px)"`` per cut camera (every cut side, ``;``-separated).
    """
    import cv2

    out = []
    for cam, m in zip(cameras, masks):
        edges = {"top": m[0], "bottom": m[-1], "left": m[:, 0], "right": m[:, -1]}
        if not any(e.any() for e in edges.values()):
            continue
        n, lab, stats, _ = cv2.connectedComponentsWithStats(m.view(np.uint8), connectivity=8)
        area = stats[1:, cv2.CC_STAT_AREA]
        big = 1 + np.flatnonzero(area >= 0.1 * area.max())
        touched = np.zeros(n, bool)
        touched[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = True
        if touched[big].any():
            sides = [f"{k} edge, {int(e.sum())} px" for k, e in edges.items() if e.any()]
            out.append(f"{cam.name} ({'; '.join(sides)})")
    return out


#: A camera whose silhouette the hull's projection covers less than this fraction of has lost
#: most of it (a warning); every camera under it: the calibration does not fit the masks (an
#: error). Good takes, synthetic and real, cover nearly all of every silhouette.
COVERAGE_MIN = 0.5
#: :func:`carve_frame` measures the coverage on a take's first carved frame and every this many
#: after (a bad calibration spoils every frame alike, and the estimate is not free).
COVERAGE_EVERY = 10
#: A camera whose silhouette the kept hull leaves more than this fraction of unexplained sees
#: something the others do not: another person or an object seen by few views, left out of the
#: hull (a note, once per take; when a camera is under :data:`COVERAGE_MIN`, the warning of a
#: bad calibration instead).
UNEXPLAINED_NOTE = 0.1


def check_coverage(take, hull: Hull, cams, masks, where: str) -> None:
    """Check that the hull covers the cameras' silhouettes, on every :data:`COVERAGE_EVERY`-th call
    for ``take`` (the first included).

    Parameters
    ----------
    take : hullcap.take.Take
        Counts the calls and remembers the cameras warned about.
    hull : Hull
    cams : sequence of Camera
    masks : sequence of ndarray
        The frame's cameras and their bool (height, width) silhouettes.
    where : str
        Names the take and frame in messages.

    Warns
    -----
    HullcapWarning
        Once per camera and take, for each camera whose silhouette the hull covers less than
        :data:`COVERAGE_MIN` of (:func:`hullcap.carve.render.coverage_estimate`), and once per
        take for the cameras that leave more than :data:`UNEXPLAINED_NOTE` of theirs
        unexplained (``hull.info["unexplained"]`` then gives every camera's fraction).

    Raises
    ------
    TakeError
        When that holds for every camera (the calibration does not fit the masks).
    """
    n = take.__dict__.get("_coverage_calls", 0)
    take.__dict__["_coverage_calls"] = n + 1
    if n % COVERAGE_EVERY:
        return
    cov = coverage_estimate(hull, cams, masks)
    other = _apart_cameras(hull, cams, masks, cov)
    low = [(c.name, float(v)) for c, v in zip(cams, cov) if v < COVERAGE_MIN and c.name not in other]
    _note_unexplained(take, hull, cams, cov, where, other)
    if not low:
        return
    if len(low) == len(cams):
        raise TakeError(f"{where}: the hull covers only {100 * min(cov):.0f}-{100 * max(cov):.0f} % of every camera's "
                        "silhouette (the cameras' cones meet in a small part of the subject): the calibration does "
                        "not fit the masks; check each camera's K, R, t and distortion, and that the masks are "
                        "this take's")
    warned = take.__dict__.setdefault("_coverage_warned", set())
    new = [(nm, v) for nm, v in low if nm not in warned]
    warned.update(nm for nm, _ in new)
    if new:
        which = ", ".join(f"{nm!r} ({100 * v:.0f} %)" for nm, v in new)
        warnings.warn(f"{where}: the hull covers under {100 * COVERAGE_MIN:.0f} % of the silhouette of camera(s) "
                      f"{which}: it lost most of what they see, probably a bad calibration of one of them or of a "
                      "camera whose cone cuts the others' (later frames are not reported)", HullcapWarning,
                      stacklevel=3)


def _apart_cameras(hull: Hull, cams, masks, cov: np.ndarray) -> set:
    """The cameras whose silhouette the hull leaves more than :data:`UNEXPLAINED_NOTE` unexplained,
    mostly (half of it or more) in 8-connected blobs that the hull's projection does not touch:
    something beside the subject (another person, an object), not a miscalibrated subject."""
    import cv2

    out = set()
    pts = hull.centers[:: max(1, hull.n_voxels // 20000)]
    for cam, m, v in zip(cams, masks, cov):
        if not v < 1.0 - UNEXPLAINED_NOTE:
            continue
        n, lab = cv2.connectedComponents(np.asarray(m, np.uint8), connectivity=8)
        uv = np.round(cam.project(pts)).astype(np.int64)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
        touched = np.zeros(n, bool)
        touched[lab[uv[ok, 1], uv[ok, 0]]] = True
        touched[0] = True
        area = np.bincount(lab.ravel(), minlength=n)
        apart = area[~touched].sum() / max(int(area[1:].sum()), 1)
        if apart >= 0.5 * (1.0 - v):
            out.add(cam.name)
    return out


def _note_unexplained(take, hull: Hull, cams, cov: np.ndarray, where: str, other: set) -> None:
    """The note of :func:`check_coverage` on the cameras whose silhouette the hull leaves more than
    :data:`UNEXPLAINED_NOTE` unexplained, mostly apart from the subject (``other``,
    :func:`_apart_cameras`): a second person or an object that few views see (the
    other views' silhouettes carve it away); every camera's share in ``hull.info["unexplained"]``."""
    if not (cov < 1.0 - UNEXPLAINED_NOTE).any():
        return
    hull.info["unexplained"] = {c.name: round(1.0 - float(v), 4) for c, v in zip(cams, cov)}
    # a loss that is not apart from the subject is the calibration's (check_coverage's warning)
    odd = [(c.name, 1.0 - float(v)) for c, v in zip(cams, cov) if c.name in other]
    if not odd or take.__dict__.get("_unexplained_noted"):
        return
    take.__dict__["_unexplained_noted"] = True
    which = ", ".join(f"{nm!r} ({100 * u:.0f} %)" for nm, u in odd)
    warnings.warn(f"{where}: the hull leaves part of the silhouette of camera(s) {which} unexplained: those "
                  "views see something the other cameras do not (another person, an object seen by few views), "
                  "which the hull leaves out; the hull is the subject that every camera supports (later frames "
                  "are not reported)", HullcapWarning, stacklevel=4)
