"""Visual hull carving: occupancy of a voxel grid from calibrated silhouettes.

The rule (the reference, :func:`carve_dense_numpy`, applies it literally to every voxel):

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

:func:`carve` gives the same voxel set, coarse to fine: it starts from cells of ``2^L`` voxels and
classifies each cell from a conservative bound on the footprint of its voxel centres in every
camera (the exact perspective box of the 8 corners, then interval arithmetic through the
distortion polynomial) against per-camera summed-area tables of the masks. A cell whose
footprint is all silhouette (or all background, or all off-image) in a camera settles that camera
for every voxel inside it; a cell settled in every camera is filled or dropped whole, and only the
cells the silhouette boundaries cross are split, down to single voxels tested as the reference
does. Cost follows the hull's surface, not its volume.

Without an explicit ``bbox`` the grid covers :func:`bounding_box_from_cameras`: the box of the
region that every camera sees inside its silhouette (up to ``max_misses``), found by conservative
coarse carves of a generous box around the cameras, so no voxel the rule keeps there is cut off.
Projection is :meth:`hullcap.cameras.Camera.project` exactly (:func:`project_point_nb`),
including the distortion polynomial's fold-back far outside the field of view.
"""

from __future__ import annotations

import inspect
import json
import math
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import numba
from numba import njit, prange

from .cameras import Camera, project_point_nb
from . import rules
from .errors import HullcapError, HullcapWarning, TakeError
from .maskio import check_silhouettes
from .rigcheck import check_rig, rig_fingerprint
from .volume import VoxelGrid, _bounds, grid_covering

__all__ = [
    "Hull",
    "masks_with_holes",
    "carve",
    "carve_dense_numpy",
    "bounding_box_from_cameras",
    "capture_box_from_cameras",
    "render_hull_masks",
    "silhouette_coverage",
    "coverage_estimate",
    "check_max_misses",
    "check_grid_memory",
    "check_take_rig",
    "remove_small_components",
]

_EMPTY = np.int8(0)
_FULL = np.int8(1)
_MIXED = np.int8(2)

# Cells whose nearest point is closer to a camera's plane than this (metres) are not bounded
# in that camera (their footprint is unbounded); they are split until they are not.
_Z_EPS = 1e-6
# Footprint bounds are widened by this many pixels (plus a relative term) so that rounding in
# the per-voxel projection can never put a centre outside its cell's bound.
_PAD_ABS = 1e-6
_PAD_REL = 1e-10


# =========================================================================== the result

@dataclass
class Hull:
    """A visual hull: the occupied voxels of ``grid``.

    ``ijk`` (N, 3) int64 occupied voxel indices in C order of the dense volume (x slowest);
    ``info``: the parameters and measurements of the carve (JSON-serializable).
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
            lo, hi = _bounds(self.ijk)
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
        lo, hi = _bounds(self.ijk)
        return np.stack([g.origin + lo * g.voxel_size, g.origin + (hi + 1) * g.voxel_size])

    def save_npz(self, path: str | Path) -> None:
        """Write ``path`` (.npz) atomically: a reader sees the old file or the complete new one."""
        from .io_utils import atomic_path, json_default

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
    def load_npz(cls, path: str | Path) -> "Hull":
        """Read a hull written by :meth:`save_npz`; raise :class:`HullcapError` naming the file if bad."""
        from .io_utils import load_npz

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


# =========================================================================== inputs

def _check_inputs(cameras: Sequence[Camera], masks: Sequence[np.ndarray], frame=None) -> list[np.ndarray]:
    """Masks as C-contiguous bool arrays matching their cameras; TakeError naming the camera if not."""
    where = "" if frame is None else f"frame {frame}: "
    if len(cameras) == 0:
        raise HullcapError(f"{where}no cameras to carve with")
    if len(masks) != len(cameras):
        raise TakeError(f"{where}{len(masks)} masks for {len(cameras)} cameras")
    out = []
    for cam, m in zip(cameras, masks):
        m = np.asarray(m)
        if m.shape != (cam.height, cam.width):
            raise TakeError(f"{where}camera {cam.name!r}: mask has shape {m.shape} but the camera is "
                            f"{cam.width}x{cam.height} (expected shape ({cam.height}, {cam.width}))")
        if m.dtype != np.bool_:
            m = m != 0
        out.append(np.ascontiguousarray(m))
    return out


def _disc(tolerance_px: float) -> np.ndarray | None:
    """The structuring element of :func:`dilate_masks` (uint8, side 2r + 1), None when r = 0."""
    if tolerance_px < 0 or not np.isfinite(tolerance_px):
        raise HullcapError(f"tolerance_px must be >= 0, got {tolerance_px}")
    r = int(np.floor(tolerance_px))
    if r == 0:
        return None
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    return ((xx * xx + yy * yy) <= tolerance_px * tolerance_px).astype(np.uint8)


def dilate_masks(masks: Sequence[np.ndarray], tolerance_px: float) -> list[np.ndarray]:
    """Masks grown by a disc of ``tolerance_px`` pixels (unchanged when 0).

    Carving with a tolerance keeps a voxel whose centre projects within that distance of a
    silhouette: it absorbs the staircase of the voxel boundary (a 1 cm voxel spans ~3 px in a
    1000-px studio view, so the strict centre rule leaves ~1 % of thin-part and outline pixels
    uncovered) and sub-pixel calibration error, at the price of a slightly fatter hull.
    """
    disc = _disc(tolerance_px)
    if disc is None:
        return list(masks)
    import cv2

    # bool and 0/1 uint8 share their bytes: views, not copies (4.1 -> 3.0 ms for 8 studio masks)
    return [cv2.dilate(np.ascontiguousarray(m, dtype=np.bool_).view(np.uint8), disc).view(np.bool_) for m in masks]


def _check_policy(max_misses: int, unseen: str, min_views: int, n_cameras: int | None = None) -> tuple[int, bool, int]:
    if unseen not in ("keep", "carve"):
        raise HullcapError(f"unseen must be 'keep' or 'carve', got {unseen!r}")
    if int(max_misses) < 0:
        raise HullcapError(f"max_misses must be >= 0, got {max_misses}")
    if n_cameras is not None:
        check_max_misses(max_misses, n_cameras)
    if int(min_views) < 0:
        raise HullcapError(f"min_views must be >= 0, got {min_views}")
    return int(max_misses), unseen == "carve", int(min_views)


def check_max_misses(max_misses: int, n_cameras: int, what: str = "cameras") -> None:
    """Raise :class:`HullcapError` unless ``max_misses`` leaves at least 2 of ``n_cameras`` that
    must agree: with ``n_cameras - 1`` misses or more a voxel needs one silhouette or none, and the
    hull fills the cones of single cameras (the whole box)."""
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
    """Raise :class:`HullcapError` with the estimate when carving ``grid`` could need more than
    :data:`MEMORY_FRACTION` of the available memory (:data:`BYTES_PER_VOXEL` per voxel), before
    anything is allocated; a grid under 256 MB is never refused (no memory query)."""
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


class _CamPack:
    """Cameras as stacked float64 arrays for the kernels."""

    def __init__(self, cameras: Sequence[Camera]):
        self.R = np.ascontiguousarray(np.stack([c.R for c in cameras]))
        self.t = np.ascontiguousarray(np.stack([c.t for c in cameras]))
        self.K = np.ascontiguousarray(np.stack([c.K for c in cameras]))
        self.dist = np.ascontiguousarray(np.stack([c.dist for c in cameras]))
        self.wh = np.array([[c.width, c.height] for c in cameras], dtype=np.int64)
        self.n = len(cameras)


class _MaskPack:
    """Per camera: the box of its silhouette pixels, the mask cropped to it and its summed-area table.

    Everything outside the crop box is background, so a camera costs memory and time in
    proportion to its silhouette's box, not to its image. ``tolerance_px``: the masks are
    :func:`dilate_masks`'s of ``masks`` (the crop dilated, not the image: the same pixels, as
    nothing outside the silhouette's box grown by the disc's radius can change; dilating and
    packing the walk benchmark's 8 masks, silhouettes a seventh of the image: 3.1-6.2 -> 3.7-4.1
    ms, alternated in one process; 20-23 -> 11-14 ms with the test suite running beside).
    """

    def __init__(self, masks: Sequence[np.ndarray], tolerance_px: float = 0.0):
        n = len(masks)
        disc = _disc(tolerance_px)
        r = 0 if disc is None else disc.shape[0] // 2
        if r:
            import cv2
        self.box = np.zeros((n, 4), np.int64)  # x0, y0, cw, ch (cw = ch = 0: empty mask)
        self.crop_off = np.zeros(n + 1, np.int64)
        self.sat_off = np.zeros(n + 1, np.int64)
        crops = []
        for c, m in enumerate(masks):
            crop, x0, y0 = _tight_crop(m)
            if r and crop.size:
                # the box grown by r (inside the image), dilated there, then cropped tight again
                h, w = m.shape
                ya, yb = max(y0 - r, 0), min(y0 + crop.shape[0] + r, h)
                xa, xb = max(x0 - r, 0), min(x0 + crop.shape[1] + r, w)
                grown = cv2.dilate(np.ascontiguousarray(m[ya:yb, xa:xb]).view(np.uint8), disc).view(np.bool_)
                crop, dx, dy = _tight_crop(grown)
                x0, y0 = xa + dx, ya + dy
            if crop.size:
                self.box[c] = (x0, y0, crop.shape[1], crop.shape[0])
            crops.append(crop.view(np.uint8))
            ch, cw = crops[-1].shape
            self.crop_off[c + 1] = self.crop_off[c] + ch * cw
            self.sat_off[c + 1] = self.sat_off[c] + (ch + 1) * (cw + 1)
        self.crop = np.empty(self.crop_off[-1], np.uint8)
        for c, cr in enumerate(crops):
            self.crop[self.crop_off[c]:self.crop_off[c + 1]] = cr.ravel()
        self.sat = np.empty(self.sat_off[-1], np.int32)
        _build_sats(self.crop, self.crop_off, self.sat, self.sat_off, self.box)


def _tight_crop(m: np.ndarray) -> tuple[np.ndarray, int, int]:
    """``(crop, x0, y0)``: the bool mask ``m`` (H, W) cut to the box of its True pixels (a view;
    (0, 0) when there are none) and the box's corner."""
    rows = np.flatnonzero(_any_rows(m))
    if len(rows) == 0:
        return np.zeros((0, 0), np.bool_), 0, 0
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    band = m[y0:y1]
    cols = np.flatnonzero(band.any(axis=0))
    x0, x1 = int(cols[0]), int(cols[-1]) + 1
    return band[:, x0:x1], x0, y0


def _any_rows(m: np.ndarray) -> np.ndarray:
    """(H,) bool: the row has a True pixel (reads the mask 8 bytes at a time when it can: a
    studio mask of 1000 x 1000 in 0.02 ms, against 0.11 for numpy's ``any(axis=1)`` of the
    same words)."""
    h, w = m.shape
    if w % 8 == 0 and m.flags.c_contiguous and m.itemsize == 1:
        out = np.empty(h, np.bool_)
        _rows_any_words(m.view(np.uint64), out)
        return out
    return m.any(axis=1)


@njit(cache=True, nogil=True)
def _rows_any_words(v, out):
    """out[y] = any word of row y of v (H, W) uint64 is non-zero."""
    for y in range(v.shape[0]):
        acc = np.uint64(0)
        for x in range(v.shape[1]):
            acc |= v[y, x]
        out[y] = acc != 0


@njit(cache=True)
def _build_sats(crop, crop_off, sat, sat_off, box):
    """Summed-area table of each crop: sat[y, x] = number of True pixels in crop[:y, :x]."""
    for c in range(box.shape[0]):
        cw = box[c, 2]
        ch = box[c, 3]
        s0 = sat_off[c]
        m0 = crop_off[c]
        W = cw + 1
        for x in range(W):
            sat[s0 + x] = 0
        for y in range(ch):
            row = 0
            sat[s0 + (y + 1) * W] = 0
            for x in range(cw):
                row += crop[m0 + y * cw + x] != 0
                sat[s0 + (y + 1) * W + x + 1] = sat[s0 + y * W + x + 1] + row


# =========================================================================== numba kernels

@njit(cache=True, inline="always")
def _imul(al, ah, bl, bh):
    p1 = al * bl
    p2 = al * bh
    p3 = ah * bl
    p4 = ah * bh
    return min(min(p1, p2), min(p3, p4)), max(max(p1, p2), max(p3, p4))


@njit(cache=True, inline="always")
def _isq(al, ah):
    if al >= 0.0:
        return al * al, ah * ah
    if ah <= 0.0:
        return ah * ah, al * al
    m = max(-al, ah)
    return 0.0, m * m


@njit(cache=True, inline="always")
def _iscale(s, al, ah):
    if s >= 0.0:
        return s * al, s * ah
    return s * ah, s * al


@njit(cache=True, inline="always")
def _count_true(box, sat, sat_off, c, i0, i1, j0, j1):
    """True pixels in image rect [i0, i1] x [j0, j1] (inclusive, already clipped to the image)."""
    x0 = box[c, 0]
    y0 = box[c, 1]
    cw = box[c, 2]
    ch = box[c, 3]
    a0 = max(i0 - x0, 0)
    a1 = min(i1 - x0 + 1, cw)
    b0 = max(j0 - y0, 0)
    b1 = min(j1 - y0 + 1, ch)
    if a0 >= a1 or b0 >= b1:
        return 0
    W = cw + 1
    s = sat_off[c]
    return sat[s + b1 * W + a1] - sat[s + b0 * W + a1] - sat[s + b1 * W + a0] + sat[s + b0 * W + a0]


@njit(cache=True, inline="always")
def _mask_at(box, crop, crop_off, c, i, j):
    x = i - box[c, 0]
    y = j - box[c, 1]
    cw = box[c, 2]
    if x < 0 or y < 0 or x >= cw or y >= box[c, 3]:
        return False
    return crop[crop_off[c] + y * cw + x] != 0


@njit(cache=True, inline="always")
def _footprint(c, lx, ly, lz, hx, hy, hz, Rs, ts, Ks, dists, wh, box, sat, sat_off, carve_unseen):
    """Bounds for camera c over every point of the world box [l, h]: (seen_certain, seen_possible,
    miss_certain, miss_possible)."""
    R = Rs[c]
    t = ts[c]
    # camera coordinates of corner l, then the three edge vectors (corners = p0 + any subset)
    p0x = R[0, 0] * lx + R[0, 1] * ly + R[0, 2] * lz + t[0]
    p0y = R[1, 0] * lx + R[1, 1] * ly + R[1, 2] * lz + t[1]
    p0z = R[2, 0] * lx + R[2, 1] * ly + R[2, 2] * lz + t[2]
    dx = hx - lx
    dy = hy - ly
    dz = hz - lz
    ex0 = R[0, 0] * dx
    ex1 = R[1, 0] * dx
    ex2 = R[2, 0] * dx
    ey0 = R[0, 1] * dy
    ey1 = R[1, 1] * dy
    ey2 = R[2, 1] * dy
    ez0 = R[0, 2] * dz
    ez1 = R[1, 2] * dz
    ez2 = R[2, 2] * dz
    # z is linear: its extremes over the box come from the signs of the edge components
    zmin = p0z + min(ex2, 0.0) + min(ey2, 0.0) + min(ez2, 0.0)
    zmax = p0z + max(ex2, 0.0) + max(ey2, 0.0) + max(ez2, 0.0)
    zslack = 1e-12 * (abs(p0z) + abs(ex2) + abs(ey2) + abs(ez2))
    if zmax + zslack <= -_Z_EPS:  # wholly behind the camera
        if carve_unseen:
            return False, False, True, True
        return False, False, False, False
    if zmin - zslack <= _Z_EPS:  # crosses the camera plane: unbounded footprint
        return False, True, False, True
    xmin = np.inf
    xmax = -np.inf
    ymin = np.inf
    ymax = -np.inf
    for corner in range(8):
        xc = p0x
        yc = p0y
        zc = p0z
        if corner & 1:
            xc += ex0
            yc += ex1
            zc += ex2
        if corner & 2:
            xc += ey0
            yc += ey1
            zc += ey2
        if corner & 4:
            xc += ez0
            yc += ez1
            zc += ez2
        iz = 1.0 / zc
        x = xc * iz
        y = yc * iz
        xmin = min(xmin, x)
        xmax = max(xmax, x)
        ymin = min(ymin, y)
        ymax = max(ymax, y)
    # With every corner in front, the box's perspective image is the hull of its corners' images,
    # so [xmin, xmax] x [ymin, ymax] bounds the undistorted normalized coordinates exactly.
    d = dists[c]
    K = Ks[c]
    ax = max(abs(xmin), abs(xmax))
    ay = max(abs(ymin), abs(ymax))
    if ax > 1e6 or ay > 1e6:  # grazing the camera plane: keep the polynomial far from overflow
        return False, True, False, True
    if d[0] != 0.0 or d[1] != 0.0 or d[2] != 0.0 or d[3] != 0.0 or d[4] != 0.0:
        x2l, x2h = _isq(xmin, xmax)
        y2l, y2h = _isq(ymin, ymax)
        r2l = x2l + y2l
        r2h = x2h + y2h
        pl, ph = _iscale(d[4], r2l, r2h)
        pl, ph = _imul(r2l, r2h, d[1] + pl, d[1] + ph)
        pl, ph = _imul(r2l, r2h, d[0] + pl, d[0] + ph)
        radl = 1.0 + pl
        radh = 1.0 + ph
        xyl, xyh = _imul(xmin, xmax, ymin, ymax)
        al, ah = _imul(xmin, xmax, radl, radh)
        bl, bh = _iscale(2.0 * d[2], xyl, xyh)
        cl, ch = _iscale(d[3], r2l + 2.0 * x2l, r2h + 2.0 * x2h)
        xdl = al + bl + cl
        xdh = ah + bh + ch
        al, ah = _imul(ymin, ymax, radl, radh)
        bl, bh = _iscale(d[2], r2l + 2.0 * y2l, r2h + 2.0 * y2h)
        cl, ch = _iscale(2.0 * d[3], xyl, xyh)
        ydl = al + bl + cl
        ydh = ah + bh + ch
        # magnitude of the terms, to size the rounding pad
        rad_mag = 1.0 + r2h * (abs(d[0]) + r2h * (abs(d[1]) + r2h * abs(d[4])))
        magx = ax * rad_mag + 2.0 * abs(d[2]) * ax * ay + abs(d[3]) * 3.0 * r2h
        magy = ay * rad_mag + abs(d[2]) * 3.0 * r2h + 2.0 * abs(d[3]) * ax * ay
    else:
        xdl, xdh, ydl, ydh = xmin, xmax, ymin, ymax
        magx = ax
        magy = ay
    ul, uh = _iscale(K[0, 0], xdl, xdh)
    sl, sh = _iscale(K[0, 1], ydl, ydh)
    ul += sl + K[0, 2]
    uh += sh + K[0, 2]
    vl, vh = _iscale(K[1, 1], ydl, ydh)
    vl += K[1, 2]
    vh += K[1, 2]
    padu = _PAD_ABS + _PAD_REL * (abs(K[0, 0]) * magx + abs(K[0, 1]) * magy + abs(K[0, 2]))
    padv = _PAD_ABS + _PAD_REL * (abs(K[1, 1]) * magy + abs(K[1, 2]))
    if not (ul == ul and uh == uh and vl == vl and vh == vh):  # NaN from overflow: no bound
        return False, True, False, True
    w = wh[c, 0]
    h = wh[c, 1]
    # pixel index is floor(u + 0.5); clamp before converting so huge bounds cannot overflow
    fi0 = min(max(ul + 0.5 - padu, -2.0), w + 2.0)
    fi1 = min(max(uh + 0.5 + padu, -2.0), w + 2.0)
    fj0 = min(max(vl + 0.5 - padv, -2.0), h + 2.0)
    fj1 = min(max(vh + 0.5 + padv, -2.0), h + 2.0)
    i0 = int(math.floor(fi0))
    i1 = int(math.floor(fi1))
    j0 = int(math.floor(fj0))
    j1 = int(math.floor(fj1))
    seen_possible = i1 >= 0 and i0 <= w - 1 and j1 >= 0 and j0 <= h - 1
    if not seen_possible:
        if carve_unseen:
            return False, False, True, True
        return False, False, False, False
    seen_certain = i0 >= 0 and i1 <= w - 1 and j0 >= 0 and j1 <= h - 1
    ci0 = max(i0, 0)
    ci1 = min(i1, w - 1)
    cj0 = max(j0, 0)
    cj1 = min(j1, h - 1)
    area = (ci1 - ci0 + 1) * (cj1 - cj0 + 1)
    n_true = _count_true(box, sat, sat_off, c, ci0, ci1, cj0, cj1)
    if carve_unseen:
        return seen_certain, True, n_true == 0, (not seen_certain) or n_true < area
    return seen_certain, True, seen_certain and n_true == 0, n_true < area


@njit(cache=True, parallel=True)
def _classify(cells, base, pending, B, half, origin, vs, shape, Rs, ts, Ks, dists, wh, box, sat, sat_off,
              max_misses, min_views, carve_unseen, mark_mixed, state, vol):
    """Classify cells of ``B`` voxels a side (cells (M, 3) in cell units) as EMPTY, FULL or MIXED.

    ``base`` (M, 2) [misses, views] already settled by ancestors and ``pending`` (M, W) uint64
    bits of the cameras still unsettled are updated in place for the cells' children. FULL cells
    (and MIXED ones when ``mark_mixed``) are written into ``vol``. The box tested is that of the
    cell's voxel centres (``half`` = 0.5) or of the whole cells (``half`` = 0).
    """
    C = Rs.shape[0]
    for m in prange(cells.shape[0]):
        lo0 = cells[m, 0] * B
        lo1 = cells[m, 1] * B
        lo2 = cells[m, 2] * B
        hi0 = min(lo0 + B, shape[0])
        hi1 = min(lo1 + B, shape[1])
        hi2 = min(lo2 + B, shape[2])
        lx = origin[0] + (lo0 + half) * vs
        ly = origin[1] + (lo1 + half) * vs
        lz = origin[2] + (lo2 + half) * vs
        hx = origin[0] + (hi0 - half) * vs
        hy = origin[1] + (hi1 - half) * vs
        hz = origin[2] + (hi2 - half) * vs
        miss_base = base[m, 0]
        seen_base = base[m, 1]
        mmin = 0
        mmax = 0
        smin = 0
        smax = 0
        empty = False
        for c in range(C):
            word = c >> 6
            bit = np.uint64(1) << np.uint64(c & 63)
            if (pending[m, word] & bit) == 0:
                continue
            sc, sp, mc, mp = _footprint(c, lx, ly, lz, hx, hy, hz, Rs, ts, Ks, dists, wh, box, sat, sat_off,
                                        carve_unseen)
            if sc == sp and mc == mp:  # settled for every voxel of the cell
                pending[m, word] &= ~bit
                if mc:
                    miss_base += 1
                if sc:
                    seen_base += 1
            else:
                if mc:
                    mmin += 1
                if mp:
                    mmax += 1
                if sc:
                    smin += 1
                if sp:
                    smax += 1
            if miss_base + mmin > max_misses:
                empty = True
                break
        base[m, 0] = miss_base
        base[m, 1] = seen_base
        if empty or seen_base + smax < min_views:
            state[m] = _EMPTY
            continue
        if miss_base + mmax <= max_misses and seen_base + smin >= min_views:
            state[m] = _FULL
        else:
            state[m] = _MIXED
            if not mark_mixed:
                continue
        for i in range(lo0, hi0):
            for j in range(lo1, hi1):
                for k in range(lo2, hi2):
                    vol[i, j, k] = 1


@njit(cache=True)
def _subdivide(cells, state, base, pending, B, shape):
    """Children (at block B // 2) of the MIXED cells, with their parents' settled counts and pending bits."""
    M = cells.shape[0]
    W = pending.shape[1]
    hb = B // 2
    n = 0
    for m in range(M):
        if state[m] == _MIXED:
            for d in range(8):
                c0 = cells[m, 0] * 2 + (d & 1)
                c1 = cells[m, 1] * 2 + ((d >> 1) & 1)
                c2 = cells[m, 2] * 2 + ((d >> 2) & 1)
                if c0 * hb < shape[0] and c1 * hb < shape[1] and c2 * hb < shape[2]:
                    n += 1
    out = np.empty((n, 3), np.int64)
    ob = np.empty((n, 2), np.int64)
    op = np.empty((n, W), np.uint64)
    n = 0
    for m in range(M):
        if state[m] == _MIXED:
            for d in range(8):
                c0 = cells[m, 0] * 2 + (d & 1)
                c1 = cells[m, 1] * 2 + ((d >> 1) & 1)
                c2 = cells[m, 2] * 2 + ((d >> 2) & 1)
                if c0 * hb < shape[0] and c1 * hb < shape[1] and c2 * hb < shape[2]:
                    out[n, 0] = c0
                    out[n, 1] = c1
                    out[n, 2] = c2
                    ob[n, 0] = base[m, 0]
                    ob[n, 1] = base[m, 1]
                    for w in range(W):
                        op[n, w] = pending[m, w]
                    n += 1
    return out, ob, op


@njit(cache=True, parallel=True)
def _leaf_test(vox, base, pending, origin, vs, Rs, ts, Ks, dists, wh, box, crop, crop_off,
               max_misses, min_views, carve_unseen, vol):
    """The reference rule on single voxels ``vox`` (M, 3), for their still-pending cameras only."""
    C = Rs.shape[0]
    for m in prange(vox.shape[0]):
        i = vox[m, 0]
        j = vox[m, 1]
        k = vox[m, 2]
        X = origin[0] + (i + 0.5) * vs
        Y = origin[1] + (j + 0.5) * vs
        Z = origin[2] + (k + 0.5) * vs
        misses = base[m, 0]
        seen = base[m, 1]
        for c in range(C):
            if ((pending[m, c >> 6] >> np.uint64(c & 63)) & np.uint64(1)) == 0:
                continue
            u, v, z = project_point_nb(X, Y, Z, Rs[c], ts[c], Ks[c], dists[c])
            a = u + 0.5
            b = v + 0.5
            if z > 0.0 and a >= 0.0 and a < wh[c, 0] and b >= 0.0 and b < wh[c, 1]:
                seen += 1
                if not _mask_at(box, crop, crop_off, c, int(a), int(b)):
                    misses += 1
            elif carve_unseen:
                misses += 1
            if misses > max_misses:
                break
        if misses <= max_misses and seen >= min_views:
            vol[i, j, k] = 1


@njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def _runs(vol):
    """Runs of nonzero voxels along k: ``row_start`` (X*Y + 1,) and ``runs`` (R, 2) [k0, k1) per row i*Y + j."""
    X, Y, Z = vol.shape
    n = 0
    for i in range(X):
        for j in range(Y):
            prev = 0
            for k in range(Z):
                v = vol[i, j, k]
                if v and not prev:
                    n += 1
                prev = v
    runs = np.empty((n, 2), np.int64)
    row_start = np.empty(X * Y + 1, np.int64)
    n = 0
    for i in range(X):
        for j in range(Y):
            row_start[i * Y + j] = n
            k = 0
            while k < Z:
                if vol[i, j, k]:
                    k0 = k
                    while k < Z and vol[i, j, k]:
                        k += 1
                    runs[n, 0] = k0
                    runs[n, 1] = k
                    n += 1
                else:
                    k += 1
    row_start[X * Y] = n
    return row_start, runs


@njit(cache=True)
def _label_runs(row_start, runs, X, Y):
    """Connected components (26-neighbourhood) of the runs: (root per run (R,), voxel count per run's root (R,))."""
    R = runs.shape[0]
    parent = np.arange(R)
    for i in range(X):
        for j in range(Y):
            a0 = row_start[i * Y + j]
            a1 = row_start[i * Y + j + 1]
            if a0 == a1:
                continue
            # rows already visited that touch row (i, j): (i-1, j-1..j+1) and (i, j-1)
            for q in range(4):
                if q < 3:
                    ni = i - 1
                    nj = j - 1 + q
                else:
                    ni = i
                    nj = j - 1
                if ni < 0 or nj < 0 or nj >= Y:
                    continue
                b = row_start[ni * Y + nj]
                b1 = row_start[ni * Y + nj + 1]
                a = a0
                while a < a1 and b < b1:
                    # diagonal contact counts: [k0, k1) touches [k0', k1') iff k0' <= k1 and k0 <= k1'
                    if runs[b, 0] <= runs[a, 1] and runs[a, 0] <= runs[b, 1]:
                        ra = _find(parent, a)
                        rb = _find(parent, b)
                        if ra != rb:
                            if ra < rb:
                                parent[rb] = ra
                            else:
                                parent[ra] = rb
                    if runs[a, 1] < runs[b, 1]:
                        a += 1
                    else:
                        b += 1
    size = np.zeros(R, np.int64)
    for r in range(R):
        root = _find(parent, r)
        parent[r] = root
        size[root] += runs[r, 1] - runs[r, 0]
    return parent, size


@njit(cache=True)
def _collect_runs(row_start, runs, keep_run, Y):
    """Indices (N, 3) int64, in C order, of the voxels of the kept runs."""
    n = 0
    for r in range(runs.shape[0]):
        if keep_run[r]:
            n += runs[r, 1] - runs[r, 0]
    out = np.empty((n, 3), np.int64)
    n = 0
    for row in range(row_start.shape[0] - 1):
        i = row // Y
        j = row - i * Y
        for r in range(row_start[row], row_start[row + 1]):
            if keep_run[r]:
                for k in range(runs[r, 0], runs[r, 1]):
                    out[n, 0] = i
                    out[n, 1] = j
                    out[n, 2] = k
                    n += 1
    return out


# =========================================================================== blob removal

def _keep_sizes(sizes: np.ndarray, min_component_fraction: float, min_component_voxels: int) -> np.ndarray:
    """(n,) bool: components of these sizes (> 0) survive the size rule."""
    if sizes.size == 0 or sizes.max() == 0:
        return np.zeros(sizes.shape, bool)
    largest = sizes.max()
    return (sizes > 0) & (sizes >= min_component_voxels) & (sizes >= min_component_fraction * largest)


def _blob_rule_active(min_component_fraction: float, min_component_voxels: int) -> bool:
    return min_component_fraction > 0 or min_component_voxels > 1


def remove_small_components(vol: np.ndarray, *, min_component_fraction: float = 0.05,
                            min_component_voxels: int = 0) -> np.ndarray:
    """Occupied indices (N, 3) int64 of ``vol`` (X, Y, Z) bool/uint8, in C order, without the small components.

    A 26-connected component survives when it has at least ``min_component_voxels`` voxels and at
    least ``min_component_fraction`` × the largest component's count. Components are found on
    runs of voxels along z (union-find), so the cost is one pass over the volume plus the runs.
    """
    v = np.ascontiguousarray(vol)
    v = v.view(np.uint8) if v.dtype == np.bool_ else (v != 0).view(np.uint8)
    X, Y, _ = v.shape
    row_start, runs = _runs(v)
    if not _blob_rule_active(min_component_fraction, min_component_voxels):
        keep = np.ones(len(runs), np.bool_)
    else:
        root, size = _label_runs(row_start, runs, X, Y)
        keep = _keep_sizes(size, min_component_fraction, min_component_voxels)[root]
    return _collect_runs(row_start, runs, keep, Y)


# =========================================================================== hierarchy driver

def _auto_levels(voxel_size: float, target: float = 0.16) -> int:
    """Top cells of ``2^L`` voxels about ``target`` metres wide (8–16 × at 1 cm), 1 ≤ L ≤ 7."""
    return int(min(7, max(1, math.floor(math.log2(max(target / voxel_size, 1.0))))))


#: Levels with fewer cells than this run serially: a parallel launch (and, on a busy machine,
#: waiting for every worker thread to be scheduled) costs more than the work it splits.
PARALLEL_MIN_CELLS = 8192


@contextmanager
def _threads(n_cells: int):
    """Run the enclosed kernel on one thread when the level is small."""
    nt = numba.get_num_threads()
    if nt > 1 and n_cells < PARALLEL_MIN_CELLS:
        numba.set_num_threads(1)
        try:
            yield
        finally:
            numba.set_num_threads(nt)
    else:
        yield


def _carve_volume(grid: VoxelGrid, cams: _CamPack, mp: _MaskPack, *, levels: int, max_misses: int,
                  min_views: int, carve_unseen: bool, conservative: bool, stats: dict) -> np.ndarray:
    """(X, Y, Z) uint8 occupancy of ``grid`` by the coarse-to-fine rule.

    ``conservative``: whole-cell boxes and no final point test; a voxel is set unless it is
    certainly empty for *every* point inside it (used to bound the subject).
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
                _leaf_test(cells, base, pending, grid.origin, grid.voxel_size, cams.R, cams.t, cams.K, cams.dist,
                           cams.wh, mp.box, mp.crop, mp.crop_off, max_misses, min_views, carve_unseen, vol)
            per_level.append({"block": 1, "cells": int(len(cells))})
            break
        state = np.empty(len(cells), np.int8)
        with _threads(len(cells)):
            _classify(cells, base, pending, B, half, grid.origin, grid.voxel_size, shape, cams.R, cams.t, cams.K,
                      cams.dist, cams.wh, mp.box, mp.sat, mp.sat_off, max_misses, min_views, carve_unseen,
                      conservative and B == 1, state, vol)
        per_level.append({"block": int(B), "cells": int(len(cells)),
                          "full": int(np.count_nonzero(state == _FULL)),
                          "mixed": int(np.count_nonzero(state == _MIXED))})
        if B == 1 or len(cells) == 0:
            break
        cells, base, pending = _subdivide(cells, state, base, pending, B, shape)
        B //= 2
        if len(cells) == 0:
            break
    stats["levels"] = per_level
    return vol


# =========================================================================== bounding box

def capture_box_from_cameras(cameras: Sequence[Camera], *, z_range=(-0.5, 3.0), margin: float = 1.0) -> np.ndarray:
    """(2, 3) generous world box where a subject can be: the cameras' centres and the point nearest
    all their optical axes (in x, y) enlarged by ``margin`` metres, and ``z_range`` in z."""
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
    """(2, 3) world box ``[min, max]`` (metres) of the subject: where the silhouette cones meet.

    Conservative carves (at 16 and 4 cell widths over ``box``, default
    :func:`capture_box_from_cameras` with ``z_range``, then at ``cell`` metres, each over what the
    previous one kept)
    keep every cell that *some* point inside could survive with ``max_misses``, ``unseen`` and
    ``min_views`` (see :func:`carve`); the box of the components of at least
    ``min_component_fraction`` × the largest, plus ``pad``, is returned. The default
    ``unseen="carve"`` asks for the region every camera sees inside its silhouette (up to
    ``max_misses``): with ``"keep"`` the volumes seen by only a few cameras, which real rigs
    have around the shared field of view, would survive and swell the box. Raises
    :class:`HullcapError` when nothing survives (empty masks, disjoint cones).
    """
    masks = _check_inputs(cameras, masks)
    max_misses, carve_unseen, min_views = _check_policy(max_misses, unseen, min_views, len(cameras))
    check_rig(cameras, warn=False)
    return _bbox_impl(cameras, _CamPack(cameras), _MaskPack(masks), z_range=z_range, cell=cell,
                      max_misses=max_misses, carve_unseen=carve_unseen, min_views=min_views,
                      min_component_fraction=min_component_fraction, box=box, pad=pad)


def _bbox_impl(cameras, cams, mp, *, z_range, cell, max_misses, carve_unseen, min_views,
               min_component_fraction, box, pad) -> np.ndarray:
    cell = float(cell)
    if not cell > 0:
        raise HullcapError(f"bounding-box cell size must be positive, got {cell}")
    big = capture_box_from_cameras(cameras, z_range=z_range) if box is None else np.asarray(box, float).reshape(2, 3)
    region = big
    for size in (16 * cell, 4 * cell, cell):
        grid = grid_covering(region, size)
        check_grid_memory(grid, f"the box search's grid ({size:g} m cells)")
        stats: dict = {}
        vol = _carve_volume(grid, cams, mp, levels=_auto_levels(size, 16 * size), max_misses=max_misses,
                            min_views=min_views, carve_unseen=carve_unseen, conservative=True, stats=stats)
        ijk = remove_small_components(vol, min_component_fraction=min_component_fraction)
        if len(ijk) == 0:
            raise HullcapError(
                f"no volume where the silhouettes of the {len(cameras)} cameras meet inside the box "
                f"{np.round(big, 3).tolist()} (empty masks, wrong calibration, or max_misses={max_misses} "
                f"too strict?)")
        lo, hi = _bounds(ijk)
        region = np.stack([grid.origin + lo * size, grid.origin + (hi + 1) * size])
    return np.stack([region[0] - pad, region[1] + pad])


# =========================================================================== public carving

def _resolve_grid(cameras, cams, mp, bbox, voxel_size, max_misses, min_views, z_range,
                  min_component_fraction) -> VoxelGrid:
    if isinstance(bbox, VoxelGrid):
        return bbox
    if bbox is None:
        # where all cones meet, up to max_misses (see bounding_box_from_cameras for why not "keep")
        bbox = _bbox_impl(cameras, cams, mp, z_range=z_range, cell=max(2 * voxel_size, 0.04),
                          max_misses=max_misses, carve_unseen=True, min_views=min_views,
                          min_component_fraction=min_component_fraction, box=None, pad=0.0)
    return grid_covering(np.asarray(bbox, float), voxel_size)


def carve(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, voxel_size: float = 0.01,
          bbox: np.ndarray | VoxelGrid | None = None, max_misses: int = 0, unseen: str = "keep",
          min_views: int = 2, min_component_fraction: float = 0.05, min_component_voxels: int = 0,
          levels: int | None = None, z_range=(-0.5, 3.0), tolerance_px: float = 0.0, frame=None) -> Hull:
    """Visual hull of one frame, coarse to fine (same voxels as :func:`carve_dense_numpy`).

    cameras: C cameras; masks: C bool (height, width) silhouettes; voxel_size in metres;
    bbox: (2, 3) world box ``[min, max]`` to carve (the grid is snapped to multiples of
    ``voxel_size``), a :class:`VoxelGrid`, or None for :func:`bounding_box_from_cameras` (with
    ``z_range``). ``max_misses``, ``unseen``, ``min_views``, ``min_component_*``: the rule in the
    module docstring. ``levels``: top cells of ``2^levels`` voxels (default: about 16 cm).
    ``tolerance_px``: a camera counts a voxel as inside when its centre projects within that many
    pixels of the silhouette (:func:`dilate_masks`; 0 is the strict rule above).
    ``frame`` only names the frame in error messages. Returns a :class:`Hull`.

    Raises :class:`~hullcap.errors.CalibrationError` for an implausible rig
    (:func:`hullcap.rigcheck.check_rig`, whose warnings only the take-level callers issue), and
    :class:`HullcapError` for ``max_misses`` that leaves fewer than 2 cameras to agree or a grid
    too large for the available memory, before carving.
    """
    check_rig(cameras, warn=False)
    return _carve(cameras, masks, voxel_size=voxel_size, bbox=bbox, max_misses=max_misses, unseen=unseen,
                  min_views=min_views, min_component_fraction=min_component_fraction,
                  min_component_voxels=min_component_voxels, levels=levels, z_range=z_range,
                  tolerance_px=tolerance_px, frame=frame)[0]


#: carve()'s keyword defaults, for callers of :func:`_carve` (one source: carve's signature).
_CARVE_DEFAULTS = {k: p.default for k, p in inspect.signature(carve).parameters.items()
                   if p.default is not inspect.Parameter.empty}


def _carve(cameras, masks, *, voxel_size, bbox, max_misses, unseen, min_views, min_component_fraction,
           min_component_voxels, levels, z_range, tolerance_px, frame) -> tuple[Hull, np.ndarray]:
    """:func:`carve` and the occupancy (X, Y, Z) before blob removal."""
    t0 = time.perf_counter()
    masks = _check_inputs(cameras, masks, frame)
    max_misses, carve_unseen, min_views = _check_policy(max_misses, unseen, min_views, len(cameras))
    cams = _CamPack(cameras)
    mp = _MaskPack(masks, tolerance_px)
    grid = _resolve_grid(cameras, cams, mp, bbox, voxel_size, max_misses, min_views, z_range,
                         min_component_fraction)
    check_grid_memory(grid)
    t1 = time.perf_counter()
    L = _auto_levels(grid.voxel_size) if levels is None else int(levels)
    if not 0 <= L <= 12:
        raise HullcapError(f"levels must be in 0..12, got {levels}")
    stats: dict = {}
    vol = _carve_volume(grid, cams, mp, levels=L, max_misses=max_misses, min_views=min_views,
                        carve_unseen=carve_unseen, conservative=False, stats=stats)
    t2 = time.perf_counter()
    ijk = remove_small_components(vol, min_component_fraction=min_component_fraction,
                                  min_component_voxels=min_component_voxels)
    t3 = time.perf_counter()
    info = dict(method="hierarchical", voxel_size=grid.voxel_size, max_misses=max_misses, unseen=unseen,
                min_views=min_views, min_component_fraction=min_component_fraction,
                min_component_voxels=min_component_voxels, top_block=1 << L, tolerance_px=float(tolerance_px),
                voxels_before_blob_removal=int(np.count_nonzero(vol)),
                seconds={"prepare_and_bbox": t1 - t0, "carve": t2 - t1, "components": t3 - t2,
                         "total": t3 - t0}, **stats)
    if frame is not None:
        info["frame"] = frame
    return Hull(grid, ijk, info), vol


def carve_dense_numpy(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, voxel_size: float = 0.01,
                      bbox: np.ndarray | VoxelGrid | None = None, max_misses: int = 0, unseen: str = "keep",
                      min_views: int = 2, min_component_fraction: float = 0.05, min_component_voxels: int = 0,
                      z_range=(-0.5, 3.0), tolerance_px: float = 0.0, chunk: int = 1 << 18, frame=None) -> Hull:
    """Reference carve: every voxel centre tested in every camera with plain numpy (slow).

    Same parameters and result as :func:`carve`; blob removal by ``scipy.ndimage.label``.
    """
    from scipy import ndimage

    masks = dilate_masks(_check_inputs(cameras, masks, frame), tolerance_px)
    max_misses, carve_unseen, min_views = _check_policy(max_misses, unseen, min_views, len(cameras))
    if isinstance(bbox, VoxelGrid):
        grid = bbox
    elif bbox is None:  # the box is an input of the rule, not part of it: share carve's
        grid = _resolve_grid(cameras, _CamPack(cameras), _MaskPack(masks), None, voxel_size, max_misses,
                             min_views, z_range, min_component_fraction)
    else:
        grid = grid_covering(np.asarray(bbox, float), voxel_size)
    shape = tuple(int(s) for s in grid.shape)
    n = grid.n_voxels
    occ = np.zeros(n, bool)
    o, vs = grid.origin, grid.voxel_size
    for s in range(0, n, chunk):
        lin = np.arange(s, min(n, s + chunk))
        i, j, k = np.unravel_index(lin, shape)
        # the same float operations, in the same order, as the kernels
        X = o[0] + (i + 0.5) * vs
        Y = o[1] + (j + 0.5) * vs
        Z = o[2] + (k + 0.5) * vs
        misses = np.zeros(len(lin), np.int64)
        seen = np.zeros(len(lin), np.int64)
        for cam, m in zip(cameras, masks):
            R, t, K, d = cam.R, cam.t, cam.K, cam.dist
            xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
            yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
            zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                x = xc / zc
                y = yc / zc
                r2 = x * x + y * y
                radial = 1.0 + r2 * (d[0] + r2 * (d[1] + r2 * d[4]))
                xd = x * radial + 2.0 * d[2] * x * y + d[3] * (r2 + 2.0 * x * x)
                yd = y * radial + d[2] * (r2 + 2.0 * y * y) + 2.0 * d[3] * x * y
                a = (K[0, 0] * xd + K[0, 1] * yd + K[0, 2]) + 0.5
                b = (K[1, 1] * yd + K[1, 2]) + 0.5
                vis = (zc > 0.0) & (a >= 0.0) & (a < cam.width) & (b >= 0.0) & (b < cam.height)
            hit = np.zeros(len(lin), bool)
            hit[vis] = m[b[vis].astype(np.int64), a[vis].astype(np.int64)]
            seen += vis
            misses += vis & ~hit
            if carve_unseen:
                misses += ~vis
        occ[lin] = (misses <= max_misses) & (seen >= min_views)
    vol = occ.reshape(shape)
    if _blob_rule_active(min_component_fraction, min_component_voxels):
        lab, nlab = ndimage.label(vol, structure=np.ones((3, 3, 3), bool))
        sizes = np.bincount(lab.ravel(), minlength=nlab + 1)
        sizes[0] = 0
        vol = _keep_sizes(sizes, min_component_fraction, min_component_voxels)[lab]
    ijk = np.argwhere(vol).astype(np.int64)
    info = dict(method="dense-numpy", voxel_size=grid.voxel_size, max_misses=max_misses, unseen=unseen,
                min_views=min_views, min_component_fraction=min_component_fraction,
                min_component_voxels=min_component_voxels, voxels_before_blob_removal=int(occ.sum()))
    return Hull(grid, ijk, info)


# =========================================================================== hull projection

@njit(cache=True)
def _render_voxels(ijk, origin, vs, R, t, K, dist, w, h, out):
    """Rasterize each voxel cube's projection (convex hull of its 8 projected corners) into ``out``."""
    px = np.empty(8)
    py = np.empty(8)
    hx = np.empty(17)
    hy = np.empty(17)
    for m in range(ijk.shape[0]):
        behind = False
        for c in range(8):
            X = origin[0] + (ijk[m, 0] + (c & 1)) * vs
            Y = origin[1] + (ijk[m, 1] + ((c >> 1) & 1)) * vs
            Z = origin[2] + (ijk[m, 2] + ((c >> 2) & 1)) * vs
            u, v, z = project_point_nb(X, Y, Z, R, t, K, dist)
            if z <= 0.0:
                behind = True
                break
            px[c] = u
            py[c] = v
        if behind:
            continue
        # Andrew's monotone chain (counter-clockwise in (u, v))
        order = np.argsort(px + 1e-9 * py)
        nh = 0
        for s in range(8):
            q = order[s]
            while nh >= 2 and ((hx[nh - 1] - hx[nh - 2]) * (py[q] - hy[nh - 2])
                               - (hy[nh - 1] - hy[nh - 2]) * (px[q] - hx[nh - 2])) <= 0.0:
                nh -= 1
            hx[nh] = px[q]
            hy[nh] = py[q]
            nh += 1
        lower = nh + 1
        for s in range(6, -1, -1):
            q = order[s]
            while nh >= lower and ((hx[nh - 1] - hx[nh - 2]) * (py[q] - hy[nh - 2])
                                   - (hy[nh - 1] - hy[nh - 2]) * (px[q] - hx[nh - 2])) <= 0.0:
                nh -= 1
            hx[nh] = px[q]
            hy[nh] = py[q]
            nh += 1
        nh -= 1  # last point repeats the first
        i0 = max(int(math.ceil(px.min())), 0)
        i1 = min(int(math.floor(px.max())), w - 1)
        j0 = max(int(math.ceil(py.min())), 0)
        j1 = min(int(math.floor(py.max())), h - 1)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                if out[j, i]:
                    continue
                inside = True
                for e in range(nh):
                    ax = hx[e]
                    ay = hy[e]
                    bx = hx[e + 1] if e + 1 < nh else hx[0]
                    by = hy[e + 1] if e + 1 < nh else hy[0]
                    if (bx - ax) * (j - ay) - (by - ay) * (i - ax) < 0.0:
                        inside = False
                        break
                if inside:
                    out[j, i] = True


def render_hull_masks(hull: Hull, cameras: Sequence[Camera]) -> list[np.ndarray]:
    """The hull's silhouette in each camera: bool (height, width) masks of the pixels whose centre
    falls inside the projection of some voxel cube (cube edges taken straight between the
    distorted projections of its corners)."""
    out = []
    for cam in cameras:
        img = np.zeros((cam.height, cam.width), np.bool_)
        if hull.n_voxels:
            R, t, K, d = cam.as_arrays()
            _render_voxels(hull.ijk, hull.grid.origin, hull.grid.voxel_size, R, t, K, d, cam.width, cam.height, img)
        out.append(img)
    return out


def silhouette_coverage(hull: Hull, cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> np.ndarray:
    """(C,) fraction of each mask's silhouette pixels covered by the hull's projection (1 if empty)."""
    masks = _check_inputs(cameras, masks)
    cov = []
    for m, r in zip(masks, render_hull_masks(hull, cameras)):
        n = np.count_nonzero(m)
        cov.append(1.0 if n == 0 else np.count_nonzero(m & r) / n)
    return np.array(cov)


@njit(cache=True)
def _mark_centres(ijk, origin, vs, R, t, K, dist, x0, y0, out):
    """Set ``out[v - y0, u - x0]`` for the pixel of each voxel centre in front of the camera
    (``out`` (h, w) uint8: the window of the image at ``(x0, y0)``)."""
    h, w = out.shape
    for m in range(ijk.shape[0]):
        X = origin[0] + (ijk[m, 0] + 0.5) * vs
        Y = origin[1] + (ijk[m, 1] + 0.5) * vs
        Z = origin[2] + (ijk[m, 2] + 0.5) * vs
        u, v, z = project_point_nb(X, Y, Z, R, t, K, dist)
        if z <= 0.0:
            continue
        i = int(math.floor(u + 0.5)) - x0
        j = int(math.floor(v + 0.5)) - y0
        if 0 <= i < w and 0 <= j < h:
            out[j, i] = 1


def coverage_estimate(hull: Hull, cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> np.ndarray:
    """(C,) fraction of each camera's silhouette pixels near the projection of a hull voxel's
    centre (within the projected half-diagonal of a voxel at the hull's nearest depth): a cheap
    stand-in for :func:`silhouette_coverage` (it reads only the window of the silhouette's box),
    1 where a silhouette is empty, 0 where the hull is."""
    import cv2

    out = np.ones(len(cameras))
    if hull.n_voxels == 0:
        return np.zeros(len(cameras))
    centres = hull.centers
    vs = hull.grid.voxel_size
    for c, (cam, m) in enumerate(zip(cameras, masks)):
        crop, x0, y0 = _tight_crop(np.asarray(m, dtype=bool))
        n_sil = np.count_nonzero(crop)
        if n_sil == 0:
            continue
        z = cam.to_camera(centres[:: max(1, len(centres) // 256)])[:, 2]
        z = z[z > 0]
        if len(z) == 0:
            out[c] = 0.0
            continue
        r = max(1, int(math.ceil(0.9 * vs * float(max(cam.K[0, 0], cam.K[1, 1])) / float(z.min()))))
        img = np.zeros((crop.shape[0] + 2 * r, crop.shape[1] + 2 * r), np.uint8)
        R, t, K, d = cam.as_arrays()
        _mark_centres(hull.ijk, hull.grid.origin, vs, R, t, K, d, x0 - r, y0 - r, img)
        img = cv2.dilate(img, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        out[c] = np.count_nonzero(crop & (img[r:r + crop.shape[0], r:r + crop.shape[1]] != 0)) / n_sil
    return out


# --------------------------------------------------------------------------- a take's frames

#: The pipeline's silhouette tolerance (see :func:`dilate_masks`): one pixel.
DEFAULT_TOLERANCE_PX = 1.0

#: :func:`carve_frame` checks for a severed part when the strict hull's blob removal drops more
#: than this fraction of its voxels (about half a hand). Clean synthetic frames drop up to 0.4 %
#: (ghosts, a few frames in a hundred: 07_01 walk, 55_01 dance); with 2 holes per mask (09_11 run,
#: ring8, ``--noise holes=2``) 20 of 43 frames drop 0.4-6 % (hands, feet), most over 0.8 %.
SEVERED_FRACTION = 0.006
#: With fewer cameras one miss leaves too much phantom volume: the strict hull is kept.
SEVERED_MIN_CAMERAS = 6
#: A removed part counts as severed subject when, in at least 2 cameras, it covers more than this
#: fraction of the silhouette that the kept hull does not: severed hands and feet measured 0.2-7 %
#: (noisy 09_11 runs), ghosts (the clean 55_01 dance's 3 frames) at most 0.03 %.
SEVERED_UNCOVERED = 0.002


def _uncovered_by(kept: Hull, gone: Hull, cameras, masks) -> np.ndarray:
    """(C,) fraction of each silhouette that ``gone``'s voxels cover and ``kept``'s do not, in the
    window around ``gone``'s projection: ``gone`` rendered, ``kept`` as a disc of its voxels'
    projected size around each centre that projects there."""
    import cv2

    out = np.zeros(len(cameras))
    if gone.n_voxels == 0:
        return out
    vs = kept.grid.voxel_size
    for c, (cam, m) in enumerate(zip(cameras, masks)):
        n_sil = np.count_nonzero(m)
        uv_g, z_g = cam.project_with_depth(gone.centers)
        ok = z_g > 0
        if not ok.any() or n_sil == 0:
            continue
        f = float(max(cam.K[0, 0], cam.K[1, 1]))
        reach = 2.0 + f * vs / float(z_g[ok].min())  # a voxel's projection about its centre's
        lo = np.floor(uv_g[ok].min(axis=0) - reach).astype(int).clip(0, [cam.width, cam.height])
        hi = np.ceil(uv_g[ok].max(axis=0) + reach + 1).astype(int).clip(0, [cam.width, cam.height])
        w, h = int(hi[0] - lo[0]), int(hi[1] - lo[1])
        if w <= 0 or h <= 0:
            continue
        R, t, K, d = cam.as_arrays()
        K = K.copy()
        K[0, 2] -= lo[0]
        K[1, 2] -= lo[1]
        img_g = np.zeros((h, w), np.bool_)
        _render_voxels(gone.ijk, gone.grid.origin, vs, R, t, K, d, w, h, img_g)
        want = img_g & m[lo[1]:hi[1], lo[0]:hi[0]]  # silhouette pixels the removed parts cover
        if not want.any():
            continue
        # the kept voxels' footprints there as discs around their centres' pixels: rendering the
        # thousands of voxels behind a ghost cost 80 ms a frame, and the test needs no exact edge
        uv_k, z_k = cam.project_with_depth(kept.centers)
        near = (z_k > 0) & np.all((uv_k > lo - reach) & (uv_k < hi + reach), axis=1)
        img_k = np.zeros((h, w), np.uint8)
        if near.any():
            px = np.rint(uv_k[near] - lo).astype(np.int64)
            inside = np.all((px >= 0) & (px < [w, h]), axis=1)
            img_k[px[inside, 1], px[inside, 0]] = 1
            r = int(np.ceil(0.9 * vs * f / float(z_k[near].min())))  # √3/2 voxel: the cube's reach
            img_k = cv2.dilate(img_k, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
        out[c] = np.count_nonzero(want & (img_k == 0)) / n_sil
    return out


def _border_cut_cameras(cameras: Sequence[Camera], masks: Sequence[np.ndarray]) -> list[str]:
    """``"cam (left edge, N px)"`` for each camera whose silhouette is cut by its image border.

    A silhouette counts as cut when a connected part of it at least a tenth the size of its largest
    part touches the outermost pixel rows or columns; small specks there (segmentation noise, as
    in the INRIA dancer's silhouettes) do not count. Only cameras whose border holds subject pixels
    are labelled, so the usual case costs four edge reads per mask.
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


def _check_coverage(take, hull: Hull, cams, masks, where: str) -> None:
    """Warn (once per camera and take) for each camera whose silhouette the hull mostly leaves
    uncovered; raise :class:`TakeError` when it leaves every camera's mostly uncovered."""
    n = take.__dict__.get("_coverage_calls", 0)
    take.__dict__["_coverage_calls"] = n + 1
    if n % COVERAGE_EVERY:
        return
    cov = coverage_estimate(hull, cams, masks)
    low = [(c.name, float(v)) for c, v in zip(cams, cov) if v < COVERAGE_MIN]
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


def check_take_rig(take, max_misses: int = 0) -> None:
    """The checks a take's carving needs once, before any frame: the rig's plausibility
    (:func:`hullcap.rigcheck.check_rig`, its warnings issued once per take and rig) and
    ``max_misses`` against the take's camera count. Raises naming ``take.root``'s cameras.json."""
    try:
        check_max_misses(max_misses, len(take.cameras), "cameras in the take")
    except HullcapError as exc:
        raise HullcapError(f"{take.root}: {exc}") from None
    key = rig_fingerprint(take.cameras)
    if take.__dict__.get("_rig_checked") == key:
        return
    check_rig(take.cameras, where=str(take.root / "cameras.json"))
    take.__dict__["_rig_checked"] = key


def carve_frame(take, frame: int, *, masks: list | None = None, severed_fallback: bool = True, **kw) -> Hull:
    """Visual hull of one frame of a :class:`hullcap.take.Take`; cameras whose mask is declared
    missing for that frame are left out. ``kw`` as for :func:`carve`, with the pipeline's
    ``tolerance_px`` default (:data:`DEFAULT_TOLERANCE_PX`); ``masks``: the frame's
    ``take.masks(frame)`` when the caller has read them already (the tracker reads the next
    frame's while it tracks this one).

    ``severed_fallback``: a hole or cut in one camera's mask severs a hand or a foot from the
    strict hull, blob removal then deletes it, and the tracker cannot get it back. So when the
    strict rule (``max_misses`` 0) loses more than :data:`SEVERED_FRACTION` of the voxels to
    blob removal, at least :data:`SEVERED_MIN_CAMERAS` cameras see the frame, and the removed
    parts cover silhouette pixels that the kept hull does not (more than
    :data:`SEVERED_UNCOVERED` of the silhouette in 2 cameras or more: real subject, not a
    ghost), the frame is carved again with one miss allowed; ``info["severed_fallback"]`` then
    gives the voxels removed and the uncovered fractions. Clean synthetic frames keep the
    strict hull (walk, run, 300-frame dance: none falls back).

    Raises :class:`TakeError` naming the take and the frame when the frame cannot be carved: fewer
    than 2 cameras, an empty silhouette, a full or inverted one
    (:func:`hullcap.maskio.check_silhouettes`), silhouettes that meet nowhere (the subject outside the
    cameras' common view, or a wrong calibration), an empty hull. Warns
    (:class:`~hullcap.errors.HullcapWarning`) when the subject is cut by the image border of some
    camera or the hull reaches the edge of the carving volume: the hull is then cut there too.

    Before the first frame, :func:`check_take_rig` checks the take's rig and ``max_misses``
    (:class:`~hullcap.errors.CalibrationError` / :class:`HullcapError`, warnings once per take).
    After carving (on the take's first carved frame and every :data:`COVERAGE_EVERY`-th), warns
    for each camera whose silhouette the hull covers less than :data:`COVERAGE_MIN` of, and raises
    :class:`TakeError` when that holds for every camera (the calibration does not fit the masks).
    """
    from .take import mask_path

    kw.setdefault("tolerance_px", DEFAULT_TOLERANCE_PX)
    check_take_rig(take, kw.get("max_misses", 0))
    where = f"{take.root}: frame {frame}"
    if masks is None:
        masks = take.masks(frame)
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
    cut = _border_cut_cameras(cams, [masks[i] for i in keep])
    if cut:
        warnings.warn(f"{where}: the subject is cut by the image border in camera(s) {', '.join(cut)}: it is "
                      "partly outside those views and the hull loses what they cannot see", HullcapWarning,
                      stacklevel=2)
    try:
        hull, before = _carve(cams, [masks[i] for i in keep], **{**_CARVE_DEFAULTS, **kw, "frame": frame})
        lost = hull.info["voxels_before_blob_removal"] - hull.n_voxels
        if (severed_fallback and kw.get("max_misses", 0) == 0 and len(cams) >= SEVERED_MIN_CAMERAS
                and lost > SEVERED_FRACTION * hull.info["voxels_before_blob_removal"]):
            gone_vol = before.copy()
            gone_vol[tuple(hull.ijk.T)] = False
            gone = Hull(hull.grid, np.argwhere(gone_vol))
            unc = _uncovered_by(hull, gone, cams, [masks[i] for i in keep])
            if np.count_nonzero(unc > SEVERED_UNCOVERED) >= 2:
                # the removed parts held silhouette pixels that the rest of the hull does not
                # explain: a part cut off in one view, which the other views still see (a ghost,
                # a blob where the cones meet in empty space, projects onto the body's own
                # pixels and stays removed). One miss keeps it
                hull = _carve(cams, [masks[i] for i in keep], **{**_CARVE_DEFAULTS, **kw, "frame": frame,
                                                                   "max_misses": 1})[0]
                hull.info["severed_fallback"] = {"strict_voxels_removed": int(lost),
                                                 "uncovered_fraction": [round(float(u), 5) for u in unc]}
    except HullcapError as exc:
        msg = str(exc)
        if msg.startswith(f"frame {frame}: "):
            msg = msg[len(f"frame {frame}: "):]
        if "no volume" in msg:
            msg = (msg[:-2] + ", or" if msg.endswith("?)") else msg + " (") + \
                " is the subject outside the cameras' common view?)"
        raise TakeError(f"{where}: {msg}") from None
    if hull.n_voxels == 0:
        raise TakeError(f"{where}: the visual hull is empty (silhouettes do not agree with "
                        f"the calibration, or the subject left the carving volume)")
    faces = []
    if kw.get("bbox") is None:
        box = capture_box_from_cameras(cams, z_range=kw.get("z_range", (-0.5, 3.0)))
        lo, hi = hull.bounds()
        tol = 1.5 * hull.grid.voxel_size
        # the box search snaps outwards to coarse cells, so a cut hull can end a little beyond the box
        faces = [f"{'xyz'[a]} = {box[0, a]:.2f} m" for a in range(3) if lo[a] < box[0, a] + tol]
        faces += [f"{'xyz'[a]} = {box[1, a]:.2f} m" for a in range(3) if hi[a] > box[1, a] - tol]
        if faces:
            warnings.warn(f"{where}: the hull reaches the edge of the carving volume at {', '.join(faces)}: the "
                          "subject leaves it and is cut there", HullcapWarning, stacklevel=2)
    if not cut and not faces:  # a subject cut by a border or the box loses coverage for that reason
        _check_coverage(take, hull, cams, [masks[i] for i in keep], where)
    return hull


#: :func:`masks_with_holes` calls a frame's masks holed when, in at least 2 cameras, more than
#: this fraction of the silhouette (pixels at least 2 px inside its edge) is not covered by the
#: strict hull and the one-miss hull covers at least half of that. Measured (ring8, 1 cm): clean
#: synthetic frames (07_01 walk, 09_11 run, 55_01 dance) leave none; eroded masks (``erode=2``)
#: at most 0.07 %; false-positive blobs (``blobs=3``) 1.5-3.3 %, which the one-miss hull does
#: not cover either; 2 holes per mask (``--noise holes=2``) 1-6.5 % on the 09_11 run (small
#: silhouettes: the rig is sized to the whole run), 0.03-0.36 % on its first 12 frames (large
#: ones). One miss is no free lunch: on the clean 07_01 walk (seeds 0-1) it tracks to 30.5 and
#: 28.8 mm against 17.7 and 18.2 strict; on the holed run 42 mm against 62 (seeds 0-2). So only
#: clear holes switch.
HOLES_UNCOVERED = 0.005


def masks_with_holes(take, frames=None, *, voxel_size: float = 0.01, tolerance_px: float = DEFAULT_TOLERANCE_PX,
                     n_check: int = 3) -> dict:
    """Whether a take's masks have holes (background inside the subject), from ``n_check`` of its
    ``frames`` (take frame numbers; default all), spread evenly, the first included.

    A hole in one camera's mask carves a tunnel through the strict hull (every camera must agree),
    and the other cameras' silhouettes then show body inside them that the hull lacks; the
    template built from such a hull and the tracker's targets have the tunnels too. One miss
    allowed closes them (at the cost of some phantom volume where the cones meet: about 20 % more
    voxels on clean ring8 frames), so it is chosen for the whole take, every frame alike, when a
    checked frame is holed (:data:`HOLES_UNCOVERED`). Only pixels 2 px inside a silhouette's edge
    count: at the edge the voxels' discretization leaves a few uncovered on clean frames.
    False-positive blobs leave their own pixels uncovered, but the one-miss hull does not cover
    them either, so they do not count. A calibration off by more than the carving tolerance
    looks the same (one camera's cone misses part of the body: 0.3° and 5 mm leave 6-10 % of
    the inside uncovered on the demo clip at 1-3 px), and one miss is the remedy there too. With
    fewer than :data:`SEVERED_MIN_CAMERAS` cameras one miss leaves too much phantom volume and
    the answer is always no.

    Returns ``{"max_misses": 0 or 1, "frames": [checked frames], "uncovered": [per frame (C,)
    inner fractions the strict hull leaves], "uncovered_one_miss": [the same for the one-miss
    hull, where it was carved]}``.
    """
    import cv2
    from scipy import ndimage

    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))

    def shell(h: Hull) -> Hull:
        # a solid's silhouette is its boundary voxels' (a ray through it enters by one): 4x fewer
        occ, lo = h.occupancy_box()
        return Hull(h.grid, np.argwhere(occ & ~ndimage.binary_erosion(occ)) + lo)

    def uncovered(h: Hull, cams, inner, n_sil) -> np.ndarray:
        seen = render_hull_masks(shell(h), cams)
        return np.array([np.count_nonzero(i & ~r) / max(n, 1) for i, r, n in zip(inner, seen, n_sil)])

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
        strict = carve_frame(take, f, masks=masks, voxel_size=voxel_size, tolerance_px=tolerance_px,
                             severed_fallback=False)
        u0 = uncovered(strict, cams, inner, n_sil)
        out["uncovered"].append([round(float(u), 5) for u in u0])
        if np.count_nonzero(u0 > HOLES_UNCOVERED) < 2:
            continue
        loose = carve_frame(take, f, masks=masks, voxel_size=voxel_size, tolerance_px=tolerance_px, max_misses=1)
        u1 = uncovered(loose, cams, inner, n_sil)
        out["uncovered_one_miss"].append([round(float(u), 5) for u in u1])
        # holes, not blobs: one miss explains what the strict hull left uncovered
        if np.count_nonzero((u0 > HOLES_UNCOVERED) & (u1 <= 0.5 * u0)) >= 2:
            out["max_misses"] = 1
    return out


def carve_take(take_path, out, *, frames: str | None = None, progress: bool = False, **kw) -> list[Path]:
    """Carve the selected frames of a take into ``out/<frame:06d>.npz`` (one :class:`Hull` each).

    Frames already written are not recomputed (a re-run resumes); each file is written atomically.
    Returns the paths of all selected frames' files.
    """
    from .folders import check_output_folder
    from .take import open_take, parse_frames

    take = open_take(take_path)
    out = check_output_folder(out, inputs=[take.root])
    check_take_rig(take, kw.get("max_misses", 0))
    sel = parse_frames(frames, take.frames)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{f:06d}.npz" for f in sel]
    todo = [(f, p) for f, p in zip(sel, paths) if not p.is_file()]
    it = todo
    if progress and todo:
        from rich.progress import track

        it = track(todo, description="carving")
    for f, p in it:
        carve_frame(take, f, **kw).save_npz(p)
    return paths


def configure_parser(p) -> None:
    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="folder for one <frame>.npz hull per frame")
    p.add_argument("--frames", help="START:STOP (STOP excluded) of the take's frame numbers")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--max-misses", type=rules.nonneg_int, default=0, help="silhouettes a voxel may miss and still be kept (default 0)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=DEFAULT_TOLERANCE_PX,
                   help=f"a voxel within this many pixels of a silhouette counts as inside (default {DEFAULT_TOLERANCE_PX})")
    p.add_argument("--unseen", choices=["keep", "carve"], default="keep",
                   help="what a camera that does not see a voxel does to it (default keep)")


def cli_main(args) -> int:
    import time

    t0 = time.perf_counter()
    paths = carve_take(args.take, args.out, frames=args.frames, progress=True, voxel_size=args.voxel_size,
                       max_misses=args.max_misses, unseen=args.unseen, tolerance_px=args.tolerance_px)
    print(f"wrote {len(paths)} hulls to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
