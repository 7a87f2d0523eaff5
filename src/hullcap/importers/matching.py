"""Calibrated cameras matched to media (videos, image folders, mask files) by name.

Tools spell one camera many ways (``cam01``, ``cam_01``, ``cam1``, ``Camera1``, ``CAM-1``,
``01``, ``port_1``, Pose2Sim's ``int_cam01_img``, FreeMoCap's ``<session>_synced_Cam1``), so a
name is reduced to a key (:func:`name_key`): a camera word (:data:`CAMERA_WORDS`) and a number,
alone or inside the name, is the number; anything else its lower-case letters and digits.
Cameras and media match when their keys are equal. When no key matches at all and the counts
agree, cameras and media are paired in sorted order (numbers compared as numbers); any other
ambiguity is an error naming the cameras and media involved.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from ..errors import TakeError

#: Words that only say "camera" before a camera's number.
CAMERA_WORDS = ("camera", "cam", "c", "view", "video", "vid", "port", "cams", "")
_NUMBERED = re.compile(r"^(?P<word>[a-z]*)[\s_\-.]*0*(?P<num>\d+)$")
_INNER = re.compile(r"(?<![a-z])(?:camera|cams|cam|view|video|vid|port|c)[\s_\-.]*(\d+)(?![0-9])")


def name_key(name: str) -> str:
    """The matching key of a camera or media name (module doc): ``"Camera1"`` -> ``"#1"``.

    A name that is a camera word and a number is that number; else the last camera word followed
    by a number inside the name (``int_cam01_img``, ``..._synced_Cam1``), the word not preceded by
    a letter; else the lower-case letters and digits.
    """
    s = name.strip().lower()
    m = _NUMBERED.match(s)
    if m and m["word"] in CAMERA_WORDS:
        return f"#{int(m['num'])}"
    inner = _INNER.findall(s)
    if inner:
        return f"#{int(inner[-1])}"
    return re.sub(r"[^a-z0-9]", "", s)


def natural_key(name: str) -> list:
    """Sort key that compares the numbers in a name as numbers (``cam2`` before ``cam10``)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name.lower())]


def match_cameras(cameras: Sequence[str], media: Sequence[str], *, where: str, what: str = "media") -> tuple[dict[str, str], str]:
    """``({camera: media name}, how)``: each camera's media, ``how`` ``"name"`` or ``"order"``.

    cameras: the calibration's camera names; media: the names found in the capture (file stems,
    folder names). Raises :class:`TakeError` (naming ``where``) for two media of one key, a
    camera without media, media without a camera, or a count mismatch with no name in common.
    """
    by_key: dict[str, list[str]] = {}
    for m in media:
        by_key.setdefault(name_key(m), []).append(m)
    dup = {k: v for k, v in by_key.items() if len(v) > 1}
    if dup:
        k, v = next(iter(dup.items()))
        raise TakeError(f"{where}: {what} {', '.join(repr(x) for x in v)} are the same camera (both read as "
                        f"{k!r}): keep one")
    cam_keys: dict[str, list[str]] = {}
    for c in cameras:
        cam_keys.setdefault(name_key(c), []).append(c)
    for k, v in cam_keys.items():
        if len(v) > 1:
            raise TakeError(f"{where}: the calibration's cameras {', '.join(map(repr, v))} read as one name ({k!r}): "
                            f"rename them so that {what} can be matched")
    named = {c: by_key[name_key(c)][0] for c in cameras if name_key(c) in by_key}
    if len(named) == len(cameras) == len(media):
        return named, "name"
    if not named and len(cameras) == len(media):
        return dict(zip(sorted(cameras, key=natural_key), sorted(media, key=natural_key))), "order"
    missing = [c for c in cameras if c not in named]
    extra = sorted(set(media) - set(named.values()), key=natural_key)
    parts = []
    if missing:
        parts.append(f"camera(s) {', '.join(map(repr, missing))} have no {what}")
    if extra:
        parts.append(f"{what} {', '.join(map(repr, extra))} match no camera")
    if not named:
        parts.append(f"{len(cameras)} cameras but {len(media)} {what}, and no name in common to match them by")
    raise TakeError(f"{where}: cannot match the calibration's cameras ({', '.join(cameras)}) to the {what} found "
                    f"({', '.join(sorted(media, key=natural_key)) or 'none'}): {'; '.join(parts)}")


def match_table(pairs: dict[str, str], how: str, *, what: str = "media", detail: dict[str, str] | None = None) -> str:
    """The match as a text table: camera, its media, and ``detail`` per camera (size, frames)."""
    rows = [("camera", what, "") if detail is None else ("camera", what, "image size")]
    for c, m in pairs.items():
        rows.append((c, m, (detail or {}).get(c, "")))
    wa = max(len(r[0]) for r in rows)
    wb = max(len(r[1]) for r in rows)
    head = f"cameras matched to {what} by {'name' if how == 'name' else 'sorted order (no name in common)'}:"
    return "\n".join([head] + [f"  {a:<{wa}}  {b:<{wb}}  {d}".rstrip() for a, b, d in rows])
