"""What both importers share: the frame selection, the quiet default log, the support check of masks.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError, HullcapError, TakeError
from ..take import parse_frames

FrameSel = str | slice | Sequence[int] | None


def log_quietly(msg: str) -> None:  # pragma: no cover - silent by default
    pass


def select_frames(frames: FrameSel, available: list[int]) -> list[int]:
    """The frame numbers of ``available`` chosen by ``frames`` (None: all)."""
    if frames is None:
        return list(available)
    if isinstance(frames, str):
        return parse_frames(frames, available)
    if isinstance(frames, slice):
        start = available[0] if frames.start is None else frames.start
        stop = available[-1] + 1 if frames.stop is None else frames.stop
        sel = [f for f in available if start <= f < stop][:: frames.step or 1]
    else:
        want = sorted({int(f) for f in frames})
        have = set(available)
        bad = [f for f in want if f not in have]
        if bad:
            raise TakeError(f"frames {bad[:5]} are not in the capture (frames {available[0]}..{available[-1]})")
        sel = want
    if not sel:
        raise TakeError(f"frames {frames!r}: selects no frame of the capture ({available[0]}..{available[-1]})")
    return sel


# =========================================================================== multi-view support

def prune_unsupported(cameras: Sequence[Camera], masks: Sequence[np.ndarray], *, voxel_size: float = 0.02,
                      min_support: float = 0.5, frame=None, bbox=None) -> tuple[list[np.ndarray], list[int]]:
    """Drop mask components that no view-consistent volume explains.

    Carves the strict hull (``max_misses=0``) of ``masks`` at ``voxel_size`` metres, renders it in
    every camera and removes each connected component (8-neighbourhood) of a mask of which less
    than ``min_support`` of the pixels fall inside the hull's projection: specks, a stand or a
    checkerboard seen by one camera only. Parts of the subject are seen by the other cameras, so
    they are kept whole (including their own noise: a component is kept or dropped, never cut).

    cameras: C cameras; masks: C bool (H, W); bbox: the (2, 3) world box to carve in (None: the
    cameras' capture box with the floor at z = 0). Returns the new masks and, per camera, the number
    of pixels dropped. With no volume at all (empty masks) nothing is dropped.
    """
    import cv2
    from scipy import ndimage

    from ..carve import Hull, carve, render_hull_masks

    masks = [np.asarray(m, dtype=bool) for m in masks]
    try:
        hull = carve(cameras, masks, voxel_size=voxel_size, max_misses=0, frame=frame, bbox=bbox)
    except (TakeError, CalibrationError):
        raise  # bad masks or an implausible rig: the import must say so, not carry on
    except HullcapError:
        return masks, [0] * len(masks)
    if hull.n_voxels == 0:
        return masks, [0] * len(masks)
    # a solid's projection is its surface voxels' projection (every ray into it crosses the surface)
    vol = hull.dense()
    shell = vol & ~ndimage.binary_erosion(vol)
    surface = Hull(hull.grid, np.argwhere(shell))
    out, dropped = [], []
    for m, r in zip(masks, render_hull_masks(surface, cameras)):
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
        if n <= 1:
            out.append(m)
            dropped.append(0)
            continue
        area = np.bincount(lab.ravel(), minlength=n)
        covered = np.bincount(lab[r], minlength=n)
        keep = covered >= min_support * area
        keep[0] = False
        new = keep[lab]
        out.append(new)
        dropped.append(int(np.count_nonzero(m) - np.count_nonzero(new)))
    return out, dropped
