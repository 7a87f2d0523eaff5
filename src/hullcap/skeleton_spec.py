"""The skeleton spec file (data/skeleton.json): segments, joints, DOFs, named points.

One loader for the whole package: it validates the file and returns a fresh dict each call
(callers may modify it; the parsed packaged file is cached).
"""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .errors import HullcapError
from .io_utils import read_json


@lru_cache(maxsize=None)
def _packaged() -> dict:
    spec = json.loads(resources.files("hullcap.data").joinpath("skeleton.json").read_text())
    validate_spec(spec, "packaged skeleton.json")
    return spec


def load_spec(path: str | Path | None = None) -> dict:
    """Load and validate a skeleton spec (the packaged ``data/skeleton.json`` when ``path`` is None).

    Returns a fresh dict (callers may modify it). Raises :class:`HullcapError` naming the file
    when the spec is malformed: unknown parents/points, a cycle, a joint without DOFs entry,
    zero axes, empty limit ranges, an unknown ``neutral``, unattached points.
    """
    if path is None:
        return copy.deepcopy(_packaged())
    where = str(path)
    spec = read_json(path, "skeleton spec")
    validate_spec(spec, where)
    return spec


def validate_spec(spec: dict, where: str) -> None:
    """Check a parsed skeleton spec (the rules :func:`load_spec` names).

    Parameters
    ----------
    spec : dict
        The parsed spec.
    where : str
        What to name it in error messages (a path, ``"<dict>"``).

    Raises
    ------
    HullcapError
        The first problem found.
    """
    def fail(msg: str):
        raise HullcapError(f"skeleton spec {where}: {msg}")

    for key in ("segments", "dofs", "points", "root"):
        if key not in spec:
            fail(f"missing key '{key}'")
    segs = spec["segments"]
    names = [s.get("name") for s in segs]
    if len(set(names)) != len(names) or any(not isinstance(n, str) for n in names):
        fail("segment names must be unique strings")
    points = list(spec["points"])
    if len(set(points)) != len(points):
        fail("point names must be unique")
    roots = [s["name"] for s in segs if s.get("parent") is None]
    if roots != [spec["root"]]:
        fail(f"exactly one segment without parent, the root '{spec['root']}', expected; got {roots}")
    joints = []
    for s in segs:
        if s.get("parent") is not None and s["parent"] not in names:
            fail(f"segment '{s['name']}': unknown parent '{s['parent']}'")
        if s.get("joint") not in points:
            fail(f"segment '{s['name']}': joint '{s.get('joint')}' is not a named point")
        if s.get("end") is not None and s["end"] not in points:
            fail(f"segment '{s['name']}': end '{s['end']}' is not a named point")
        joints.append(s["joint"])
    if len(set(joints)) != len(joints):
        fail("two segments share a proximal joint")
    # every segment must reach the root (no cycles)
    parent = {s["name"]: s.get("parent") for s in segs}
    for n in names:
        seen, cur = set(), n
        while cur is not None:
            if cur in seen:
                fail(f"segment '{n}' is on a cycle")
            seen.add(cur)
            cur = parent[cur]
    attached = set(joints) | {s["end"] for s in segs if s.get("end") is not None}
    if set(points) - attached:
        fail(f"points attached to no segment: {sorted(set(points) - attached)}")
    for j in joints:
        if j not in spec["dofs"]:
            fail(f"joint '{j}' has no entry in 'dofs' (use [] for a rigid joint)")
    for j, dofs in spec["dofs"].items():
        if j not in joints:
            fail(f"dofs given for '{j}', which is no segment's joint")
        for d in dofs:
            ax = np.asarray(d.get("axis", []), dtype=np.float64)
            lim = np.asarray(d.get("limits", []), dtype=np.float64)
            if ax.shape != (3,) or not np.all(np.isfinite(ax)) or np.linalg.norm(ax) < 1e-9:
                fail(f"joint '{j}': axis {d.get('axis')} is not a nonzero 3-vector")
            if lim.shape != (2,) or not lim[0] < lim[1]:
                fail(f"joint '{j}': limits {d.get('limits')} are not [lower, upper] with lower < upper")
            if d.get("neutral") not in (None, "parent", "down"):
                fail(f"joint '{j}': neutral must be 'parent' or 'down' (limits measured from a bone along "
                     f"its parent's or down the trunk) or absent (limits relative to the rest pose), "
                     f"got {d['neutral']!r}")
            if d.get("neutral") == "down":
                axes = {tuple(e.get("axis", ())) for e in dofs}
                if tuple(d["axis"]) not in ((1, 0, 0), (0, 1, 0)) or not {(1, 0, 0), (0, 1, 0)} <= axes:
                    fail(f"joint '{j}': neutral 'down' is for the x and y DOFs of a joint that has both")
    if len(spec["dofs"].get(spec["segments"][names.index(spec["root"])]["joint"], [])) == 0:
        fail("the root joint needs its global-rotation DOFs")



def point_names(spec: dict | None = None) -> list[str]:
    """The 20 named points: pelvis, the 14 joints and the 5 ends, in spec order."""
    return list((spec or _packaged())["points"])


def segment_names(spec: dict | None = None) -> list[str]:
    return [s["name"] for s in (spec or _packaged())["segments"]]
