"""Shared fixtures: where the real data lives and small synthetic takes cached per session."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # see hullcap/__init__.py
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
