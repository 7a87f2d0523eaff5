"""``hullcap template``: the segmented template of a take's frame (:func:`hullcap.template.make_template`)."""

from __future__ import annotations

import argparse

from .. import rules
from .overrides import CONFIG_HELP, Given, given


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap template``; ``--config``'s [carve], [template] and [run] seed set
    the defaults of the matching ones (the carving and the automatic fit are ``hullcap run``'s)."""
    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="folder for template.npz and template.ply")
    p.add_argument("--config", help=CONFIG_HELP)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init-joints", metavar="FILE",
                   help="joints JSON of the template frame ({\"points\": {name: [x, y, z]}}), or 'groundtruth' "
                        "for a synthetic take's own")
    g.add_argument("--auto-init", action="store_true",
                   help="fit the default skeleton to the hull automatically (the default)")
    p.add_argument("--mesh", metavar="FILE", help="closed PLY/OBJ template mesh to use instead of the hull's")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, action=Given,
                   help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--max-misses", type=rules.nonneg_int, default=None, action=Given,
                   help="silhouettes a voxel may miss (default: 0, or 1 when the masks have holes, as hullcap run "
                        "decides)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=None, action=Given,
                   help="carving tolerance in pixels (default 1, as hullcap run's, so both build the same template)")
    p.add_argument("--subject-height", type=rules.subject_height, default=None, action=Given, metavar="METRES",
                   help="the subject's standing height for the automatic skeleton (default: the hull's height, "
                        "which assumes the subject stands upright)")
    p.add_argument("--frame", type=rules.nonneg_int, help="take frame number to build from (default the first)")
    p.add_argument("--segmentation", choices=["auto", "bones", "geodesic", "planes"], default="auto", action=Given,
                   help="mesh segmentation (default auto: bones, the radius-normalized nearest bone)")
    p.add_argument("--seed", type=rules.seed, default=0, action=Given)


def main(args: argparse.Namespace) -> int:
    """Build and save the template (its settings: :func:`hullcap.config.template_settings`); print a summary."""
    from ..config import template_settings
    from ..template import make_template

    joints = "auto" if args.auto_init or not args.init_joints else args.init_joints
    settings = template_settings(args.config, **given(args, voxel_size="voxel_size", max_misses="max_misses",
                                                      tolerance_px="tolerance_px", subject_height="subject_height",
                                                      segmentation="segmentation", seed="seed"))
    tpl = make_template(args.take, args.out, frame=args.frame, joints=joints, mesh=args.mesh, **settings)
    i = tpl.info
    print(f"wrote {args.out}: {i['n_vertices']} vertices, {i['n_voxels']} voxels, sample {i['n_sample']} "
          f"({100.0 * i['n_sample'] / max(i['n_voxels'], 1):.1f} %), joints {i['joints']}, "
          f"segmentation {i['segmentation']['method']}, {i['seconds']['total']:.1f} s")
    return 0
