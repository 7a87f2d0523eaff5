"""Exports of a run: spreadsheet tables (:mod:`.tables`) and the animated glTF (:mod:`.gltf`).

The BVH writer is :mod:`hullcap.export_bvh`; the HTML report is :mod:`hullcap.report`.
"""

from .. import rules
from .gltf import SEGMENT_COLORS, top_weights, write_animation_glb, write_run_glb
from .tables import (
    read_csv_table,
    write_joints_csv,
    write_metrics_csv,
    write_run_tables,
)

__all__ = [
    "SEGMENT_COLORS",
    "cli_main",
    "configure_parser",
    "read_csv_table",
    "top_weights",
    "write_animation_glb",
    "write_joints_csv",
    "write_metrics_csv",
    "write_run_glb",
    "write_run_tables",
]


def configure_parser(p) -> None:
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--no-glb", action="store_true", help="skip animation.glb")
    p.add_argument("--no-csv", action="store_true", help="skip joints.csv and metrics.csv")
    p.add_argument("--weights", choices=("auto", "rigid"), default="auto",
                   help="skin weights of the glTF: the surface stage's / bone heat (auto) or rigid by segment")
    p.add_argument("--max-morph-values", type=rules.positive_int, default=None,
                   help="write per-frame surfaces as morph targets only when frames x vertices is at most this")


def cli_main(args) -> int:
    from .gltf import DEFAULT_MAX_MORPH_VALUES

    if not args.no_csv:
        for path in write_run_tables(args.run):
            print(path)
    if not args.no_glb:
        info = write_run_glb(args.run, weights=args.weights,
                             max_morph_values=args.max_morph_values or DEFAULT_MAX_MORPH_VALUES)
        print(info["path"])
        for note in info["notes"]:
            print(f"  note: {note}")
    return 0
