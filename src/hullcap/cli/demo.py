"""``hullcap demo``: :func:`hullcap.demo.run_demo` on the embedded take, and its metrics."""

from __future__ import annotations

import argparse

from .. import rules


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap demo``."""
    p.add_argument("--out", default="hullcap-demo", help="folder for the demo take and run (default ./hullcap-demo)")
    p.add_argument("--frames", help="START:STOP of the take's frames (default all 60)")
    p.add_argument("--seed", type=rules.seed, default=0)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object, and nothing else")


def main(args: argparse.Namespace) -> int:
    """Run the demo; print its metrics (a table, or one JSON object with ``--json``)."""
    import json
    import time
    from pathlib import Path

    from ..demo import run_demo

    t0 = time.perf_counter()
    # --json: stdout carries the JSON object alone (no bars, no table), for a pipe
    metrics = run_demo(args.out, frames=args.frames, seed=args.seed, progress=not args.json)
    if args.json:
        print(json.dumps(metrics))
        return 0
    print(f"\nhullcap demo finished in {time.perf_counter() - t0:.0f} s")
    for key, label in (("frames", "frames"), ("mpjpe_mm", "joint error (MPJPE, mm)"), ("ends_mm", "end points (mm)"),
                       ("max_joint_error_mm", "worst joint (mm)"), ("segment_distance_cm", "segment distance (cm)"),
                       ("silhouette_mismatch", "silhouette mismatch"), ("surface_error_mm", "surface error (mm)")):
        if key in metrics:
            v = metrics[key]
            print(f"  {label:>26}: {v:.2f}" if isinstance(v, float) else f"  {label:>26}: {v}")
    run = Path(args.out) / "run"
    for name in ("report.html", "motion.bvh", "joints.npz", "metrics.json"):
        if (run / name).exists():
            print(f"  {name:>26}: {run / name}")
    return 0
