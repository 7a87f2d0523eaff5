"""``hullcap track``: track the skeleton through a take into a run folder (:func:`hullcap.track.run.track_take`)."""

from __future__ import annotations

import argparse

import numpy as np

from .. import rules
from .apf import APFConfig
from .confidence import is_lost
from .options import TrackOptions
from .run import track_take

__all__ = ["cli_main", "configure_parser"]


def configure_parser(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap track``."""
    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="run folder (joints.npz, poses.npz, tracking.npz, motion.bvh, run.json)")
    p.add_argument("--frames", help="START:STOP of the take's frame numbers (STOP excluded; default all); "
                                    "the first is the template frame")
    p.add_argument("--method", choices=["apf", "apf-lm"], default="apf-lm",
                   help="plain annealed particle filter or with local memorization (default)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init-joints", metavar="FILE",
                   help="joints JSON of the first frame ({\"points\": {name: [x, y, z]}}, e.g. a synthetic take's "
                        "groundtruth/init_joints.json), or 'truth' for a synthetic take's own")
    g.add_argument("--auto-init", action="store_true", help="fit the default skeleton to the first hull (the default)")
    p.add_argument("--template", metavar="DIR", help="a template folder from 'hullcap template' (built at the first "
                                                     "tracked frame) instead of building one")
    from ..config import option_type

    p.add_argument("--seed", type=rules.seed, default=0, help="every random step's seed, 0 <= seed < 2**32 (default 0)")
    p.add_argument("--particles", type=option_type("search", "n_particles"), default=100,
                   help="particles per layer, N (default 100)")
    p.add_argument("--layers", type=option_type("search", "n_layers"), default=10, help="annealing layers, M (default 10)")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=None,
                   help="carving tolerance in pixels (default 1; raise it when thin parts vanish from the hulls "
                        "because the calibration is off by a few pixels)")
    p.add_argument("--icp", choices=["segments", "articulated", "none"], default="segments",
                   help="pose refinement after the search (default segments)")
    p.add_argument("--no-recover", action="store_true",
                   help="no label-free search for limbs that left the hull (hullcap.track.recover)")
    p.add_argument("--no-backward", action="store_true",
                   help="no backward pass over the low-confidence frames after the forward one")
    p.add_argument("--feedback", action="store_true",
                   help="the paper's loop: each tracked pose is refined by the surface stage before the next "
                        "frame (about 5x slower)")
    p.add_argument("--no-progress", action="store_true")



def cli_main(args: argparse.Namespace) -> int:
    """Track the take (:func:`hullcap.track.run.track_take`, with the surface stage's feedback step
    when ``--feedback``), then write motion.bvh from the tracked poses."""
    from ..pipeline import surface_refiner, write_motion_bvh
    from ..take import open_take

    init = "auto" if args.auto_init or not args.init_joints else args.init_joints
    cfg = APFConfig(n_particles=args.particles, n_layers=args.layers)
    res = track_take(args.take, args.out, frames=args.frames, method=args.method, init_joints=init, config=cfg,
                     seed=args.seed, voxel_size=args.voxel_size, tolerance_px=args.tolerance_px,
                     options=TrackOptions(icp=args.icp, recover=not args.no_recover, feedback=args.feedback,
                                          backward=not args.no_backward),
                     template=args.template, refine=surface_refiner(args.out) if args.feedback else None,
                     progress=not args.no_progress)
    write_motion_bvh(res.out, open_take(args.take).fps)
    speed = f"{res.fps:.2f} frames/s" if len(res.frames) > 1 else "the template frame only"
    lost = int(np.sum(is_lost(res.confidence)))
    back = res.run.get("backward")
    n_mended = len(back["replaced_frames"]) if back else 0
    mended = f", {n_mended} low-confidence frames mended backwards" if n_mended else ""
    print(f"tracked {len(res.frames)} frames ({res.computed} computed) into {res.out}: {speed}{mended}, "
          f"mean D {100 * float(res.D.mean()):.2f} cm" + (f", tracking lost in {lost} frames (see tracking.npz)"
                                                          if lost else ""))
    return 0
