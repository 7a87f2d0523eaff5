"""A take on disk: cameras, per-frame silhouettes, optional images and ground truth.

Layout (see docs/take-format.md)::

    TAKE/
      take.json                      format, version, fps, frame numbers, camera names, provenance
      cameras.json                   hullcap camera file (hullcap.calibration)
      masks/<camera>/<frame:06d>.png 8-bit, 0 = background, 255 = subject
      images/<camera>/<frame:06d>.png   optional shaded/colour images
      groundtruth/...                synthetic takes only (joints.npz, init_joints.json, meshes.npz)

``open_take`` validates the whole layout up front (missing cameras, wrong mask sizes, frame gaps)
so that a long run never dies on frame 250 because of a bad file.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cameras import Camera
from .errors import TakeError
from .io_utils import atomic_path, load_npz, read_json, write_json
from .maskio import read_mask_file

TAKE_FORMAT = "hullcap-take"
TAKE_VERSION = 1


def mask_path(root: Path, camera: str, frame: int, kind: str = "masks") -> Path:
    return Path(root) / kind / camera / f"{frame:06d}.png"


def read_mask(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a mask file as bool (H, W) in any common encoding (:func:`hullcap.maskio.read_mask_file`:
    0/255, 0/1, 8 or 16 bit, grey RGB, alpha); TakeError naming the file if it is unreadable, not a
    mask or mis-sized."""
    return read_mask_file(path, shape)


def write_mask(path: Path, mask: np.ndarray) -> None:
    """Write a bool mask as a 1-bit PNG (read back as 0/255 by every PNG reader), atomically.

    1-bit, because the tracker reads every camera's mask of every frame: it decodes several
    times faster than OpenCV's default 8-bit PNG (whose run-length deflate stream inflates byte
    by byte), and the file is half the size (docs/design-notes/import.md).
    """
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.where(mask, 255, 0).astype(np.uint8), [cv2.IMWRITE_PNG_BILEVEL, 1]):
            raise TakeError(f"{path}: could not write mask")


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
#: A chunk walk longer than this many chunks stops there and trusts the decoder with the rest (a
#: mask holds a few dozen; a hostile file of empty chunks would otherwise cost a read per 12 bytes).
_PNG_MAX_CHUNKS = 100_000


def _png_check(path: Path) -> tuple[tuple[int, int] | None, bool]:
    """``((width, height) or None, complete)`` of a PNG from its chunk headers, without decoding.

    The size is None when the file is not a readable PNG. ``complete`` is False when the file is
    cut short: a chunk runs past the end of the file, or the file ends before its IEND chunk (an
    interrupted copy or write). Bytes after IEND are allowed (some writers pad files). The walk
    reads each chunk's 8-byte header and seeks over its data and CRC.
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
            if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
                return None, False
            size = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
            n = os.fstat(fh.fileno()).st_size
            pos = 8
            for _ in range(_PNG_MAX_CHUNKS):
                fh.seek(pos)
                hdr = fh.read(8)
                if len(hdr) < 8:
                    return size, False
                length = int.from_bytes(hdr[:4], "big")
                if length > 2**31 - 1:  # the PNG limit: not a chunk header
                    return None, False
                pos += 12 + length  # length, type, data, CRC
                if pos > n:
                    return size, False
                if hdr[4:8] == b"IEND":
                    return size, True
            return size, True
    except OSError:
        return None, False


def _frame_list(meta_path: Path, key: str, value) -> list[int]:
    """``value`` as a list of frame numbers (integers >= 0); TakeError naming ``key`` otherwise."""
    if not isinstance(value, list):
        raise TakeError(f"{meta_path}: {key!r} must be a list of frame numbers, got {type(value).__name__}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer() or v < 0:
            raise TakeError(f"{meta_path}: {key!r} holds {v!r}, not a frame number (an integer >= 0)")
        out.append(int(v))
    return out


@dataclass
class Take:
    """A validated take: ``cameras``, the frame numbers ``frames`` and accessors for masks.

    Frames are addressed by their number as stored (``frames[i]``), not by position.
    """

    root: Path
    cameras: list[Camera]
    frames: list[int]
    fps: float
    meta: dict = field(default_factory=dict)

    @property
    def camera_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    def mask(self, frame: int, camera: int | str) -> np.ndarray:
        """bool (H, W) silhouette of one camera (index or name) at frame number ``frame``."""
        cam = self.cameras[camera] if isinstance(camera, int) else self.camera(camera)
        return read_mask(mask_path(self.root, cam.name, frame), (cam.height, cam.width))

    def masks(self, frame: int) -> list[np.ndarray | None]:
        """Silhouettes of every camera at frame number ``frame``, in camera order.

        A camera whose frame is declared missing (take.json ``missing``) gives None there.
        """
        if frame not in self._frame_set:
            raise TakeError(f"{self.root}: frame {frame} is not in the take (frames {self.frames[0]}..{self.frames[-1]})")
        missing = self.missing
        want = [i for i, c in enumerate(self.cameras) if frame not in missing.get(c.name, ())]
        out: list[np.ndarray | None] = [None] * len(self.cameras)
        # PNG decoding releases the GIL: the cameras' masks are read side by side
        with ThreadPoolExecutor(max(1, min(len(want), os.cpu_count() or 1))) as pool:
            for i, m in zip(want, pool.map(lambda i: self.mask(frame, i), want)):
                out[i] = m
        return out

    @property
    def missing(self) -> dict[str, set[int]]:
        """Camera name -> frame numbers declared missing for it."""
        return {str(k): {int(f) for f in v} for k, v in (self.meta.get("missing") or {}).items()}

    def image(self, frame: int, camera: int | str) -> np.ndarray | None:
        """BGR uint8 image (H, W, 3) if the take has images, else None."""
        import cv2

        cam = self.cameras[camera] if isinstance(camera, int) else self.camera(camera)
        p = mask_path(self.root, cam.name, frame, "images")
        if not p.is_file():
            return None
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise TakeError(f"{p}: cannot be read as an image")
        return img

    def camera(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise TakeError(f"{self.root}: no camera named {name!r} (cameras: {', '.join(self.camera_names)})")

    @property
    def _frame_set(self) -> set[int]:
        return set(self.frames)

    @property
    def groundtruth_dir(self) -> Path:
        return self.root / "groundtruth"

    @property
    def has_groundtruth(self) -> bool:
        return (self.groundtruth_dir / "joints.npz").is_file()

    def groundtruth_joints(self) -> tuple[list[str], np.ndarray]:
        """Ground-truth point names and positions (frames, points, 3) in metres."""
        p = self.groundtruth_dir / "joints.npz"
        if not p.is_file():
            raise TakeError(f"{p}: this take has no ground truth")
        z = load_npz(p, "ground-truth joints file", ["names", "positions"], numeric=["positions"], error=TakeError)
        pos = z["positions"]
        if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != z["names"].size:
            raise TakeError(f"{p}: 'positions' has shape {pos.shape}, expected (frames, {z['names'].size}, 3)")
        return [str(n) for n in z["names"].ravel()], pos.astype(np.float64)

    def init_joints(self) -> dict[str, np.ndarray]:
        """The frame-0 points of groundtruth/init_joints.json (name -> (3,))."""
        return read_joints_json(self.groundtruth_dir / "init_joints.json")


#: The units a joints file may give (``"units"``), as how many make a metre; a file without
#: the key is in metres.
JOINT_UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0, "in": 1.0 / 0.0254}
_UNIT_NAMES = {**{a: "m" for a in ("m", "meter", "meters", "metre", "metres")},
               **{a: "cm" for a in ("cm", "centimeter", "centimeters", "centimetre", "centimetres")},
               **{a: "mm" for a in ("mm", "millimeter", "millimeters", "millimetre", "millimetres")},
               **{a: "in" for a in ("in", "inch", "inches")}}


@dataclass
class JointsFile:
    """A joints file as read: ``points`` name -> (3,) metres (the file's units converted),
    ``units`` the file's unit (None when it gives none: metres), ``frame`` its ``"frame"`` or None."""

    path: Path
    points: dict
    units: str | None
    frame: int | None


def _unique_object(pairs):
    """json object hook: a dict, or ValueError naming the first key given twice."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"name {k!r} appears more than once")
        out[k] = v
    return out


def _joint_units(path: Path, value) -> tuple[str | None, float]:
    if value is None:
        return None, 1.0
    unit = _UNIT_NAMES.get(value.strip().lower()) if isinstance(value, str) else None
    if unit is None:
        raise TakeError(f'{path}: "units" is {json.dumps(value)}; a joints file gives "m", "cm", "mm" or "in"')
    return unit, JOINT_UNITS[unit]


def _joint_point(path: Path, name: str, value, per: float) -> np.ndarray:
    """One point's [x, y, z] as (3,) metres (``per`` file units make a metre); TakeError naming it."""
    ok = (isinstance(value, list) and len(value) == 3
          and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value))
    if not ok:
        raise TakeError(f"{path}: point {name!r} must be [x, y, z], three numbers, got {json.dumps(value)[:80]}")
    try:
        p = np.array(value, dtype=np.float64)
    except OverflowError:  # an integer beyond float range
        p = np.full(3, np.inf)
    if not np.all(np.isfinite(p)):
        raise TakeError(f"{path}: point {name!r} has non-finite coordinates {json.dumps(value)}")
    # dividing by the count per metre gives back numbers written as metres times 1000 or 100
    # (multiplying by 0.001 would round them differently)
    return p / per


def read_joints_doc(path: Path, names: list[str] | None = None) -> JointsFile:
    """Read and check a joints file ``{"units": "m", "frame": F, "points": {name: [x, y, z]}}``.

    names: the point names it must give, each exactly once, and no others (default the
    skeleton spec's 20). Raises :class:`TakeError` naming the file, and the point or key, for a
    missing or unreadable file, malformed JSON, a top level or ``points`` that is not an object,
    a name given twice, a point that is not three finite numbers, unknown or missing names, an
    unknown ``units`` or a ``frame`` that is not a frame number.
    """
    from .skeleton_spec import point_names

    path = Path(path)
    want = point_names() if names is None else list(names)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TakeError(f"{path}: joints file is missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TakeError(f"{path}: cannot read the joints file ({exc})") from None
    try:
        doc = json.loads(text, object_pairs_hook=_unique_object)
    except (ValueError, RecursionError) as exc:
        raise TakeError(f"{path}: not a joints file ({exc})") from None
    if not isinstance(doc, dict):
        raise TakeError(f'{path}: not a joints file: expected an object {{"units": "m", "points": {{name: '
                        f"[x, y, z], ...}}}}, got {type(doc).__name__}")
    if "points" not in doc:
        raise TakeError(f'{path}: not a joints file: no "points" (an object name -> [x, y, z])')
    pts = doc["points"]
    if not isinstance(pts, dict):
        raise TakeError(f'{path}: "points" must be an object name -> [x, y, z] (e.g. {{"pelvis": [0, 0, 0.9], '
                        f"...}}), got {type(pts).__name__}")
    frame = doc.get("frame")
    if frame is not None and (isinstance(frame, bool) or not isinstance(frame, int) or frame < 0):
        raise TakeError(f'{path}: "frame" must be a frame number (an integer >= 0) or null, got {json.dumps(frame)}')
    units, per = _joint_units(path, doc.get("units"))
    unknown = [k for k in pts if k not in want]
    missing = [n for n in want if n not in pts]
    if unknown or missing:
        parts = ([f"joints file lacks points {missing}"] if missing else []) + \
                ([f"unknown point names {unknown}"] if unknown else [])
        raise TakeError(f"{path}: {'; '.join(parts)} (needs each of: {', '.join(want)})")
    out = {n: _joint_point(path, n, pts[n], per) for n in want}
    return JointsFile(path=path, points=out, units=units, frame=frame)


def read_joints_json(path: Path, names: list[str] | None = None) -> dict[str, np.ndarray]:
    """A joints file (:func:`read_joints_doc`) -> name -> (3,) array, metres."""
    return read_joints_doc(path, names).points


def write_joints_json(path: Path, names: list[str], positions: np.ndarray, frame: int | None = None) -> None:
    doc = {"units": "m", "frame": frame,
           "points": {n: [float(x) for x in p] for n, p in zip(names, np.asarray(positions))}}
    write_json(path, doc)


def write_take_meta(root: Path, *, fps: float, frames: list[int], cameras: list[Camera], **extra) -> None:
    """Write take.json (the last file a writer produces: its presence marks a complete take)."""
    doc = {"format": TAKE_FORMAT, "version": TAKE_VERSION, "fps": float(fps),
           "frames": [int(f) for f in frames], "cameras": [c.name for c in cameras]}
    doc.update(extra)
    write_json(Path(root) / "take.json", doc)


def open_take(path: str | Path, *, check_files: bool = True) -> Take:
    """Open and validate a take folder.

    Raises TakeError naming the problem: no take.json, a camera without masks, a camera in one
    file but not the other, a frame missing for a camera, a mask of the wrong size.

    Parameters
    ----------
    path : str or Path
        The take folder.
    check_files : bool
        Also check the masks folder: every frame's mask present and of its camera's size.

    Returns
    -------
    Take
        Its cameras in take.json's order, frames, fps and take.json's contents.
    """
    root = Path(path)
    if not root.exists():
        raise TakeError(f"{root}: take folder does not exist")
    if not root.is_dir():
        raise TakeError(f"{root}: is a file, not a take folder")
    meta_path = root / "take.json"
    if not meta_path.is_file():
        raise TakeError(f"{meta_path}: missing (not a hullcap take; see docs/take-format.md)")
    meta = read_json(meta_path, "take.json", error=TakeError)
    frames, fps, names = _check_meta(meta_path, meta)
    cameras = _take_cameras(root, names)
    missing = meta.get("missing") or {}
    if not isinstance(missing, dict) or any(k not in names for k in missing):
        raise TakeError(f"{meta_path}: 'missing' must map camera names of the take to frame lists")
    missing = {k: _frame_list(meta_path, f"missing/{k}", v) for k, v in missing.items()}
    meta = {**meta, "missing": missing}
    if check_files:
        _check_mask_files(root / "masks", cameras, names, frames, missing)
    return Take(root=root, cameras=cameras, frames=frames, fps=fps, meta=meta)


def _check_meta(meta_path: Path, meta) -> tuple[list[int], float, list[str]]:
    """take.json's format, version, frames, fps and camera names checked: (frames, fps, names)."""
    if not isinstance(meta, dict) or meta.get("format") != TAKE_FORMAT:
        raise TakeError(f"{meta_path}: 'format' is not {TAKE_FORMAT!r}")
    ver = meta.get("version")
    if isinstance(ver, bool) or not isinstance(ver, int) or ver < 1:
        raise TakeError(f"{meta_path}: bad or missing format 'version' {ver!r} (expected {TAKE_VERSION})")
    if ver > TAKE_VERSION:
        raise TakeError(f"{meta_path}: format version {ver} is newer than this hullcap reads ({TAKE_VERSION})")
    for key in ("frames", "fps", "cameras"):
        if key not in meta:
            raise TakeError(f"{meta_path}: missing field {key!r}")
    frames = _frame_list(meta_path, "frames", meta["frames"])
    fps = meta["fps"]
    if isinstance(fps, bool) or not isinstance(fps, (int, float)):
        raise TakeError(f"{meta_path}: 'fps' must be a number, got {fps!r}")
    fps = float(fps)
    if not isinstance(meta["cameras"], list) or not all(isinstance(n, str) and n for n in meta["cameras"]):
        raise TakeError(f"{meta_path}: 'cameras' must be a list of camera names (non-empty strings)")
    names = list(meta["cameras"])
    if len(frames) == 0:
        raise TakeError(f"{meta_path}: the take has no frames")
    if sorted(set(frames)) != frames:
        raise TakeError(f"{meta_path}: frame numbers must be increasing and unique")
    if not np.isfinite(fps) or fps <= 0:
        raise TakeError(f"{meta_path}: fps must be positive, got {fps}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise TakeError(f"{meta_path}: camera names {dup} appear more than once")
    bad = [n for n in names if n in (".", "..") or "/" in n or "\\" in n]
    if bad:
        raise TakeError(f"{meta_path}: camera name {bad[0]!r} cannot be a folder name under masks/")
    return frames, fps, names


def _take_cameras(root: Path, names: list[str]) -> list[Camera]:
    """cameras.json's cameras in take.json's order; TakeError when the two name different cameras."""
    from .calibration import read_cameras_json

    cameras = read_cameras_json(root / "cameras.json")
    cam_names = [c.name for c in cameras]
    if sorted(cam_names) != sorted(names):
        only_meta = [n for n in names if n not in cam_names]
        only_cal = [n for n in cam_names if n not in names]
        detail = "; ".join(x for x in (
            f"not calibrated: {', '.join(only_meta)}" if only_meta else "",
            f"not in take.json: {', '.join(only_cal)}" if only_cal else "") if x)
        raise TakeError(
            f"{root}: camera count mismatch: take.json lists {len(names)} cameras, cameras.json has "
            f"{len(cam_names)} ({detail})"
        )
    return [cameras[cam_names.index(n)] for n in names]


def _check_mask_files(masks_dir: Path, cameras: list[Camera], names: list[str], frames: list[int],
                      missing: dict[str, list[int]]) -> None:
    """Every camera's masks folder, each frame's mask present (unless listed missing), a complete
    PNG of its camera's size; no masks folder of a camera the take does not have."""
    if not masks_dir.is_dir():
        raise TakeError(f"{masks_dir}: the take has no masks folder")
    # a masks folder of a camera the calibration does not know: the calibration is probably
    # that of another setup (or lost a camera), and carving without that view would hide it
    extra = sorted(p.name for p in masks_dir.iterdir() if p.is_dir() and not p.name.startswith(".")
                   and p.name not in names)
    if extra:
        raise TakeError(f"{masks_dir / extra[0]}: masks of camera {extra[0]!r}, which is not in cameras.json "
                        f"({len(extra)} such folder(s): {', '.join(extra[:5])}; the take's {len(names)} "
                        f"cameras: {', '.join(names)})")
    for cam in cameras:
        skip = set(missing.get(cam.name, ()))
        d = masks_dir / cam.name
        if not d.is_dir():
            raise TakeError(f"{d}: camera {cam.name!r} has no masks folder")
        present = {p.name for p in d.iterdir()}
        for f in frames:
            fname = f"{f:06d}.png"
            if fname not in present and f not in skip:
                raise TakeError(f"{d / fname}: frame {f} is missing for camera {cam.name!r} (list it under "
                                f"'missing' in take.json if that camera has no image there)")
        # Header-only size check of every mask: cheap, and catches a wrong file before hours of work.
        for f in frames:
            if f in skip:
                continue
            p = d / f"{f:06d}.png"
            size, complete = _png_check(p)
            if size is None:
                raise TakeError(f"{p}: not a readable PNG (corrupt or truncated?)")
            if not complete:
                raise TakeError(f"{p}: truncated PNG (camera {cam.name!r}, frame {f}: the file ends before "
                                "its IEND chunk; an interrupted copy or write?)")
            if size != (cam.width, cam.height):
                raise TakeError(
                    f"{p}: mask is {size[0]}x{size[1]} but camera {cam.name!r} is {cam.width}x{cam.height} "
                    f"(frame {f}; width x height)"
                )


def parse_frames(spec: str | None, available: list[int] | None = None) -> slice | list[int]:
    """Parse ``A:B`` (B excluded; either may be empty) or ``A:B:S``.

    With ``available`` given, returns the selected frame numbers among them; otherwise a slice.
    """
    if spec is None or spec == "":
        s = slice(None)
    else:
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            raise TakeError(f"--frames {spec!r}: expected START:STOP or START:STOP:STEP")
        try:
            vals = [int(p) if p.strip() else None for p in parts]
        except ValueError:
            raise TakeError(f"--frames {spec!r}: START, STOP and STEP must be integers") from None
        s = slice(*vals)
    if available is None:
        return s
    start = s.start if s.start is not None else available[0]
    stop = s.stop if s.stop is not None else available[-1] + 1
    sel = [f for f in available if start <= f < stop][:: (s.step or 1)]
    if not sel:
        raise TakeError(f"--frames {spec!r}: selects no frame of the take ({available[0]}..{available[-1]})")
    return sel
