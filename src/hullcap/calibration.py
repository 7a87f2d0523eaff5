"""Calibration readers and writers, and world-frame conversion.

Every reader returns ``list[Camera]`` in hullcap's convention (see :mod:`hullcap.cameras` and
``docs/cameras.md``): metres, right-handed world with z up, ``x_cam = R @ X + t``. Readers that
meet a file in another frame or unit convert it with :func:`transform_world` (a similarity: rotation,
uniform scale, translation), never with a reflection.

Formats (``docs/cameras.md`` has an example of each):

- hullcap ``cameras.json`` (:func:`read_cameras_json` / :func:`write_cameras_json`), exact round trip;
- INRIA-style 3×4 projection matrices, ``<camera>12 numbers</camera>`` (:func:`read_projection_xml`,
  :func:`read_projection_folder`), decomposed by :func:`decompose_projection`;
- OpenCV FileStorage XML/YAML with ``CameraMatrix``, ``DistortionCoeffs``, ``Rotation``,
  ``Translation`` (:func:`read_opencv_storage`; the Utrecht studio layout: :func:`read_utrecht_folder`);
- EasyMocap ``intri.yml`` + ``extri.yml`` (:func:`read_easymocap` / :func:`write_easymocap`);
- Pose2Sim / anipose ``Calib.toml`` (:func:`read_calib_toml` / :func:`write_calib_toml`).

:func:`load_cameras` picks the reader from the path. Every input problem raises
:class:`~hullcap.errors.CalibrationError` naming the file (and the camera where there is one).
Image sizes are ``(width, height)`` in pixels throughout.
"""

from __future__ import annotations

import inspect
import json
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import numpy as np
import scipy.linalg

from .cameras import Camera
from .errors import CalibrationError
from .io_utils import atomic_path, read_json

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Z_DOWN_TO_Z_UP",
    "Y_UP_TO_Z_UP",
    "decompose_projection",
    "similarity_transform",
    "transform_world",
    "read_projection_xml",
    "read_projection_folder",
    "read_opencv_storage",
    "read_utrecht_folder",
    "read_easymocap",
    "write_easymocap",
    "read_calib_toml",
    "write_calib_toml",
    "read_cameras_json",
    "write_cameras_json",
    "detect_format",
    "load_cameras",
]

FORMAT_NAME = "hullcap-cameras"
FORMAT_VERSION = 1

#: 180° about x: (x, y, z) -> (x, -y, -z). Takes a frame with -z up (OpenCV checkerboards on the
#: floor) to z up; a proper rotation, so handedness is kept.
Z_DOWN_TO_Z_UP = np.diag([1.0, -1.0, -1.0, 1.0])
#: +90° about x: (x, y, z) -> (x, -z, y). Takes a y-up frame to z up.
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])

_IMAGE_EXT = {".png", ".jpg", ".jpeg", ".pbm", ".pgm", ".ppm", ".pnm", ".bmp", ".tif", ".tiff", ".webp"}
_VIDEO_EXT = {".avi", ".mp4", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg"}


# ---------------------------------------------------------------------------- small helpers
def _wrap(path, exc: CalibrationError) -> CalibrationError:
    """Prefix a camera-level error (from :class:`Camera` validation) with the file name."""
    return CalibrationError(f"{path}: {exc}")


def _make_camera(path, **kw) -> Camera:
    try:
        return Camera(**kw)
    except CalibrationError as exc:
        raise _wrap(path, exc) from None


def _finite(path, where: str, what: str, a) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{path}: {where}{what} is not numeric: {a!r}") from None
    if not np.all(np.isfinite(arr)):
        raise CalibrationError(f"{path}: {where}{what} has non-finite values: {arr.ravel().tolist()}")
    return arr


def _shaped(path, where: str, what: str, a, sizes: Sequence[int]) -> np.ndarray:
    """``a`` as float64, checked finite and with ``a.size`` in ``sizes``."""
    arr = _finite(path, where, what, a)
    if arr.size not in sizes:
        want = " or ".join(str(s) for s in sizes)
        raise CalibrationError(f"{path}: {where}{what} has {arr.size} values, expected {want}")
    return arr


def _rotation_from(path, where: str, what: str, a) -> np.ndarray:
    """A rotation from a Rodrigues vector (3 values) or a matrix (9 values)."""
    import cv2

    arr = _shaped(path, where, what, a, (3, 9))
    if arr.size == 3:
        return cv2.Rodrigues(arr.reshape(3, 1))[0]
    R = arr.reshape(3, 3)
    # same test as Camera.validate, here so that the message names the file holding R
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0.999:
        raise CalibrationError(f"{path}: {where}{what} is not a rotation (R Rᵀ ≠ I or det R ≠ +1)")
    return R


def _rodrigues(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(R, dtype=np.float64))[0].ravel()


def _image_size_param(path, image_size) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in image_size)
        if (w, h) != tuple(float(v) for v in image_size):
            raise ValueError
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{path}: image size must be (width, height) integers, got {image_size!r}") from None
    if w <= 0 or h <= 0:
        raise CalibrationError(f"{path}: image size {w}x{h} is not positive")
    return w, h


def _media_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image or video file."""
    import cv2

    if path.suffix.lower() in _VIDEO_EXT:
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


def _is_media(p: Path) -> bool:
    return p.is_file() and p.suffix.lower() in (_IMAGE_EXT | _VIDEO_EXT)


def _find_media(name: str, dirs: Sequence[Path]) -> Path | None:
    """An image/video of camera ``name`` in ``dirs``.

    Looks for files whose name holds ``name`` as a whole token (``cam00_001.png``,
    ``silh_cam00_x.pbm``, not ``cam001.png``), then for a sub-folder called ``name``.
    """
    token = re.compile(rf"(^|[^0-9A-Za-z]){re.escape(name)}($|[^0-9A-Za-z])")
    for d in dirs:
        if not d.is_dir():
            continue
        hits = sorted(p for p in d.iterdir() if _is_media(p) and token.search(p.stem))
        if hits:
            return hits[0]
        sub = d / name
        if sub.is_dir():
            inside = sorted(p for p in sub.iterdir() if _is_media(p))
            if inside:
                return inside[0]
    return None


def _check_unique(path, cameras: list[Camera]) -> list[Camera]:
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


def _exists(path) -> Path:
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


# ---------------------------------------------------------------------------- geometry
def decompose_projection(P, *, where: str = "projection matrix") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a (3, 4) projection matrix ``P ~ K [R | t]`` into ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,).

    RQ decomposition of ``P[:, :3]``; the result has positive focal lengths (positive diagonal of
    ``K``), ``K[2, 2] = 1`` and ``det R = +1``. ``P`` is only defined up to scale, and its sign is
    chosen so that ``det P[:, :3] > 0``, which also makes points in front of the camera have
    positive depth. ``t`` is in the units of the world that ``P`` maps from. ``where`` names the
    input in error messages.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise CalibrationError(f"{where}: expected a 3x4 matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise CalibrationError(f"{where}: has non-finite values")
    M = P[:, :3]
    det = np.linalg.det(M)
    scale = np.linalg.norm(M)
    if scale == 0 or abs(det) <= 1e-12 * scale**3:
        raise CalibrationError(f"{where}: its left 3x3 block is singular (not a finite camera)")
    if det < 0:
        P = -P
        M = P[:, :3]
    K, R = scipy.linalg.rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R  # D @ D = I, so K @ R is unchanged
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0  # exact zeros in RQ already; keep them exact
    K[2, 2] = 1.0
    return K, R, t


def similarity_transform(rotation=None, scale: float = 1.0, translation=None) -> np.ndarray:
    """(4, 4) similarity ``X_new = scale * rotation @ X_old + translation``.

    rotation: (3, 3) proper rotation (default identity); scale > 0; translation (3,) in new units.
    """
    Q = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    d = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64).reshape(3)
    S = np.eye(4)
    S[:3, :3] = float(scale) * Q
    S[:3, 3] = d
    _split_similarity(S)
    return S


def _split_similarity(S) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, rotation (3, 3), translation (3,)) of a (4, 4) similarity; rejects anything else."""
    S = np.asarray(S, dtype=np.float64)
    if S.shape != (4, 4) or not np.all(np.isfinite(S)):
        raise CalibrationError(f"world transform must be a finite 4x4 matrix, got shape {S.shape}")
    if np.abs(S[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise CalibrationError(f"world transform's last row must be [0, 0, 0, 1], got {S[3].tolist()}")
    A = S[:3, :3]
    det = np.linalg.det(A)
    if det <= 0:
        raise CalibrationError("world transform must keep handedness (det > 0); a reflection is not allowed")
    s = float(np.cbrt(det))
    Q = A / s
    if np.abs(Q @ Q.T - np.eye(3)).max() > 1e-9:
        raise CalibrationError("world transform is not a similarity (rotation x uniform scale + translation)")
    return s, Q, S[:3, 3].copy()


def transform_world(cameras: Sequence[Camera], S) -> list[Camera]:
    """Re-express cameras in a new world frame, ``X_new = S @ X_old`` (homogeneous).

    S: (4, 4) similarity (rotation ``Q``, uniform scale ``s`` > 0, translation ``d``; see
    :func:`similarity_transform`). Camera coordinates scale with the world (so ``t`` stays in the
    new unit): ``R_new = R Qᵀ``, ``t_new = s t − R_new d``. Images are unchanged: every world point
    projects to the same pixel before and after.
    """
    s, Q, d = _split_similarity(S)
    out = []
    for c in cameras:
        R_new = c.R @ Q.T
        out.append(c.copy(R=R_new, t=s * c.t - R_new @ d))
    return out


# ---------------------------------------------------------------------------- INRIA P matrices
def _read_projection_matrix(path: Path) -> np.ndarray:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise CalibrationError(f"{path}: malformed XML ({exc})") from None
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None
    node = root if root.tag == "camera" else root.find(".//camera")
    if node is None:
        raise CalibrationError(f"{path}: no <camera> element holding a 3x4 projection matrix")
    fields = (node.text or "").replace(",", " ").split()
    if len(fields) != 12:
        raise CalibrationError(f"{path}: <camera> holds {len(fields)} numbers, expected 12 (a 3x4 matrix)")
    try:
        vals = [float(v) for v in fields]
    except ValueError:
        raise CalibrationError(f"{path}: <camera> holds a value that is not a number: {fields}") from None
    P = np.array(vals).reshape(3, 4)
    if not np.all(np.isfinite(P)):
        raise CalibrationError(f"{path}: projection matrix has non-finite values")
    return P


def read_projection_xml(path, width: int | None = None, height: int | None = None,
                        name: str | None = None) -> list[Camera]:
    """One camera from an INRIA-style ``<camera>P00 P01 … P23</camera>`` file (row-major 3×4 P).

    The world is taken as is (the INRIA GrImage files are in metres, z up); no distortion.
    ``width``/``height`` in pixels; when omitted, read from an image/video of the camera found
    beside the file or in its parent folder (see :func:`read_projection_folder`).
    ``name`` defaults to the file stem. Returns a one-camera list.
    """
    p = _exists(path)
    P = _read_projection_matrix(p)
    name = p.stem if name is None else str(name)
    if width is None or height is None:
        media = _find_media(name, [p.parent, p.parent.parent])
        if media is None:
            raise CalibrationError(
                f"{p}: camera {name!r}: no image size given and no image of the camera found "
                f"in {p.parent} or {p.parent.parent}; pass width and height"
            )
        width, height = _media_size(media)
    width, height = _image_size_param(p, (width, height))
    K, R, t = decompose_projection(P, where=f"{p}: camera {name!r}")
    return [_make_camera(p, name=name, K=K, R=R, t=t, width=width, height=height)]


def read_projection_folder(folder, image_size=None) -> list[Camera]:
    """All ``*.xml`` projection files of a folder, sorted by name; camera names are the file stems.

    image_size: ``(width, height)`` for every camera, or a folder of images/videos to read each
    camera's size from (a file whose name holds the camera name as a token, e.g.
    ``silh_cam00_0001.pbm`` for ``cam00.xml``, or a sub-folder named after the camera). When
    None, that search runs in ``folder`` and then in its parent (the INRIA layout keeps images
    beside the ``calibration/`` folder).
    """
    d = Path(folder)
    if not d.is_dir():
        raise CalibrationError(f"{d}: calibration folder not found")
    files = sorted(d.glob("*.xml"))
    if not files:
        raise CalibrationError(f"{d}: no *.xml projection files")
    if image_size is None:
        search = [d, d.parent]
    elif isinstance(image_size, (str, Path)):
        search = [Path(image_size)]
        if not search[0].is_dir():
            raise CalibrationError(f"{search[0]}: image folder not found")
    else:
        search = None
        w, h = _image_size_param(d, image_size)
    cams = []
    for f in files:
        if search is not None:
            media = _find_media(f.stem, search)
            if media is None:
                where = " or ".join(str(s) for s in search)
                raise CalibrationError(
                    f"{f}: camera {f.stem!r}: no image of this camera in {where} to read its size from; "
                    "pass image_size=(width, height)"
                )
            w, h = _media_size(media)
        cams += read_projection_xml(f, w, h, name=f.stem)
    return _check_unique(d, cams)


# ---------------------------------------------------------------------------- OpenCV FileStorage
_FS_K = ("CameraMatrix", "camera_matrix", "cameraMatrix", "K", "intrinsic", "Intrinsics")
_FS_DIST = ("DistortionCoeffs", "distortion_coefficients", "distCoeffs", "dist_coeffs", "dist", "D")
_FS_R = ("Rotation", "rotation", "rvec", "R", "rotation_matrix")
_FS_T = ("Translation", "translation", "tvec", "T")
_FS_SIZE = ("ImageSize", "image_size", "imageSize", "resolution", "cameraResolution")
_FS_WH = (("image_width", "image_height"), ("ImageWidth", "ImageHeight"), ("width", "height"))
_GENERIC_STEMS = {"config", "calib", "calibration", "camera", "cam", "extrinsics", "parameters", "params"}


def _fs_open(path: Path):
    import cv2

    head = _head(path, 256).lstrip("\ufeff \t\r\n")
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


def _fs_value(path: Path, fs, key: str):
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
        v = _fs_value(path, fs, k)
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
    p = _exists(path)
    if name is None:
        name = p.parent.name if p.stem.lower() in _GENERIC_STEMS and p.parent.name else p.stem
    where = f"camera {name!r}: "
    fs = _fs_open(p)
    try:
        kK, K = _fs_first(p, fs, _FS_K)
        kD, dist = _fs_first(p, fs, _FS_DIST)
        kR, rot = _fs_first(p, fs, _FS_R)
        kT, trans = _fs_first(p, fs, _FS_T)
        _, size = _fs_first(p, fs, _FS_SIZE)
        if size is None:
            for kw_, kh_ in _FS_WH:
                w_, h_ = _fs_value(p, fs, kw_), _fs_value(p, fs, kh_)
                if w_ is not None and h_ is not None:
                    size = np.concatenate([w_.ravel()[:1], h_.ravel()[:1]])
                    break
    finally:
        fs.release()
    for key, val in (("CameraMatrix", K), ("Rotation", rot), ("Translation", trans)):
        if val is None:
            raise CalibrationError(f"{p}: {where}missing {key} node")
    K = _shaped(p, where, kK, K, (9,)).reshape(3, 3)
    dist = np.zeros(5) if dist is None else _finite(p, where, kD, dist).ravel()
    R = _rotation_from(p, where, kR, rot)
    t = _shaped(p, where, kT, trans, (3,)).reshape(3)
    if size is not None:
        w, h = _image_size_param(p, _shaped(p, where, "image size", size, (2,)).ravel())
    elif image_size is not None:
        w, h = _image_size_param(p, image_size)
    else:
        media = sorted((q for q in p.parent.iterdir() if _is_media(q)),
                       key=lambda q: (q.suffix.lower() not in _VIDEO_EXT, q.stem != "video", q.name))
        if not media:
            raise CalibrationError(f"{p}: {where}no image size in the file and none given; pass image_size")
        w, h = _media_size(media[0])
    cam = _make_camera(p, name=name, K=K, R=R, t=t, width=w, height=h, dist=dist)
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
    size = None if image_size is None else _image_size_param(d, image_size)
    cams = []
    for s in subs:
        cams += read_opencv_storage(s / "config.xml", size, name=s.name, unit_scale=unit_scale,
                                    world_flip=world_flip)
    return _check_unique(d, cams)


# ---------------------------------------------------------------------------- EasyMocap
_NAME_RE = re.compile(r"[A-Za-z0-9_\-]+")


def _fs_names(path: Path, fs) -> list[str]:
    node = fs.getNode("names")
    if node.empty() or not node.isSeq():
        raise CalibrationError(f"{path}: missing 'names' list")
    names = []
    for i in range(node.size()):
        it = node.at(i)
        if it.isString():
            try:
                names.append(it.string())
            except UnicodeDecodeError:
                raise CalibrationError(f"{path}: names[{i}] is not valid UTF-8 text") from None
        elif it.isInt() or it.isReal():
            v = it.real()  # unquoted numeric names such as `- 1`
            names.append(str(int(v)) if float(v).is_integer() else str(v))
        else:
            raise CalibrationError(f"{path}: names[{i}] is not a string")
    return names


def _easymocap_paths(path, extri) -> tuple[Path, Path]:
    p = Path(path)
    if p.is_dir():
        intri, extri_p = p / "intri.yml", p / "extri.yml"
    else:
        intri = p
        if extri is not None:
            extri_p = Path(extri)
        elif p.name.startswith("extri"):
            intri, extri_p = p.with_name(p.name.replace("extri", "intri", 1)), p
        else:
            extri_p = p.with_name(p.name.replace("intri", "extri", 1)) if "intri" in p.name else p.parent / "extri.yml"
    return _exists(intri), _exists(extri_p)


def read_easymocap(path, image_size=None, *, extri=None, world=None) -> list[Camera]:
    """EasyMocap cameras: a folder with ``intri.yml`` + ``extri.yml``, or the ``intri.yml`` path.

    intri.yml: ``names`` (list), ``K_<cam>`` (3×3), ``dist_<cam>`` (or ``D_<cam>``; 5 values,
    absent = no distortion), optional ``H_<cam>``/``W_<cam>`` (image size). extri.yml: ``Rot_<cam>``
    (3×3) or ``R_<cam>`` (Rodrigues 3×1), ``T_<cam>`` (3×1, metres); world to camera. When both
    ``Rot_`` and ``R_`` are present they must agree. Image size: ``H_``/``W_``, else ``image_size``
    ``(width, height)``. The world is taken as is, unless ``world`` gives a (4, 4) similarity
    (e.g. :data:`Y_UP_TO_Z_UP`) to apply.
    """
    import cv2

    ipath, epath = _easymocap_paths(path, extri)
    fi, fe = _fs_open(ipath), _fs_open(epath)
    try:
        names = _fs_names(ipath, fi)
        cams = []
        for nm in names:
            where = f"camera {nm!r}: "
            K = _fs_value(ipath, fi, f"K_{nm}")
            if K is None:
                raise CalibrationError(f"{ipath}: {where}missing K_{nm}")
            K = _shaped(ipath, where, f"K_{nm}", K, (9,)).reshape(3, 3)
            dk = f"dist_{nm}" if not fi.getNode(f"dist_{nm}").empty() else f"D_{nm}"
            dist = _fs_value(ipath, fi, dk)
            dist = np.zeros(5) if dist is None else _finite(ipath, where, dk, dist).ravel()
            H, W = _fs_value(ipath, fi, f"H_{nm}"), _fs_value(ipath, fi, f"W_{nm}")
            if H is not None and W is not None and H.size == 1 and W.size == 1 and H[0] > 0 and W[0] > 0:
                w, h = _image_size_param(ipath, (W[0], H[0]))
            elif image_size is not None:
                w, h = _image_size_param(ipath, image_size)
            else:
                raise CalibrationError(f"{ipath}: {where}no H_{nm}/W_{nm} image size; pass image_size")
            rot, rvec = _fs_value(epath, fe, f"Rot_{nm}"), _fs_value(epath, fe, f"R_{nm}")
            if rot is None and rvec is None:
                raise CalibrationError(f"{epath}: {where}missing Rot_{nm} and R_{nm}")
            R = _rotation_from(epath, where, f"Rot_{nm}" if rot is not None else f"R_{nm}",
                               rot if rot is not None else rvec)
            if rot is not None and rvec is not None:
                R2 = _rotation_from(epath, where, f"R_{nm}", rvec)
                if np.abs(R - R2).max() > 1e-4:
                    raise CalibrationError(f"{epath}: {where}Rot_{nm} and R_{nm} describe different rotations")
            T = _fs_value(epath, fe, f"T_{nm}")
            if T is None:
                raise CalibrationError(f"{epath}: {where}missing T_{nm}")
            t = _shaped(epath, where, f"T_{nm}", T, (3,)).reshape(3)
            cams.append(_make_camera(ipath, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    except cv2.error as exc:
        raise CalibrationError(f"{ipath}: malformed EasyMocap file ({str(exc).strip()[:160]})") from None
    finally:
        fi.release()
        fe.release()
    cams = _check_unique(ipath, cams)
    return cams if world is None else transform_world(cams, world)


def write_easymocap(folder, cameras: Sequence[Camera]) -> tuple[Path, Path]:
    """Write ``intri.yml`` and ``extri.yml`` into ``folder`` (created if needed), each atomically.

    Writes names, ``K_``, ``dist_`` (1×5), ``H_``/``W_``, ``R_`` (Rodrigues), ``Rot_`` (3×3) and
    ``T_`` (metres) with full float64 precision. Camera names must be ``[A-Za-z0-9_-]+`` (they
    become YAML keys). Returns the two paths.
    """
    import cv2

    d = Path(folder)
    for c in cameras:
        if not _NAME_RE.fullmatch(c.name):
            raise CalibrationError(f"{d}: camera {c.name!r}: EasyMocap names must match [A-Za-z0-9_-]+")
    _check_unique(d, list(cameras))

    def names(fs):
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for c in cameras:
            fs.write("", c.name)
        fs.endWriteStruct()

    paths = d / "intri.yml", d / "extri.yml"
    with atomic_path(paths[0], suffix=".yml") as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        names(fs)
        for c in cameras:
            fs.write(f"K_{c.name}", c.K)
            fs.write(f"dist_{c.name}", c.dist.reshape(1, 5))
            fs.write(f"H_{c.name}", int(c.height))
            fs.write(f"W_{c.name}", int(c.width))
        fs.release()
    with atomic_path(paths[1], suffix=".yml") as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        names(fs)
        for c in cameras:
            fs.write(f"R_{c.name}", _rodrigues(c.R).reshape(3, 1))
            fs.write(f"Rot_{c.name}", c.R)
            fs.write(f"T_{c.name}", c.t.reshape(3, 1))
        fs.release()
    return paths


# ---------------------------------------------------------------------------- Pose2Sim / anipose TOML
def read_calib_toml(path, *, world=None) -> list[Camera]:
    """Pose2Sim / anipose ``Calib.toml``: one table per camera, other tables (``[metadata]``) skipped.

    Keys: ``name``, ``size`` ([width, height]), ``matrix`` (3×3), ``distortions`` (4 values
    ``k1 k2 p1 p2``, or 5 with ``k3``), ``rotation`` (Rodrigues 3; a 3×3 matrix is accepted),
    ``translation`` (3, metres), ``fisheye`` (must be false: the fisheye model is not supported).
    World to camera, OpenCV convention. The world is taken as is, unless ``world`` gives a
    (4, 4) similarity to apply.
    """
    p = _exists(path)
    try:
        with open(p, "rb") as fh:
            doc = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{p}: malformed TOML ({exc})") from None
    except RecursionError:
        raise CalibrationError(f"{p}: malformed TOML (arrays or tables nested too deep for a calibration)") from None
    except MemoryError:
        raise CalibrationError(f"{p}: malformed TOML (too large to parse)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read ({exc})") from None
    cams = []
    for key, sec in doc.items():
        if not isinstance(sec, dict) or key == "metadata":
            continue
        nm = str(sec.get("name", key))
        where = f"camera {nm!r}: "
        for k in ("size", "matrix", "rotation", "translation"):
            if k not in sec:
                raise CalibrationError(f"{p}: [{key}] {where}missing '{k}'")
        if sec.get("fisheye", False):
            raise CalibrationError(f"{p}: {where}fisheye cameras are not supported (only the OpenCV pinhole model)")
        size = _shaped(p, where, "size", sec["size"], (2,))
        w, h = _image_size_param(p, size)
        K = _shaped(p, where, "matrix", sec["matrix"], (9,)).reshape(3, 3)
        dist = _shaped(p, where, "distortions", sec.get("distortions", [0.0] * 4), (4, 5))
        R = _rotation_from(p, where, "rotation", sec["rotation"])
        t = _shaped(p, where, "translation", sec["translation"], (3,))
        cams.append(_make_camera(p, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    cams = _check_unique(p, cams)
    return cams if world is None else transform_world(cams, world)


def write_calib_toml(path, cameras: Sequence[Camera]) -> Path:
    """Write a Pose2Sim-style ``Calib.toml`` atomically (needs the ``tomli_w`` package).

    One table per camera keyed by its name, ``size`` as [width, height] floats, ``distortions``
    with 4 values (``k1 k2 p1 p2``, what Pose2Sim reads) or 5 when ``k3`` is non-zero, Rodrigues
    ``rotation``, ``translation`` in metres, ``fisheye = false``; then ``[metadata]``.
    """
    try:
        import tomli_w
    except ImportError:  # pragma: no cover - optional writer dependency
        raise CalibrationError("writing Calib.toml needs the 'tomli-w' package (pip install tomli-w)") from None
    p = Path(path)
    _check_unique(p, list(cameras))
    doc: dict = {}
    for i, c in enumerate(cameras):
        key = c.name if c.name != "metadata" else f"cam_{i + 1:02d}"
        dist = c.dist if c.dist[4] != 0 else c.dist[:4]
        doc[key] = {
            "name": c.name,
            "size": [float(c.width), float(c.height)],
            "matrix": c.K.tolist(),
            "distortions": [float(v) for v in dist],
            "rotation": _rodrigues(c.R).tolist(),
            "translation": c.t.tolist(),
            "fisheye": False,
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0}
    with atomic_path(p) as tmp:
        tmp.write_text(tomli_w.dumps(doc))
    return p


# ---------------------------------------------------------------------------- cameras.json
_CONVENTION = ("metres; right-handed world, z up; x_cam = R @ X + t (camera looks along +z, x right, "
               "y down); OpenCV distortion k1 k2 p1 p2 k3; pixel centres at integer coordinates")


def write_cameras_json(path, cameras: Sequence[Camera], world_note: str | None = None) -> Path:
    """Write hullcap's ``cameras.json`` atomically; floats keep full precision (exact round trip).

    ``world_note`` (optional) says where the world frame came from (e.g. "INRIA P matrices, as is").
    """
    p = Path(path)
    _check_unique(p, list(cameras))
    doc = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "convention": _CONVENTION,
        "world_note": world_note,
        "cameras": [
            {
                "name": c.name,
                "width": int(c.width),
                "height": int(c.height),
                "K": c.K.tolist(),
                "dist": c.dist.tolist(),
                "R": c.R.tolist(),
                "t": c.t.tolist(),
            }
            for c in cameras
        ],
    }
    # json writes floats with repr (shortest string that reads back to the same double)
    text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    with atomic_path(p) as tmp:
        tmp.write_text(text)
    return p


def read_cameras_json(path, *, return_note: bool = False):
    """Read hullcap's ``cameras.json``; returns ``list[Camera]`` (and the world note if asked)."""
    p = _exists(path)
    doc = read_json(p, "cameras.json", error=CalibrationError, expect=None)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise CalibrationError(f"{p}: not a hullcap cameras.json (missing \"format\": \"{FORMAT_NAME}\")")
    ver = doc.get("version")
    if not isinstance(ver, int) or ver < 1:
        raise CalibrationError(f"{p}: bad format version {ver!r}")
    if ver > FORMAT_VERSION:
        raise CalibrationError(f"{p}: format version {ver} is newer than this hullcap reads ({FORMAT_VERSION})")
    entries = doc.get("cameras")
    if not isinstance(entries, list):
        raise CalibrationError(f"{p}: \"cameras\" must be a list")
    cams = []
    for i, e in enumerate(entries):
        if not isinstance(e, dict):
            raise CalibrationError(f"{p}: cameras[{i}] is not an object")
        nm = e.get("name")
        if not isinstance(nm, str) or not nm:
            raise CalibrationError(f"{p}: cameras[{i}] has no name")
        where = f"camera {nm!r}: "
        for k in ("width", "height", "K", "R", "t"):
            if k not in e:
                raise CalibrationError(f"{p}: {where}missing \"{k}\"")
        w, h = _image_size_param(p, (e["width"], e["height"]))
        K = _shaped(p, where, "K", e["K"], (9,)).reshape(3, 3)
        R = _shaped(p, where, "R", e["R"], (9,)).reshape(3, 3)
        t = _shaped(p, where, "t", e["t"], (3,))
        dist = _finite(p, where, "dist", e.get("dist", [0.0] * 5)).ravel()
        cams.append(_make_camera(p, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    cams = _check_unique(p, cams)
    return (cams, doc.get("world_note")) if return_note else cams


# ---------------------------------------------------------------------------- autodetection
def _head(path: Path, n: int = 4096) -> str:
    try:
        with open(path, "rb") as fh:
            return fh.read(n).decode("utf-8", errors="replace")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read ({exc})") from None


def _resolve(path) -> tuple[str, Path]:
    """(format, the file or folder its reader takes) for ``path``."""
    p = _exists(path)
    if p.is_dir():
        if (p / "cameras.json").is_file():
            return "cameras-json", p / "cameras.json"
        if (p / "intri.yml").is_file() and (p / "extri.yml").is_file():
            return "easymocap", p
        if any(p.glob("cam*/config.xml")):
            return "utrecht-folder", p
        tomls = sorted(p.glob("*.toml"))
        if len(tomls) == 1:
            return "calib-toml", tomls[0]
        xmls = sorted(p.glob("*.xml"))
        if xmls and all("<camera" in h and "<opencv_storage" not in h for h in map(_head, xmls)):
            return "projection-folder", p
        if (p / "calibration").is_dir():
            return _resolve(p / "calibration")
        raise CalibrationError(f"{p}: no calibration layout recognised in this folder "
                               "(cameras.json, intri.yml+extri.yml, camN/config.xml, one *.toml, *.xml P matrices)")
    sfx = p.suffix.lower()
    if sfx == ".json":
        return "cameras-json", p
    if sfx == ".toml":
        return "calib-toml", p
    if sfx in (".xml", ".yml", ".yaml"):
        head = _head(p)
        if p.name in ("intri.yml", "extri.yml") or re.search(r"^names\s*:|<names>", head, re.M):
            return "easymocap", p
        if "<opencv_storage" in head or head.lstrip().startswith("%YAML"):
            return "opencv", p
        if "<camera" in head:
            return "projection-xml", p
    raise CalibrationError(f"{p}: unknown calibration format (by extension and content)")


def detect_format(path) -> str:
    """Which reader fits ``path``: one of ``"cameras-json"``, ``"projection-xml"``,
    ``"projection-folder"``, ``"opencv"``, ``"utrecht-folder"``, ``"easymocap"``, ``"calib-toml"``.

    Folders: ``cameras.json`` inside, ``intri.yml`` + ``extri.yml``, ``camN/config.xml``, a single
    ``*.toml``, ``*.xml`` files holding ``<camera>`` P matrices, or a ``calibration/`` sub-folder
    holding one of these. Files: by extension, then by content for XML/YAML.
    """
    return _resolve(path)[0]


_READERS = {
    "cameras-json": read_cameras_json,
    "projection-xml": read_projection_xml,
    "projection-folder": read_projection_folder,
    "opencv": read_opencv_storage,
    "utrecht-folder": read_utrecht_folder,
    "easymocap": read_easymocap,
    "calib-toml": read_calib_toml,
}


def load_cameras(path, **kw) -> list[Camera]:
    """Read cameras from any supported file or folder, picking the reader by :func:`detect_format`.

    Keyword arguments go to that reader (e.g. ``image_size=(w, h)``, ``unit_scale``,
    ``world_flip``, ``world``); ones set to None are dropped, and one the reader does not take
    raises :class:`CalibrationError`. For a single projection XML ``image_size`` is accepted in
    place of ``width``/``height``.
    """
    fmt, p = _resolve(path)
    kw = {k: v for k, v in kw.items() if v is not None}
    if fmt == "projection-xml" and "image_size" in kw:
        kw["width"], kw["height"] = _image_size_param(p, kw.pop("image_size"))
    reader = _READERS[fmt]
    params = inspect.signature(reader).parameters
    bad = sorted(k for k in kw if k not in params or k == "path")
    if bad:
        raise CalibrationError(f"{p}: option(s) {', '.join(bad)} do not apply to the {fmt} format")
    return reader(p, **kw)
