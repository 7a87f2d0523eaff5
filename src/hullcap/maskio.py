"""Reading silhouette masks in any common encoding, and telling a wrong mask from a silhouette.

:func:`read_mask_file` is the one reader of mask files (take masks, imported silhouettes). It
reads the file as stored (``cv2.IMREAD_UNCHANGED``) and recognises the encoding:

- single channel, 8 or 16 bit: 0/1 (foreground where non-zero), 0/255 or a few grey levels
  (foreground above 127), 0/65535 (foreground above 32767); the scale is decided from the
  largest value present, so a 16-bit 0/255 mask reads as one;
- BGR (palette PNGs included, which OpenCV expands): grey when the three channels are equal;
- BGRA (grey+alpha PNGs included, which OpenCV expands): the colour's grey when alpha is opaque
  everywhere, the alpha when the colour is the same everywhere (or agrees with the alpha).

Anything else (a photograph, a colour image, a float image) raises :class:`TakeError` naming the
file, what was found (dtype, channels, distinct values) and what is expected (:data:`EXPECTED`).

:func:`check_silhouettes` names the masks of a frame that cannot be silhouettes: every or almost
every pixel foreground (the mask constrains nothing), or foreground over most of the image and of
its border (a subject drawn black on white: inverted).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import TakeError

__all__ = ["EXPECTED", "decode_mask", "read_mask_file", "check_silhouettes", "silhouette_fill"]

#: What a mask file should be, as the error messages say it.
EXPECTED = "8-bit single-channel, 0 = background, 255 = subject"

#: A grey mask is a photograph rather than a (possibly anti-aliased) mask when more than this
#: fraction of its pixels lies strictly between its lowest and highest value: a mask's grey
#: pixels are its edges only.
MAX_GREY_FRACTION = 0.25

#: A silhouette whose foreground covers more than this fraction of its image constrains almost
#: nothing: an all-white mask, or a segmentation that failed.
FULL_FRACTION = 0.98

#: A silhouette whose foreground covers more than :data:`INVERTED_FILL` of its image and more than
#: :data:`INVERTED_BORDER` of its outermost pixels is the background: a subject stands inside the
#: view, so its silhouette meets the border on a small part of it (feet, a cut limb) at most.
INVERTED_FILL = 0.5
INVERTED_BORDER = 0.75


def _values(a: np.ndarray, n: int = 6) -> str:
    u = np.unique(a)
    shown = ", ".join(str(int(v)) if float(v).is_integer() else f"{float(v):g}" for v in u[:n])
    return f"{len(u)} distinct value(s): {shown}{', ...' if len(u) > n else ''}"


def _found(img: np.ndarray) -> str:
    ch = 1 if img.ndim == 2 else img.shape[2]
    return f"{img.dtype} with {ch} channel(s), {_values(img)}"


def _not_a_mask(path, img: np.ndarray, why: str) -> TakeError:
    return TakeError(f"{path}: not a mask ({why}; found {_found(img)}); expected {EXPECTED}")


def _sample(img: np.ndarray) -> np.ndarray:
    """A strided subsample of a 2-D image (the whole of a small one): enough to tell a photo."""
    return img if img.size <= 65536 else img[::4, ::4]


def _decode_grey(img: np.ndarray, path) -> np.ndarray:
    """bool (H, W) of a single-channel 8- or 16-bit image (see the module doc for the scale)."""
    vmax = int(img.max()) if img.size else 0
    if vmax <= 1:
        return img != 0
    s = _sample(img)
    grey = np.count_nonzero((s > 0) & (s < vmax))
    if grey > MAX_GREY_FRACTION * s.size:
        raise _not_a_mask(path, img, f"{grey / s.size:.0%} of its pixels are grey levels: a photograph?")
    return img > (127 if vmax <= 255 else 32767)


def _same_everywhere(a: np.ndarray) -> bool:
    """(H, W, C): every pixel holds the same C values."""
    return bool(np.all(a == a[:1, :1]))


def _grey_of_colour(img: np.ndarray, path, full: np.ndarray) -> np.ndarray:
    """(H, W, 3) BGR whose channels are equal as its single channel; TakeError for a colour image."""
    if not (np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 0], img[..., 2])):
        raise _not_a_mask(path, full, "a colour image: its channels differ")
    return np.ascontiguousarray(img[..., 0])


def decode_mask(img: np.ndarray, path="mask") -> np.ndarray:
    """bool (H, W) silhouette of an image as OpenCV reads it unchanged ((H, W), (H, W, 3) BGR or
    (H, W, 4) BGRA; uint8 or uint16); TakeError naming ``path`` for anything else."""
    if img.dtype not in (np.uint8, np.uint16):
        raise _not_a_mask(path, img, f"{img.dtype} pixels")
    if img.ndim == 2:
        return _decode_grey(img, path)
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4):
        raise _not_a_mask(path, img, f"an image of shape {img.shape}")
    if img.shape[2] == 1:
        return _decode_grey(img[..., 0], path)
    if img.shape[2] == 3:
        return _decode_grey(_grey_of_colour(img, path, img), path)
    colour, alpha = img[..., :3], np.ascontiguousarray(img[..., 3])
    top = np.iinfo(img.dtype).max
    if np.all(alpha == top):  # opaque: the colour is the mask
        return _decode_grey(_grey_of_colour(colour, path, img), path)
    by_alpha = _decode_grey(alpha, path)
    if _same_everywhere(colour):
        return by_alpha
    grey = _grey_of_colour(colour, path, img)
    if np.array_equal(_decode_grey(grey, path), by_alpha):  # white opaque subject on clear black
        return by_alpha
    raise _not_a_mask(path, img, "an image whose colour and alpha both vary and disagree: which is the mask?")


def read_mask_file(path, shape: tuple[int, int] | None = None, *, what: str = "mask",
                   unreadable: str = "cannot be read as an image (corrupt or truncated?)") -> np.ndarray:
    """Read a mask file as bool (H, W) in any encoding :func:`decode_mask` knows.

    TakeError naming the file when it is missing, unreadable (``unreadable`` says so), not a mask,
    or not of ``shape`` (H, W) (``what`` names it in that message).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise TakeError(f"{path}: {what} file is missing")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise TakeError(f"{path}: {unreadable}")
    if shape is not None and img.shape[:2] != tuple(shape):
        raise TakeError(f"{path}: {what} is {img.shape[1]}x{img.shape[0]} but its camera is {shape[1]}x{shape[0]}")
    if img.dtype == np.uint8 and img.ndim == 2:  # the common case (1-bit or 8-bit grey PNG)
        return _decode_grey(img, path)
    return decode_mask(img, path)


# ---------------------------------------------------------------------------- wrong silhouettes
def silhouette_fill(m: np.ndarray) -> tuple[float, float]:
    """``(image fraction, border fraction)`` of a bool (H, W) mask's foreground; the border is
    its outermost rows and columns."""
    h, w = m.shape
    fill = np.count_nonzero(m) / max(m.size, 1)
    if h <= 2 or w <= 2:  # every pixel is on the border
        return fill, fill
    on_border = (np.count_nonzero(m[0]) + np.count_nonzero(m[-1]) + np.count_nonzero(m[1:-1, 0])
                 + np.count_nonzero(m[1:-1, -1]))
    return fill, on_border / (2 * w + 2 * (h - 2))


_TAKE_HINT = "fix the mask, or declare frame {frame} missing for {camera} in take.json to carve without that camera"


def check_silhouettes(names: Sequence[str], masks: Sequence[np.ndarray], where: str, frame: int,
                      files: Sequence | None = None, hint: str | None = None) -> None:
    """TakeError naming the camera and ``frame`` for the first mask of a frame that is no silhouette.

    ``names``, ``masks`` (bool (H, W)) and ``files`` (the mask paths, optional) per camera;
    ``where`` starts the message (the take and frame); ``hint`` ends the message of a full mask
    ("{frame}" and "{camera}" filled in; by default: declare the frame missing, which carves
    without that camera). A full or almost full mask is an error (it constrains nothing); so is an
    inverted-looking one (see :data:`INVERTED_BORDER`), which says whether the frame's other
    cameras look the same (a take written inverted) or not.
    """
    stats = [silhouette_fill(m) for m in masks]
    inverted = [fill > INVERTED_FILL and border > INVERTED_BORDER for fill, border in stats]
    for i, (name, (fill, border)) in enumerate(zip(names, stats)):
        file = f" ({files[i]})" if files is not None else ""
        fix = (hint or _TAKE_HINT).format(frame=frame, camera=repr(name))
        if fill >= 1.0:
            raise TakeError(f"{where}: every pixel of the silhouette of camera {name!r}{file} is foreground (an "
                            f"all-white mask constrains nothing): {fix}")
        if fill > FULL_FRACTION:
            raise TakeError(f"{where}: {fill:.1%} of the silhouette of camera {name!r}{file} is foreground (an almost "
                            f"full mask constrains almost nothing; inverted? 0 must be background): {fix}")
        if inverted[i]:
            others = [n for n, inv in zip(names, inverted) if not inv]
            ctx = (f"unlike camera(s) {', '.join(others[:3])}{', ...' if len(others) > 3 else ''}" if others
                   else "as in every camera of the frame")
            raise TakeError(f"{where}: the silhouette of camera {name!r}{file} covers {fill:.0%} of the image and "
                            f"{border:.0%} of its border, {ctx}: inverted? 0 must be background, 255 the subject")
