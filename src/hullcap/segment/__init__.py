"""Person masks of one camera's frames without an empty-room plate.

Two evidences are combined (docs/design-notes/segmentation.md has the measured comparison):

- a learned prior, :mod:`.learned` (MediaPipe selfie segmentation on LiteRT, the optional extra
  ``hullcap[video]``): right about who is a person, a few pixels loose at the contour;
- a plate estimated from the frames themselves, :mod:`.temporal` (the per-pixel median over the
  frames where the prior says nobody is there): exact at the contour wherever the person has
  uncovered the background at some point, unknown where they never did; what moves against it
  also gets a crop of the learned pass (a person too small for the whole-frame network).

:func:`person_masks` keeps the prior's interior and settles its contour band by background
subtraction against the estimated plate where that plate is reliable. Frames are processed in
windows of :data:`WINDOW` frames (the last window takes up the remainder, so every plate comes
from at least ``min(n, WINDOW)`` frames); memory is about 1.5 windows of frames.
:func:`plate_masks_of` is the plate-only method, which needs no extra (right for a person who
walks through the view, wrong for one who stays).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from ..errors import HullcapError
from .learned import (
    PRIOR_THRESHOLD,
    SegmenterUnavailable,
    add_boxes,
    coarse_pass,
    refine,
    runtime_status,
    square_box,
)
from .temporal import (
    fuse,
    moving_boxes,
    noise_threshold,
    plate_masks,
    scale_radius,
    temporal_plate,
)

__all__ = ["WINDOW", "SegmenterUnavailable", "person_masks", "plate_masks_of", "segmenter_available"]

#: Frames per plate window.
WINDOW = 40
#: The prior is dilated by this fraction of the image's shorter side before it excludes a
#: pixel's sample from the plate, and the contour band is this fraction on either side.
EXCLUDE_FRACTION = 0.008
BAND_FRACTION = 0.008


def segmenter_available() -> tuple[bool, str]:
    """(True, what runs) when :func:`person_masks` can run, else (False, how to install it)."""
    return runtime_status()


def _check_frame(i: int, frame, shape) -> np.ndarray:
    f = np.asarray(frame)
    if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
        raise HullcapError(f"person segmentation: frame {i} must be (H, W, 3) uint8 RGB, got {f.shape} {f.dtype}")
    if shape is not None and f.shape != shape:
        raise HullcapError(f"person segmentation: frame {i} is {f.shape[1]}x{f.shape[0]}, "
                           f"the camera's first frame {shape[1]}x{shape[0]}")
    return f


def _windows(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """Consecutive (N, H, W, 3) windows of WINDOW frames; the last holds up to 1.5 WINDOW."""
    buf: list[np.ndarray] = []
    shape = None
    for i, frame in enumerate(frames):
        f = _check_frame(i, frame, shape)
        shape = f.shape
        buf.append(f)
        if len(buf) >= WINDOW + WINDOW // 2:
            yield np.stack(buf[:WINDOW])
            buf = buf[WINDOW:]
    if buf:
        yield np.stack(buf)


def _fused_window(win: np.ndarray, boxes: list) -> tuple[list[np.ndarray], list]:
    """The masks of one window (the learned prior, the plate where it excludes the person, fused)
    and the people's crops of its last frame; ``boxes``: those of the frame before the window."""
    import cv2

    shape = win.shape[1:3]
    coarse = [coarse_pass(f) for f in win]
    moving = moving_boxes(win, [c for c, _ in coarse])
    priors = []
    for f, (c, found), mv in zip(win, coarse, moving):
        boxes = add_boxes(found, [square_box(*b, shape) for b in mv]) or boxes
        priors.append(refine(f, c, boxes) > PRIOR_THRESHOLD)
    prior = np.stack(priors)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * scale_radius(shape, EXCLUDE_FRACTION) + 1,) * 2)
    exclude = np.stack([cv2.dilate(p.astype(np.uint8), k).astype(bool) for p in prior])
    plate, reliable = temporal_plate(win, exclude)
    tau = noise_threshold(win, plate, exclude, reliable)
    band = scale_radius(shape, BAND_FRACTION)
    return [fuse(f, p, plate, reliable, tau, band) for f, p in zip(win, prior)], boxes


def person_masks(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """(H, W) bool person masks of one camera's frames, in order.

    frames: an iterable (or list) of (H, W, 3) uint8 RGB frames of one fixed camera in time order,
    all of one size. Yields one mask per frame (a window at a time). Raises
    :class:`SegmenterUnavailable` (a HullcapError that says how to install the extra) when the
    runtime is missing; :func:`segmenter_available` tells beforehand.
    """
    ok, msg = segmenter_available()
    if not ok:
        raise SegmenterUnavailable(msg)
    boxes: list = []
    for win in _windows(frames):
        masks, boxes = _fused_window(win, boxes)
        yield from masks


def plate_masks_of(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """(H, W) bool masks by background subtraction against each window's plain temporal median
    (no learned prior, no extra needed); same ``frames`` as :func:`person_masks`."""
    for win in _windows(frames):
        yield from plate_masks(win)
