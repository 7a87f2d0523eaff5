"""Layout detection, :func:`import_take`, and :func:`import_capture` (``hullcap import``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import HullcapError, TakeError
from ..io_utils import read_json
from .common import FrameSel
from .capture import calibration_candidates, import_media
from .dancer import SILHOUETTE_NAME, import_dancer
from .media import scan_media
from .video import import_video, video_cameras

LAYOUTS = ("dancer", "video", "media")


def detect_layout(src: str | Path, *, video_name: str = "video.avi") -> str:
    """``"dancer"``, ``"video"`` or ``"media"`` for the folder ``src``; :class:`TakeError` naming it if none.

    video: ``camN/config.xml`` + ``camN/<video_name>`` sub-folders; dancer: ``silh_*`` silhouettes
    (or a ``calibration/`` folder of ``*.xml`` projection files); media: per-camera videos or image
    folders, or a calibration file (:mod:`hullcap.importers.capture`).
    """
    src = Path(src)
    if not src.is_dir():
        raise TakeError(f"{src}: capture folder does not exist" if not src.exists() else
                        f"{src}: is a file, not a capture folder")
    if video_cameras(src, video_name):
        return "video"
    if any(SILHOUETTE_NAME.match(p.name) for p in src.iterdir()) or any((src / "calibration").glob("*.xml")):
        return "dancer"
    if scan_media(src) or calibration_candidates(src):
        return "media"
    raise TakeError(
        f"{src}: not a capture layout hullcap can import: expected either camN/config.xml with "
        f"camN/{video_name} (video layout), silh_<cam>_<seq>_<frame>.pbm silhouettes with "
        "calibration/<cam>.xml (dancer layout), or per-camera videos or image folders with a calibration "
        "(media layout; existing silhouettes: --masks PATTERN)")


def import_take(src: str | Path, out: str | Path, *, frames: FrameSel = None, layout: str | None = None,
                **kw) -> Path:
    """Import a capture folder ``src`` into the take folder ``out``.

    Parameters
    ----------
    src : str or Path
        The capture folder.
    out : str or Path
        The take folder to write (docs/take-format.md).
    frames : str, slice or list of int, optional
        ``"A:B[:S]"``, a slice or a list of frame numbers (None: all).
    layout : str, optional
        ``"dancer"``, ``"video"`` or ``"media"`` (None: :func:`detect_layout`).
    **kw
        Go to :func:`import_dancer`, :func:`import_video` or
        :func:`~hullcap.importers.capture.import_media`.

    Returns
    -------
    Path
        ``out``, which opens with :func:`hullcap.take.open_take`.
    """
    if layout is None:
        layout = detect_layout(src, video_name=kw.get("video_name", "video.avi"))
    if layout not in LAYOUTS:
        raise TakeError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    fn = {"dancer": import_dancer, "video": import_video, "media": import_media}[layout]
    return Path(fn(src, out, frames=frames, **kw))


@dataclass(frozen=True)
class ImportedTake:
    """What :func:`import_capture` wrote: the take folder, its layout, its camera and frame counts."""

    out: Path
    layout: str
    cameras: int
    frames: int


#: The options only the media layout takes (``hullcap import`` refuses them with another layout).
MEDIA_OPTIONS = ("calibration", "masks", "background", "units", "up", "floor")


def import_capture(src: str | Path, out: str | Path, *, layout: str | None = None, frames: FrameSel = None,
                   images: bool = True, support: bool = True, fps: float | None = None, overwrite: bool = False,
                   log=None, sequence: str | None = None, fill_holes: int = 0, background_frames: int = 31,
                   threshold: float | None = None, align: bool = True, shadow_distance: float | None = None,
                   calibration=None, masks: str | None = None, background=None, units: str | None = None,
                   up: str | None = None, floor: bool = False) -> ImportedTake:
    """``hullcap import``: :func:`import_take` with every layout's options, each given to the
    layout that takes it (the other layouts' are not used).

    Parameters
    ----------
    src, out : path
        The capture folder and the take folder to write.
    layout : {"dancer", "video", "media"}, optional
        None: ``"media"`` when a media-only option is given, else :func:`detect_layout`.
    frames, images, support, fps, overwrite, log
        Every layout's (:func:`~hullcap.importers.dancer.import_dancer`,
        :func:`~hullcap.importers.video.import_video`, :func:`~hullcap.importers.capture.import_media`).
    sequence, fill_holes
        The dancer layout's.
    background_frames, threshold
        The video and media layouts' (``background_frames`` >= 1).
    align, shadow_distance
        The video layout's.
    calibration, masks, background, units, up, floor
        The media layout's (:data:`MEDIA_OPTIONS`; an error with another layout).

    Returns
    -------
    ImportedTake
    """
    src = Path(src)
    media_kw = dict(calibration=calibration, masks=masks, background=background, units=units, up=up, floor=floor)
    given = [k for k, v in media_kw.items() if v not in (None, False)]
    layout = layout or ("media" if given else detect_layout(src))
    if given and layout != "media":
        raise HullcapError(f"{src}: --{', --'.join(given)} only apply to the media layout (per-camera videos or "
                           f"images with a calibration), not the {layout} layout")
    if background_frames < 1:
        raise HullcapError(f"--background-frames must be >= 1, got {background_frames}")
    common = dict(frames=frames, images=images, support=support, fps=fps, overwrite=overwrite, log=log)
    if layout == "dancer":
        kw = dict(sequence=sequence, fill_holes=fill_holes)
    elif layout == "video":
        kw = dict(background_frames=background_frames, threshold=threshold, align=align,
                  shadow_distance=shadow_distance)
    else:
        kw = dict(media_kw, background_frames=background_frames, threshold=threshold)
    path = import_take(src, out, layout=layout, **common, **kw)
    meta = read_json(path / "take.json", "take.json", error=TakeError)
    return ImportedTake(out=path, layout=layout, cameras=len(meta["cameras"]), frames=len(meta["frames"]))
