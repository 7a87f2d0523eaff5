"""The ``video`` layout: per-camera videos, background videos and OpenCV calibrations (the Utrecht
studio layout; see :mod:`hullcap.importers`); masks by background subtraction.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import TakeError
from ..folders import check_take_destination, staged_take
from ..rigcheck import check_rig
from ..take import mask_path, open_take, parse_frames, write_mask, write_take_meta
from .common import FrameSel, log_quietly, prune_unsupported

_VIDEO_EXT = (".avi", ".mp4", ".mov", ".mkv")


def video_cameras(src: Path, video_name: str) -> list[Path]:
    subs = [s for s in src.iterdir() if s.is_dir() and re.fullmatch(r"cam\d+", s.name)
            and (s / "config.xml").is_file() and (s / video_name).is_file()]
    return sorted(subs, key=lambda s: int(s.name[3:]))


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
                 log: Callable[[str], None] = log_quietly) -> Path:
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
    from ..bgsub import BgSubParams, read_video_frames
    from ..calibration import read_utrecht_folder, write_cameras_json

    src, out = Path(src), check_take_destination(out, overwrite=overwrite, inputs=[src])
    params = params or BgSubParams()
    subs = video_cameras(src, video_name) if src.is_dir() else []
    if not subs:
        raise TakeError(f"{src}: no camN/config.xml + camN/{video_name} folders (video layout)")
    cameras = read_utrecht_folder(src)
    check_rig(cameras, where=str(src))  # before anything is written
    rates = _check_videos(subs, {c.name: c for c in cameras}, video_name, background_name)
    if fps is None:
        fps = _common_rate(src, rates)
    start, stop, step, explicit = _frame_window(frames)

    with staged_take(out, overwrite=overwrite, inputs=[src]) as root:
        write_cameras_json(root / "cameras.json", cameras,
                           world_note="OpenCV FileStorage (mm, checkerboard world with -z up) -> metres, z up")
        models, room = _background_models(src, cameras, background_name, background_frames, params,
                                          threshold, shadow_distance)
        # decode every camera in lockstep: one frame of masks in memory at a time
        readers = [read_video_frames(src / c.name / video_name, start=start, stop=stop, step=step) for c in cameras]
        models, done, ended, k, dropped, fg = _subtract_frames(root, cameras, readers, models, params, start, step,
                                                               explicit, images=images, align=align, support=support)
        for r in readers:
            r.close()
        want = sorted(explicit) if explicit is not None else (list(range(start, stop, step)) if stop is not None else None)
        if not done or (want is not None and done != want):
            missing = sorted(set(want or [start]) - set(done))
            raise TakeError(f"{src / ended[0] / video_name}: frames {missing[:5]}{'…' if len(missing) > 5 else ''} "
                            f"are past the end of the video (camera(s) {', '.join(ended)} end before frame "
                            f"{start + k * step})")
        per_cam = _camera_report(cameras, models, dropped, fg, log)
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


def _check_videos(subs, by_name, video_name, background_name) -> dict[str, float]:
    """Each camera's take and background videos present and of its calibrated size; the take videos' rates."""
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
    return rates


def _common_rate(src, rates) -> float:
    """The take's frame rate: the videos' common rate; TakeError when one has none or they differ."""
    vals = np.array(list(rates.values()))
    if not np.all(np.isfinite(vals) & (vals > 0)):
        raise TakeError(f"{src}: a video has no frame rate ({rates}); pass fps= / --fps")
    if vals.max() - vals.min() > 1e-3 * vals.max():
        raise TakeError(f"{src}: the videos' frame rates differ ({rates}): not one synchronized take")
    return float(vals[0])


def _background_models(src, cameras, background_name, background_frames, params, threshold, shadow_distance):
    """(one background model per camera, the room's size in metres): median plates, the fixed
    threshold if given, and the floor region where cast shadows are explained."""
    from ..bgsub import background_model, floor_shadow_region

    centres = np.array([c.center for c in cameras])
    # the room's size: the largest horizontal distance between two cameras
    room = float(max(np.hypot(*(a[:2] - b[:2])) for a in centres for b in centres)) if len(cameras) > 1 else 10.0
    models = []
    for cam in cameras:
        model = background_model(src / cam.name / background_name, background_frames, params=params)
        if threshold is not None:
            model = replace(model, threshold=float(threshold))
        if shadow_distance is None or shadow_distance > 0:  # 0: shadows explained anywhere
            model.shadow_region = floor_shadow_region(cam, room if shadow_distance is None else shadow_distance)
        models.append(model)
    return models, room


def _subtract_frames(root, cameras, readers, models, params, start, step, explicit, *, images, align, support):
    """Decode every camera in lockstep (one frame of masks in memory at a time), subtract, clean and
    write. Returns (models, as aligned), frames done, cameras whose video ended, frames read,
    pixels dropped per camera, foreground fractions per camera."""
    from ..bgsub import subtract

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
    return models, done, ended, k, dropped, fg


def _camera_report(cameras, models, dropped, fg, log) -> dict[str, dict]:
    """Per camera: the background model's info, pixels dropped, mean foreground fraction (also logged)."""
    per_cam = {}
    for c, m in zip(cameras, models):
        per_cam[c.name] = m.info()
        per_cam[c.name]["pixels_dropped_by_support_check"] = dropped[c.name]
        per_cam[c.name]["foreground_fraction_mean"] = round(float(np.mean(fg[c.name])), 6)
        q = "unmeasured" if m.noise_q is None else f"{m.noise_q:.1f}"
        log(f"{c.name}: threshold {m.threshold:.1f} (noise q {q}), plate shift "
            f"({m.shift[0]:.2f}, {m.shift[1]:.2f}) px, foreground {100 * per_cam[c.name]['foreground_fraction_mean']:.1f} %")
    return per_cam


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    from ..io_utils import atomic_path

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise TakeError(f"{path}: could not write image")
