"""``hullcap track``: the skeleton tracked through a take into a run folder
(:func:`hullcap.pipeline.track_and_write_bvh`)."""

from __future__ import annotations

import argparse

from .. import rules
from .overrides import CONFIG_HELP, Given, GivenFlag, given


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap track``; ``--config``'s [search], [tracking], the carving's voxel
    size and tolerance and [run] method, seed and init_joints set the defaults of the matching ones."""
    from ..config import option_type

    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="run folder (joints.npz, poses.npz, tracking.npz, motion.bvh, run.json)")
    p.add_argument("--frames", help="START:STOP of the take's frame numbers (STOP excluded; default all); "
                                    "the first is the template frame")
    p.add_argument("--config", help=CONFIG_HELP)
    p.add_argument("--method", choices=["apf", "apf-lm"], default="apf-lm", action=Given,
                   help="plain annealed particle filter or with local memorization (default)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init-joints", metavar="FILE", action=Given,
                   help="joints JSON of the first frame ({\"points\": {name: [x, y, z]}}, e.g. a synthetic take's "
                        "groundtruth/init_joints.json), or 'truth' for a synthetic take's own")
    g.add_argument("--auto-init", action=GivenFlag, help="fit the default skeleton to the first hull (the default)")
    p.add_argument("--init-frame", type=rules.nonneg_int, metavar="N",
                   help="take frame whose hull builds the template and initialises the skeleton (default the first "
                        "of --frames): tracking runs forwards from it, then backwards over the frames before it")
    p.add_argument("--subject-height", type=rules.subject_height, default=None, action=Given, metavar="METRES",
                   help="the subject's standing height for the automatic skeleton (default: [template] "
                        "subject_height, 0: the hull's height, which assumes the subject stands upright)")
    p.add_argument("--template", metavar="DIR", help="a template folder from 'hullcap template' (built at the first "
                                                     "tracked frame) instead of building one")
    p.add_argument("--seed", type=rules.seed, default=0, action=Given,
                   help="every random step's seed, 0 <= seed < 2**32 (default 0)")
    p.add_argument("--particles", type=option_type("search", "n_particles"), default=100, action=Given,
                   help="particles per layer, N (default 100)")
    p.add_argument("--layers", type=option_type("search", "n_layers"), default=10, action=Given,
                   help="annealing layers, M (default 10)")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, action=Given,
                   help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=None, action=Given,
                   help="carving tolerance in pixels (default 1; raise it when thin parts vanish from the hulls "
                        "because the calibration is off by a few pixels)")
    p.add_argument("--volume", type=rules.volume, default=None, action=Given, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help=rules.VOLUME_HELP)
    p.add_argument("--icp", choices=["segments", "articulated", "none"], default="segments", action=Given,
                   help="pose refinement after the search (default segments)")
    p.add_argument("--no-recover", action=GivenFlag,
                   help="no label-free search for limbs that left the hull (hullcap.track.recover)")
    p.add_argument("--no-backward", action=GivenFlag,
                   help="no backward pass over the low-confidence frames after the forward one")
    p.add_argument("--feedback", action=GivenFlag,
                   help="the paper's loop: each tracked pose is refined by the surface stage before the next "
                        "frame (about 5x slower)")
    p.add_argument("--no-progress", action="store_true")


def main(args: argparse.Namespace) -> int:
    """Track the take (its settings: :func:`hullcap.config.track_settings`) and write motion.bvh;
    print the speed, the mean distance and the frames lost or mended."""
    import numpy as np

    from ..config import track_settings
    from ..pipeline import track_and_write_bvh
    from ..track.confidence import is_lost

    cli = given(args, method="method", seed="seed", n_particles="particles", n_layers="layers",
                voxel_size="voxel_size", tolerance_px="tolerance_px", icp="icp", recover=("no_recover", False),
                backward=("no_backward", False), feedback="feedback", subject_height="subject_height")
    if {"init_joints", "auto_init"} & getattr(args, "given", frozenset()):
        cli["init_joints"] = "auto" if args.auto_init or not args.init_joints else args.init_joints
    if "volume" in getattr(args, "given", frozenset()):
        cli["carve_options"] = {"volume": args.volume}
    settings = track_settings(args.config, **cli)
    res = track_and_write_bvh(args.take, args.out, frames=args.frames, template=args.template, init_frame=args.init_frame,
                              progress=not args.no_progress, **settings)
    speed = f"{res.fps:.2f} frames/s" if len(res.frames) > 1 else "the template frame only"
    lost = int(np.sum(is_lost(res.confidence)))
    back = res.run.get("backward")
    n_mended = len(back["replaced_frames"]) if back else 0
    mended = f", {n_mended} low-confidence frames mended backwards" if n_mended else ""
    print(f"tracked {len(res.frames)} frames ({res.computed} computed) into {res.out}: {speed}{mended}, "
          f"mean D {100 * float(res.D.mean()):.2f} cm" + (f", tracking lost in {lost} frames (see tracking.npz)"
                                                          if lost else ""))
    return 0
