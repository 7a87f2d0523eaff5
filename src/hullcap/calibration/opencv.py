"""OpenCV FileStorage XML/YAML calibrations (one camera per file) and the Utrecht studio layout.

Also the FileStorage node readers the EasyMocap reader shares (:func:`fs_open`, :func:`fs_value`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import (
    MAX_NODE_ITEMS,
    VIDEO_EXT,
    check_unique,
    existing_path,
    finite_array,
    image_size_param,
    is_media,
    make_camera,
    media_size,
    read_head,
    rotation_from,
    shaped_array,
)
from .world import similarity_transform, transform_world

# ---------------------------------------------------------------------------- OpenCV FileStorage
_FS_K = ("CameraMatrix", "camera_matrix", "cameraMatrix", "K", "intrinsic", "Intrinsics")
_FS_DIST = ("DistortionCoeffs", "distortion_coefficients", "distCoeffs", "dist_coeffs", "dist", "D")
_FS_R = ("Rotation", "rotation", "rvec", "R", "rotation_matrix")
_FS_T = ("Translation", "translation", "tvec", "T")
_FS_SIZE = ("ImageSize", "image_size", "imageSize", "resolution", "cameraResolution")
_FS_WH = (("image_width", "image_height"), ("ImageWidth", "ImageHeight"), ("width", "height"))
_GENERIC_STEMS = {"config", "calib", "calibration", "camera", "cam", "extrinsics", "parameters", "params"}


def fs_open(path: Path):
    import cv2

    head = read_head(path, 256).lstrip("\ufeff \t\r\n")
    try:
        if head.startswith("<") and not head.startswith("<?xml"):
            # without the <?xml ?> line OpenCV guesses YAML and fails; give it the header
            text = '<?xml version="1.0"?>\n' + path.read_text(errors="replace")
            fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        else:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the binding raises SystemError on parse errors
        cause = exc.__cause__ or exc
        raise CalibrationError(f"{path}: malformed OpenCV FileStorage file ({str(cause).strip()[:200]})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open as an OpenCV FileStorage file")
    if not fs.root().isMap():
        fs.release()
        raise CalibrationError(f"{path}: not an OpenCV FileStorage file of named nodes (its top level is not a map)")
    return fs


def _fs_numbers(path: Path, key: str, node) -> list[float]:
    """The items of a sequence node as floats; CalibrationError naming ``key`` for a non-number."""
    vals = []
    if node.size() > MAX_NODE_ITEMS:
        raise CalibrationError(f"{path}: {key} holds {node.size()} items, more than a calibration matrix "
                               f"(at most {MAX_NODE_ITEMS})")
    for i in range(node.size()):
        it = node.at(i)
        if not (it.isReal() or it.isInt()):
            raise CalibrationError(f"{path}: {key}: item {i} is not a number")
        vals.append(it.real())
    return vals


def _fs_matrix(path: Path, key: str, node) -> np.ndarray:
    """An ``!!opencv-matrix`` map node (rows, cols, dt, data) as a float64 (rows, cols·channels) array.

    Parsed here rather than with ``FileNode.mat()``: on a malformed matrix (a missing ``cols``, a
    ``data`` of the wrong length) OpenCV 5.1's ``mat()`` raises and leaves the heap corrupted, so
    the process later aborts (double free) instead of reporting the file.
    """
    rows, cols, dt, data = (node.getNode(k) for k in ("rows", "cols", "dt", "data"))
    if rows.empty() or cols.empty() or data.empty() or not (rows.isInt() and cols.isInt()) or not data.isSeq():
        raise CalibrationError(f"{path}: {key} is not a well-formed opencv-matrix "
                               "(needs integer rows and cols and a data sequence)")
    r, c = int(rows.real()), int(cols.real())
    code = dt.string() if dt.isString() else "d"
    m = re.fullmatch(r"(\d*)([ucwsifdh])", code or "")
    if m is None:
        raise CalibrationError(f"{path}: {key}: unknown matrix element type dt={code!r}")
    ch = int(m.group(1) or 1)
    vals = _fs_numbers(path, f"{key} data", data)
    if r < 0 or c < 0 or ch < 1 or len(vals) != r * c * ch:
        raise CalibrationError(f"{path}: {key}: a {r}x{c} matrix of {ch} channel(s) needs {max(r * c * ch, 0)} "
                               f"numbers, its data holds {len(vals)}")
    arr = np.array(vals, dtype=np.float64).reshape(r, c * ch)
    # what FileNode.mat() would give: single-precision elements keep their float32 value
    return arr.astype(np.float32).astype(np.float64) if m.group(2) == "f" else arr


def fs_value(path: Path, fs, key: str):
    """The numbers under ``key`` as a float64 array, or None when the key is absent."""
    import cv2

    try:
        node = fs.getNode(key)
        if node.empty() or node.isNone():
            return None
        if node.isSeq():
            return np.array(_fs_numbers(path, key, node), dtype=np.float64)
        if node.isInt() or node.isReal():
            return np.array([node.real()], dtype=np.float64)
        if node.isMap():
            return _fs_matrix(path, key, node)
    except (cv2.error, SystemError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path}: {key}: cannot read as numbers ({str(exc).strip()[:160]})") from None
    raise CalibrationError(f"{path}: {key} is not a matrix or a number sequence")


def _fs_first(path: Path, fs, keys: Sequence[str]):
    for k in keys:
        v = fs_value(path, fs, k)
        if v is not None:
            return k, v
    return None, None


def read_opencv_storage(path, image_size=None, *, name: str | None = None, unit_scale: float = 1e-3,
                        world_flip: bool = True) -> list[Camera]:
    """One camera from an OpenCV FileStorage XML/YAML file (parsed by ``cv2.FileStorage``).

    Nodes: ``CameraMatrix`` (3×3), ``DistortionCoeffs`` (4, 5 or more values; optional),
    ``Rotation`` (Rodrigues 3×1 or a 3×3 matrix), ``Translation`` (3); world to camera (common
    alternative spellings are accepted too: ``camera_matrix``, ``distortion_coefficients``,
    ``rvec``/``tvec``, ``R``/``T``…). The image size comes from the file (``ImageSize`` [w, h] or
    ``image_width``/``image_height``), else ``image_size`` ``(width, height)``, else from a video
    or image in the file's folder.

    Conversion, with the defaults suited to an OpenCV checkerboard calibration in millimetres
    with the board flat on the floor (whose z axis then points down, as in the Utrecht studio):
    world coordinates are multiplied by ``unit_scale`` (default 1e-3: mm → m) and, if
    ``world_flip``, rotated 180° about x (:data:`Z_DOWN_TO_Z_UP`), a proper rotation that takes
    −z up to z up. Pass ``unit_scale=1, world_flip=False`` for a file already in metres, z up.
    ``name`` defaults to the file stem, or to the folder name for generic stems (``config.xml``).
    """
    p = existing_path(path)
    if name is None:
        name = p.parent.name if p.stem.lower() in _GENERIC_STEMS and p.parent.name else p.stem
    where = f"camera {name!r}: "
    fs = fs_open(p)
    try:
        kK, K = _fs_first(p, fs, _FS_K)
        kD, dist = _fs_first(p, fs, _FS_DIST)
        kR, rot = _fs_first(p, fs, _FS_R)
        kT, trans = _fs_first(p, fs, _FS_T)
        _, size = _fs_first(p, fs, _FS_SIZE)
        if size is None:
            for kw_, kh_ in _FS_WH:
                w_, h_ = fs_value(p, fs, kw_), fs_value(p, fs, kh_)
                if w_ is not None and h_ is not None:
                    size = np.concatenate([w_.ravel()[:1], h_.ravel()[:1]])
                    break
    finally:
        fs.release()
    for key, val in (("CameraMatrix", K), ("Rotation", rot), ("Translation", trans)):
        if val is None:
            raise CalibrationError(f"{p}: {where}missing {key} node")
    K = shaped_array(p, where, kK, K, (9,)).reshape(3, 3)
    dist = np.zeros(5) if dist is None else finite_array(p, where, kD, dist).ravel()
    R = rotation_from(p, where, kR, rot)
    t = shaped_array(p, where, kT, trans, (3,)).reshape(3)
    if size is not None:
        w, h = image_size_param(p, shaped_array(p, where, "image size", size, (2,)).ravel())
    elif image_size is not None:
        w, h = image_size_param(p, image_size)
    else:
        media = sorted((q for q in p.parent.iterdir() if is_media(q)),
                       key=lambda q: (q.suffix.lower() not in VIDEO_EXT, q.stem != "video", q.name))
        if not media:
            raise CalibrationError(f"{p}: {where}no image size in the file and none given; pass image_size")
        w, h = media_size(media[0])
    cam = make_camera(p, name=name, K=K, R=R, t=t, width=w, height=h, dist=dist)
    S = similarity_transform(np.diag([1.0, -1.0, -1.0]) if world_flip else None, unit_scale)
    return transform_world([cam], S)


def read_utrecht_folder(folder, image_size=None, *, unit_scale: float = 1e-3,
                        world_flip: bool = True) -> list[Camera]:
    """The Utrecht studio layout: ``cam1/config.xml`` … ``camN/config.xml`` (OpenCV FileStorage).

    Cameras are named after their folders and sorted by number. Image size: from the file if it
    has one, else ``image_size`` ``(width, height)``, else from ``camN/video.avi`` (or another
    video/image in the folder); the Utrecht videos are 644×486. Conversion as in
    :func:`read_opencv_storage` (defaults: mm → m, 180° about x so z is up).
    """
    d = Path(folder)
    if not d.is_dir():
        raise CalibrationError(f"{d}: calibration folder not found")
    subs = [s for s in d.iterdir() if s.is_dir() and re.fullmatch(r"cam\d+", s.name) and (s / "config.xml").is_file()]
    if not subs:
        raise CalibrationError(f"{d}: no camN/config.xml files (Utrecht layout)")
    subs.sort(key=lambda s: int(s.name[3:]))
    size = None if image_size is None else image_size_param(d, image_size)
    cams = []
    for s in subs:
        cams += read_opencv_storage(s / "config.xml", size, name=s.name, unit_scale=unit_scale,
                                    world_flip=world_flip)
    return check_unique(d, cams)
