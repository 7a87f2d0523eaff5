"""The ``media`` layout: any calibrated multi-camera recording as a take.

A capture folder holds one medium per camera, either a video (``cam01.mp4``, ``cam_02.avi``, ...)
or a folder of numbered images (``cam01/000001.png``), in the folder itself or in ``videos/`` or
``images/`` (:func:`hullcap.importers.media.scan_media`), and a calibration in any format
:func:`hullcap.calibration.load_cameras` reads (found by :func:`find_calibration`, or given).
Existing silhouettes may stand in for the media (``--masks PATTERN`` with no videos).

The import, all checked before anything is written:

1. cameras matched to media by name, else sorted order (:mod:`.matching`), printed as a table;
2. image sizes from the media when the calibration has none (EasyMocap); a calibration of another
   size with the same aspect ratio has its intrinsics rescaled (with a warning), any other size is
   an error (:func:`hullcap.calibration.match_media_size`);
3. the unit: ``--units``, then the cameras must be a room apart
   (:func:`hullcap.calibration.check_rig_scale`);
4. the world: ``--up AXIS`` turns it z up; a world that is a camera's frame, or not z up, is
   said (a warning naming the ``--up`` to pass); ``--floor`` moves the origin to the floor under
   the first frame's hull (its lowest point, under its centre);
5. silhouettes from ``--masks``, else background subtraction against ``--background`` plates,
   else the learned segmenter (:mod:`.silhouettes`); components no multi-view volume supports
   are dropped (:func:`~hullcap.importers.common.prune_unsupported`).

Frame numbers are the media's (videos from 0, images by their names). Masks given by a pattern
keep their own numbers, and the lowest of them is the media's first frame (the tools number from
0 or from 1: masks 1..N over a video's frames 0..N-1).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError, HullcapWarning, TakeError
from ..folders import check_take_destination, staged_take
from ..maskio import check_silhouettes
from ..rigcheck import check_rig
from ..take import mask_path, open_take, write_mask, write_take_meta
from .common import FrameSel, log_quietly, prune_unsupported, select_frames
from .matching import match_cameras, match_table
from .media import Media, find_masks, parse_mask_pattern, plate_media, scan_media, video_media

#: Frame rate recorded when neither the media nor ``--fps`` give one.
ASSUMED_FPS = 30.0
_CALIB_PLACES = ("", "calibration", "calib")


def calibration_candidates(src: Path) -> list[Path]:
    """Files and folders in ``src`` (or its ``calibration/``) that hold a calibration."""
    from ..calibration.caliscope import is_caliscope
    from ..calibration.checks import read_head
    from ..calibration.ptext import is_projection_text
    from ..calibration.qualisys import is_qca
    from ..calibration.toml import load_toml

    out: list[Path] = []
    for sub in _CALIB_PLACES:
        d = src / sub if sub else src
        if not d.is_dir():
            continue
        if (d / "intri.yml").is_file() and (d / "extri.yml").is_file():
            out.append(d)
        if (d / "cameras.json").is_file():
            out.append(d / "cameras.json")
        out += [p for p in sorted(d.glob("*.qca.txt")) if is_qca(read_head(p))]
        txts = [p for p in sorted(d.glob("*.txt")) if not p.name.endswith(".qca.txt")]
        if txts and is_projection_text(d):
            out.append(txts[0] if len(txts) == 1 else d)  # P matrices as numbers, in one file or one per camera
        for p in sorted(d.glob("*.toml")):
            if is_caliscope(read_head(p)):
                out.append(p)
                continue
            try:
                doc = load_toml(p)
            except CalibrationError:
                continue
            if any(isinstance(v, dict) and "matrix" in v for v in doc.values()):
                out.append(p)  # Pose2Sim / anipose / FreeMoCap camera tables
    return out


def find_calibration(src: Path) -> Path:
    """The one calibration in the capture folder ``src``; CalibrationError when there is none or several."""
    found = calibration_candidates(src)
    if len(found) == 1:
        return found[0]
    if not found:
        raise CalibrationError(f"{src}: no calibration found (looked in it and in calibration/ for Calib.toml or another "
                               "camera TOML, intri.yml + extri.yml, *.qca.txt, camera_array.toml / config.toml, "
                               "cameras.json, *.txt P matrices): pass --calibration FILE")
    raise CalibrationError(f"{src}: several calibrations ({', '.join(str(p.relative_to(src)) for p in found)}): "
                           "pick one with --calibration FILE")


def _first_mask_size(files: dict[int, Path], video: bool) -> tuple[int, int]:
    if video:
        return video_media(files[0]).size
    from .media import read_image

    img = read_image(files[min(files)])
    return img.shape[1], img.shape[0]


def load_rig(calib: Path, names: dict[str, tuple[int, int]], *, units: str | None, where: str,
             what: str, log) -> tuple[list[Camera], dict[str, str], str]:
    """The calibration's cameras matched to the media ``names`` ({media name: (width, height)}):
    (cameras sized to their media, {camera: media name}, "name" or "order"). Unit and size checked."""
    from ..calibration import check_rig_scale, detect_format, load_cameras, match_media_size, read_easymocap_names

    from ..calibration.ptext import projection_text_names

    fmt = detect_format(calib)
    if fmt in ("easymocap", "projection-text"):  # formats without image sizes: the media's
        cam_names = read_easymocap_names(calib) if fmt == "easymocap" else projection_text_names(calib)
        pairs, how = match_cameras(cam_names, list(names), where=where, what=what)
        cams = load_cameras(calib, units=units, image_size={c: names[m] for c, m in pairs.items()})
    else:
        cams = load_cameras(calib, units=units)
        pairs, how = match_cameras([c.name for c in cams], list(names), where=where, what=what)
    check_rig_scale(cams, str(calib), units)
    out, detail = [], {}
    for c in cams:
        w, h = names[pairs[c.name]]
        new, rescaled = match_media_size(c, w, h, str(calib))
        if rescaled:
            warnings.warn(f"{calib}: camera {c.name!r} is calibrated at {c.width}x{c.height}; its media are {w}x{h} "
                          "(the same aspect ratio): its intrinsics are rescaled to the media", HullcapWarning, stacklevel=2)
        detail[c.name] = f"{w}x{h}" + (" (K rescaled)" if rescaled else "")
        out.append(new)
    log(match_table({c.name: pairs[c.name] for c in out}, how, what=what, detail=detail))
    return out, pairs, how


def room_box(cams: list[Camera]) -> np.ndarray:
    """(2, 3) a carving box for a world whose floor is not (yet) at z = 0: the cameras' capture box
    from 4 m below the lowest camera to 1 m above the highest."""
    from ..carve import capture_box_from_cameras

    z = [float(c.center[2]) for c in cams]
    return capture_box_from_cameras(cams, z_range=(min(z) - 4.0, max(z) + 1.0))


def _floor_shift(cams: list[Camera], masks: list[np.ndarray], frame: int, where: str) -> np.ndarray:
    """(3,) the world point moved to the origin by ``--floor``: under the centre of the first frame's
    hull, at its lowest point (the subject's feet on the floor)."""
    from ..carve import carve

    hull = carve(cams, masks, voxel_size=0.02, max_misses=0, frame=frame, bbox=room_box(cams))
    if hull.n_voxels == 0:
        raise TakeError(f"{where}: --floor: the first frame ({frame}) carves an empty hull, so there is no subject to "
                        "stand on the floor")
    lo, hi = hull.bounds()
    return np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])


def _available(media: dict[str, Media | None], mask_files, video_masks: bool, cams) -> tuple[list[int], int]:
    """(the capture's frames, mask number minus media frame number). Videos: the frames every
    video has (they may be trimmed unevenly); numbered files: every number found, so a file missing
    for one camera is an error naming it (:class:`~hullcap.importers.silhouettes.PatternMasks`)."""
    if mask_files is not None and video_masks:
        return list(range(min(video_media(mask_files[c.name][0]).count for c in cams))), 0
    videos = any(m is not None and m.kind == "video" for m in media.values())
    if mask_files is not None:
        sets = [set(mask_files[c.name]) for c in cams]
        firsts = [m.frames[0] for m in media.values() if m is not None]
        # the first mask is the media's first frame (tools number from 0 or from 1)
        offset = min(min(s) for s in sets) - min(firsts) if firsts else 0
        return sorted(set.union(*sets)), offset
    sets = [set(media[c.name].frames) for c in cams]
    common = sorted(set.intersection(*sets) if videos else set.union(*sets))
    if not common:
        raise TakeError(f"the cameras have no frame number in common ({', '.join(f'{c.name}: {min(s)}..{max(s)}' for c, s in zip(cams, sets))})")
    return common, 0


def _rate(media: dict[str, Media | None], fps: float | None) -> tuple[float, bool]:
    """(the take's frame rate, whether it was assumed): ``fps``, else the videos' common rate."""
    if fps is not None:
        return float(fps), False
    rates = {c: m.fps for c, m in media.items() if m is not None and m.kind == "video"}
    if not rates or any(r is None for r in rates.values()):
        return ASSUMED_FPS, True
    vals = np.array(list(rates.values()))
    if vals.max() - vals.min() > 1e-3 * vals.max():
        raise TakeError(f"the videos' frame rates differ ({', '.join(f'{c}: {r:g}' for c, r in rates.items())}): not one "
                        "synchronized take; pass --fps to import them anyway")
    return float(vals[0]), False


def _rig_and_media(src: Path, calib: Path, pat, units: str | None, log):
    """(cameras, {camera: Media or None}, {camera: {frame: mask file}} or None, the match record)."""
    media_list = scan_media(src)
    found = find_masks(pat) if pat is not None else None
    video_masks = pat is not None and not pat.has_frame
    if media_list:
        by_name = {m.name: m for m in media_list}
        cams, pairs, how = load_rig(calib, {m.name: m.size for m in media_list}, units=units, where=str(src),
                                    what="media", log=log)
        media = {c.name: by_name[pairs[c.name]] for c in cams}
        match = {"by": how, "media": {c: str(by_name[m].path) for c, m in pairs.items()}}
    elif found is not None:
        sizes = {k: _first_mask_size(v, video_masks) for k, v in found.items()}
        cams, pairs, how = load_rig(calib, sizes, units=units, where=pat.text, what="masks", log=log)
        media = {c.name: None for c in cams}
        match = {"by": how, "masks": dict(pairs)}
    else:
        raise TakeError(f"{src}: no per-camera videos or image folders (looked in it and in "
                        f"{', '.join(d + '/' for d in ('videos', 'video', 'images'))}) and no --masks")
    files = None
    if found is not None:
        if media_list:
            mp, how_m = match_cameras([c.name for c in cams], list(found), where=pat.text, what="masks")
            log(match_table(mp, how_m, what="masks"))
            match["masks"] = dict(mp)
        else:
            mp = pairs
        files = {c.name: found[mp[c.name]] for c in cams}
    return cams, media, files, match


def _frame_source(cams, media, files, pat, sel, offset, *, background, background_frames, threshold, images, where):
    """The :class:`~hullcap.importers.silhouettes.FrameSource` of the import: masks, plates or the segmenter."""
    from .silhouettes import PatternMasks, PlateMasks, SegmenterMasks, load_segmenter

    have_media = all(m is not None for m in media.values())
    kw = dict(offset=offset, images=images and have_media)
    if files is not None:
        return PatternMasks(cams, media, sel, files, pat.text, video=not pat.has_frame, **kw)
    if background is not None:
        plates = plate_media(Path(background))
        pp, _ = match_cameras([c.name for c in cams], [m.name for m in plates], where=str(background),
                                what="background plates")
        by = {m.name: m for m in plates}
        return PlateMasks(cams, media, sel, {c: by[m] for c, m in pp.items()}, n_plate=background_frames,
                          threshold=threshold, **kw)
    return SegmenterMasks(cams, media, sel, load_segmenter(where), **kw)


def _write_image(path: Path, img: np.ndarray) -> None:
    import cv2

    from ..io_utils import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise TakeError(f"{path}: could not write image")


def import_media(src: str | Path, out: str | Path, *, calibration: str | Path | None = None, masks: str | None = None,
                 background: str | Path | None = None, frames: FrameSel = None, fps: float | None = None,
                 units: str | None = None, up: str | None = None, floor: bool = False, images: bool = True,
                 support: bool = True, background_frames: int = 31, threshold: float | None = None,
                 overwrite: bool = False, log: Callable[[str], None] = log_quietly) -> Path:
    """Import the capture folder ``src`` (module doc) into the take folder ``out``; returns ``out``.

    calibration: the calibration file or folder (None: :func:`find_calibration` in ``src``); masks:
    a ``--masks`` pattern (:func:`~hullcap.importers.media.parse_mask_pattern`); background: the
    empty-room plates (a folder with a video or image per camera, or one file for one camera);
    frames: ``"A:B[:S]"``, a slice or frame numbers; fps: the take's rate (default: the videos',
    else 30, recorded as assumed); units: ``"m"``, ``"cm"`` or ``"mm"``; up: the calibration
    world's up axis (:data:`hullcap.calibration.UP_AXES`); floor: move the world's origin to the
    floor under the first frame's hull; images: write the media's frames as ``images/``; support:
    :func:`prune_unsupported`; background_frames, threshold: the plates' median and a fixed
    difference threshold (grey levels).

    Errors (:class:`~hullcap.errors.HullcapError`, exit 2, naming the file, camera or frame): no
    or several calibrations, cameras and media that do not match, sizes, units, mask files missing
    or of the wrong size, no silhouette source.
    """
    from ..calibration import similarity_transform, transform_world, turn_up, world_up_warning, write_cameras_json

    src = Path(src)
    if not src.is_dir():
        raise TakeError(f"{src}: capture folder does not exist" if not src.exists() else f"{src}: is a file, not a capture folder")
    calib = Path(calibration) if calibration is not None else find_calibration(src)
    inputs = [src, calib] + ([Path(background)] if background is not None else [])
    out = check_take_destination(out, overwrite=overwrite, inputs=inputs)
    pat = parse_mask_pattern(masks) if masks is not None else None
    cams, media, files, match = _rig_and_media(src, calib, pat, units, log)
    tilted = False
    if up is not None:
        cams, _ = turn_up(cams, up)
    elif world_up_warning(cams, str(calib)):
        if floor:
            raise CalibrationError(f"{calib}: --floor needs a z-up world: pass --up too")
        tilted = True
    check_rig(cams, where=str(calib))
    available, offset = _available(media, files, pat is not None and not pat.has_frame, cams)
    sel = select_frames(frames, available)
    rate, assumed = _rate(media, fps)
    source = _frame_source(cams, media, files, pat, sel, offset, background=background,
                           background_frames=background_frames, threshold=threshold, images=images, where=str(src))
    with staged_take(out, overwrite=overwrite, inputs=inputs) as root:
        dropped = {c.name: 0 for c in cams}
        shift = None
        for k, (f, masks_f, imgs) in enumerate(source):
            if files is not None:
                check_silhouettes([c.name for c in cams], masks_f, f"{pat.text} frame {f}", f,
                                  hint="fix the mask, or leave frame {frame} out with --frames")
            if k == 0:
                if floor:
                    shift = _floor_shift(cams, masks_f, f, str(src))
                    cams = transform_world(cams, similarity_transform(translation=-shift))
                # a world without its floor at z = 0 is searched whole, not above the floor
                box = room_box(cams) if tilted or (up is not None and not floor) else None
                write_cameras_json(root / "cameras.json", cams, world_note=f"imported from {calib.name}"
                                   + (f", turned {up} up" if up else "") + (", floor at the hull's feet" if floor else ""))
            if support:
                masks_f, dd = prune_unsupported(cams, masks_f, frame=f, bbox=box)
                for c, n in zip(cams, dd):
                    dropped[c.name] += n
            for c, m, img in zip(cams, masks_f, imgs):
                write_mask(mask_path(root, c.name, f), m)
                if img is not None:
                    _write_image(mask_path(root, c.name, f, "images"), img)
        for c in cams:
            if dropped[c.name]:
                log(f"{c.name}: dropped {dropped[c.name]} pixels of mask components that no multi-view volume supports "
                    "(another person or object seen by too few cameras)")
        meta = {"kind": source.kind, "layout": "media", "path": str(src.resolve()), "calibration": str(calib.resolve()),
                "units": units, "up": up, "floor_origin": None if shift is None else [round(float(v), 6) for v in shift],
                "match": match, "silhouettes": source.info(), "fps_assumed": assumed, "media_frame_offset": offset,
                "cleanup": {"support_check": bool(support), "pixels_dropped": dropped}}
        write_take_meta(root, fps=rate, frames=sel, cameras=cams, source=meta, groundtruth=False)
        log(f"{out}: {len(cams)} cameras, {len(sel)} frames ({sel[0]}..{sel[-1]}), {rate:g} fps"
            + (" (assumed: pass --fps)" if assumed else ""))
        open_take(root)
    return out
