"""A plate estimated from the take itself, and its use around a prior mask.

For a fixed camera the empty room is what a pixel shows in the frames where nobody covers it:
the plate is the per-pixel median of a window of frames, over the frames where the pixel lies
outside the (dilated) prior person mask (all frames when there is no prior). A pixel with fewer
than ``max(MIN_SAMPLES, MIN_SAMPLE_FRACTION * n)`` such frames has no reliable plate (a person who
sits or dances on the spot covers it most of the time).

The fused mask keeps the prior's interior, and decides the band of ``band`` pixels on either side
of the prior's contour by background subtraction (:func:`hullcap.bgsub.classify`) against the
plate where the plate is reliable, and by the prior elsewhere: the network's edges are a few of
its 256 pixels wide, the colour difference is exact to the pixel, and the interior (where
clothes can match the wall) is the network's to decide. A component of the prior that the plate
explains (at least ``STATIC_FRACTION`` of its pixels reliable and no different from the plate)
is scenery the network took for a person in some frames (a draped cloth, a coat stand): its
explained pixels are dropped.
"""

from __future__ import annotations

import numpy as np

from ..bgsub import BgSubParams, classify, clean_mask

MIN_SAMPLES = 3
MIN_SAMPLE_FRACTION = 0.2
#: The camera's difference threshold: this margin over the given quantile of ``||frame - plate||``
#: on pixels away from the people, floored (the rule of :func:`hullcap.bgsub.background_model`).
STATIC_FRACTION = 0.6
MIN_MOVING_FRACTION = 0.001
NOISE_QUANTILE, NOISE_MARGIN, MIN_THRESHOLD, ROBUST_FACTOR = 0.995, 1.5, 8.0, 4.0


def _disc(radius: int) -> np.ndarray:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def scale_radius(shape: tuple[int, int], fraction: float) -> int:
    """A radius of ``fraction`` of the image's shorter side, at least one pixel."""
    return max(1, round(fraction * min(shape)))


def temporal_plate(frames: np.ndarray, exclude: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The per-pixel median of ``frames`` (N, H, W, 3) uint8 over the frames where ``exclude``
    (N, H, W) bool is False (None: all frames).

    Returns ``(plate (H, W, 3) uint8, reliable (H, W) bool)``; ``reliable`` says the pixel had at
    least ``max(MIN_SAMPLES, MIN_SAMPLE_FRACTION * N)`` samples (an unreliable pixel holds the
    median of its few samples, or the middle frame's value when it has none).
    """
    n = frames.shape[0]
    if exclude is None:
        return np.median(frames, axis=0).round().astype(np.uint8), np.ones(frames.shape[1:3], bool)
    # excluded samples sort last as 256; the median is the middle of the valid ones
    v = frames.astype(np.uint16)
    v[exclude] = 256
    v = np.ascontiguousarray(np.moveaxis(v, 0, -1))  # (H, W, 3, N): each pixel's samples contiguous
    v.sort(axis=-1)
    count = (n - exclude.sum(axis=0)).astype(np.int64)
    lo = np.maximum(count - 1, 0) // 2
    hi = np.minimum(count // 2, np.maximum(count - 1, 0))
    pick_lo = np.take_along_axis(v, lo[:, :, None, None].repeat(3, axis=2), axis=-1)[..., 0]
    pick_hi = np.take_along_axis(v, hi[:, :, None, None].repeat(3, axis=2), axis=-1)[..., 0]
    plate = ((pick_lo.astype(np.float32) + pick_hi) / 2).round()
    reliable = count >= max(MIN_SAMPLES, MIN_SAMPLE_FRACTION * n)
    plate = np.where(count[:, :, None] > 0, plate, frames[n // 2])
    return plate.astype(np.uint8), reliable


def noise_threshold(frames: np.ndarray, plate: np.ndarray, exclude: np.ndarray | None,
                    reliable: np.ndarray) -> float:
    """``τ_D`` (grey levels) of the window, at least ``MIN_THRESHOLD``: ``NOISE_MARGIN`` times the
    ``NOISE_QUANTILE`` quantile of ``||frame - plate||`` over reliable pixels outside ``exclude``;
    without ``exclude`` (the people are among the samples) ``ROBUST_FACTOR`` times its median,
    which the few pixels a person covers cannot move (for Gaussian noise the median of the
    3-channel norm is 1.54 σ, the 0.999 quantile 4.0 σ)."""
    step = max(1, frames.shape[0] // 8)
    vals = []
    for i in range(0, frames.shape[0], step):
        d = np.linalg.norm(frames[i].astype(np.float32) - plate, axis=2)
        keep = reliable if exclude is None else reliable & ~exclude[i]
        vals.append(d[keep][::7])
    v = np.concatenate(vals) if vals else np.zeros(0)
    if v.size == 0:
        return MIN_THRESHOLD
    if exclude is None:
        return max(MIN_THRESHOLD, ROBUST_FACTOR * float(np.median(v)))
    return max(MIN_THRESHOLD, NOISE_MARGIN * float(np.quantile(v, NOISE_QUANTILE)))


def drop_static(prior: np.ndarray, explained: np.ndarray) -> np.ndarray:
    """``prior`` (H, W) bool less the ``explained`` (H, W) bool pixels (reliable plate, no colour
    difference) of each 8-connected component at least ``STATIC_FRACTION`` explained: scenery
    alone goes, and a person the scenery's false mask touches keeps their unexplained pixels."""
    import cv2

    n, lab = cv2.connectedComponents(prior.astype(np.uint8), connectivity=8)
    if n <= 1:
        return prior
    area = np.bincount(lab.ravel(), minlength=n)
    hit = np.bincount(lab.ravel(), weights=explained.ravel(), minlength=n)
    static = hit >= STATIC_FRACTION * np.maximum(area, 1)
    static[0] = False
    return prior & ~(static[lab] & explained)


def fuse(frame: np.ndarray, prior: np.ndarray, plate: np.ndarray, reliable: np.ndarray, threshold: float,
         band: int, params: BgSubParams | None = None) -> np.ndarray:
    """The prior (H, W) bool with its contour band decided by the plate (see the module doc).

    frame, plate: (H, W, 3) uint8 in one channel order; reliable: (H, W) bool; threshold: ``τ_D``;
    band: pixels on either side of the prior's contour. Returns the cleaned (H, W) bool mask
    (:func:`hullcap.bgsub.clean_mask`). The work is done in the box of the dilated prior with a
    background margin, where it gives what it gives on the whole image.
    """
    import cv2

    params = params or BgSubParams()
    out = np.zeros(prior.shape, bool)
    ys, xs = np.nonzero(prior)
    if ys.size == 0:
        return out
    m = band + int(params.close_radius) + 2
    H, W = prior.shape
    y0, y1, x0, x1 = max(0, ys.min() - m), min(H, ys.max() + m + 1), max(0, xs.min() - m), min(W, xs.max() + m + 1)
    box = (slice(y0, y1), slice(x0, x1))
    colour = classify(np.ascontiguousarray(frame[box]), np.ascontiguousarray(plate[box]), threshold, params)
    sure = reliable[box]
    p = drop_static(prior[box], sure & ~colour)
    k = _disc(band)
    p8 = p.astype(np.uint8)
    outer = cv2.dilate(p8, k).astype(bool)
    inner = cv2.erode(p8, k).astype(bool)
    ring = outer & ~inner
    out[box] = clean_mask(inner | (ring & sure & colour) | (ring & ~sure & p), params)
    return out


def moving_boxes(frames: np.ndarray, coarse: list[np.ndarray], step: int = 4,
                 params: BgSubParams | None = None) -> list[list[tuple[float, float, float, float]]]:
    """Per frame, the boxes (x0, y0, x1, y1, full-resolution pixels) of what differs from the
    window's plate: frames (N, H, W, 3) uint8 subsampled by ``step``, the plate taken where the
    whole-frame person maps ``coarse`` (N maps in [0, 1]) see nobody, and components of at least
    ``MIN_MOVING_FRACTION`` of the image kept. They catch a person too small for the whole-frame
    pass (the crops then find their body)."""
    import cv2

    params = params or BgSubParams()
    small = np.ascontiguousarray(frames[:, ::step, ::step])
    h, w = small.shape[1:3]
    k = _disc(1)
    exclude = np.stack([cv2.dilate((cv2.resize(c, (w, h)) > 0.5).astype(np.uint8), k).astype(bool) for c in coarse])
    plate, reliable = temporal_plate(small, exclude)
    tau = noise_threshold(small, plate, exclude, reliable)
    out = []
    for f in small:
        m = cv2.morphologyEx((classify(f, plate, tau, params) & reliable).astype(np.uint8), cv2.MORPH_OPEN, k)
        n, _lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        keep = [i for i in range(1, n) if st[i, cv2.CC_STAT_AREA] >= MIN_MOVING_FRACTION * h * w]
        out.append([(st[i, 0] * step, st[i, 1] * step, (st[i, 0] + st[i, 2]) * step, (st[i, 1] + st[i, 3]) * step)
                    for i in keep])
    return out


def plate_masks(frames: np.ndarray, params: BgSubParams | None = None) -> list[np.ndarray]:
    """Masks of a window of frames (N, H, W, 3) uint8 without any prior: background subtraction
    against the window's plain median (right when the person moves across the view, wrong where
    they stay)."""
    from ..bgsub import subtract

    plate, reliable = temporal_plate(frames)
    tau = noise_threshold(frames, plate, None, reliable)
    return [subtract(f, plate, threshold=tau, params=params) for f in frames]
