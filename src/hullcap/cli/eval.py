"""``hullcap eval``: a run against ground truth (:func:`hullcap.metrics.evaluate_run`)."""

from __future__ import annotations

import argparse


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap eval``."""
    p.add_argument("out", help="run folder (from hullcap track / hullcap run)")
    p.add_argument("--truth", help="take with ground truth (default: the take recorded in run.json)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a summary")


def main(args: argparse.Namespace) -> int:
    """Evaluate the run (metrics.json written); print its summary numbers or the JSON object."""
    import json
    from pathlib import Path

    from ..metrics import evaluate_run

    res = evaluate_run(args.out, args.truth)
    if args.json:
        print(json.dumps(res))
        return 0
    if not res["complete"]:
        print(f"{'INCOMPLETE RUN':>22}: {'; '.join(res['incomplete'])}")
    for key in ("frames", "mpjpe_mm", "ends_mm", "max_joint_error_mm", "segment_distance_cm",
                "segment_rotation_error_deg", "segment_twist_error_deg", "silhouette_mismatch", "surface_error_mm"):
        if key in res:
            v = res[key]
            print(f"{key:>22}: {v:.2f}" if isinstance(v, float) else f"{key:>22}: {v}")
    print(f"{'metrics':>22}: {Path(args.out) / 'metrics.json'}")
    return 0
