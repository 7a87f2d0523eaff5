"""Writing BVH text; floats with ``repr`` so that :func:`~hullcap.bvh.read_bvh` reads back the same doubles.
"""

from __future__ import annotations

import os
import re

import numpy as np

from ..errors import MotionError
from ..io_utils import atomic_path
from .motion import Motion

_NAME_OK = re.compile(r"^[^\s{}]+$")


def _num(x: float) -> str:
    # repr of a Python float is the shortest string that parses back to the same double
    return repr(float(x))


def format_bvh(motion: Motion) -> str:
    """The BVH text of ``motion`` (tabs for indentation, floats at repr precision)."""
    for name in motion.names:
        if not _NAME_OK.match(name):
            raise MotionError(f"{motion.source}: joint name {name!r} cannot be written to BVH (whitespace or braces)")
    if not np.all(np.isfinite(motion.values)):
        raise MotionError(f"{motion.source}: motion values are not all finite; cannot write BVH")
    children: list[list[int]] = [[] for _ in motion.names]
    for j, p in enumerate(motion.parents):
        if p >= 0:
            children[p].append(j)
    out = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        kind = "ROOT" if motion.parents[j] < 0 else "JOINT"
        out.append(f"{ind}{kind} {motion.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET " + " ".join(_num(v) for v in motion.offsets[j]))
        ch = motion.channels[j]
        if ch:
            out.append(f"{ind}\tCHANNELS {len(ch)} " + " ".join(ch))
        for c in children[j]:
            emit(c, depth + 1)
        e = motion.end_sites[j]
        if e is not None:
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET " + " ".join(_num(v) for v in e))
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    for r in np.flatnonzero(motion.parents < 0):
        emit(int(r), 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    out.append(f"Frame Time: {_num(motion.frame_time)}")
    for row in motion.values.tolist():
        out.append(" ".join(map(repr, row)))
    return "\n".join(out) + "\n"


def write_bvh(path: str | os.PathLike, motion: Motion) -> None:
    """Write ``motion`` to ``path`` atomically (temporary file beside it, then ``os.replace``)."""
    text = format_bvh(motion)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
