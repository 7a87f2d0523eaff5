"""Spreadsheet copies of a run: ``joints.csv`` and ``metrics.csv`` (docs/outputs.md).

Both are plain comma-separated text with one header row and one row per frame, written
atomically (:func:`hullcap.io_utils.atomic_path`):

- ``joints.csv``: ``frame, <name>_x, <name>_y, <name>_z, …`` for the 20 named points of the
  skeleton spec, metres in the world frame (z up), 6 decimals (1 µm);
- ``metrics.csv``: ``frame`` and one column per per-frame quantity of the run's metrics
  (``per_frame_mpjpe_mm``, …, the per-segment distances of ``tracking.npz`` as
  ``segment_distance_m.<segment>``). Summary scalars stay in ``metrics.json``.

Missing values (NaN) are written as empty cells, which spreadsheets read as blanks.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import HullcapError
from ..io_utils import atomic_path

__all__ = [
    "per_frame_columns",
    "read_csv_table",
    "write_joints_csv",
    "write_metrics_csv",
    "write_run_tables",
]


def _cell(x: float, fmt: str) -> str:
    return "" if not np.isfinite(x) else fmt % x


def _frame_column(frames, n: int, what: str) -> list[int]:
    if frames is None:
        return list(range(n))
    fr = [int(f) for f in np.asarray(frames).reshape(-1)]
    if len(fr) != n:
        raise HullcapError(f"{what}: {len(fr)} frame numbers for {n} rows")
    return fr


def write_joints_csv(path, names: Sequence[str], positions: np.ndarray, frames=None) -> Path:
    """Write ``joints.csv``: one row per frame, columns ``frame, <name>_x, <name>_y, <name>_z``.

    names: P point names; positions: (F, P, 3) metres; frames: (F,) take frame numbers
    (None: 0 … F-1). Returns the path.
    """
    path = Path(path)
    names = [str(n) for n in names]
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim == 2 and pos.shape == (len(names), 3):
        pos = pos[None]
    if pos.ndim != 3 or pos.shape[1:] != (len(names), 3):
        raise HullcapError(f"{path}: positions of shape {pos.shape}, expected (frames, {len(names)}, 3)")
    fr = _frame_column(frames, pos.shape[0], str(path))
    header = ["frame"] + [f"{n}_{a}" for n in names for a in "xyz"]
    flat = pos.reshape(len(pos), -1)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for f, row in zip(fr, flat):
            w.writerow([f] + [_cell(x, "%.6f") for x in row])
    return path


def per_frame_columns(metrics: Mapping, n_frames: int | None = None) -> tuple[int, dict[str, np.ndarray]]:
    """The per-frame quantities of a metrics dict as named columns.

    A value is per-frame when it is a 1-D sequence/array of ``n_frames`` numbers (one column,
    its key), a 2-D array (``n_frames``, K) (columns ``key.0 … key.K-1``), or a mapping
    name → such a sequence (columns ``key.name``). ``n_frames`` defaults to ``metrics["frames"]``
    when that is an int or a list, else to the longest 1-D sequence. Scalars, strings and
    sequences of another length are left out. Returns ``(n_frames, {column: (n_frames,) float})``.
    """
    def as_array(v):
        if isinstance(v, (str, bytes, Mapping)):
            return None
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            return None
        return a if a.ndim in (1, 2) and a.size else None

    if n_frames is None:
        fr = metrics.get("frames")
        if isinstance(fr, (int, np.integer)) and not isinstance(fr, bool):
            n_frames = int(fr)
        elif fr is not None and as_array(fr) is not None and as_array(fr).ndim == 1:
            n_frames = len(as_array(fr))
        else:
            lengths = [len(a) for a in map(as_array, metrics.values()) if a is not None and a.ndim == 1]
            n_frames = max(lengths) if lengths else 0
    cols: dict[str, np.ndarray] = {}
    for key, v in metrics.items():
        if key == "frames":
            continue
        if isinstance(v, Mapping):
            for name, sub in v.items():
                a = as_array(sub)
                if a is not None and a.ndim == 1 and len(a) == n_frames:
                    cols[f"{key}.{name}"] = a
            continue
        a = as_array(v)
        if a is None or a.shape[0] != n_frames:
            continue
        if a.ndim == 1:
            cols[str(key)] = a
        else:
            for k in range(a.shape[1]):
                cols[f"{key}.{k}"] = a[:, k]
    return n_frames, cols


def write_metrics_csv(path, metrics: Mapping, frames=None) -> list[str]:
    """Write ``metrics.csv``: ``frame`` and the per-frame arrays of ``metrics`` as columns.

    metrics: a dict such as ``metrics.json`` (see :func:`per_frame_columns` for what counts as
    per-frame); frames: (F,) take frame numbers (None: ``metrics["frames"]`` when it is a list,
    else 0 … F-1). Numbers are written with 6 significant digits. Returns the column names
    written (``frame`` first).
    """
    path = Path(path)
    fr_list = None
    if frames is not None:
        fr_list = [int(f) for f in np.asarray(frames).reshape(-1)]
    elif isinstance(metrics.get("frames"), (list, tuple, np.ndarray)):
        fr_list = [int(f) for f in metrics["frames"]]
    n, cols = per_frame_columns(metrics, len(fr_list) if fr_list is not None else None)
    fr = _frame_column(fr_list, n, str(path))
    header = ["frame"] + list(cols)
    table = np.stack(list(cols.values()), axis=1) if cols else np.zeros((n, 0))
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for f, row in zip(fr, table):
            w.writerow([f] + [_cell(x, "%.6g") for x in row])
    return header


def read_csv_table(path) -> tuple[list[str], np.ndarray]:
    """Read a table written here: ``(header, values (rows, columns) float64)``; blanks are NaN."""
    path = Path(path)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise HullcapError(f"{path}: empty CSV file")
    header = rows[0]
    try:
        vals = np.array([[float(c) if c != "" else np.nan for c in r] for r in rows[1:]], dtype=np.float64)
    except ValueError as exc:
        raise HullcapError(f"{path}: non-numeric cell ({exc})") from exc
    return header, vals.reshape(len(rows) - 1, len(header))


def write_run_tables(run_dir) -> list[Path]:
    """Write ``joints.csv`` and ``metrics.csv`` of a run folder from what it holds.

    ``joints.csv`` from ``joints.npz`` (frame numbers from ``poses.npz`` / ``tracking.npz``);
    ``metrics.csv`` from ``metrics.json`` and the per-segment distances of ``tracking.npz``.
    A file whose sources are missing is not written.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    HullcapError
        ``run_dir`` is not a folder.
    """
    from ..runfolder import RunFolder

    run = Path(run_dir)
    if not run.is_dir():
        raise HullcapError(f"{run}: run folder does not exist")
    rf = RunFolder(run)
    frames = rf.frames()
    written = []
    if rf.has_joints():
        names, pos = rf.points()
        fr = frames if frames is not None and len(frames) == len(pos) else None
        written.append(write_joints_csv(rf.joints_csv_path, names, pos, fr))
    metrics = rf.metrics()
    if rf.has_tracking():
        from ..skeleton_spec import segment_names

        z = rf.tracking(optional=["segment_distance", "D"], numeric=["segment_distance", "D"])
        if "segment_distance" in z:
            sd = z["segment_distance"]
            segs = segment_names()
            if sd.ndim == 2 and sd.shape[1] == len(segs):
                metrics["segment_distance_m"] = {s: sd[:, i] for i, s in enumerate(segs)}
        if "D" in z:
            metrics["D"] = z["D"]
    if metrics:
        if frames is not None:
            metrics["frames"] = [int(f) for f in frames]
        write_metrics_csv(rf.metrics_csv_path, metrics)
        written.append(rf.metrics_csv_path)
    return written
