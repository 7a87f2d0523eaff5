"""Forward kinematics of a :class:`~hullcap.bvh.Motion` into hullcap's world (metres, z up).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..errors import MotionError
from .motion import CMU_UNIT, Motion

_AXIS = {"X": 0, "Y": 1, "Z": 2}


#: Candidate file units (metres per unit) for :func:`guess_scale`.
_UNIT_CANDIDATES = {
    "m": 1.0,
    "dm": 0.1,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": CMU_UNIT,
}
_TYPICAL_HEIGHT_M = 1.7


def _axis_rotations(axis: int, deg: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by ``deg`` degrees about coordinate axis ``axis``."""
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    i, k = (axis + 1) % 3, (axis + 2) % 3
    R[..., axis, axis] = 1.0
    R[..., i, i] = c
    R[..., k, k] = c
    R[..., i, k] = -s
    R[..., k, i] = s
    return R


def channel_rotations(motion: Motion, values: np.ndarray | None = None) -> np.ndarray:
    """(F, J, 3, 3) local joint rotations from the rotation channels (identity where none)."""
    vals = motion.values if values is None else np.asarray(values, dtype=np.float64)
    F = vals.shape[0]
    R = np.broadcast_to(np.eye(3), (F, motion.n_joints, 3, 3)).copy()
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        Rj = None
        for k, name in enumerate(ch):
            if name.endswith("rotation"):
                Ra = _axis_rotations(_AXIS[name[0]], vals[:, starts[j] + k])
                Rj = Ra if Rj is None else Rj @ Ra
        if Rj is not None:
            R[:, j] = Rj
    return R


def _local_translations(motion: Motion, values: np.ndarray) -> np.ndarray:
    """(F, J, 3) local translations (file units): offset plus position channels, or the channel
    values in place of the offset on the joints whose channels replace it
    (``motion.position_replaces``)."""
    F = values.shape[0]
    t = np.broadcast_to(motion.offsets, (F, motion.n_joints, 3)).copy()
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        for k, name in enumerate(ch):
            if name.endswith("position"):
                a = _AXIS[name[0]]
                if motion.position_replaces[j]:
                    t[:, j, a] = values[:, starts[j] + k]
                else:
                    t[:, j, a] += values[:, starts[j] + k]
    return t


def rest_values(motion: Motion) -> np.ndarray:
    """(1, C) channel values of the rest pose: zero rotations and displacements, and the OFFSET
    in the position channels that replace it, so that the rest pose is the OFFSETs' skeleton
    for every file (what :func:`rest_positions` and the unit guess measure)."""
    vals = np.zeros((1, motion.n_channels))
    starts = motion.channel_starts
    for j in np.flatnonzero(motion.position_replaces):
        for k, name in enumerate(motion.channels[j]):
            if name.endswith("position"):
                vals[0, starts[j] + k] = motion.offsets[j, _AXIS[name[0]]]
    return vals


def up_rotation(up: str = "y") -> np.ndarray:
    """(3, 3) proper rotation from BVH axes to the world (z up, rest facing +y, x = subject's right).

    ``up="y"``: ``world = (-x, z, y)``; ``up="z"``: identity (the file is already z up).
    """
    if up == "y":
        return np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    if up == "z":
        return np.eye(3)
    raise MotionError(f"unknown up axis {up!r} (expected 'y' or 'z')")


# ---------------------------------------------------------------------------------------------
# forward kinematics
# ---------------------------------------------------------------------------------------------


class FKResult(NamedTuple):
    """Forward kinematics in the world (metres, z up).

    frames: (F, J, 4, 4) rigid joint frames; each maps a point given in the joint's local BVH
    axes, in metres, to world metres (so a child sits at ``frames[p] @ [scale * offset, 1]``);
    the translation column is the joint's world position.
    end_sites: (F, J, 3) world end-site positions, NaN for joints without one.
    scale: the units-to-metres factor used.
    """

    frames: np.ndarray
    end_sites: np.ndarray
    scale: float

    @property
    def positions(self) -> np.ndarray:
        """(F, J, 3) world joint positions."""
        return self.frames[..., :3, 3]


def rest_positions(motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """Joint (J, 3) and end-site (J, 3, NaN where none) positions at rest, file units and axes."""
    pos = np.zeros((motion.n_joints, 3))
    ends = np.full((motion.n_joints, 3), np.nan)
    for j, p in enumerate(motion.parents):
        pos[j] = motion.offsets[j] + (pos[p] if p >= 0 else 0.0)
        if motion.end_sites[j] is not None:
            ends[j] = pos[j] + motion.end_sites[j]
    return pos, ends


def guess_scale(motion: Motion, up: str = "y") -> float:
    """Guess the file's length unit (metres per unit) from the rest skeleton's height.

    The candidate units are m, dm, cm, mm, inch and the CMU unit; the one that makes the rest
    skeleton's extent along the up axis (joints and end sites) closest, in ratio, to 1.7 m wins.
    Heights between about 1.1 and 2.6 m come out right for every pair of candidates.
    """
    pos, ends = rest_positions(motion)
    pts = np.concatenate([pos, ends[np.all(np.isfinite(ends), axis=1)]])
    ax = 1 if up == "y" else 2
    h = float(pts[:, ax].max() - pts[:, ax].min())
    if not h > 0:
        raise MotionError(f"{motion.source}: the rest skeleton is flat along the up axis; give scale explicitly")
    best = min(_UNIT_CANDIDATES.values(), key=lambda u: abs(math.log(h * u / _TYPICAL_HEIGHT_M)))
    return float(best)


def fk(
    motion: Motion, *, scale: float | None = None, up: str = "y", values: np.ndarray | None = None
) -> FKResult:
    """Global joint frames for every frame, in world metres, z up (see :class:`FKResult`).

    scale: metres per file unit (``CMU_UNIT`` for CMU files); None guesses it (:func:`guess_scale`).
    up: the file's up axis, "y" (BVH default) or "z". values: (F, C) channel values to use
    instead of ``motion.values`` (e.g. zeros for the rest pose).
    Vectorized over frames: the loop runs over joints only.
    """
    C = up_rotation(up)
    s = guess_scale(motion, up) if scale is None else float(scale)
    if not (math.isfinite(s) and s > 0):
        raise MotionError(f"{motion.source}: scale must be a positive number, got {scale}")
    vals = motion.values if values is None else np.asarray(values, dtype=np.float64)
    if vals.ndim != 2 or vals.shape[1] != motion.n_channels:
        raise MotionError(f"{motion.source}: values of shape {vals.shape} do not match {motion.n_channels} channels")
    F, J = vals.shape[0], motion.n_joints
    Rl = channel_rotations(motion, vals)
    tl = _local_translations(motion, vals) * s
    Rg = np.empty((F, J, 3, 3))
    pg = np.empty((F, J, 3))
    for j, p in enumerate(motion.parents):
        if p < 0:
            Rg[:, j] = C @ Rl[:, j]
            pg[:, j] = tl[:, j] @ C.T
        else:
            Rg[:, j] = Rg[:, p] @ Rl[:, j]
            pg[:, j] = pg[:, p] + np.einsum("fab,fb->fa", Rg[:, p], tl[:, j])
    frames = np.zeros((F, J, 4, 4))
    frames[..., :3, :3] = Rg
    frames[..., :3, 3] = pg
    frames[..., 3, 3] = 1.0
    ends = np.full((F, J, 3), np.nan)
    for j, e in enumerate(motion.end_sites):
        if e is not None:
            ends[:, j] = pg[:, j] + Rg[:, j] @ (s * e)
    return FKResult(frames, ends, s)


def rest_fk(motion: Motion, *, scale: float | None = None, up: str = "y") -> FKResult:
    """FK of the rest pose (:func:`rest_values`: the OFFSETs' skeleton, no rotation): one frame,
    shapes (1, J, 4, 4) and (1, J, 3)."""
    return fk(motion, scale=scale, up=up, values=rest_values(motion))
