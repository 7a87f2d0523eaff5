"""Qualisys QTM calibration export (``.qca.txt``, XML).

Layout: ``<calibration><cameras><camera serial=... model=...>`` holding ``<fov_video left right
top bottom>`` (the video image window, inclusive pixel bounds), ``<transform x y z r11..r33>``
(camera centre in millimetres; ``r11..r33`` row by row: the world-to-camera rotation in QTM's
camera axes) and
``<intrinsic focalLengthU/V centerPointU/V ...>`` (sensor sub-pixel units, 64 per pixel).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import check_unique, existing_path, image_size_param, make_camera, read_head, shaped_array
from .world import transform_world

#: QTM stores sensor coordinates in 1/64 pixel.
SUBPIXELS = 64.0
#: QTM camera axes to OpenCV camera axes: a half turn about the camera x axis (y and z flipped).
QTM_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def is_qca(head: str) -> bool:
    """Whether a file's first bytes look like a QTM calibration export."""
    return "<calibration" in head and "<cameras" in head


def _parse(p) -> ET.Element:
    head = read_head(p)
    if "<!DOCTYPE" in head or "<!ENTITY" in head:
        raise CalibrationError(f"{p}: XML with a DOCTYPE/ENTITY declaration is not read (QTM never writes one)")
    try:
        return ET.parse(p).getroot()
    except ET.ParseError as exc:
        raise CalibrationError(f"{p}: malformed Qualisys XML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read ({exc})") from None


def _numbers(p, where: str, el, tag: str, keys) -> np.ndarray:
    """The attributes ``keys`` of child ``tag`` of ``el`` as float64."""
    node = el.find(tag)
    if node is None:
        raise CalibrationError(f"{p}: {where}missing <{tag}>")
    missing = [k for k in keys if k not in node.attrib]
    if missing:
        raise CalibrationError(f"{p}: {where}<{tag}> lacks {', '.join(missing)}")
    vals = []
    for k in keys:
        try:
            vals.append(float(node.attrib[k]))
        except ValueError:
            raise CalibrationError(f"{p}: {where}<{tag} {k}> is not numeric: {node.attrib[k]!r}") from None
    return shaped_array(p, where, f"<{tag}>", vals, (len(keys),))


def _camera(p, el, i: int) -> Camera:
    name = el.attrib.get("serial") or f"cam_{i + 1:02d}"
    where = f"camera {name!r}: "
    left, right, top, bottom = _numbers(p, where, el, "fov_video", ("left", "right", "top", "bottom"))
    w, h = image_size_param(p, (right - left + 1, bottom - top + 1))
    fu, fv, cu, cv = _numbers(p, where, el, "intrinsic",
                              ("focalLengthU", "focalLengthV", "centerPointU", "centerPointV")) / SUBPIXELS
    K = np.array([[fu, 0.0, cu - left], [0.0, fv, cv - top], [0.0, 0.0, 1.0]])
    dist = np.zeros(5)
    intr = el.find("intrinsic")
    for j, k in enumerate(("radialDistortion1", "radialDistortion2", "tangentalDistortion1",
                           "tangentalDistortion2", "radialDistortion3")):
        if k in intr.attrib:
            dist[j] = _numbers(p, where, el, "intrinsic", (k,))[0]
    tr = _numbers(p, where, el, "transform", ("x", "y", "z") + tuple(f"r{a}{b}" for a in "123" for b in "123"))
    centre_m = tr[:3] / 1000.0
    world_to_qtm_cam = tr[3:].reshape(3, 3)
    R = QTM_TO_OPENCV @ world_to_qtm_cam
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0.999:
        raise CalibrationError(f"{p}: {where}<transform> r11..r33 is not a rotation (R Rᵀ ≠ I or det R ≠ +1)")
    return make_camera(p, name=name, K=K, R=R, t=-R @ centre_m, width=w, height=h, dist=dist)


def read_qualisys(path, *, world=None, video_only: bool = True) -> list[Camera]:
    """Qualisys ``.qca.txt``: every ``<camera>`` (with ``video_only``, only video cameras:
    ``model`` naming a video camera or ``none``, as Pose2Sim keeps), in QTM's world (z up),
    translations converted from millimetres to metres.

    Image size: the ``<fov_video>`` window; principal point: ``centerPoint / 64`` less the window's
    left/top; focal lengths ``focalLength{U,V} / 64``; distortion ``k1 k2 p1 p2 k3`` as stored.
    The rotation is ``r11..r33`` (row by row) turned into OpenCV camera axes (y, z flipped), ``t = -R c``.
    ``world`` optionally gives a (4, 4) similarity to apply.
    """
    p = existing_path(path)
    root = _parse(p)
    els = root.findall("cameras/camera")
    if root.tag != "calibration" or not els:
        raise CalibrationError(f"{p}: not a Qualisys calibration (no <calibration><cameras><camera>)")
    if video_only:
        els = [e for e in els if any(m in e.attrib.get("model", "none").lower() for m in ("video", "none"))]
        if not els:
            raise CalibrationError(f"{p}: no video cameras (every <camera model> is a marker camera); "
                                   "pass video_only=False to read marker cameras")
    cams = check_unique(p, [_camera(p, e, i) for i, e in enumerate(els)])
    return cams if world is None else transform_world(cams, world)
