"""``hullcap report RUN``: the command-line front of :func:`hullcap.report.write_report`.
"""

from __future__ import annotations

from .. import rules
from .document import write_report


def configure_parser(p) -> None:
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--take", help="the take (default: the one recorded in run.json)")
    p.add_argument("--out", help="report file or folder (default: RUN/report.html)")
    p.add_argument("--frames", type=rules.nonneg_int, default=3, help="frames with overlays and surface pictures (default 3)")


def cli_main(args) -> int:
    path = write_report(args.run, take=args.take, out=args.out, overlay_frames=args.frames)
    print(path)
    return 0
