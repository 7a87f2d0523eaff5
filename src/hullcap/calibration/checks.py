"""Checks and small helpers shared by the calibration readers.

Every helper raises :class:`~hullcap.errors.CalibrationError` naming the file (and the camera
where there is one): numbers checked finite and of the expected size, rotations checked proper,
image sizes checked positive integers, files checked present and of a calibration's size, image
or video files of a camera found to read its image size from.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".pbm", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff", ".webp"}
VIDEO_EXT = {".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg"}


# ---------------------------------------------------------------------------- small helpers
def wrap_error(path, exc: CalibrationError) -> CalibrationError:
    """Prefix a camera-level error (from :class:`Camera` validation) with the file name."""
    return CalibrationError(f"{path}: {exc}")


def make_camera(path, **kw) -> Camera:
    try:
        return Camera(**kw)
    except CalibrationError as exc:
        raise wrap_error(path, exc) from None


def finite_array(path, where: str, what: str, a) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {where}{what} is not numeric: {a!r}") from None
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{path}: {where}{what} has non-finite values: {arr.ravel().tolist()}")
    return arr


def shaped_array(path, where: str, what: str, a, sizes: Sequence[int]) -> np.ndarray:
    """``a`` as float64, checked finite and with ``a.size`` in ``sizes``."""
    arr = finite_array(path, where, what, a)
    if arr.size not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise CalibrationError(f"{path}: {where}{what} has {arr.size} values, expected {want}")
    return arr


def rotation_from(path, where: str, what: str, a) -> np.ndarray:
    """A rotation from a Rodrigues vector (3 values) or a matrix (9 values)."""
    import cv2

    arr = shaped_array(path, where, what, a, (3, 9))
    if arr.size == 3:
        return cv2.Rodrigues(arr.reshape(3, 1))[0]
    R = arr.reshape(3, 3)
    # same test as Camera.validate, here so that the message names the file holding R
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0.999:
        raise CalibrationError(f"{path}: {where}{what} is not a rotation (R Rᵀ ≠ I or det R ≠ +1)")
    return R


def rodrigues_vector(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=np.float64))[0].ravel()


def image_size_param(path, image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
        if (w, h) != tuple(float(v) for v in image_size):
            raise ValueError
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{path}: image size must be (width, height) integers, got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{path}: image size {w}x{h} is not positive")
    return w, h


def media_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image or video file."""
    import cv2

    if path.suffix.lower() in VIDEO_EXT:
        cap = cv2.VideoCapture(str(path))
        try:
            if not cap.isOpened():
                raise CalibrationError(f"{path}: cannot open the video to read its image size")
            w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        finally:
            cap.release()
    else:
        buf = np.fromfile(path, dtype=np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
        if img is None:
            raise CalibrationError(f"{path}: cannot read the image to get its size")
        h, w = img.shape[:2]
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{path}: could not read an image size")
    return w, h


def is_media(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in (IMAGE_EXT | VIDEO_EXT)


def find_media(name: str, dirs: Sequence[Path]) -> Path | None:
    """An image/video of camera ``name`` in ``dirs``.

    Looks for files whose name holds ``name`` as a whole token (``cam00_001.png``,
    ``silh_cam00_x.pbm``, not ``cam001.png``), then for a sub-folder called ``name``.
    """
    token = re.compile(rf"(^|[^0-9A-Za-z]){re.escape(name)}($|[^0-9A-Za-z])")
    for d in dirs:
        if not d.is_dir():
            continue
        hits = sorted(p for p in d.iterdir() if is_media(p) and token.search(p.stem))
        if hits:
            return hits[0]
        sub = d / name
        if sub.is_dir():
            inside = sorted(p for p in sub.iterdir() if is_media(p))
            if inside:
                return inside[0]
    return None


def check_unique(path, cameras: list[Camera]) -> list[Camera]:
    if not cameras:
        raise CalibrationError(f"{path}: no cameras found")
    seen: set[str] = set()
    for c in cameras:
        if c.name in seen:
            raise CalibrationError(f"{path}: camera name {c.name!r} appears twice")
        seen.add(c.name)
    return cameras


#: The largest calibration file read: every format holds a few numbers per camera, so a bigger
#: file is not a calibration (and parsing it whole could exhaust memory).
MAX_CALIBRATION_BYTES = 64 * 2**20
#: The most numbers one node of an OpenCV file may hold (a matrix or a distortion vector has a few).
MAX_NODE_ITEMS = 4096


def existing_path(path) -> Path:
    """``path`` as a Path; CalibrationError when it does not exist or is a file too large to read."""
    p = Path(path)
    if not p.exists():
        raise CalibrationError(f"{p}: calibration file not found")
    if p.is_file():
        size = p.stat().st_size
        if size > MAX_CALIBRATION_BYTES:
            raise CalibrationError(f"{p}: {size} bytes is too large for a calibration file "
                                   f"(at most {MAX_CALIBRATION_BYTES}): not a calibration?")
    return p


# ---------------------------------------------------------------------------- autodetection
def read_head(path: Path, n: int = 4096) -> str:
    try:
        with open(path, "rb") as fh:
            return fh.read(n).decode("utf-8", errors="replace")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
