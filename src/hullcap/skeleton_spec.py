"""The skeleton spec file (data/skeleton.json): segments, joints, DOFs, named points."""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources
from pathlib import Path


@lru_cache(maxsize=None)
def _load(path: str | None) -> dict:
    if path is None:
        return json.loads(resources.files("hullcap.data").joinpath("skeleton.json").read_text())
    return json.loads(Path(path).read_text())


def load_spec(path: str | Path | None = None) -> dict:
    """The spec as a dict (the packaged default when ``path`` is None)."""
    return _load(None if path is None else str(path))


def point_names(spec: dict | None = None) -> list[str]:
    """The 20 named points: pelvis, the 14 joints and the 5 ends, in spec order."""
    return list((spec or load_spec())["points"])


def segment_names(spec: dict | None = None) -> list[str]:
    return [s["name"] for s in (spec or load_spec())["segments"]]
