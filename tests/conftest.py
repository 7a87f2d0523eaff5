"""Shared fixtures: where the real data lives and small synthetic takes cached per session."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see hullcap/__init__.py
os.environ.setdefault("HULLCAP_WARMUP", "0")  # no background compile per test run (hullcap/warmup.py)
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("HULLCAP_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (or ``$HULLCAP_DATA``); CI sets HULLCAP_REQUIRE_DATA=1 so it is never skipped there."""
    if not SHARED_DATA.is_dir():
        if os.environ.get("HULLCAP_REQUIRE_DATA"):
            raise RuntimeError(f"shared data not found at {SHARED_DATA}")
        pytest.skip(f"shared data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory) -> Path:
    """A run folder of the demo clip's first 4 frames (ring8, 30 fps) tracked from the true first
    frame (``hullcap run --init-joints truth``), shared by the tests that only read it."""
    from hullcap.demo import demo_clip_path
    from hullcap.pipeline import run_take
    from hullcap.synth import synthesize

    tmp = tmp_path_factory.mktemp("demo_run")
    take = synthesize(demo_clip_path(), tmp / "take", frames=(0, 4), fps=30, rig="ring8").out
    run_take(take, tmp / "run", init_joints="truth", progress=False)
    return tmp / "run"


@pytest.fixture(scope="session")
def demo_clip_frame(tmp_path_factory):
    """A factory ``rig -> (take, template, hull, truth)``: the demo clip's first 12 frames at 30 fps
    on ``rig`` (seed 0), the template built from the true first frame (1 px tolerance), and the
    last frame's hull and true joints (20, 3); built once per rig and session (read-only)."""
    import warnings

    from hullcap.carve import carve_frame
    from hullcap.demo import demo_clip_path
    from hullcap.synth import synthesize
    from hullcap.take import open_take
    from hullcap.template import build_template

    cache = {}

    def make(rig: str):
        if rig not in cache:
            root = tmp_path_factory.mktemp(f"demo12-{rig}")
            tk = open_take(synthesize(demo_clip_path(), root / "take", frames=(0, 12), fps=30, rig=rig,
                                      seed=0).out)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # a 4-camera template's lopsided hands are reported
                tpl = build_template(tk, joints="groundtruth", carve_options={"tolerance_px": 1.0})
            _, gt = tk.groundtruth_joints()
            cache[rig] = (tk, tpl, carve_frame(tk, tk.frames[-1]), gt[len(tk.frames) - 1])
        return cache[rig]

    return make
