"""``hullcap demo``: the embedded default take, end to end.

The take is rendered on the fly from what ships in the package (the CC0 MakeHuman body and a
2-second CMU walk, 60 frames at 30 fps, 8 cameras), so the demo needs nothing else; then the
whole pipeline runs on it and the metrics against its ground truth are printed.
"""

from __future__ import annotations

import time
from importlib import resources
from pathlib import Path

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
    from . import warmup

    out = Path(out)
    compiling = warmup.start()  # a first run: the second core compiles the pipeline's kernels
    try:
        return _render_and_run(out, frames, seed, progress)
    finally:
        warmup.stop(compiling)


def _render_and_run(out: Path, frames: str | None, seed: int, progress: bool) -> dict:
    """:func:`run_demo`'s take and run, a mismatched old run moved aside."""
    import sys

    from .errors import RunMismatchError
    from .pipeline import run_take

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
