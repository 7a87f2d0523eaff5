"""``hullcap demo``: the embedded default take, end to end.

The take is rendered on the fly from what ships in the package (the CC0 MakeHuman body and a
2-second CMU walk, 60 frames at 30 fps, 8 cameras), so the demo needs nothing else; then the
whole pipeline runs on it and the metrics against its ground truth are printed.
"""

from __future__ import annotations

import argparse
import json
import time
from importlib import resources
from pathlib import Path

from . import rules

DEMO_CLIP = "demo_walk.bvh"


def demo_clip_path() -> Path:
    return Path(str(resources.files("hullcap.data").joinpath(DEMO_CLIP)))


def make_demo_take(out: str | Path, *, rig: str = "ring8", seed: int = 0, progress: bool = True) -> Path:
    """Render the embedded demo take into ``out`` (skipped when a complete take is already there)."""
    from .synth import synthesize

    out = Path(out)
    if (out / "take.json").is_file():
        return out
    synthesize(demo_clip_path(), out, frames=(0, None), fps=30.0, rig=rig, seed=seed, progress=progress)
    return out


def run_demo(out: str | Path = "hullcap-demo", *, frames: str | None = None, seed: int = 0,
             progress: bool = True) -> dict:
    """Render the demo take into ``out/take`` and run the pipeline into ``out/run``; returns the
    metrics. ``progress``: progress bars and the summary table (on stdout). A run already in
    ``out/run`` is resumed; one made with other parameters (another seed, another hullcap) is
    moved to ``out/run-<date-time>`` and the demo starts afresh, so a re-run after an upgrade
    works and loses nothing."""
    import sys

    from .errors import RunMismatchError
    from .pipeline import run_take

    out = Path(out)
    take = make_demo_take(out / "take", seed=seed, progress=progress)
    try:
        return run_take(take, out / "run", frames=frames, seed=seed, progress=progress)
    except RunMismatchError as exc:
        stamp = f"run-{time.strftime('%Y%m%d-%H%M%S')}"
        old, k = out / stamp, 1
        while old.exists():  # two upgrades within a second
            k += 1
            old = out / f"{stamp}-{k}"
        (out / "run").rename(old)
        print(f"hullcap demo: {exc}\nhullcap demo: moved that run to {old} and starting afresh", file=sys.stderr)
        return run_take(take, out / "run", frames=frames, seed=seed, progress=progress)


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="hullcap-demo", help="folder for the demo take and run (default ./hullcap-demo)")
    p.add_argument("--frames", help="START:STOP of the take's frames (default all 60)")
    p.add_argument("--seed", type=rules.seed, default=0)
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object, and nothing else")


def cli_main(args: argparse.Namespace) -> int:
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
