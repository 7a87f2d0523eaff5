"""Import real capture layouts into hullcap takes (``hullcap import SRC --out TAKE``).

hullcap reads one take format everywhere (``docs/take-format.md``); real recordings are converted
into it once. Two layouts are recognised (:func:`detect_layout`):

``dancer`` — silhouettes and projection matrices (the INRIA 4D repository / GrImage layout)::

    SRC/calibration/<cam>.xml                 3x4 P matrix in <camera>, metres, z up
    SRC/silh_<cam>_<seq>_<frame>.pbm          silhouettes, white = subject (.pgm/.png accepted)
    SRC/actual_images/<cam>_<seq>_<frame>.png colour images (optional; give the image size)

  Frame numbers come from the file names; images are copied to ``images/``.

``video`` — per-camera videos and OpenCV calibrations (the Utrecht studio layout)::

    SRC/camN/config.xml       OpenCV FileStorage, millimetres, checkerboard world with -z up
    SRC/camN/video.avi        the take
    SRC/camN/background.avi   the empty scene

  Frames are decoded with OpenCV, numbered from 0 in the video; masks come from background
  subtraction (:mod:`hullcap.bgsub`) with a threshold measured per camera on its background video;
  the calibration is converted to metres with z up; ``fps`` is the video's.

Both importers then drop the mask components that no view-consistent volume supports
(:func:`prune_unsupported`: specks, a lamp stand, a checkerboard that is in the take but not in
the background), unless told not to, and record what they did in ``take.json`` (``source``).
``take.json`` is written last, so an interrupted import never looks like a complete take.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from .cameras import Camera
from . import rules
from .errors import CalibrationError, HullcapError, TakeError
from .folders import check_take_destination, staged_take
from .io_utils import read_json
from .maskio import check_silhouettes, read_mask_file
from .rigcheck import check_rig
from .take import mask_path, open_take, parse_frames, write_mask, write_take_meta

__all__ = [
    "LAYOUTS",
    "detect_layout",
    "import_take",
    "import_dancer",
    "import_video",
    "prune_unsupported",
    "configure_parser",
    "cli_main",
]

LAYOUTS = ("dancer", "video")

FrameSel = str | slice | Sequence[int] | None

_SILH_RE = re.compile(r"^silh_(?P<cam>[A-Za-z0-9]+)_(?P<seq>\d+)_(?P<frame>\d+)\.(?P<ext>pbm|pgm|png)$", re.IGNORECASE)
_IMG_RE = re.compile(r"^(?P<cam>[A-Za-z0-9]+)_(?P<seq>\d+)_(?P<frame>\d+)\.(?P<ext>png|jpg|jpeg|bmp|ppm)$", re.IGNORECASE)
_VIDEO_EXT = (".avi", ".mp4", ".mov", ".mkv")


def _log_default(msg: str) -> None:  # pragma: no cover - silent by default
    pass


# =========================================================================== layout detection

def _video_cams(src: Path, video_name: str) -> list[Path]:
    subs = [s for s in src.iterdir() if s.is_dir() and re.fullmatch(r"cam\d+", s.name)
            and (s / "config.xml").is_file() and (s / video_name).is_file()]
    return sorted(subs, key=lambda s: int(s.name[3:]))


def detect_layout(src: str | Path, *, video_name: str = "video.avi") -> str:
    """``"dancer"`` or ``"video"`` for the folder ``src``; :class:`TakeError` naming it if neither.

    video: ``camN/config.xml`` + ``camN/<video_name>`` sub-folders; dancer: ``silh_*`` silhouettes
    (or a ``calibration/`` folder of ``*.xml`` projection files).
    """
    src = Path(src)
    if not src.is_dir():
        raise TakeError(f"{src}: capture folder does not exist" if not src.exists() else
                        f"{src}: is a file, not a capture folder")
    if _video_cams(src, video_name):
        return "video"
    if any(_SILH_RE.match(p.name) for p in src.iterdir()) or any((src / "calibration").glob("*.xml")):
        return "dancer"
    raise TakeError(
        f"{src}: not a capture layout hullcap can import: expected either camN/config.xml with "
        f"camN/{video_name} (video layout) or silh_<cam>_<seq>_<frame>.pbm silhouettes with "
        "calibration/<cam>.xml (dancer layout)")


def _select(frames: FrameSel, available: list[int]) -> list[int]:
    """The frame numbers of ``available`` chosen by ``frames`` (None: all)."""
    if frames is None:
        return list(available)
    if isinstance(frames, str):
        return parse_frames(frames, available)
    if isinstance(frames, slice):
        start = available[0] if frames.start is None else frames.start
        stop = available[-1] + 1 if frames.stop is None else frames.stop
        sel = [f for f in available if start <= f < stop][:: frames.step or 1]
    else:
        want = sorted({int(f) for f in frames})
        have = set(available)
        bad = [f for f in want if f not in have]
        if bad:
            raise TakeError(f"frames {bad[:5]} are not in the capture (frames {available[0]}..{available[-1]})")
        sel = want
    if not sel:
        raise TakeError(f"frames {frames!r}: selects no frame of the capture ({available[0]}..{available[-1]})")
    return sel


# =========================================================================== multi-view support

def prune_unsupported(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, voxel_size: float = 0.02,
                      min_support: float = 0.5, frame=None) -> tuple[list[np.ndarray], list[int]]:
    """Drop mask components that no view-consistent volume explains.

    Carves the strict hull (``max_misses=0``) of ``masks`` at ``voxel_size`` metres, renders it in
    every camera and removes each connected component (8-neighbourhood) of a mask of which less
    than ``min_support`` of the pixels fall inside the hull's projection: specks, a stand or a
    checkerboard seen by one camera only. Parts of the subject are seen by the other cameras, so
    they are kept whole (including their own noise: a component is kept or dropped, never cut).

    cameras: C cameras; masks: C bool (H, W). Returns the new masks and, per camera, the number
    of pixels dropped. With no volume at all (empty masks) nothing is dropped.
    """
    import cv2
    from scipy import ndimage

    from .carve import Hull, carve, render_hull_masks

    masks = [np.asarray(m, dtype=bool) for m in masks]
    try:
        hull = carve(cameras, masks, voxel_size=voxel_size, max_misses=0, frame=frame)
    except (TakeError, CalibrationError):
        raise  # bad masks or an implausible rig: the import must say so, not carry on
    except HullcapError:
        return masks, [0] * len(masks)
    if hull.n_voxels == 0:
        return masks, [0] * len(masks)
    # a solid's projection is its surface voxels' projection (every ray into it crosses the surface)
    vol = hull.dense()
    shell = vol & ~ndimage.binary_erosion(vol)
    surface = Hull(hull.grid, np.argwhere(shell))
    out, dropped = [], []
    for m, r in zip(masks, render_hull_masks(surface, cameras)):
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
        if n <= 1:
            out.append(m)
            dropped.append(0)
            continue
        area = np.bincount(lab.ravel(), minlength=n)
        covered = np.bincount(lab[r], minlength=n)
        keep = covered >= min_support * area
        keep[0] = False
        new = keep[lab]
        out.append(new)
        dropped.append(int(np.count_nonzero(m) - np.count_nonzero(new)))
    return out, dropped


# =========================================================================== dancer layout

def _scan_dancer(src: Path, sequence: str | None) -> tuple[dict, dict, str]:
    """silhouettes {cam: {frame: path}}, images {cam: {frame: path}}, the sequence id."""
    silh: dict[str, dict[int, Path]] = {}
    seqs: dict[str, Path] = {}
    for p in sorted(src.iterdir()):
        m = _SILH_RE.match(p.name)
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
                  overwrite: bool = False, log: Callable[[str], None] = _log_default) -> Path:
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
    from .calibration import read_projection_xml, write_cameras_json

    src, out = Path(src), check_take_destination(out, overwrite=overwrite, inputs=[src])
    silh, imgs, seq = _scan_dancer(src, sequence)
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
    names = sorted(calib)
    available = sorted(set().union(*(set(silh[c]) for c in names)))
    sel = _select(frames, available)
    for cam in names:
        for f in sel:
            if f not in silh[cam]:
                raise TakeError(f"{src / f'silh_{cam}_{seq}_{f:010d}.pbm'}: frame {f} is missing for camera {cam!r}")

    cameras: list[Camera] = []
    size_from: dict[str, Path] = {}
    for cam in names:
        img = imgs.get(cam, {}).get(sel[0])
        size_from[cam] = img if img is not None else silh[cam][sel[0]]
        w, h = _image_size(size_from[cam])
        cameras += read_projection_xml(calib[cam], w, h, name=cam)
        log(f"{cam}: {w}x{h} (size from {size_from[cam].name})")

    # every silhouette's size before anything is written: a bad file must not cost the previous take
    for f in sel:
        for cam in cameras:
            p = silh[cam.name][f]
            size = _header_size(p)
            if size is not None and size != (cam.width, cam.height):
                raise TakeError(f"{p}: silhouette is {size[0]}x{size[1]} but camera {cam.name!r} is "
                                f"{cam.width}x{cam.height} (frame {f}; size of {size_from[cam.name]})")
    check_rig(cameras, where=str(cdir))  # after the sizes (a wrong size also moves the principal point)
    with staged_take(out, overwrite=overwrite, inputs=[src]) as root:
        write_cameras_json(root / "cameras.json", cameras, world_note="INRIA projection matrices, as is (metres, z up)")
        dropped = {c.name: 0 for c in cameras}
        filled = {c.name: 0 for c in cameras}
        n_images = 0
        for f in sel:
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
                from .bgsub import _fill_small_holes

                for i, cam in enumerate(cameras):
                    new = _fill_small_holes(masks[i], fill_holes)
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
        source = {"kind": "masks", "layout": "dancer", "path": str(src.resolve()), "sequence": seq,
                  "images": n_images, "fps_assumed": fps is None,
                  "cleanup": {"support_check": bool(support), "pixels_dropped": dropped,
                              "hole_fill_max_pixels": int(fill_holes), "pixels_filled": filled}}
        write_take_meta(root, fps=30.0 if fps is None else float(fps), frames=sel, cameras=cameras, source=source,
                        groundtruth=False)
        log(f"{out}: {len(cameras)} cameras, {len(sel)} frames, {n_images} images")
        open_take(root)  # validate what was written, as every reader will, before it replaces anything
    return out


def _copy_image(src: Path, dst: Path) -> None:
    """Copy a PNG as is (same pixels, no re-encoding); other formats are re-encoded to PNG."""
    import cv2

    from .io_utils import atomic_path

    with atomic_path(dst) as tmp:
        if src.suffix.lower() == ".png":
            shutil.copyfile(src, tmp)
        else:
            img = cv2.imread(str(src), cv2.IMREAD_COLOR)
            if img is None or not cv2.imwrite(str(tmp), img):
                raise TakeError(f"{src}: cannot convert the image to PNG")


# =========================================================================== video layout

def _video_props(path: Path) -> tuple[int, int, float]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise TakeError(f"{path}: cannot open the video (unsupported codec or corrupt file?)")
        return (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                float(cap.get(cv2.CAP_PROP_FPS)))
    finally:
        cap.release()


def _frame_window(frames: FrameSel) -> tuple[int, int | None, int, set[int] | None]:
    """(start, stop or None, step, explicit set or None) of a selection on 0-based video frames."""
    if frames is None:
        return 0, None, 1, None
    if isinstance(frames, str):
        frames = parse_frames(frames)
    if isinstance(frames, slice):
        start = 0 if frames.start is None else int(frames.start)
        step = 1 if frames.step is None else int(frames.step)
        if start < 0 or step <= 0 or (frames.stop is not None and frames.stop <= start):
            raise TakeError(f"frames {frames.start}:{frames.stop}:{frames.step}: need 0 <= START < STOP and STEP > 0")
        return start, None if frames.stop is None else int(frames.stop), step, None
    want = sorted({int(f) for f in frames})
    if not want or want[0] < 0:
        raise TakeError(f"frames {list(frames)[:5]}: need a non-empty list of frame numbers >= 0")
    return want[0], want[-1] + 1, 1, set(want)


def import_video(src: str | Path, out: str | Path, *, frames: FrameSel = None, images: bool = True,
                 params=None, background_frames: int = 31, align: bool = True, support: bool = True,
                 threshold: float | None = None, shadow_distance: float | None = None,
                 fps: float | None = None, video_name: str = "video.avi",
                 background_name: str = "background.avi", overwrite: bool = False,
                 log: Callable[[str], None] = _log_default) -> Path:
    """Import the video layout (module doc) into the take folder ``out``; returns ``out``.

    frames: ``"A:B[:S]"``, a slice or a list of 0-based video frame numbers (None = all; only the
    frames up to the last one selected are decoded); images: write the decoded frames as PNG;
    params: :class:`hullcap.bgsub.BgSubParams`; background_frames: frames of the background video
    in the median plate; align: move each plate onto the take's first frame when the camera moved
    by a fraction of a pixel (:meth:`BackgroundModel.aligned_to`); support:
    :func:`prune_unsupported`; threshold: a fixed difference threshold for every camera instead of
    the measured ones; shadow_distance: darker-than-background pixels may be explained as cast
    shadows only where the pixel sees the floor (z = 0) within this many metres of its camera
    (:func:`hullcap.bgsub.floor_shadow_region`; None: the room's size, the largest horizontal
    distance between two cameras; 0: anywhere in the image); fps: override the videos' rate.

    Errors (:class:`TakeError` naming the file): a missing video or background video, a video
    whose size differs from its calibration's, videos with different frame rates, frames past the
    end of a video.
    """
    from .bgsub import (
        BgSubParams,
        background_model,
        floor_shadow_region,
        read_video_frames,
        subtract,
    )
    from .calibration import read_utrecht_folder, write_cameras_json

    src, out = Path(src), check_take_destination(out, overwrite=overwrite, inputs=[src])
    params = params or BgSubParams()
    subs = _video_cams(src, video_name) if src.is_dir() else []
    if not subs:
        raise TakeError(f"{src}: no camN/config.xml + camN/{video_name} folders (video layout)")
    cameras = read_utrecht_folder(src)
    check_rig(cameras, where=str(src))  # before anything is written
    by_name = {c.name: c for c in cameras}
    rates = {}
    for s in subs:
        cam = by_name[s.name]
        for name in (video_name, background_name):
            p = s / name
            if not p.is_file():
                raise TakeError(f"{p}: missing (camera {cam.name!r} needs its {'take' if name == video_name else 'background'} video)")
            w, h, r = _video_props(p)
            if (w, h) != (cam.width, cam.height):
                raise TakeError(f"{p}: video is {w}x{h} but camera {cam.name!r} is {cam.width}x{cam.height}")
            if name == video_name:
                rates[cam.name] = r
    if fps is None:
        vals = np.array(list(rates.values()))
        if not np.all(np.isfinite(vals) & (vals > 0)):
            raise TakeError(f"{src}: a video has no frame rate ({rates}); pass fps= / --fps")
        if vals.max() - vals.min() > 1e-3 * vals.max():
            raise TakeError(f"{src}: the videos' frame rates differ ({rates}): not one synchronized take")
        fps = float(vals[0])
    start, stop, step, explicit = _frame_window(frames)

    with staged_take(out, overwrite=overwrite, inputs=[src]) as root:
        write_cameras_json(root / "cameras.json", cameras,
                           world_note="OpenCV FileStorage (mm, checkerboard world with -z up) -> metres, z up")
        centres = np.array([c.center for c in cameras])
        # the room's size: the largest horizontal distance between two cameras
        room = float(max(np.hypot(*(a[:2] - b[:2])) for a in centres for b in centres)) if len(cameras) > 1 else 10.0
        models, per_cam = [], {}
        for cam in cameras:
            model = background_model(src / cam.name / background_name, background_frames, params=params)
            if threshold is not None:
                model = replace(model, threshold=float(threshold))
            if shadow_distance is None or shadow_distance > 0:  # 0: shadows explained anywhere
                model.shadow_region = floor_shadow_region(cam, room if shadow_distance is None else shadow_distance)
            models.append(model)
        # decode every camera in lockstep: one frame of masks in memory at a time
        readers = [read_video_frames(src / c.name / video_name, start=start, stop=stop, step=step) for c in cameras]
        dropped = {c.name: 0 for c in cameras}
        fg: dict[str, list[float]] = {c.name: [] for c in cameras}
        done: list[int] = []
        ended: list[str] = []
        k = 0
        while True:
            imgs = []
            for c, r in zip(cameras, readers):
                img = next(r, None)
                if img is None:
                    ended.append(c.name)
                imgs.append(img)
            if ended:
                break
            f = start + k * step
            k += 1
            if explicit is not None and f not in explicit:
                continue
            if not done and align:
                models = [m.aligned_to(img) for m, img in zip(models, imgs)]
            masks = [subtract(img, m, params=params) for img, m in zip(imgs, models)]
            if support:
                masks, dd = prune_unsupported(cameras, masks, frame=f)
                for c, n in zip(cameras, dd):
                    dropped[c.name] += n
            for c, m, img in zip(cameras, masks, imgs):
                write_mask(mask_path(root, c.name, f), m)
                if images:
                    _write_png(mask_path(root, c.name, f, "images"), img)
                fg[c.name].append(float(np.count_nonzero(m)) / m.size)
            done.append(f)
            if explicit is not None and len(done) == len(explicit):
                break
        for r in readers:
            r.close()
        want = sorted(explicit) if explicit is not None else (list(range(start, stop, step)) if stop is not None else None)
        if not done or (want is not None and done != want):
            missing = sorted(set(want or [start]) - set(done))
            raise TakeError(f"{src / ended[0] / video_name}: frames {missing[:5]}{'…' if len(missing) > 5 else ''} "
                            f"are past the end of the video (camera(s) {', '.join(ended)} end before frame "
                            f"{start + k * step})")
        for c, m in zip(cameras, models):
            per_cam[c.name] = m.info()
            per_cam[c.name]["pixels_dropped_by_support_check"] = dropped[c.name]
            per_cam[c.name]["foreground_fraction_mean"] = round(float(np.mean(fg[c.name])), 6)
            q = "unmeasured" if m.noise_q is None else f"{m.noise_q:.1f}"
            log(f"{c.name}: threshold {m.threshold:.1f} (noise q {q}), plate shift "
                f"({m.shift[0]:.2f}, {m.shift[1]:.2f}) px, foreground {100 * per_cam[c.name]['foreground_fraction_mean']:.1f} %")
        common = done
        source = {"kind": "video", "layout": "video", "path": str(src.resolve()), "video": video_name,
                  "background": background_name, "images": bool(images), "support_check": bool(support),
                  "align": bool(align), "background_frames": int(background_frames),
                  "shadow_distance_m": None if shadow_distance == 0 else round(room if shadow_distance is None
                                                                               else float(shadow_distance), 3),
                  "bgsub_params": params.as_dict(), "cameras": per_cam}
        write_take_meta(root, fps=fps, frames=common, cameras=cameras, source=source, groundtruth=False)
        log(f"{out}: {len(cameras)} cameras, {len(common)} frames ({common[0]}..{common[-1]}), {fps:g} fps")
        open_take(root)  # validate what was written, as every reader will, before it replaces anything
    return out


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    from .io_utils import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise TakeError(f"{path}: could not write image")


# =========================================================================== entry points

def import_take(src: str | Path, out: str | Path, *, frames: FrameSel = None, layout: str | None = None,
                **kw) -> Path:
    """Import a capture folder ``src`` into the take folder ``out`` and return ``out``.

    layout: ``"dancer"`` or ``"video"`` (None: :func:`detect_layout`); frames: ``"A:B[:S]"``, a
    slice or a list of frame numbers (None: all); other keywords go to :func:`import_dancer` or
    :func:`import_video`. The result opens with :func:`hullcap.take.open_take`.
    """
    if layout is None:
        layout = detect_layout(src, video_name=kw.get("video_name", "video.avi"))
    if layout not in LAYOUTS:
        raise TakeError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    fn = import_dancer if layout == "dancer" else import_video
    return Path(fn(src, out, frames=frames, **kw))


def configure_parser(p) -> None:
    """Arguments of ``hullcap import``."""
    p.add_argument("src", help="capture folder (dancer: silh_*.pbm + calibration/; video: camN/{config.xml,video.avi,background.avi})")
    p.add_argument("--out", required=True, help="take folder to write")
    p.add_argument("--frames", default=None, help="frames START:STOP[:STEP] (STOP excluded; numbers as in the "
                                                  "capture: file names, or 0-based video frames)")
    p.add_argument("--layout", choices=LAYOUTS, default=None, help="layout (default: detected)")
    p.add_argument("--overwrite", action="store_true", help="replace a previous take in --out")
    p.add_argument("--no-images", dest="images", action="store_false", help="do not copy/write colour images")
    p.add_argument("--no-support-check", dest="support", action="store_false",
                   help="keep mask components that no multi-view volume supports")
    p.add_argument("--fps", type=rules.positive_float, default=None, help="frame rate (default: the videos'; 30 for silhouettes)")
    p.add_argument("--sequence", default=None, help="dancer: the <seq> field to import when there are several")
    p.add_argument("--fill-holes", type=rules.nonneg_int, default=0, metavar="PIXELS",
                   help="dancer: fill enclosed silhouette holes up to this many pixels")
    p.add_argument("--background-frames", type=rules.positive_int, default=31, help="video: frames in the median background plate")
    p.add_argument("--threshold", type=rules.nonneg_float, default=None,
                   help="video: fixed colour-difference threshold (grey levels) instead of the measured ones")
    p.add_argument("--no-align", dest="align", action="store_false",
                   help="video: do not re-align the background plate onto the take")
    p.add_argument("--shadow-distance", type=rules.nonneg_float, default=None, metavar="METRES",
                   help="video: explain darker pixels as shadows only where they see the floor within "
                        "this distance of the camera (default: the room's size; 0: anywhere)")


def cli_main(args) -> int:
    """Run ``hullcap import``; prints a line per camera and a summary."""
    src = Path(args.src)
    layout = args.layout or detect_layout(src)
    common = dict(frames=args.frames, images=args.images, support=args.support, fps=args.fps,
                  overwrite=args.overwrite, log=print)
    if layout == "dancer":
        kw = dict(sequence=args.sequence, fill_holes=args.fill_holes)
    else:
        if args.background_frames < 1:
            raise HullcapError(f"--background-frames must be >= 1, got {args.background_frames}")
        kw = dict(background_frames=args.background_frames, threshold=args.threshold, align=args.align,
                  shadow_distance=args.shadow_distance)
    out = import_take(src, args.out, layout=layout, **common, **kw)
    meta = read_json(out / "take.json", "take.json", error=TakeError)
    print(f"wrote {out} ({layout} layout): {len(meta['cameras'])} cameras, {len(meta['frames'])} frames")
    return 0
