"""``hullcap synth``: a synthetic take from a BVH clip (:func:`hullcap.synth.synthesize`)."""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap synth``."""
    from ..synth import RIGS, TAKE_FPS

    p.add_argument("--motion", required=True, help="BVH clip (CMU or any skeleton the name map knows)")
    p.add_argument("--frames", default=None,
                   help="clip frames START:STOP at the clip's rate, STOP excluded (default 1:, skipping the "
                        "T-pose; 0: for a motion.bvh hullcap wrote, whose rest pose is in its offsets)")
    p.add_argument("--fps", type=rules.positive_float, default=None,
                   help=f"take frame rate; the clip is resampled (default {TAKE_FPS:g}; a hullcap motion.bvh's own "
                        "rate: hullcap.synth.clip_defaults)")
    p.add_argument("--rig", default="ring8", help=f"camera rig: {', '.join(RIGS)} or a calibration file")
    p.add_argument("--units", choices=("m", "mm", "cm"), default=None,
                   help="unit of the --rig calibration file's translations (anipose/FreeMoCap TOML: mm)")
    p.add_argument("--out", required=True, help="take folder to write")
    p.add_argument("--shape", action="append", help="body sliders, e.g. gender=0.2,weight=0.7,muscle=0.5,height=0.3 (0..1)")
    p.add_argument("--noise", action="append", help="erode=N, dilate=N, blobs=N, holes=N, missing=CAM:FRAC, calib=DEG:MM")
    p.add_argument("--images", action="store_true", help="also write shaded colour frames (images/) over --background")
    p.add_argument("--background", default=None, metavar="PLATE",
                   help="empty-room plate of --images: an image, a video or a folder of them (one per camera, cycled)")
    p.add_argument("--seed", type=rules.seed, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace a take already in --out (once the new one is complete)")


def main(args: argparse.Namespace) -> int:
    """Render the take (the arguments' text parsed by the library's parsers); print what was written."""
    from ..synth import Noise, clip_defaults, parse_shape, synthesize
    from ..take import parse_frames

    frames, fps = clip_defaults(args.motion, args.frames, args.fps)
    s = parse_frames(frames)
    res = synthesize(args.motion, args.out, frames=(s.start, s.stop), fps=fps, rig=args.rig,
                     shape=parse_shape(args.shape), noise=Noise.parse(args.noise), seed=args.seed,
                     images=args.images, background=args.background, overwrite=args.overwrite,
                     progress=True, units=args.units)
    print(f"wrote {res.out}: {res.frames} frames x {len(res.cameras)} cameras in {res.seconds:.1f} s")
    return 0
