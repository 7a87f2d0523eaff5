"""``hullcap carve``: visual hulls of a take's frames (a thin call of
:func:`hullcap.carve.take.carve_take`)."""

from __future__ import annotations

import time

from .. import rules
from .options import DEFAULT_TOLERANCE_PX, CarveOptions
from .take import carve_take

__all__ = ["configure_parser", "cli_main"]


def configure_parser(p) -> None:
    """Add ``hullcap carve``'s arguments to the argparse parser ``p``."""
    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="folder for one <frame>.npz hull per frame")
    p.add_argument("--frames", help="START:STOP (STOP excluded) of the take's frame numbers")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--max-misses", type=rules.nonneg_int, default=0, help="silhouettes a voxel may miss and still be kept (default 0)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=DEFAULT_TOLERANCE_PX,
                   help=f"a voxel within this many pixels of a silhouette counts as inside (default {DEFAULT_TOLERANCE_PX})")
    p.add_argument("--unseen", choices=["keep", "carve"], default="keep",
                   help="what a camera that does not see a voxel does to it (default keep)")


def cli_main(args) -> int:
    """Run ``hullcap carve`` with the parsed ``args``; returns the exit status (0)."""
    t0 = time.perf_counter()
    options = CarveOptions(voxel_size=args.voxel_size, max_misses=args.max_misses, unseen=args.unseen,
                           tolerance_px=args.tolerance_px)
    paths = carve_take(args.take, args.out, frames=args.frames, progress=True, options=options)
    print(f"wrote {len(paths)} hulls to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
