"""3×4 projection matrices in plain text: one file holding a block per camera (KITTI-style
``P0: 12 numbers`` lines, or a name line followed by 3 rows of 4 numbers), or a folder of files
holding one matrix each.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError
from .checks import check_unique, existing_path, image_size_param, make_camera
from .world import decompose_projection


def _number(tok: str) -> float | None:
    try:
        return float(tok)
    except ValueError:
        return None


def parse_projection_text(path: Path, text: str, default_name: str | None = None) -> list[tuple[str, np.ndarray]]:
    """``[(name, P (3, 4))]`` of a projection text (module doc); CalibrationError naming the line.

    A line is numbers, or a name followed by numbers (``P0: …``, ``cam01 …``), or a name alone;
    ``#`` starts a comment. Every 12 numbers make one camera, named by the last name seen before
    them (else ``default_name`` for a single matrix, else ``cam00``, ``cam01``, … in order).
    """
    out: list[tuple[str, np.ndarray]] = []
    name, nums, first_line = None, [], 0
    for i, raw in enumerate(text.splitlines(), 1):
        toks = raw.split("#", 1)[0].replace(",", " ").split()
        if not toks:
            continue
        vals = [_number(t) for t in toks]
        if vals[0] is None:
            if nums:
                raise CalibrationError(f"{path}: line {i}: a name inside a matrix ({len(nums)} of its 12 numbers read)")
            name, vals = toks[0].rstrip(":"), vals[1:]
        if any(v is None for v in vals):
            raise CalibrationError(f"{path}: line {i}: not a number in {raw.strip()[:60]!r}")
        if not nums:
            first_line = i
        nums += vals
        while len(nums) >= 12:
            block, nums = nums[:12], nums[12:]
            out.append((name if name is not None else "", np.array(block, float).reshape(3, 4)))
            name = None
    if nums:
        raise CalibrationError(f"{path}: line {first_line}: {len(nums)} numbers left over (a 3x4 matrix has 12)")
    if not out:
        raise CalibrationError(f"{path}: no 3x4 projection matrix (12 numbers) in this file")
    if len(out) == 1 and not out[0][0] and default_name:
        return [(default_name, out[0][1])]
    return [(nm or f"cam{k:02d}", P) for k, (nm, P) in enumerate(out)]


def _files(path) -> list[tuple[Path, str | None]]:
    p = existing_path(path)
    if p.is_dir():
        files = sorted(f for f in p.glob("*.txt") if not f.name.endswith(".qca.txt"))
        if not files:
            raise CalibrationError(f"{p}: no *.txt projection files")
        return [(f, f.stem) for f in files]
    return [(p, None)]


def _matrices(path) -> list[tuple[Path, str, np.ndarray]]:
    out = []
    for f, stem in _files(path):
        try:
            text = f.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise CalibrationError(f"{f}: cannot read ({exc})") from None
        out += [(f, nm, P) for nm, P in parse_projection_text(f, text, default_name=stem)]
    return out


def projection_text_names(path) -> list[str]:
    """The camera names of a projection text file or folder, before image sizes are known."""
    return [nm for _, nm, _ in _matrices(path)]


def read_projection_text(path, image_size=None) -> list[Camera]:
    """Cameras from projection matrices in text (module doc); world as is, no distortion.

    image_size: ``(width, height)`` for every camera or ``{name: (width, height)}`` (the media's,
    :func:`hullcap.importers.import_media`); the text holds none.
    """
    cams = []
    for f, nm, P in _matrices(path):
        size = image_size.get(nm) if isinstance(image_size, Mapping) else image_size
        if size is None:
            raise CalibrationError(f"{f}: camera {nm!r}: a projection matrix holds no image size; pass image_size")
        w, h = image_size_param(f, size)
        K, R, t = decompose_projection(P, where=f"{f}: camera {nm!r}")
        cams.append(make_camera(f, name=nm, K=K, R=R, t=t, width=w, height=h))
    return check_unique(path, cams)


def is_projection_text(path: Path) -> bool:
    """Whether a ``.txt`` file (or every ``.txt`` of a folder) parses as projection matrices."""
    try:
        _matrices(path)
    except CalibrationError:
        return False
    return True


def looks_like_projection_text(head: str) -> bool:
    """Whether a text's first bytes hold a line of at least 4 numbers (after an optional name):
    such a ``.txt`` is read as projection matrices, so that its errors are named."""
    for raw in head.splitlines():
        toks = raw.split("#", 1)[0].replace(",", " ").split()
        if sum(_number(t) is not None for t in toks) >= 4:
            return True
    return False
