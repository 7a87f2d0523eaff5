"""``hullcap export``: a run folder's tables, animated glTF and marker files in one call."""

from __future__ import annotations

from pathlib import Path

__all__ = ["export_run"]


def export_run(run_dir, *, tables: bool = True, glb: bool = True, trc: bool = True, c3d: bool = True,
               weights: str = "auto", max_morph_values: int | None = None, written=None) -> dict:
    """Write the exports of a run folder: ``joints.csv`` and ``metrics.csv``
    (:func:`~hullcap.export.tables.write_run_tables`), ``joints.trc`` and ``joints.c3d``
    (:func:`~hullcap.export.markers.write_run_markers`), then ``animation.glb``
    (:func:`~hullcap.export.gltf_run.write_run_glb`). The marker files need ``joints.npz``: when
    they are asked for and it is missing, nothing is written.

    Parameters
    ----------
    run_dir : path
        A run folder (from ``hullcap run`` / ``hullcap track``).
    tables, glb, trc, c3d : bool
        Which exports to write.
    weights : {"auto", "rigid"}
        The glTF's skin weights (see ``write_run_glb``).
    max_morph_values : int, optional
        Per-frame surfaces become morph targets only when frames x vertices is at most this
        (None: :data:`~hullcap.export.gltf.DEFAULT_MAX_MORPH_VALUES`).
    written : callable, optional
        Called with each file's path once it is written.

    Returns
    -------
    dict
        ``paths``: the files written, in order; ``notes``: the glTF writer's notes.
    """
    from .gltf import DEFAULT_MAX_MORPH_VALUES
    from .gltf_run import write_run_glb
    from .markers import write_run_markers
    from .tables import write_run_tables

    paths: list[Path] = []
    notes: list[str] = []

    def add(path) -> None:
        paths.append(path)
        if written is not None:
            written(path)

    if trc or c3d:
        _require_joints(run_dir)
    if tables:
        for path in write_run_tables(run_dir):
            add(path)
    if trc or c3d:
        for path in write_run_markers(run_dir, trc=trc, c3d=c3d):
            add(path)
    if glb:
        info = write_run_glb(run_dir, weights=weights, max_morph_values=max_morph_values or DEFAULT_MAX_MORPH_VALUES)
        for path in info["paths"]:  # animation.glb, then its parts when the take was split
            add(path)
        notes = list(info["notes"])
    return {"paths": paths, "notes": notes}


def _require_joints(run_dir) -> None:
    """HullcapError naming the run folder or its ``joints.npz`` when either is missing."""
    from ..errors import HullcapError
    from ..runfolder import RunFolder

    rf = RunFolder(run_dir)
    if not rf.root.is_dir():
        raise HullcapError(f"{rf.root}: run folder does not exist")
    if not rf.has_joints():
        raise HullcapError(f"{rf.joints_path()}: missing, and joints.trc / joints.c3d are made from it "
                           "(run hullcap track first)")
