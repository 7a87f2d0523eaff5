"""Silhouette masks for carving: their checks, the tolerance dilation and the packed crops.

:class:`MaskPack` holds, per camera, the box of its silhouette pixels, the mask cropped to it and
its summed-area table: the footprint kernels (:mod:`hullcap.carve.kernels`) count silhouette
pixels over any rectangle in constant time, and a camera costs in proportion to its
silhouette's box, not to its image.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numba import njit

from ..cameras import Camera
from ..errors import HullcapError, TakeError

__all__ = ["check_masks", "tolerance_disc", "dilate_masks", "MaskPack", "tight_crop"]


def check_masks(cameras: Sequence[Camera], masks: Sequence[np.ndarray], frame=None) -> list[np.ndarray]:
    """The masks as C-contiguous bool arrays, checked against their cameras.

    Parameters
    ----------
    cameras : sequence of Camera
        C cameras (at least one).
    masks : sequence of ndarray
        C silhouettes, (height, width) of their camera, bool or any number type (non-zero: subject).
    frame : optional
        Names the frame in error messages.

    Returns
    -------
    list of ndarray
        C bool (height, width) masks.

    Raises
    ------
    HullcapError
        No cameras.
    TakeError
        A mask count or shape that does not match the cameras (naming the camera).
    """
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


def tolerance_disc(tolerance_px: float) -> np.ndarray | None:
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
    silhouette: it absorbs the staircase of the voxel boundary and sub-pixel calibration error,
    at the price of a slightly fatter hull (figures: docs/design-notes/carve.md).

    Parameters
    ----------
    masks : sequence of ndarray
        (H, W) bool silhouettes.
    tolerance_px : float
        Disc radius in pixels, >= 0 (:func:`tolerance_disc`).

    Returns
    -------
    list of ndarray
        (H, W) bool masks (the inputs themselves when the radius rounds down to 0).
    """
    disc = tolerance_disc(tolerance_px)
    if disc is None:
        return list(masks)
    import cv2

    # bool and 0/1 uint8 share their bytes: views, not copies
    return [cv2.dilate(np.ascontiguousarray(m, dtype=np.bool_).view(np.uint8), disc).view(np.bool_) for m in masks]


class MaskPack:
    """Per camera: the box of its silhouette pixels, the mask cropped to it and its summed-area table.

    Everything outside the crop box is background, so a camera costs memory and time in
    proportion to its silhouette's box, not to its image.

    Parameters
    ----------
    masks : sequence of ndarray
        C bool (H, W) silhouettes (:func:`check_masks`'s).
    tolerance_px : float
        The packed masks are :func:`dilate_masks`'s of ``masks``: the crop is dilated, not the
        image (the same pixels, as nothing outside the silhouette's box grown by the disc's
        radius can change).

    Attributes
    ----------
    box : ndarray
        (C, 4) int64 ``x0, y0, cw, ch`` of each crop in its image (``cw = ch = 0``: empty mask).
    crop, crop_off : ndarray
        The crops, uint8, row-major one after the other; (C + 1,) int64 offsets.
    sat, sat_off : ndarray
        Their summed-area tables, int32 ((ch + 1) x (cw + 1) each); (C + 1,) int64 offsets.
    """

    def __init__(self, masks: Sequence[np.ndarray], tolerance_px: float = 0.0):
        n = len(masks)
        disc = tolerance_disc(tolerance_px)
        r = 0 if disc is None else disc.shape[0] // 2
        if r:
            import cv2
        self.box = np.zeros((n, 4), np.int64)  # x0, y0, cw, ch (cw = ch = 0: empty mask)
        self.crop_off = np.zeros(n + 1, np.int64)
        self.sat_off = np.zeros(n + 1, np.int64)
        crops = []
        for c, m in enumerate(masks):
            crop, x0, y0 = tight_crop(m)
            if r and crop.size:
                # the box grown by r (inside the image), dilated there, then cropped tight again
                h, w = m.shape
                ya, yb = max(y0 - r, 0), min(y0 + crop.shape[0] + r, h)
                xa, xb = max(x0 - r, 0), min(x0 + crop.shape[1] + r, w)
                grown = cv2.dilate(np.ascontiguousarray(m[ya:yb, xa:xb]).view(np.uint8), disc).view(np.bool_)
                crop, dx, dy = tight_crop(grown)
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


def tight_crop(m: np.ndarray) -> tuple[np.ndarray, int, int]:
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
    """(H,) bool: the row has a True pixel (reads the mask 8 bytes at a time when it can, several
    times faster than numpy's ``any(axis=1)``)."""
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
