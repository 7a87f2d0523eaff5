"""``hullcap export``: a run's animation.glb, joints.csv and metrics.csv (:func:`hullcap.export.export_run`)."""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap export``."""
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--no-glb", action="store_true", help="skip animation.glb")
    p.add_argument("--no-csv", action="store_true", help="skip joints.csv and metrics.csv")
    p.add_argument("--weights", choices=("auto", "rigid"), default="auto",
                   help="skin weights of the glTF: the surface stage's / bone heat (auto) or rigid by segment")
    p.add_argument("--max-morph-values", type=rules.positive_int, default=None,
                   help="write per-frame surfaces as morph targets only when frames x vertices is at most this")


def main(args: argparse.Namespace) -> int:
    """Write the exports; print each file as it is written, then the glTF writer's notes."""
    from ..export import export_run

    res = export_run(args.run, tables=not args.no_csv, glb=not args.no_glb, weights=args.weights,
                     max_morph_values=args.max_morph_values, written=print)
    for note in res["notes"]:
        print(f"  note: {note}")
    return 0
