"""Caliscope ``camera_array.toml`` (``[cameras.N]`` tables) and ``config.toml`` (``[cam_N]`` tables).

Each camera: ``cam_id``, ``size`` ([width, height]), ``matrix`` (3×3), ``distortions`` (5:
``k1 k2 p1 p2 k3``), ``rotation`` (3×3 matrix, or Rodrigues 3), ``translation`` (3, metres), world
to camera (OpenCV), ``ignore`` (true: left out). Other tables (``[charuco]``,
``[capture_volume]``...) are not cameras.
"""

from __future__ import annotations

import re

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import check_unique, existing_path, image_size_param, make_camera, rotation_from, shaped_array
from .world import transform_world

_CAM_TABLE = re.compile(r"cam_(\d+)$")


def is_caliscope(head: str) -> bool:
    """Whether a TOML's first bytes look like Caliscope's (camera tables keyed by ``cam_id``)."""
    return re.search(r"^\s*cam_id\s*=", head, re.M) is not None


def _tables(p, doc: dict) -> list[tuple[str, dict]]:
    """(table name, camera table) pairs of either layout."""
    if isinstance(doc.get("cameras"), dict):
        return [(f"cameras.{k}", v) for k, v in doc["cameras"].items() if isinstance(v, dict)]
    return [(k, v) for k, v in doc.items() if isinstance(v, dict) and _CAM_TABLE.match(k)]


def _camera(p, key: str, sec: dict) -> Camera:
    nm = f"cam_{sec.get('cam_id', key.split('.')[-1].removeprefix('cam_'))}"
    where = f"[{key}] camera {nm!r}: "
    for k in ("size", "matrix"):
        if k not in sec:
            raise CalibrationError(f"{p}: {where}missing '{k}'")
    if "rotation" not in sec or "translation" not in sec:
        raise CalibrationError(f"{p}: {where}has no extrinsics (rotation, translation): finish Caliscope's "
                               "extrinsic calibration, or set ignore = true for this camera")
    w, h = image_size_param(p, shaped_array(p, where, "size", sec["size"], (2,)))
    K = shaped_array(p, where, "matrix", sec["matrix"], (9,)).reshape(3, 3)
    dist = shaped_array(p, where, "distortions", sec.get("distortions", [0.0] * 5), (4, 5))
    R = rotation_from(p, where, "rotation", sec["rotation"])
    t = shaped_array(p, where, "translation", sec["translation"], (3,))
    return make_camera(p, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist)


def read_caliscope(path, *, world=None) -> list[Camera]:
    """Caliscope calibration: every camera not marked ``ignore``, world as is (Caliscope's: the
    board or an anchor camera; metres), or ``world`` (a (4, 4) similarity) applied."""
    from .toml import load_toml

    p = existing_path(path)
    doc = load_toml(p)
    tables = _tables(p, doc)
    if not tables:
        raise CalibrationError(f"{p}: no Caliscope camera tables ([cameras.N] or [cam_N])")
    cams = [_camera(p, k, s) for k, s in tables if not s.get("ignore", False)]
    if not cams:
        raise CalibrationError(f"{p}: every camera is marked ignore = true")
    cams = check_unique(p, cams)
    return cams if world is None else transform_world(cams, world)
