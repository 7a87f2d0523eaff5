"""EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage YAML): reader and writer.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError
from ..io_utils import atomic_path
from .checks import (
    check_unique,
    existing_path,
    finite_array,
    image_size_param,
    make_camera,
    rodrigues_vector,
    rotation_from,
    shaped_array,
)
from .opencv import fs_open, fs_value
from .world import transform_world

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
    return existing_path(intri), existing_path(extri_p)


def read_easymocap(path, image_size=None, *, extri=None, world=None) -> list[Camera]:
    """EasyMocap cameras: a folder with ``intri.yml`` + ``extri.yml``, or the ``intri.yml`` path.

    intri.yml: ``names`` (list), ``K_<cam>`` (3×3), ``dist_<cam>`` (or ``D_<cam>``; 5 values,
    absent = no distortion), optional ``H_<cam>``/``W_<cam>`` (image size). extri.yml: ``Rot_<cam>``
    (3×3) or ``R_<cam>`` (Rodrigues 3×1), ``T_<cam>`` (3×1, metres); world to camera. When both
    ``Rot_`` and ``R_`` are present they must agree. Image size: ``H_``/``W_``, else ``image_size``
    ``(width, height)`` for every camera, or a mapping ``{name: (width, height)}`` (the sizes of
    each camera's media, :func:`hullcap.importers.import_media`). The world is taken as is, unless ``world`` gives a (4, 4) similarity
    (e.g. :data:`Y_UP_TO_Z_UP`) to apply.
    """
    import cv2

    ipath, epath = _easymocap_paths(path, extri)
    fi, fe = fs_open(ipath), fs_open(epath)
    try:
        names = _fs_names(ipath, fi)
        cams = []
        for nm in names:
            where = f"camera {nm!r}: "
            K = fs_value(ipath, fi, f"K_{nm}")
            if K is None:
                raise CalibrationError(f"{ipath}: {where}missing K_{nm}")
            K = shaped_array(ipath, where, f"K_{nm}", K, (9,)).reshape(3, 3)
            dk = f"dist_{nm}" if not fi.getNode(f"dist_{nm}").empty() else f"D_{nm}"
            dist = fs_value(ipath, fi, dk)
            dist = np.zeros(5) if dist is None else finite_array(ipath, where, dk, dist).ravel()
            H, W = fs_value(ipath, fi, f"H_{nm}"), fs_value(ipath, fi, f"W_{nm}")
            if H is not None and W is not None and H.size == 1 and W.size == 1 and H[0] > 0 and W[0] > 0:
                w, h = image_size_param(ipath, (W[0], H[0]))
            elif isinstance(image_size, Mapping) and nm in image_size:
                w, h = image_size_param(ipath, image_size[nm])
            elif image_size is not None and not isinstance(image_size, Mapping):
                w, h = image_size_param(ipath, image_size)
            else:
                raise CalibrationError(f"{ipath}: {where}no H_{nm}/W_{nm} image size; pass image_size")
            rot, rvec = fs_value(epath, fe, f"Rot_{nm}"), fs_value(epath, fe, f"R_{nm}")
            if rot is None and rvec is None:
                raise CalibrationError(f"{epath}: {where}missing Rot_{nm} and R_{nm}")
            R = rotation_from(epath, where, f"Rot_{nm}" if rot is not None else f"R_{nm}",
                               rot if rot is not None else rvec)
            if rot is not None and rvec is not None:
                R2 = rotation_from(epath, where, f"R_{nm}", rvec)
                if np.abs(R - R2).max() > 1e-4:
                    raise CalibrationError(f"{epath}: {where}Rot_{nm} and R_{nm} describe different rotations")
            T = fs_value(epath, fe, f"T_{nm}")
            if T is None:
                raise CalibrationError(f"{epath}: {where}missing T_{nm}")
            t = shaped_array(epath, where, f"T_{nm}", T, (3,)).reshape(3)
            cams.append(make_camera(ipath, name=nm, K=K, R=R, t=t, width=w, height=h, dist=dist))
    except cv2.error as exc:
        raise CalibrationError(f"{ipath}: malformed EasyMocap file ({str(exc).strip()[:160]})") from None
    finally:
        fi.release()
        fe.release()
    cams = check_unique(ipath, cams)
    return cams if world is None else transform_world(cams, world)


def read_easymocap_names(path, *, extri=None) -> list[str]:
    """The camera names of an EasyMocap calibration (``names`` of its ``intri.yml``), before sizes are known."""
    ipath, _ = _easymocap_paths(path, extri)
    fi = fs_open(ipath)
    try:
        return _fs_names(ipath, fi)
    finally:
        fi.release()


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
    check_unique(d, list(cameras))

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
            fs.write(f"R_{c.name}", rodrigues_vector(c.R).reshape(3, 1))
            fs.write(f"Rot_{c.name}", c.R)
            fs.write(f"T_{c.name}", c.t.reshape(3, 1))
        fs.release()
    return paths
