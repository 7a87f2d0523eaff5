"""hullcap's own ``cameras.json``: reader and writer, an exact round trip.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from ..cameras import Camera
from ..errors import CalibrationError
from ..io_utils import atomic_path, read_json
from .checks import (
    check_unique,
    existing_path,
    finite_array,
    image_size_param,
    make_camera,
    shaped_array,
)

FORMAT_NAME = "hullcap-cameras"
FORMAT_VERSION = 1


# ---------------------------------------------------------------------------- cameras.json
_CONVENTION = ("metres; right-handed world, z up; x_cam = R @ X + t (camera looks along +z, x right, "
               "y down); OpenCV distortion k1 k2 p1 p2 k3; pixel centres at integer coordinates")


def write_cameras_json(path, cameras: Sequence[Camera], world_note: str | None = None) -> Path:
    """Write hullcap's ``cameras.json`` atomically; floats keep full precision (exact round trip).

    ``world_note`` (optional) says where the world frame came from (e.g. "INRIA P matrices, as is").
    """
    p = Path(path)
    check_unique(p, list(cameras))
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
    p = existing_path(path)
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
        w, h = image_size_param(p, (e["width"], e["height"]))
        K = shaped_array(p, where, "K", e["K"], (9,)).reshape(3, 3)
        R = shaped_array(p, where, "R", e["R"], (9,)).reshape(3, 3)
        t = shaped_array(p, where, "t", e["t"], (3,))
        dist = finite_array(p, where, "dist", e.get("dist", [0.0] * 5)).ravel()
        cams.append(make_camera(p, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    cams = check_unique(p, cams)
    return (cams, doc.get("world_note")) if return_note else cams
