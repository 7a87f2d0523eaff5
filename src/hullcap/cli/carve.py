"""``hullcap carve``: visual hulls of a take's frames (:func:`hullcap.carve.take.carve_take`)."""

from __future__ import annotations

import argparse

from .. import rules
from .overrides import CONFIG_HELP, Given, given


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap carve``; ``--config``'s [carve] sets the defaults of the carving ones."""
    from ..carve import DEFAULT_TOLERANCE_PX

    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="folder for one <frame>.npz hull per frame")
    p.add_argument("--frames", help="START:STOP (STOP excluded) of the take's frame numbers")
    p.add_argument("--config", help=CONFIG_HELP)
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, action=Given,
                   help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--max-misses", type=rules.nonneg_int, default=0, action=Given,
                   help="silhouettes a voxel may miss and still be kept (default 0)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=DEFAULT_TOLERANCE_PX, action=Given,
                   help=f"a voxel within this many pixels of a silhouette counts as inside (default {DEFAULT_TOLERANCE_PX})")
    p.add_argument("--unseen", choices=["keep", "carve"], default="keep", action=Given,
                   help="what a camera that does not see a voxel does to it (default keep)")
    p.add_argument("--volume", type=rules.volume, default=None, action=Given, metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help=rules.VOLUME_HELP)


def main(args: argparse.Namespace) -> int:
    """Carve every frame (the options: :func:`hullcap.config.carve_settings`); print the count and time."""
    import time

    from ..carve.take import carve_take
    from ..config import carve_settings

    t0 = time.perf_counter()
    options = carve_settings(args.config, **given(args, voxel_size="voxel_size", max_misses="max_misses",
                                                  unseen="unseen", tolerance_px="tolerance_px", volume="volume"))
    paths = carve_take(args.take, args.out, frames=args.frames, progress=True, options=options)
    print(f"wrote {len(paths)} hulls to {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0
