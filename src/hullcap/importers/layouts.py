"""Layout detection, :func:`import_take` and the ``hullcap import`` command line.
"""

from __future__ import annotations

from pathlib import Path

from .. import rules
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
