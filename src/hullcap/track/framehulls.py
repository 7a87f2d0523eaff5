"""The visual hull of each tracked frame: pre-carved by ``hullcap carve``/``batch`` or carved on
demand, and the next frame's masks read ahead while this one is tracked."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import HullcapError

__all__ = ["ReadAhead", "frame_hull", "precarved"]


def precarved(hulls, frame: int) -> Path | None:
    """The pre-carved file of ``frame`` in the folder ``hulls`` (None: no folder or no file)."""
    path = None if hulls is None else Path(hulls) / f"{int(frame):06d}.npz"
    return path if path is not None and path.is_file() else None


class ReadAhead:
    """The next frame's masks read in a worker thread (PNG decoding releases the GIL) while this
    frame is tracked. Every frame's are read, pre-carved hull or not: the frame's model check
    and per-camera evidence need them."""

    def __init__(self, tk, sel: list[int]):
        self.tk, self.sel = tk, sel
        self.pool = ThreadPoolExecutor(1)
        self.ahead: dict = {}

    def request(self, k: int) -> None:
        if k < len(self.sel) and k not in self.ahead:
            self.ahead[k] = self.pool.submit(self.tk.masks, self.sel[k])

    def take(self, i: int):
        """Frame i's masks (read now when they were not requested)."""
        return self.ahead.pop(i).result() if i in self.ahead else self.tk.masks(self.sel[i])

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


def frame_hull(tk, frame: int, voxel_size: float, hulls, tolerance_px: float, masks=None, max_misses: int = 0,
               carve_options: dict | None = None, remove=None):
    """The visual hull of one frame of a run, pre-carved or carved here (the same rule either way).

    Parameters
    ----------
    tk, frame : hullcap.take.Take, int
        The take and the frame number.
    voxel_size, tolerance_px : float
        The run's voxels (metres) and silhouette tolerance (pixels).
    hulls : path, optional
        A folder of pre-carved frames (:func:`hullcap.carve.carve_take`, e.g. spread over
        workers by ``hullcap batch``): ``hulls/<frame:06d>.npz`` is used when it has this run's
        voxel size and tolerance (an error when not).
    masks : optional
        The frame's masks, already read (None: read from the take's files).
    max_misses : int
        1: one miss allowed (holed masks, :func:`hullcap.carve.masks_with_holes`), and a
        pre-carved strict hull is carved again.
    carve_options, remove : :func:`track_take`'s, and its StaticScene (a pre-carved hull is then carved again)

    Returns
    -------
    hullcap.carve.Hull
    """
    from ..carve import Hull, carve_frame

    path = precarved(hulls, frame)
    hull = None if path is None or remove is not None else Hull.load_npz(path)
    if hull is not None and max_misses and hull.info.get("max_misses", 0) != max_misses:
        hull = None
    if hull is not None:
        tol = hull.info.get("tolerance_px")
        if (abs(hull.grid.voxel_size - voxel_size) > 1e-12 or tol is None
                or abs(float(tol) - tolerance_px) > 1e-12):
            raise HullcapError(f"{path}: carved with {hull.grid.voxel_size} m voxels and {tol} px tolerance, "
                               f"this run needs {voxel_size} m and {tolerance_px} px")
        return hull
    return carve_frame(tk, frame, voxel_size=voxel_size, tolerance_px=tolerance_px, masks=masks, remove=remove,
                       **({"max_misses": max_misses} if max_misses else {}), **(carve_options or {}))

