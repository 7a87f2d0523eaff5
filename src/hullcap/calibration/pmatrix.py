"""INRIA-style 3×4 projection matrices, ``<camera>12 numbers</camera>``, one file per camera.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import (
    check_unique,
    existing_path,
    find_media,
    image_size_param,
    make_camera,
    media_size,
)
from .world import decompose_projection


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
    p = existing_path(path)
    P = _read_projection_matrix(p)
    name = p.stem if name is None else str(name)
    if width is None or height is None:
        media = find_media(name, [p.parent, p.parent.parent])
        if media is None:
            raise CalibrationError(
                f"{p}: camera {name!r}: no image size given and no image of the camera found "
                f"in {p.parent} or {p.parent.parent}; pass width and height"
            )
        width, height = media_size(media)
    width, height = image_size_param(p, (width, height))
    K, R, t = decompose_projection(P, where=f"{p}: camera {name!r}")
    return [make_camera(p, name=name, K=K, R=R, t=t, width=width, height=height)]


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
        w, h = image_size_param(d, image_size)
    cams = []
    for f in files:
        if search is not None:
            media = find_media(f.stem, search)
            if media is None:
                where = " or ".join(str(s) for s in search)
                raise CalibrationError(
                    f"{f}: camera {f.stem!r}: no image of this camera in {where} to read its size from; "
                    "pass image_size=(width, height)"
                )
            w, h = media_size(media)
        cams += read_projection_xml(f, w, h, name=f.stem)
    return check_unique(d, cams)
