"""Layout detection, :func:`import_take`, and :func:`import_capture` (``hullcap import``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import HullcapError, TakeError
from ..io_utils import read_json
from .common import FrameSel
from .dancer import SILHOUETTE_NAME, import_dancer
from .video import import_video, video_cameras

LAYOUTS = ("dancer", "video")


def detect_layout(src: str | Path, *, video_name: str = "video.avi") -> str:
    """``"dancer"`` or ``"video"`` for the folder ``src``; :class:`TakeError` naming it if neither.

    video: ``camN/config.xml`` + ``camN/<video_name>`` sub-folders; dancer: ``silh_*`` silhouettes
    (or a ``calibration/`` folder of ``*.xml`` projection files).
    """
    src = Path(src)
    if not src.is_dir():
        raise TakeError(f"{src}: capture folder does not exist" if not src.exists() else
                        f"{src}: is a file, not a capture folder")
    if video_cameras(src, video_name):
        return "video"
    if any(SILHOUETTE_NAME.match(p.name) for p in src.iterdir()) or any((src / "calibration").glob("*.xml")):
        return "dancer"
    raise TakeError(
        f"{src}: not a capture layout hullcap can import: expected either camN/config.xml with "
        f"camN/{video_name} (video layout) or silh_<cam>_<seq>_<frame>.pbm silhouettes with "
        "calibration/<cam>.xml (dancer layout)")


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
        ``"dancer"`` or ``"video"`` (None: :func:`detect_layout`).
    **kw
        Go to :func:`import_dancer` or :func:`import_video`.

    Returns
    -------
    Path
        ``out``, which opens with :func:`hullcap.take.open_take`.
    """
    if layout is None:
        layout = detect_layout(src, video_name=kw.get("video_name", "video.avi"))
    if layout not in LAYOUTS:
        raise TakeError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    fn = import_dancer if layout == "dancer" else import_video
    return Path(fn(src, out, frames=frames, **kw))


@dataclass(frozen=True)
class ImportedTake:
    """What :func:`import_capture` wrote: the take folder, its layout, its camera and frame counts."""

    out: Path
    layout: str
    cameras: int
    frames: int


def import_capture(src: str | Path, out: str | Path, *, layout: str | None = None, frames: FrameSel = None,
                   images: bool = True, support: bool = True, fps: float | None = None, overwrite: bool = False,
                   log=None, sequence: str | None = None, fill_holes: int = 0, background_frames: int = 31,
                   threshold: float | None = None, align: bool = True,
                   shadow_distance: float | None = None) -> ImportedTake:
    """``hullcap import``: :func:`import_take` with every layout's options, each given to the
    layout that takes it (the other layout's are not used).

    Parameters
    ----------
    src, out : path
        The capture folder and the take folder to write.
    layout : {"dancer", "video"}, optional
        None: :func:`detect_layout`.
    frames, images, support, fps, overwrite, log
        Both layouts' (:func:`~hullcap.importers.dancer.import_dancer`,
        :func:`~hullcap.importers.video.import_video`).
    sequence, fill_holes
        The dancer layout's.
    background_frames, threshold, align, shadow_distance
        The video layout's (``background_frames`` >= 1).

    Returns
    -------
    ImportedTake
    """
    src = Path(src)
    layout = layout or detect_layout(src)
    common = dict(frames=frames, images=images, support=support, fps=fps, overwrite=overwrite, log=log)
    if layout == "dancer":
        kw = dict(sequence=sequence, fill_holes=fill_holes)
    else:
        if background_frames < 1:
            raise HullcapError(f"--background-frames must be >= 1, got {background_frames}")
        kw = dict(background_frames=background_frames, threshold=threshold, align=align,
                  shadow_distance=shadow_distance)
    path = import_take(src, out, layout=layout, **common, **kw)
    meta = read_json(path / "take.json", "take.json", error=TakeError)
    return ImportedTake(out=path, layout=layout, cameras=len(meta["cameras"]), frames=len(meta["frames"]))
