"""Marker trajectories of a run for biomechanics tools: ``joints.trc`` and ``joints.c3d``.

The 20 named points of ``joints.npz`` become 20 markers, one sample per take frame at the
take's rate (docs/outputs.md):

- ``joints.trc``: OpenSim's / Pose2Sim's tab-separated marker file, metres, in OpenSim's lab
  frame (Y up) as Pose2Sim writes it from a z-up calibration (its ``zup2yup``):
  ``(X, Y, Z)_trc = (y, z, x)`` of hullcap's z-up world, a cyclic permutation that keeps the
  frame right-handed and puts up on +Y (OpenSim expects gravity along -Y), so a hullcap TRC
  and a Pose2Sim TRC of the same rig share their axes;
- ``joints.c3d``: the binary C3D format through ``ezc3d`` (the maintained C3D library of
  biomechanics; C3D's parameter sections are error-prone to write by hand), millimetres
  (``POINT:UNITS`` "mm", C3D's usual unit) in hullcap's own z-up world, since C3D readers take
  the axes from the file.

Both sample uniformly from the run's first frame to its last: a take frame the run does not hold
(a run of chosen frames) and a missing value (NaN) are a gap, blank cells in the TRC and a
residual of -1 (C3D's "invalid point") in the C3D. Both are written atomically
(:func:`hullcap.io_utils.atomic_path`).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import HullcapError, HullcapWarning
from ..io_utils import atomic_path
from ..runfolder import DEFAULT_FPS

__all__ = [
    "MAX_GAP_FRAMES",
    "TRC_FROM_WORLD",
    "marker_samples",
    "write_c3d",
    "write_run_markers",
    "write_trc",
]


#: the most gap samples a run of chosen frames may add between its first and last frame: a
#: frame list far sparser than this is a mistake, not a recording to fill with blanks
MAX_GAP_FRAMES = 100_000

#: (3, 3): ``p_trc = TRC_FROM_WORLD @ p_world``; OpenSim's Y-up frame from hullcap's z-up one
TRC_FROM_WORLD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _checked_fps(fps, where: str) -> float:
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not np.isfinite(fps) or not fps > 0:
        raise HullcapError(f"{where}: frame rate must be a positive number, got {fps!r}")
    return float(fps)


def marker_samples(positions, frames=None, where: str = "joints") -> tuple[np.ndarray, np.ndarray]:
    """The uniform samples of a marker file from a run's points.

    positions: (F, P, 3); frames: (F,) strictly increasing take frame numbers (None: 0 … F-1).
    Returns ``(frames (N,), positions (N, P, 3))`` with N = last - first + 1: every take frame
    from the first to the last, NaN where the run has none. HullcapError (naming ``where``) when
    there is no frame, the frames are not strictly increasing or the gaps exceed
    :data:`MAX_GAP_FRAMES`.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise HullcapError(f"{where}: positions of shape {pos.shape}, expected (frames, markers, 3)")
    if len(pos) == 0:
        raise HullcapError(f"{where}: no frames to write (track at least one frame first)")
    fr = np.arange(len(pos), dtype=np.int64) if frames is None else np.asarray(frames).reshape(-1)
    if len(fr) != len(pos) or not np.all(np.isfinite(fr)) or not np.all(fr == np.round(fr)):
        raise HullcapError(f"{where}: {len(fr)} frame numbers for {len(pos)} frames of points, or not integers")
    fr = fr.astype(np.int64)
    if np.any(np.diff(fr) <= 0):
        raise HullcapError(f"{where}: frame numbers are not strictly increasing; re-run the tracking")
    n = int(fr[-1] - fr[0]) + 1
    if n - len(fr) > MAX_GAP_FRAMES:
        raise HullcapError(f"{where}: frames {fr[0]} … {fr[-1]} leave {n - len(fr)} frames untracked, more than "
                           f"{MAX_GAP_FRAMES}: export a run of consecutive frames")
    out = np.full((n, pos.shape[1], 3), np.nan)
    out[fr - fr[0]] = pos
    return np.arange(fr[0], fr[-1] + 1, dtype=np.int64), out


def _cell(x: float) -> str:
    return "%.6f" % x if np.isfinite(x) else ""


def write_trc(path, names, positions, fps: float, frames=None) -> Path:
    """Write a TRC marker file as OpenSim and Pose2Sim read it.

    names: P marker names; positions: (F, P, 3) metres in hullcap's z-up world (written in
    OpenSim's Y-up frame, :data:`TRC_FROM_WORLD`); fps: the take's frames per second; frames:
    (F,) take frame numbers (None: 0 … F-1; gaps become blank rows, :func:`marker_samples`).
    Rows are ``Frame#`` (1-based from the first frame), ``Time`` (s from the first frame) and
    ``X Y Z`` per marker, 6 decimals. Returns the path.
    """
    path = Path(path)
    names = [str(n) for n in names]
    rate = _checked_fps(fps, str(path))
    fr, pos = marker_samples(positions, frames, str(path))
    if pos.shape[1] != len(names) or any("\t" in n or "\n" in n or not n for n in names):
        raise HullcapError(f"{path}: {len(names)} marker names for {pos.shape[1]} markers, or a name that is "
                           "empty or holds a tab or line break")
    pos = pos @ TRC_FROM_WORLD.T
    n, m = len(fr), len(names)
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
             f"{rate:.10g}\t{rate:.10g}\t{n}\t{m}\tm\t{rate:.10g}\t1\t{n}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, m + 1)),
             ""]
    for i, row in enumerate(pos.reshape(n, -1)):
        lines.append(f"{i + 1}\t{(fr[i] - fr[0]) / rate:.6f}\t" + "\t".join(_cell(x) for x in row))
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def write_c3d(path, names, positions, fps: float, frames=None) -> Path:
    """Write a C3D file of marker trajectories (``ezc3d``).

    names: P marker labels (``POINT:LABELS``); positions: (F, P, 3) metres in hullcap's z-up
    world, written in millimetres on the same axes (``POINT:UNITS`` "mm"); fps: ``POINT:RATE``;
    frames: (F,) take frame numbers (None: 0 … F-1; gaps and NaN become residual -1,
    :func:`marker_samples`). Returns the path.
    """
    import ezc3d

    path = Path(path)
    names = [str(n) for n in names]
    rate = _checked_fps(fps, str(path))
    _, pos = marker_samples(positions, frames, str(path))
    if pos.shape[1] != len(names) or any(not n for n in names):
        raise HullcapError(f"{path}: {len(names)} marker names for {pos.shape[1]} markers, or an empty name")
    pts = np.ones((4, pos.shape[1], len(pos)))
    pts[:3] = np.transpose(pos * 1000.0, (2, 1, 0))  # (3, P, N) mm
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["data"]["points"] = pts
    with atomic_path(path) as tmp:
        c.write(str(tmp))
    return path


def write_run_markers(run_dir, fps: float | None = None, *, trc: bool = True, c3d: bool = True) -> list[Path]:
    """``joints.trc`` and ``joints.c3d`` of a run folder from its ``joints.npz``.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    fps : float, optional
        The take's frames per second (None: the run's take's, :meth:`RunFolder.take_fps`; else
        :data:`hullcap.runfolder.DEFAULT_FPS` with a HullcapWarning).
    trc, c3d : bool
        Which files to write.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    HullcapError
        The folder or its ``joints.npz`` is missing or unreadable, or the frame rate is not a
        positive number.
    """
    from ..runfolder import RunFolder

    rf = RunFolder(run_dir)
    if not rf.root.is_dir():
        raise HullcapError(f"{rf.root}: run folder does not exist")
    jp = rf.joints_path()
    if not jp.is_file():
        raise HullcapError(f"{jp}: missing (run hullcap track first)")
    names, pos = rf.points()
    if fps is None:
        fps = rf.take_fps()
    if fps is None:
        warnings.warn(f"{rf.root}: the take's frame rate is unknown (no take.json through run.json): joints.trc "
                      f"and joints.c3d are written at {DEFAULT_FPS:g} frames/s", HullcapWarning, stacklevel=2)
        fps = DEFAULT_FPS
    frames = rf.frames()
    frames = frames if frames is not None and len(frames) == len(pos) else None
    written = []
    if trc:
        written.append(write_trc(rf.trc_path, names, pos, fps, frames))
    if c3d:
        written.append(write_c3d(rf.c3d_path, names, pos, fps, frames))
    return written
