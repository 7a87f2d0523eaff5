"""``hullcap import``: a real capture as a take (:func:`hullcap.importers.import_capture`).

(The module is ``import_``: ``import`` is a keyword.)
"""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap import``."""
    from ..importers import LAYOUTS

    from ..calibration import UNITS, UP_AXES

    p.add_argument("src", help="capture folder: per-camera videos (cam01.mp4 ...) or image folders (cam01/000001.png ...) "
                               "with a calibration (media layout); dancer: silh_*.pbm + calibration/; video: "
                               "camN/{config.xml,video.avi,background.avi}")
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
    p.add_argument("--background-frames", type=rules.positive_int, default=31,
                   help="video, media: frames in the median background plate")
    p.add_argument("--threshold", type=rules.nonneg_float, default=None,
                   help="video, media: fixed colour-difference threshold (grey levels) instead of the measured ones")
    p.add_argument("--no-align", dest="align", action="store_false",
                   help="video: do not re-align the background plate onto the take")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="media: the calibration (default: the one in SRC or SRC/calibration: Calib.toml, intri.yml + "
                        "extri.yml, *.qca.txt, camera_array.toml, cameras.json, ...)")
    p.add_argument("--masks", default=None, metavar="PATTERN",
                   help="media: existing silhouettes, e.g. 'masks/{camera}/{frame:06d}.png' (padded or not) or "
                        "'masks/{camera}.mp4'; subject above half the grey scale")
    p.add_argument("--background", default=None, metavar="PLATES",
                   help="media: empty-room plates for background subtraction: a folder with a video or image per "
                        "camera (matched like the media), or one file for one camera")
    p.add_argument("--units", choices=tuple(UNITS), default=None,
                   help="media: the unit of the calibration's translations (default: the format's own)")
    p.add_argument("--up", choices=UP_AXES, default=None,
                   help="media: the calibration world's up axis, turned to +z (cameras: the cameras' mean up); "
                        "write a negative axis with '=': --up=-y")
    p.add_argument("--floor", action="store_true",
                   help="media: put the world's origin on the floor under the first frame's hull (its lowest point)")
    p.add_argument("--shadow-distance", type=rules.nonneg_float, default=None, metavar="METRES",
                   help="video: explain darker pixels as shadows only where they see the floor within "
                        "this distance of the camera (default: the room's size; 0: anywhere)")


def main(args: argparse.Namespace) -> int:
    """Import the capture (the importer prints a line per camera); print a summary."""
    from ..importers import import_capture

    res = import_capture(args.src, args.out, layout=args.layout, frames=args.frames, images=args.images,
                         support=args.support, fps=args.fps, overwrite=args.overwrite, log=print,
                         sequence=args.sequence, fill_holes=args.fill_holes,
                         background_frames=args.background_frames, threshold=args.threshold, align=args.align,
                         shadow_distance=args.shadow_distance, calibration=args.calibration, masks=args.masks,
                         background=args.background, units=args.units, up=args.up, floor=args.floor)
    print(f"wrote {res.out} ({res.layout} layout): {res.cameras} cameras, {res.frames} frames")
    return 0
