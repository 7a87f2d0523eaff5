"""Pose2Sim / anipose ``Calib.toml``: reader and writer.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Sequence

from ..cameras import Camera
from ..errors import CalibrationError
from ..io_utils import atomic_path
from .checks import (
    check_unique,
    existing_path,
    image_size_param,
    make_camera,
    rodrigues_vector,
    rotation_from,
    shaped_array,
)
from .world import transform_world


def load_toml(p) -> dict:
    """The parsed TOML file ``p``; CalibrationError when it is not TOML."""
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{p}: malformed TOML ({exc})") from None
    except RecursionError:
        raise CalibrationError(f"{p}: malformed TOML (arrays or tables nested too deep for a calibration)") from None
    except MemoryError:
        raise CalibrationError(f"{p}: malformed TOML (too large to parse)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read ({exc})") from None


# ---------------------------------------------------------------------------- Pose2Sim / anipose TOML
def read_calib_toml(path, *, world=None) -> list[Camera]:
    """Pose2Sim / anipose ``Calib.toml``: one table per camera, other tables (``[metadata]``) skipped.

    Keys: ``name``, ``size`` ([width, height]), ``matrix`` (3×3), ``distortions`` (4 values
    ``k1 k2 p1 p2``, or 5 with ``k3``), ``rotation`` (Rodrigues 3; a 3×3 matrix is accepted),
    ``translation`` (3, metres), ``fisheye`` (must be false: the fisheye model is not supported).
    World to camera, OpenCV convention. The world is taken as is, unless ``world`` gives a
    (4, 4) similarity to apply.
    """
    p = existing_path(path)
    doc = load_toml(p)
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
        size = shaped_array(p, where, "size", sec["size"], (2,))
        w, h = image_size_param(p, size)
        K = shaped_array(p, where, "matrix", sec["matrix"], (9,)).reshape(3, 3)
        dist = shaped_array(p, where, "distortions", sec.get("distortions", [0.0] * 4), (4, 5))
        R = rotation_from(p, where, "rotation", sec["rotation"])
        t = shaped_array(p, where, "translation", sec["translation"], (3,))
        cams.append(make_camera(p, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    cams = check_unique(p, cams)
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
    check_unique(p, list(cameras))
    doc: dict = {}
    for i, c in enumerate(cameras):
        key = c.name if c.name != "metadata" else f"cam_{i + 1:02d}"
        dist = c.dist if c.dist[4] != 0 else c.dist[:4]
        doc[key] = {
            "name": c.name,
            "size": [float(c.width), float(c.height)],
            "matrix": c.K.tolist(),
            "distortions": [float(v) for v in dist],
            "rotation": rodrigues_vector(c.R).tolist(),
            "translation": c.t.tolist(),
            "fisheye": False,
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0}
    with atomic_path(p) as tmp:
        tmp.write_text(tomli_w.dumps(doc))
    return p
