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
