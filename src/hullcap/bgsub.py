"""Background subtraction for fixed cameras: a median plate, a shadow-aware colour difference, cleanup.

The colour model is Horprasert, Harwood & Davis (1999, "A statistical approach for real-time robust
background subtraction and shadow detection"), with one noise level per camera instead of one per
pixel. For a pixel of observed colour ``I`` and background colour ``E`` (BGR, grey levels):

- difference ``D = ||I − E||``;
- brightness distortion ``α = (I·E) / (E·E)``: the brightness scale that best explains ``I`` as a
  darker or brighter ``E`` (a cast shadow has ``α < 1``, a highlight ``α > 1``);
- chromaticity distortion ``C = ||I − α E||``: the part of the difference that no brightness change
  explains (a shadow keeps the colour's direction, so its ``C`` is small).

A pixel is *foreground* when ``D > τ_D`` (it differs beyond the camera's noise) and it is not a
shadow or highlight, i.e. not ``(α_lo ≤ α ≤ α_hi and C ≤ τ_C)`` with
``τ_C = c_N τ_D + s_max α ||E||`` (a noise term plus a tolerance on the angle between ``I`` and
``E``). Each camera gets its own ``τ_D``, measured on its background video
(:func:`background_model`): a margin over a high quantile of the frame-to-frame differences of the
empty scene.

The raw decision is then cleaned (:func:`clean_mask`): a morphological opening removes specks and
thin slivers, a closing bridges small gaps, components much smaller than the largest one are
dropped, and holes small relative to the silhouette are filled.

Every image here is ``(H, W, 3)`` uint8 BGR (what OpenCV decodes); masks are bool ``(H, W)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from numba import njit, prange

from .errors import HullcapError

__all__ = [
    "BgSubParams",
    "BackgroundModel",
    "read_video_frames",
    "median_background",
    "estimate_noise",
    "background_model",
    "estimate_shift",
    "shift_image",
    "floor_shadow_region",
    "distortions",
    "classify",
    "classify_reference",
    "clean_mask",
    "fill_small_holes",
    "subtract",
]


class VideoError(HullcapError):
    """A video cannot be opened or decoded, or holds too few frames."""


@dataclass(frozen=True)
class BgSubParams:
    """Parameters of :func:`subtract` and :func:`background_model` (defaults tuned on the Utrecht
    studio and on the synthetic tests).

    Difference threshold ``τ_D`` (grey levels, on ``||I − E||``):

    - with a measured background (:func:`background_model`): ``τ_D = max(min_difference,
      noise_margin × q)``, ``q`` the ``noise_quantile`` (0.999) quantile of ``||frame − plate||``
      over held-out background frames, ``noise_margin`` 1.5 — so each camera's threshold follows its
      own sensor and compression noise (the Utrecht cameras measure q ≈ 9, τ_D ≈ 14);
    - ``min_difference`` (8.0): floor of the automatic threshold;
    - ``default_threshold`` (15.0): ``τ_D`` for a bare plate without a measured noise.

    Shadow / highlight test (a pixel explained by a brightness change of the background is background):

    - ``shadow_min_brightness`` (α_lo, 0.4): darker than this fraction of the background is never a
      shadow (dark clothes on a light floor stay foreground);
    - ``highlight_max_brightness`` (α_hi, 1.3): brighter than this is never a highlight;
    - ``chroma_noise`` (0.5) and ``max_chroma`` (s_max, 0.06): the chromaticity distortion of a
      shadow may reach ``τ_C = chroma_noise × τ_D + s_max α ||E||`` (the noise, plus about 3.4° of
      angle between the pixel's colour and the background's).

    Cleanup (:func:`clean_mask`):

    - ``open_radius`` (1 px) and ``close_radius`` (2 px): disc radii of the opening (removes specks
      and 1–2 px slivers) and of the closing that follows; 0 disables either;
    - ``min_component_fraction`` (0.15) and ``min_component_pixels`` (150): connected components
      (8-neighbourhood) smaller than this fraction of the largest one, or than this many pixels,
      are dropped;
    - ``max_hole_fraction`` (0.01): background holes enclosed by the silhouette (not touching the
      image border) smaller than this fraction of the largest component are filled.
    """

    noise_quantile: float = 0.999
    noise_margin: float = 1.5
    min_difference: float = 8.0
    default_threshold: float = 15.0
    shadow_min_brightness: float = 0.4
    highlight_max_brightness: float = 1.3
    chroma_noise: float = 0.5
    max_chroma: float = 0.06
    open_radius: int = 1
    close_radius: int = 2
    min_component_fraction: float = 0.15
    min_component_pixels: int = 150
    max_hole_fraction: float = 0.01

    def __post_init__(self) -> None:
        for name in ("noise_margin", "min_difference", "default_threshold", "chroma_noise", "max_chroma",
                     "min_component_fraction", "max_hole_fraction"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise HullcapError(f"background subtraction: {name} must be >= 0, got {v!r}")
        if not 0 < self.noise_quantile < 1:
            raise HullcapError(f"background subtraction: noise_quantile must be in (0, 1), got {self.noise_quantile!r}")
        if not 0 <= self.shadow_min_brightness <= 1 <= self.highlight_max_brightness:
            raise HullcapError("background subtraction: need 0 <= shadow_min_brightness <= 1 <= "
                               f"highlight_max_brightness, got {self.shadow_min_brightness}, "
                               f"{self.highlight_max_brightness}")
        for name in ("open_radius", "close_radius", "min_component_pixels"):
            if int(getattr(self, name)) < 0:
                raise HullcapError(f"background subtraction: {name} must be >= 0")

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class BackgroundModel:
    """A camera's background: the ``plate`` (H, W, 3) uint8 and its measured noise.

    ``threshold``: the camera's difference threshold ``τ_D`` (grey levels; see :class:`BgSubParams`);
    ``noise_q``: the measured quantile of ``||frame − plate||`` it came from (None if not measured);
    ``sigma``: per-channel RMS noise (grey levels, for the record); ``n_plate`` / ``n_noise``: frames
    used for the plate / for the noise; ``false_positive_rate``: fraction of the held-out background
    pixels that :func:`subtract` still marks as foreground; ``shift``: (dx, dy) pixels the plate was
    moved by :meth:`aligned_to` ((0, 0) if never); ``shadow_region``: bool (H, W) where darker
    pixels may be explained as shadows (None: everywhere; see :func:`floor_shadow_region`).
    """

    plate: np.ndarray
    threshold: float
    noise_q: float | None = None
    sigma: float | None = None
    n_plate: int = 0
    n_noise: int = 0
    false_positive_rate: float | None = None
    shift: tuple[float, float] = (0.0, 0.0)
    shadow_region: np.ndarray | None = None

    def aligned_to(self, image: np.ndarray, *, min_shift: float = 0.1, max_shift: float = 8.0) -> BackgroundModel:
        """This model with its plate translated onto ``image`` when the camera moved a little.

        A camera nudged by a fraction of a pixel between the background and the take turns every
        edge of the room into foreground (the Utrecht camera 2 moved by 1.4 px); :func:`estimate_shift`
        measures the translation and the plate is resampled when it exceeds ``min_shift`` px. A
        shift above ``max_shift`` px is not a nudge but a different view: HullcapError.
        """
        dx, dy = estimate_shift(self.plate, image)
        if np.hypot(dx, dy) > max_shift:
            raise HullcapError(f"the video is shifted by ({dx:.1f}, {dy:.1f}) px from its background plate "
                               f"(more than {max_shift} px): did the camera move?")
        if np.hypot(dx, dy) < min_shift:
            return self
        return replace(self, plate=shift_image(self.plate, dx, dy), shift=(float(dx), float(dy)))

    def info(self) -> dict:
        """JSON-serializable summary (for take.json provenance)."""
        def r(v):
            return None if v is None else round(float(v), 6)
        return {"threshold": r(self.threshold), "noise_q": r(self.noise_q), "sigma": r(self.sigma),
                "n_plate": int(self.n_plate), "n_noise": int(self.n_noise),
                "false_positive_rate": r(self.false_positive_rate),
                "shift_px": [round(float(s), 4) for s in self.shift]}


# =========================================================================== plates and noise

def read_video_frames(path: str | Path, *, start: int = 0, stop: int | None = None, step: int = 1) -> Iterator[np.ndarray]:
    """Decode frames ``start, start+step, … < stop`` of a video as (H, W, 3) uint8 BGR.

    Decodes sequentially (seeking in inter-coded video is not frame exact) and skips unwanted
    frames with ``grab`` (no colour conversion). Raises :class:`VideoError` naming the file if it
    cannot be opened.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise VideoError(f"{path}: video file is missing")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise VideoError(f"{path}: cannot open the video (unsupported codec or corrupt file?)")
        i = 0
        while stop is None or i < stop:
            wanted = i >= start and (i - start) % step == 0
            if wanted:
                ok, frame = cap.read()
            else:
                ok, frame = cap.grab(), None
            if not ok:
                break
            if wanted:
                yield frame
            i += 1
    finally:
        cap.release()


def _as_frames(source, what: str) -> list[np.ndarray]:
    frames = list(read_video_frames(source)) if isinstance(source, (str, Path)) else list(source)
    if not frames:
        raise VideoError(f"{source if isinstance(source, (str, Path)) else what}: no frames")
    shape = frames[0].shape
    for i, f in enumerate(frames):
        if f.shape != shape or f.ndim != 3 or f.shape[2] != 3:
            raise VideoError(f"{what}: frame {i} has shape {f.shape}, expected {shape} (H, W, 3)")
    return frames


def _spread(n_total: int, n: int) -> np.ndarray:
    """``min(n, n_total)`` indices spread evenly over ``range(n_total)``."""
    n = max(1, min(int(n), n_total))
    return np.unique(np.round(np.linspace(0, n_total - 1, n)).astype(np.int64))


def median_background(frames: Iterable[np.ndarray] | str | Path, n: int = 31) -> np.ndarray:
    """Per-pixel, per-channel median of ``n`` frames spread evenly over ``frames``.

    frames: an iterable of (H, W, 3) uint8 images, or a video path. The median ignores anything
    that crosses the view in fewer than half of the frames. Returns the (H, W, 3) uint8 plate.
    """
    fr = _as_frames(frames, "background frames")
    idx = _spread(len(fr), n)
    return _median_u8(np.stack([fr[i] for i in idx]))


def _median_u8(stack: np.ndarray) -> np.ndarray:
    # partition-based median on uint8 (np.median would copy the stack to float64)
    k = stack.shape[0]
    if k == 1:
        return stack[0].copy()
    part = np.partition(stack, [(k - 1) // 2, k // 2], axis=0)
    lo = part[(k - 1) // 2].astype(np.uint16)
    hi = part[k // 2].astype(np.uint16)
    return ((lo + hi + 1) // 2).astype(np.uint8)


def estimate_noise(frames: Iterable[np.ndarray], plate: np.ndarray, *, quantile: float = 0.999) -> tuple[float, float]:
    """Noise of background ``frames`` against ``plate``: ``(q, sigma)`` in grey levels.

    ``q``: the ``quantile`` of the colour difference ``||frame − plate||`` over all pixels of all
    frames (what a threshold must clear); ``sigma``: the per-channel RMS of ``frame − plate``. A
    robust MAD would read 0 on video: compression repeats most static pixels exactly, so the
    threshold is taken from the tail rather than from a Gaussian model.
    """
    P = plate.astype(np.float32)
    ds, sq, n = [], 0.0, 0
    for f in frames:
        d = f.astype(np.float32) - P
        d2 = np.einsum("ijk,ijk->ij", d, d)
        sq += float(d2.sum(dtype=np.float64))
        n += d.size
        ds.append(np.sqrt(d2).ravel())
    if not ds:
        raise VideoError("no background frames left to measure the noise on")
    D = np.concatenate(ds)
    return float(np.quantile(D, quantile)), float(np.sqrt(sq / n))


def background_model(source: Iterable[np.ndarray] | str | Path, n: int = 31, *, n_noise: int = 10,
                     params: BgSubParams | None = None) -> BackgroundModel:
    """Plate, noise and threshold of one camera from its background video (path) or frames.

    ``n`` frames spread over the source make the median plate; up to ``n_noise`` of the others
    measure the noise (:func:`estimate_noise`), which sets the camera's threshold
    ``τ_D = max(min_difference, noise_margin × q)``, and the false-positive rate of
    :func:`subtract` on those held-out frames. With fewer than 2 frames the threshold is
    ``params.default_threshold`` and nothing is measured.
    """
    params = params or BgSubParams()
    fr = _as_frames(source, "background frames")
    idx = _spread(len(fr), n)
    plate = _median_u8(np.stack([fr[i] for i in idx]))
    if len(fr) < 2:
        return BackgroundModel(plate, params.default_threshold, n_plate=len(idx))
    rest = np.setdiff1d(np.arange(len(fr)), idx)
    if len(rest) == 0:
        rest = idx  # every frame went into the plate: measure on them (an underestimate)
    held = rest[_spread(len(rest), n_noise)]
    q, sigma = estimate_noise((fr[i] for i in held), plate, quantile=params.noise_quantile)
    tau = max(params.min_difference, params.noise_margin * q)
    model = BackgroundModel(plate, tau, noise_q=q, sigma=sigma, n_plate=len(idx), n_noise=len(held))
    fp = [np.count_nonzero(subtract(fr[i], model, params=params)) / (fr[i].shape[0] * fr[i].shape[1])
          for i in held]
    model.false_positive_rate = float(np.mean(fp))
    return model


def estimate_shift(plate: np.ndarray, image: np.ndarray) -> tuple[float, float]:
    """Sub-pixel translation (dx, dy) that moves ``plate`` onto ``image`` (ECC, greyscale, smoothed).

    ``image(x + dx, y + dy) ≈ plate(x, y)``; a foreground subject covering part of the view biases it
    little (the room's edges dominate). Returns (0, 0) when ECC does not converge.
    """
    import cv2

    g0 = cv2.cvtColor(plate, cv2.COLOR_BGR2GRAY).astype(np.float32)
    g1 = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    warp = np.eye(2, 3, dtype=np.float32)
    try:
        _, warp = cv2.findTransformECC(g0, g1, warp, cv2.MOTION_TRANSLATION,
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-5), None, 5)
    except cv2.error:
        return 0.0, 0.0
    return float(warp[0, 2]), float(warp[1, 2])


def shift_image(img: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """``img`` translated by (dx, dy) pixels (bilinear, border replicated): ``out(x+dx, y+dy) = img(x, y)``."""
    import cv2

    M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def floor_shadow_region(camera, max_distance: float, *, floor_z: float = 0.0) -> np.ndarray:
    """bool (H, W): the pixels of ``camera`` whose ray meets the floor plane ``z = floor_z`` within
    ``max_distance`` metres (horizontally) of the camera.

    Cast shadows of a subject lit from above fall on the floor around it; behind a head or a
    shoulder the background is a wall far above the floor's visible part, and a dark-but-same-hue
    garment there must not be explained away as a shadow. Limiting the shadow test to this region
    (``max_distance`` about the size of the room) keeps it where shadows fall.
    """
    h, w = camera.height, camera.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    o, d = camera.rays(np.stack([u.ravel(), v.ravel()], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (floor_z - o[:, 2]) / d[:, 2]
        hit = o[:, :2] + s[:, None] * d[:, :2]
        dist = np.hypot(hit[:, 0] - o[:, 0], hit[:, 1] - o[:, 1])
        ok = (s > 0) & (dist <= max_distance)
    return ok.reshape(h, w)


# =========================================================================== the decision

def distortions(image: np.ndarray, plate: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel ``(D, α, C, ||E||)``, each (H, W) float64, of ``image`` against ``plate`` (module doc).

    Where the background is black (``E·E < 1``) no brightness change explains anything: α = 1 there.
    """
    I = image.astype(np.float64)
    E = plate.astype(np.float64)
    ee = np.einsum("ijk,ijk->ij", E, E)
    ie = np.einsum("ijk,ijk->ij", I, E)
    alpha = np.where(ee >= 1.0, ie / np.maximum(ee, 1.0), 1.0)
    d = I - E
    D = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
    r = I - alpha[..., None] * E
    C = np.sqrt(np.einsum("ijk,ijk->ij", r, r))
    return D, alpha, C, np.sqrt(ee)


def classify_reference(image: np.ndarray, plate: np.ndarray, threshold: float, params: BgSubParams,
                   shadow_region: np.ndarray | None = None) -> np.ndarray:
    """Reference of :func:`classify` in plain numpy (same decisions)."""
    D, alpha, C, normE = distortions(image, plate)
    tau_c = params.chroma_noise * threshold + params.max_chroma * alpha * normE
    explained = ((alpha >= params.shadow_min_brightness) & (alpha <= params.highlight_max_brightness)
                 & (C <= tau_c))
    if shadow_region is not None:
        explained &= (alpha >= 1.0) | shadow_region
    return (D > threshold) & ~explained


@njit(cache=True, parallel=True)
def _classify_kernel(img, plate, region, tau_d, c_noise, s_max, a_lo, a_hi, out):
    h, w = out.shape
    for j in prange(h):
        for i in range(w):
            i0 = float(img[j, i, 0])
            i1 = float(img[j, i, 1])
            i2 = float(img[j, i, 2])
            e0 = float(plate[j, i, 0])
            e1 = float(plate[j, i, 1])
            e2 = float(plate[j, i, 2])
            d0 = i0 - e0
            d1 = i1 - e1
            d2 = i2 - e2
            dd = d0 * d0 + d1 * d1 + d2 * d2
            if not np.sqrt(dd) > tau_d:
                out[j, i] = False
                continue
            ee = e0 * e0 + e1 * e1 + e2 * e2
            if ee >= 1.0:
                a = (i0 * e0 + i1 * e1 + i2 * e2) / ee
            else:
                a = 1.0
            if a < a_lo or a > a_hi or (a < 1.0 and region[j, i] == 0):
                out[j, i] = True
                continue
            r0 = i0 - a * e0
            r1 = i1 - a * e1
            r2 = i2 - a * e2
            tau_c = c_noise * tau_d + s_max * a * np.sqrt(ee)
            out[j, i] = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2) > tau_c


def classify(image: np.ndarray, plate: np.ndarray, threshold: float, params: BgSubParams,
             shadow_region: np.ndarray | None = None) -> np.ndarray:
    """The raw per-pixel decision (no cleanup): bool (H, W), True = foreground.

    image, plate: (H, W, 3) uint8; threshold: ``τ_D`` in grey levels; shadow_region: bool (H, W),
    where a darker pixel may be explained as a shadow (None: everywhere; see
    :func:`floor_shadow_region`). Numba kernel; :func:`classify_reference` is its reference.
    """
    out = np.empty(image.shape[:2], np.bool_)
    if shadow_region is None:
        region = np.ones(image.shape[:2], np.uint8)
    else:
        region = np.ascontiguousarray(shadow_region, dtype=np.uint8)
        if region.shape != image.shape[:2]:
            raise HullcapError(f"background subtraction: shadow region {region.shape} does not match the image {image.shape[:2]}")
    _classify_kernel(np.ascontiguousarray(image), np.ascontiguousarray(plate), region, float(threshold),
                     float(params.chroma_noise), float(params.max_chroma), float(params.shadow_min_brightness),
                     float(params.highlight_max_brightness), out)
    return out


def _disc(radius: int) -> np.ndarray:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def clean_mask(mask: np.ndarray, params: BgSubParams | None = None) -> np.ndarray:
    """Opening, closing, small-component removal and small-hole filling of a bool (H, W) mask.

    The steps and their sizes are those of ``params`` (:class:`BgSubParams`). Returns bool (H, W).
    """
    import cv2

    params = params or BgSubParams()
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    if params.open_radius > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(int(params.open_radius)))
    if params.close_radius > 0:
        # pad so that the closing does not glue the silhouette to the image border
        r = int(params.close_radius)
        m = cv2.copyMakeBorder(m, r, r, r, r, cv2.BORDER_CONSTANT, value=0)
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disc(r))[r:-r, r:-r]
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep_min = max(params.min_component_pixels, params.min_component_fraction * areas.max())
    keep = np.concatenate([[False], areas >= keep_min])
    out = keep[lab]
    if params.max_hole_fraction > 0 and out.any():
        out = fill_small_holes(out, params.max_hole_fraction * areas.max())
    return out


def fill_small_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """The mask with its enclosed holes of at most ``max_area`` pixels filled.

    A hole is a 4-connected component of background that does not touch the image border.

    Parameters
    ----------
    mask : (H, W) bool
    max_area : float
        Largest hole filled, in pixels.

    Returns
    -------
    (H, W) bool
        ``mask`` itself when it has no background component.
    """
    import cv2

    inv = np.ascontiguousarray(~mask, dtype=np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 1:
        return mask
    h, w = mask.shape
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    touches = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    fill = (~touches) & (stats[:, cv2.CC_STAT_AREA] <= max_area)
    fill[0] = False  # label 0 is the mask itself
    return mask | fill[lab]


def subtract(image: np.ndarray, plate: np.ndarray | BackgroundModel, *, params: BgSubParams | None = None,
             threshold: float | None = None, shadow_region: np.ndarray | None = None) -> np.ndarray:
    """Foreground mask of ``image`` (H, W, 3) uint8 against a background: bool (H, W).

    plate: a (H, W, 3) uint8 plate or a :class:`BackgroundModel` (whose measured ``threshold`` is
    the camera's ``τ_D``); ``threshold`` overrides ``τ_D`` (grey levels), else
    ``params.default_threshold`` for a bare plate; shadow_region: bool (H, W) where darker pixels
    may be shadows (None: the model's ``shadow_region``, else everywhere). The colour test
    (:func:`classify`) then :func:`clean_mask`.
    """
    params = params or BgSubParams()
    if isinstance(plate, BackgroundModel):
        tau = plate.threshold if threshold is None else threshold
        if shadow_region is None:
            shadow_region = plate.shadow_region
        plate = plate.plate
    else:
        tau = params.default_threshold if threshold is None else threshold
    image = np.asarray(image)
    plate = np.asarray(plate)
    if image.shape != plate.shape or image.ndim != 3 or image.shape[2] != 3:
        raise HullcapError(f"background subtraction: image {image.shape} and plate {plate.shape} must both be (H, W, 3)")
    if image.dtype != np.uint8 or plate.dtype != np.uint8:
        raise HullcapError(f"background subtraction: image and plate must be uint8, got {image.dtype}, {plate.dtype}")
    if not (np.isfinite(tau) and tau >= 0):
        raise HullcapError(f"background subtraction: threshold must be >= 0, got {tau!r}")
    return clean_mask(classify(image, plate, float(tau), params, shadow_region), params)
