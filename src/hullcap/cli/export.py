"""``hullcap export``: a run's animation.glb, joints.csv and metrics.csv, joints.trc and joints.c3d
(:func:`hullcap.export.export_run`)."""

from __future__ import annotations

import argparse

from .. import rules

#: the names ``--format`` takes: csv (joints.csv, metrics.csv), glb, trc, c3d
FORMATS = ("csv", "glb", "trc", "c3d")


def formats(text: str) -> frozenset[str]:
    """``--format``'s value: a comma-separated list of :data:`FORMATS` names (case and spaces
    ignored), at least one."""
    names = [t.strip().lower() for t in str(text).split(",")]
    bad = [n for n in names if n not in FORMATS]
    if bad or not any(names):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma-separated list of {', '.join(FORMATS)}"
                                         + (f" ({', '.join(map(repr, bad))} is not one)" if bad else ""))
    return frozenset(names)


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap export``."""
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--format", type=formats, default=frozenset(FORMATS), metavar="LIST",
                   help="what to write, comma-separated: csv (joints.csv, metrics.csv), glb (animation.glb), "
                        "trc (joints.trc, OpenSim's Y-up frame, m), c3d (joints.c3d, z up, mm); default all")
    p.add_argument("--no-glb", action="store_true", help="skip animation.glb")
    p.add_argument("--no-csv", action="store_true", help="skip joints.csv and metrics.csv")
    p.add_argument("--weights", choices=("auto", "rigid"), default="auto",
                   help="skin weights of the glTF: the surface stage's / bone heat (auto) or rigid by segment")
    p.add_argument("--max-morph-values", type=rules.positive_int, default=None,
                   help="the most per-frame surface values (frames x vertices) one glTF file holds; a longer take is split into animation.glb, animation_part2.glb, ...")


def main(args: argparse.Namespace) -> int:
    """Write the exports; print each file as it is written, then the glTF writer's notes."""
    from ..export import export_run

    want = args.format
    res = export_run(args.run, tables="csv" in want and not args.no_csv, glb="glb" in want and not args.no_glb,
                     trc="trc" in want, c3d="c3d" in want, weights=args.weights,
                     max_morph_values=args.max_morph_values, written=print)
    for note in res["notes"]:
        print(f"  note: {note}")
    return 0
