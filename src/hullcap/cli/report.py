"""``hullcap report``: the self-contained HTML report of a run (:func:`hullcap.report.write_report`)."""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap report``."""
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--take", help="the take (default: the one recorded in run.json)")
    p.add_argument("--out", help="report file or folder (default: RUN/report.html)")
    p.add_argument("--frames", type=rules.nonneg_int, default=3, help="frames with overlays and surface pictures (default 3)")


def main(args: argparse.Namespace) -> int:
    """Write the report; print its path."""
    from ..report import write_report

    print(write_report(args.run, take=args.take, out=args.out, overlay_frames=args.frames))
    return 0
