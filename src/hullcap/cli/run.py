"""``hullcap run``: one take end to end (:func:`hullcap.pipeline.run_take`)."""

from __future__ import annotations

import argparse

from .. import rules


def add_run_options(p: argparse.ArgumentParser) -> None:
    """The options of a run that override its config (shared by ``hullcap run`` and ``hullcap batch``)."""
    p.add_argument("--config", help="TOML config (hullcap config --default prints one)")
    p.add_argument("--frames", help="START:STOP of the take's frames; the first is the template frame")
    p.add_argument("--method", choices=["apf", "apf-lm"], help="search method (default apf-lm)")
    p.add_argument("--init-joints", help="frame-0 joints JSON, 'truth' for a synthetic take's, or 'auto' (default)")
    p.add_argument("--seed", type=rules.seed, help="every random step's seed, 0 <= seed < 2**32 (default: [run] seed)")
    p.add_argument("--no-progress", action="store_true")


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap run``."""
    p.add_argument("take", help="take folder (docs/take-format.md; real captures: hullcap import)")
    p.add_argument("--out", required=True, help="run folder (docs/outputs.md)")
    add_run_options(p)
    p.add_argument("--init-frame", type=rules.nonneg_int, metavar="N",
                   help="take frame whose hull builds the template and initialises the skeleton (default the first "
                        "of --frames): tracking runs forwards from it, then backwards over the frames before it")
    p.add_argument("--subject-height", type=rules.subject_height, metavar="METRES",
                   help="the subject's standing height for the automatic skeleton (default: [template] "
                        "subject_height, 0: the hull's height, which assumes the subject stands upright)")
    p.add_argument("--volume", type=rules.volume, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help=rules.VOLUME_HELP + " (over the config's [carve] volume)")


def main(args: argparse.Namespace) -> int:
    """Run every stage (``run_take`` prints the summary table)."""
    from ..pipeline import run_take

    run_take(args.take, args.out, frames=args.frames, config=args.config, seed=args.seed,
             method=args.method, init_joints=args.init_joints, volume=args.volume, progress=not args.no_progress,
             subject_height=args.subject_height, init_frame=args.init_frame)
    return 0
