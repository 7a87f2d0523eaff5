"""The order in which a take's frames are tracked when the template frame is not the first.

The template frame (``init_frame``) is tracked first, the frames after it forwards in time, then
the frames before it backwards in time; each frame is predicted from the two frames tracked
before it in its own direction. Every index here is into the tracking order.
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError


def tracking_order(frames: list[int], init_frame) -> list[int]:
    """The selected ``frames`` (increasing take frame numbers) in tracking order: ``init_frame``
    (None: the first) first, the frames after it, then those before it from the latest back.
    HullcapError when ``init_frame`` is not one of ``frames``."""
    if init_frame is None or int(init_frame) == frames[0]:
        return list(frames)
    k = int(init_frame)
    if k not in frames:
        raise HullcapError(f"track: init_frame {k} is not one of the tracked frames ({frames[0]}..{frames[-1]}); "
                           f"pick a frame inside --frames")
    i = frames.index(k)
    return frames[i:] + frames[:i][::-1]


def n_forward(order: list[int]) -> int:
    """How many frames of a tracking order run forwards in time (the template frame's included)."""
    return next((i for i, f in enumerate(order) if f < order[0]), len(order))


def previous(i: int, n_fwd: int) -> tuple[int, int]:
    """The indices of the two frames before the i-th (i >= 1) in its direction: the ones before
    it in the order, except at the first frame tracked backwards (index ``n_fwd``), whose
    neighbours in time are the template frame (0) and the frame after it."""
    if i == n_fwd:
        return 0, min(1, n_fwd - 1)
    if i == n_fwd + 1:
        return i - 1, 0
    return i - 1, max(i - 2, 0)


def directions(n_fwd: int, n: int) -> list[np.ndarray]:
    """The index runs of each direction, each from the template frame (index 0) out."""
    runs = [np.arange(n_fwd)]
    if n_fwd < n:
        runs.append(np.r_[0, np.arange(n_fwd, n)])
    return runs


def in_time(order: list[int], n_done: int) -> np.ndarray:
    """Indices of the first ``n_done`` frames of a tracking ``order`` sorted by take frame number."""
    return np.argsort(np.asarray(order[:n_done]), kind="stable")
