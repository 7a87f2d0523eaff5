"""Format detection and :func:`load_cameras`, which picks the reader from the path.
"""

from __future__ import annotations

import inspect
import re
from pathlib import Path

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import existing_path, image_size_param, read_head
from .easymocap import read_easymocap
from .hullcap_json import read_cameras_json
from .opencv import read_opencv_storage, read_utrecht_folder
from .caliscope import is_caliscope, read_caliscope
from .qualisys import is_qca, read_qualisys
from .pmatrix import read_projection_folder, read_projection_xml
from .ptext import is_projection_text, looks_like_projection_text, read_projection_text
from .toml import read_calib_toml


def _resolve(path) -> tuple[str, Path]:
    """(format, the file or folder its reader takes) for ``path``."""
    p = existing_path(path)
    if p.is_dir():
        if (p / "cameras.json").is_file():
            return "cameras-json", p / "cameras.json"
        if (p / "intri.yml").is_file() and (p / "extri.yml").is_file():
            return "easymocap", p
        if any(p.glob("cam*/config.xml")):
            return "utrecht-folder", p
        qcas = sorted(p.glob("*.qca.txt"))
        if len(qcas) == 1:
            return "qualisys", qcas[0]
        tomls = sorted(p.glob("*.toml"))
        if len(tomls) == 1:
            return _resolve(tomls[0])
        xmls = sorted(p.glob("*.xml"))
        if xmls and all("<camera" in h and "<opencv_storage" not in h for h in map(read_head, xmls)):
            return "projection-folder", p
        txts = [t for t in sorted(p.glob("*.txt")) if not t.name.endswith(".qca.txt")]
        if txts and is_projection_text(p):
            return "projection-text", p
        if (p / "calibration").is_dir():
            return _resolve(p / "calibration")
        raise CalibrationError(f"{p}: no calibration layout recognised in this folder "
                               "(cameras.json, intri.yml+extri.yml, camN/config.xml, one *.qca.txt, one *.toml, "
                               "*.xml P matrices)")
    sfx = p.suffix.lower()
    if sfx == ".json":
        return "cameras-json", p
    if sfx == ".toml":
        return ("caliscope" if is_caliscope(read_head(p)) else "calib-toml"), p
    if sfx in (".xml", ".txt") and is_qca(read_head(p)):
        return "qualisys", p
    if sfx == ".txt" and looks_like_projection_text(read_head(p)):
        return "projection-text", p
    if sfx in (".xml", ".yml", ".yaml"):
        head = read_head(p)
        if p.name in ("intri.yml", "extri.yml") or re.search(r"^names\s*:|<names>", head, re.M):
            return "easymocap", p
        if "<opencv_storage" in head or head.lstrip().startswith("%YAML"):
            return "opencv", p
        if "<camera" in head:
            return "projection-xml", p
    raise CalibrationError(f"{p}: unknown calibration format (by extension and content)")


def detect_format(path) -> str:
    """Which reader fits ``path``: one of ``"cameras-json"``, ``"projection-xml"``,
    ``"projection-folder"``, ``"opencv"``, ``"utrecht-folder"``, ``"easymocap"``, ``"calib-toml"``, ``"qualisys"``, ``"caliscope"``,
    ``"projection-text"``.

    Folders: ``cameras.json`` inside, ``intri.yml`` + ``extri.yml``, ``camN/config.xml``, a single
    ``*.qca.txt``, a single ``*.toml``, ``*.xml`` files holding ``<camera>`` P matrices, ``*.txt`` files
    holding 3x4 P matrices as numbers (:mod:`.ptext`), or a ``calibration/`` sub-folder
    holding one of these. Files: by extension, then by content for XML/YAML
    (``.txt``/``.xml`` holding ``<calibration><cameras>`` is a Qualisys export) and TOML (camera
    tables keyed by ``cam_id``: Caliscope).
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
    "qualisys": read_qualisys,
    "caliscope": read_caliscope,
    "projection-text": read_projection_text,
}


#: Metres per unit of the ``units`` option of :func:`load_cameras`.
UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
#: Formats whose unit the reader already sets through ``unit_scale`` (metres per file unit).
_UNIT_SCALE_FORMATS = ("opencv", "utrecht-folder")
#: Formats whose unit the format itself fixes (the reader converts).
_FIXED_UNIT_FORMATS = {"qualisys": "millimetres, converted by the reader"}


def _units_option(p, fmt: str, units, kw: dict) -> float | None:
    """The metres per file unit that ``units`` asks for (None: not given), checked against the format."""
    if units is None:
        return None
    if units not in UNITS:
        raise CalibrationError(f"{p}: units={units!r} is not one of {', '.join(UNITS)}")
    if fmt in _FIXED_UNIT_FORMATS:
        raise CalibrationError(f"{p}: units do not apply to the {fmt} format (always {_FIXED_UNIT_FORMATS[fmt]})")
    if fmt in _UNIT_SCALE_FORMATS:
        if "unit_scale" in kw:
            raise CalibrationError(f"{p}: give units or unit_scale, not both")
        kw["unit_scale"] = UNITS[units]
        return None
    return UNITS[units]


def _check_units(p, fmt: str, cams: list[Camera]) -> None:
    """Refuse a TOML rig too large to be in metres (anipose and FreeMoCap write millimetres)."""
    from ..rigcheck import RIG_SIZE, rig_size, unit_guess

    guess = unit_guess(cams) if fmt == "calib-toml" else None
    if guess:
        unit = {"mm": "millimetres", "cm": "centimetres"}[guess]
        raise CalibrationError(
            f"{p}: the {len(cams)} cameras are {rig_size(cams):,.0f} m apart read as metres (the median distance "
            f"between their centres; a capture rig spans {RIG_SIZE[0]:g}-{RIG_SIZE[1]:g} m): is the calibration in "
            f"{unit}? (anipose and FreeMoCap write mm) load it with units=\"{guess}\" (hullcap synth, import: --units {guess})")


def load_cameras(path, units: str | None = None, **kw) -> list[Camera]:
    """Read cameras from any supported file or folder, picking the reader by :func:`detect_format`.

    Parameters
    ----------
    path : str or Path
        A calibration file or folder of any supported format.
    units : {"m", "mm", "cm"}, optional
        The unit of the file's translations: the cameras' t is converted to metres (OpenCV
        FileStorage: sets ``unit_scale``; Qualisys, always in mm: refused). None: the format's
        own unit, and a Pose2Sim/anipose TOML whose rig is too large for metres is refused with
        the unit to give.
    **kw
        Go to that reader (e.g. ``image_size=(w, h)`` pixels, ``unit_scale``, ``world_flip``,
        ``world``); ones set to None are dropped. For a single projection XML ``image_size`` is
        accepted in place of ``width``/``height``.

    Returns
    -------
    list of Camera
        The cameras (world frame in metres, z up).

    Raises
    ------
    CalibrationError
        An unknown format, a keyword the reader does not take, or (``units`` None) a TOML rig
        in millimetres or centimetres.
    """
    fmt, p = _resolve(path)
    kw = {k: v for k, v in kw.items() if v is not None}
    scale = _units_option(p, fmt, units, kw)
    if fmt == "projection-xml" and "image_size" in kw:
        kw["width"], kw["height"] = image_size_param(p, kw.pop("image_size"))
    reader = _READERS[fmt]
    params = inspect.signature(reader).parameters
    bad = sorted(k for k in kw if k not in params or k == "path")
    if bad:
        raise CalibrationError(f"{p}: option(s) {', '.join(bad)} do not apply to the {fmt} format")
    cams = reader(p, **kw)
    if scale is not None:
        return [c.copy(t=c.t * scale) for c in cams]
    _check_units(p, fmt, cams)
    return cams
