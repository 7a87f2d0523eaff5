"""The ``dancer`` layout: silhouettes and INRIA projection matrices (see :mod:`hullcap.importers`).
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError, TakeError
from ..folders import check_take_destination, staged_take
from ..maskio import check_silhouettes, read_mask_file
from ..rigcheck import check_rig
from ..take import mask_path, open_take, write_mask, write_take_meta
from .common import FrameSel, log_quietly, prune_unsupported, select_frames

SILHOUETTE_NAME = re.compile(r"^silh_(?P<cam>[A-Za-z0-9]+)_(?P<seq>\d+)_(?P<frame>\d+)\.(?P<ext>pbm|pgm|png)$", re.IGNORECASE)
_IMG_RE = re.compile(r"^(?P<cam>[A-Za-z0-9]+)_(?P<seq>\d+)_(?P<frame>\d+)\.(?P<ext>png|jpg|jpeg|bmp|ppm)$", re.IGNORECASE)


def _scan_dancer(src: Path, sequence: str | None) -> tuple[dict, dict, str]:
    """silhouettes {cam: {frame: path}}, images {cam: {frame: path}}, the sequence id."""
    silh: dict[str, dict[int, Path]] = {}
    seqs: dict[str, Path] = {}
    for p in sorted(src.iterdir()):
        m = SILHOUETTE_NAME.match(p.name)
        if m and p.is_file():
            seqs.setdefault(m["seq"], p)
            if sequence is None or m["seq"] == sequence:
                silh.setdefault(m["cam"], {})
                f = int(m["frame"])
                if f in silh[m["cam"]]:
                    raise TakeError(f"{p}: frame {f} of camera {m['cam']!r} also in {silh[m['cam']][f].name}")
                silh[m["cam"]][f] = p
    if not seqs:
        raise TakeError(f"{src}: no silhouettes silh_<cam>_<seq>_<frame>.pbm")
    if sequence is None and len(seqs) > 1:
        raise TakeError(f"{src}: silhouettes of several sequences ({', '.join(sorted(seqs))}); pick one with "
                        "sequence= / --sequence")
    if sequence is not None and sequence not in seqs:
        raise TakeError(f"{src}: no silhouettes of sequence {sequence!r} (found {', '.join(sorted(seqs))})")
    seq = sequence if sequence is not None else next(iter(seqs))
    images: dict[str, dict[int, Path]] = {}
    idir = src / "actual_images"
    if idir.is_dir():
        for p in sorted(idir.iterdir()):
            m = _IMG_RE.match(p.name)
            if m and p.is_file() and m["seq"] == seq:
                images.setdefault(m["cam"], {})[int(m["frame"])] = p
    return silh, images, seq


def _read_silhouette(path: Path) -> np.ndarray:
    """bool (H, W) silhouette in any mask encoding (:func:`hullcap.maskio.read_mask_file`)."""
    return read_mask_file(path, what="silhouette",
                          unreadable="cannot be read as a silhouette image (corrupt or unsupported?)")


def _header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNM (P1-P6) or PNG header without decoding; None for other files."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except OSError as exc:
        raise TakeError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and len(head) >= 24:
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if len(head) >= 2 and head[:1] == b"P" and head[1:2] in b"123456":
        fields = re.sub(rb"#[^\n]*", b" ", head[2:]).split()
        if len(fields) >= 2 and fields[0].isdigit() and fields[1].isdigit():
            return int(fields[0]), int(fields[1])
    return None


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise TakeError(f"{path}: cannot be read as an image")
    return img.shape[1], img.shape[0]


def import_dancer(src: str | Path, out: str | Path, *, frames: FrameSel = None, sequence: str | None = None,
                  images: bool = True, support: bool = True, fill_holes: int = 0, fps: float | None = None,
                  overwrite: bool = False, log: Callable[[str], None] = log_quietly) -> Path:
    """Import the dancer layout (module doc) into the take folder ``out``; returns ``out``.

    frames: ``"A:B[:S]"``, a slice or a list of frame numbers (as in the file names), None = all;
    sequence: the ``<seq>`` field when the folder holds several; images: copy ``actual_images``;
    support: apply :func:`prune_unsupported`; fill_holes: also fill enclosed holes of at most this
    many pixels (0 = keep the silhouettes' holes); fps: the take's rate (the layout does not say;
    default 30, recorded as assumed).

    Errors (:class:`TakeError` / :class:`CalibrationError`, naming the file): no calibration folder,
    a silhouette whose camera has no calibration, a calibration without silhouettes, a frame
    missing for a camera, a silhouette or image whose size differs from its camera's.
    """
    from ..calibration import write_cameras_json

    src, out = Path(src), check_take_destination(out, overwrite=overwrite, inputs=[src])
    silh, imgs, seq = _scan_dancer(src, sequence)
    cdir, calib = _dancer_calibration(src, silh, seq)
    names = sorted(calib)
    available = sorted(set().union(*(set(silh[c]) for c in names)))
    sel = select_frames(frames, available)
    for cam in names:
        for f in sel:
            if f not in silh[cam]:
                raise TakeError(f"{src / f'silh_{cam}_{seq}_{f:010d}.pbm'}: frame {f} is missing for camera {cam!r}")
    cameras, size_from = _dancer_cameras(names, calib, silh, imgs, sel, log)
    _check_silhouette_sizes(sel, cameras, silh, size_from)
    check_rig(cameras, where=str(cdir))  # after the sizes (a wrong size also moves the principal point)
    with staged_take(out, overwrite=overwrite, inputs=[src]) as root:
        write_cameras_json(root / "cameras.json", cameras, world_note="INRIA projection matrices, as is (metres, z up)")
        dropped = {c.name: 0 for c in cameras}
        filled = {c.name: 0 for c in cameras}
        n_images = 0
        for f in sel:
            n_images += _write_dancer_frame(root, src, f, cameras, silh, imgs, size_from, images=images,
                                            support=support, fill_holes=fill_holes, dropped=dropped, filled=filled)
        source = {"kind": "masks", "layout": "dancer", "path": str(src.resolve()), "sequence": seq,
                  "images": n_images, "fps_assumed": fps is None,
                  "cleanup": {"support_check": bool(support), "pixels_dropped": dropped,
                              "hole_fill_max_pixels": int(fill_holes), "pixels_filled": filled}}
        write_take_meta(root, fps=30.0 if fps is None else float(fps), frames=sel, cameras=cameras, source=source,
                        groundtruth=False)
        log(f"{out}: {len(cameras)} cameras, {len(sel)} frames, {n_images} images")
        open_take(root)  # validate what was written, as every reader will, before it replaces anything
    return out


def _dancer_calibration(src: Path, silh: dict, seq: str) -> tuple[Path, dict[str, Path]]:
    """The calibration folder and its ``<cam>.xml`` files, each camera checked to have silhouettes
    and each silhouette camera a calibration."""
    cdir = src / "calibration"
    if not cdir.is_dir():
        raise CalibrationError(f"{cdir}: calibration folder is missing (expected calibration/<cam>.xml "
                               "projection matrices)")
    calib = {p.stem: p for p in sorted(cdir.glob("*.xml"))}
    if not calib:
        raise CalibrationError(f"{cdir}: no <cam>.xml projection files")
    for cam, fr in silh.items():
        if cam not in calib:
            first = fr[min(fr)]
            raise CalibrationError(f"{first}: camera {cam!r} has no calibration ({cdir / (cam + '.xml')} is missing)")
    for cam, p in calib.items():
        if cam not in silh:
            raise TakeError(f"{p}: camera {cam!r} has a calibration but no silhouettes silh_{cam}_{seq}_*.pbm in {src}")
    return cdir, calib


def _dancer_cameras(names, calib, silh, imgs, sel, log) -> tuple[list[Camera], dict[str, Path]]:
    """The cameras from their P matrices, each sized by its first selected image (or silhouette)."""
    from ..calibration import read_projection_xml

    cameras: list[Camera] = []
    size_from: dict[str, Path] = {}
    for cam in names:
        img = imgs.get(cam, {}).get(sel[0])
        size_from[cam] = img if img is not None else silh[cam][sel[0]]
        w, h = _image_size(size_from[cam])
        cameras += read_projection_xml(calib[cam], w, h, name=cam)
        log(f"{cam}: {w}x{h} (size from {size_from[cam].name})")
    return cameras, size_from


def _check_silhouette_sizes(sel, cameras, silh, size_from) -> None:
    """Every silhouette's size before anything is written: a bad file must not cost the previous take."""
    for f in sel:
        for cam in cameras:
            p = silh[cam.name][f]
            size = _header_size(p)
            if size is not None and size != (cam.width, cam.height):
                raise TakeError(f"{p}: silhouette is {size[0]}x{size[1]} but camera {cam.name!r} is "
                                f"{cam.width}x{cam.height} (frame {f}; size of {size_from[cam.name]})")


def _write_dancer_frame(root, src, f, cameras, silh, imgs, size_from, *, images, support, fill_holes,
                        dropped, filled) -> int:
    """Frame ``f`` into the staged take: silhouettes read, checked, cleaned (support check, hole
    fill; counts added to ``dropped`` / ``filled``) and written, images copied. Returns the number
    of images copied."""
    n_images = 0
    masks = []
    for cam in cameras:
        p = silh[cam.name][f]
        m = _read_silhouette(p)
        if m.shape != (cam.height, cam.width):
            raise TakeError(f"{p}: silhouette is {m.shape[1]}x{m.shape[0]} but camera {cam.name!r} is "
                            f"{cam.width}x{cam.height} (size of {size_from[cam.name]})")
        masks.append(m)
    check_silhouettes([c.name for c in cameras], masks, f"{src}: frame {f}", f,
                      [silh[c.name][f] for c in cameras], hint="fix or replace that silhouette file")
    if support:
        masks, d = prune_unsupported(cameras, masks, frame=f)
        for cam, k in zip(cameras, d):
            dropped[cam.name] += k
    if fill_holes > 0:
        from ..bgsub import fill_small_holes

        for i, cam in enumerate(cameras):
            new = fill_small_holes(masks[i], fill_holes)
            filled[cam.name] += int(np.count_nonzero(new) - np.count_nonzero(masks[i]))
            masks[i] = new
    for cam, m in zip(cameras, masks):
        write_mask(mask_path(root, cam.name, f), m)
        ip = imgs.get(cam.name, {}).get(f) if images else None
        if ip is not None:
            w, h = _image_size(ip)
            if (w, h) != (cam.width, cam.height):
                raise TakeError(f"{ip}: image is {w}x{h} but camera {cam.name!r} is {cam.width}x{cam.height}")
            _copy_image(ip, mask_path(root, cam.name, f, "images"))
            n_images += 1
    return n_images


def _copy_image(src: Path, dst: Path) -> None:
    """Copy a PNG as is (same pixels, no re-encoding); other formats are re-encoded to PNG."""
    import cv2

    from ..io_utils import atomic_path

    with atomic_path(dst) as tmp:
        if src.suffix.lower() == ".png":
            shutil.copyfile(src, tmp)
        else:
            img = cv2.imread(str(src), cv2.IMREAD_COLOR)
            if img is None or not cv2.imwrite(str(tmp), img):
                raise TakeError(f"{src}: cannot convert the image to PNG")
