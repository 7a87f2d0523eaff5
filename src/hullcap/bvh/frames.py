"""Frame selection and resampling of a :class:`~hullcap.bvh.Motion` (quaternion slerp, Euler angles kept continuous).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import MotionError
from .motion import Motion


def select_frames(motion: Motion, start: int | None = None, stop: int | None = None, step: int = 1) -> Motion:
    """Frames ``start:stop:step`` (Python slice semantics, negative indices count from the end).

    The frame time becomes ``step * frame_time``. Raises MotionError when nothing is selected.
    """
    if step is None:
        step = 1
    if int(step) < 1:
        raise MotionError(f"{motion.source}: frame step must be >= 1, got {step}")
    idx = np.arange(motion.n_frames)[slice(start, stop, int(step))]
    if idx.size == 0:
        raise MotionError(
            f"{motion.source}: frames {start}:{stop} select nothing from {motion.n_frames} frames"
        )
    return motion.copy(values=motion.values[idx], frame_time=motion.frame_time * int(step))


def _euler_seq(ch: tuple[str, ...], start: int) -> tuple[str, list[int]] | None:
    """The scipy intrinsic sequence ('ZYX') and columns of a joint's 3 rotation channels, if any."""
    rot = [(k, name[0]) for k, name in enumerate(ch) if name.endswith("rotation")]
    if len(rot) != 3:
        return None
    seq = "".join(a for _, a in rot)
    return seq, [start + k for k, _ in rot]


def _quat_slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Slerp of (N, 4) unit quaternions (x, y, z, w) by (N,) fractions, shortest arc."""
    d = np.sum(q0 * q1, axis=1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_t = np.sin(theta)
    small = sin_t < 1e-9
    safe = np.where(small, 1.0, sin_t)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def nearest_euler(rot: Rotation, seq: str, ref: np.ndarray) -> np.ndarray:
    """Euler angles of ``rot`` in ``seq``, the equivalent set nearest ``ref``.

    Each rotation has two Euler triples (and 2*pi shifts); picking the one closest to the
    interpolated input angles keeps written channels continuous instead of jumping at +-180.

    Parameters
    ----------
    rot : scipy Rotation of N rotations
    seq : str
        Intrinsic axis sequence in scipy's spelling (e.g. ``"ZYX"``).
    ref : (N, 3) float
        Reference angles in radians.

    Returns
    -------
    (N, 3) float
        Angles in radians, each row the triple (of the two, shifted by multiples of 2*pi) nearest
        its ``ref`` row in squared distance.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal-lock warnings: the rotation is still exact
        e = rot.as_euler(seq, degrees=False)
    proper = seq[0] == seq[2]
    alt = e.copy()
    alt[:, 0] += np.pi
    alt[:, 1] = -e[:, 1] if proper else np.pi - e[:, 1]
    alt[:, 2] += np.pi
    best = None
    best_cost = None
    for cand in (e, alt):
        shifted = cand + 2 * np.pi * np.round((ref - cand) / (2 * np.pi))
        cost = np.sum((shifted - ref) ** 2, axis=1)
        if best is None:
            best, best_cost = shifted, cost
        else:
            take = cost < best_cost
            best = np.where(take[:, None], shifted, best)
            best_cost = np.minimum(cost, best_cost)
    return best


def resample(motion: Motion, fps: float) -> Motion:
    """The motion sampled at ``fps`` frames per second over the same time span.

    New frame k is at time k / fps (frame 0 at time 0, the last one not after the last input
    frame, give or take 1 % of an output frame, which then takes the last input frame). Joints with three rotation channels are interpolated by quaternion slerp and
    written back as Euler angles in their own channel order, choosing the equivalent angles
    nearest the input's (so curves stay continuous); other rotation channels (one or two per
    joint) and all position channels are interpolated linearly. Input frames that fall exactly
    on an output time are reproduced to rounding.
    """
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise MotionError(f"{motion.source}: fps must be a positive number, got {fps}")
    F = motion.n_frames
    if F == 0:
        raise MotionError(f"{motion.source}: cannot resample a motion with no frames")
    if abs(fps * motion.frame_time - 1.0) < 1e-12:
        return motion.copy()
    duration = (F - 1) * motion.frame_time
    # a 1 % frame slack: files round the frame time (CMU: .0083333 for 1/120 s), which would
    # otherwise drop the last output frame of an exact multiple
    n_out = int(math.floor(duration * fps + 0.01)) + 1
    t = np.arange(n_out) / fps
    x = t / motion.frame_time  # position in input frames
    i0 = np.clip(np.floor(x + 1e-9).astype(np.int64), 0, F - 1)
    u = np.clip(x - i0, 0.0, 1.0)
    u[np.abs(u) < 1e-9] = 0.0
    i1 = np.minimum(i0 + 1, F - 1)
    V = motion.values
    out = V[i0] * (1.0 - u[:, None]) + V[i1] * u[:, None]  # linear for every channel first
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        es = _euler_seq(ch, int(starts[j]))
        if es is None:
            continue
        seq, cols = es
        ang = np.deg2rad(V[:, cols])
        unwrapped = np.unwrap(ang, axis=0)
        ref = unwrapped[i0] * (1.0 - u[:, None]) + unwrapped[i1] * u[:, None]
        q = Rotation.from_euler(seq, ang, degrees=False).as_quat()
        qi = _quat_slerp(q[i0], q[i1], u)
        e = nearest_euler(Rotation.from_quat(qi), seq, ref)
        out[:, cols] = np.rad2deg(e)
        # input frames that land on an output time keep their values (no Euler round trip)
        exact = u == 0.0
        out[np.ix_(exact, cols)] = V[np.ix_(i0[exact], cols)]
    return motion.copy(values=out, frame_time=1.0 / fps)
