"""``hullcap export``: a run folder's tables and animated glTF in one call."""

from __future__ import annotations

from pathlib import Path

__all__ = ["export_run"]


def export_run(run_dir, *, tables: bool = True, glb: bool = True, weights: str = "auto",
               max_morph_values: int | None = None, written=None) -> dict:
    """Write the exports of a run folder: ``joints.csv`` and ``metrics.csv``
    (:func:`~hullcap.export.tables.write_run_tables`), then ``animation.glb``
    (:func:`~hullcap.export.gltf.write_run_glb`).

    Parameters
    ----------
    run_dir : path
        A run folder (from ``hullcap run`` / ``hullcap track``).
    tables, glb : bool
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
    from .gltf import DEFAULT_MAX_MORPH_VALUES, write_run_glb
    from .tables import write_run_tables

    paths: list[Path] = []
    notes: list[str] = []

    def add(path) -> None:
        paths.append(path)
        if written is not None:
            written(path)

    if tables:
        for path in write_run_tables(run_dir):
            add(path)
    if glb:
        info = write_run_glb(run_dir, weights=weights, max_morph_values=max_morph_values or DEFAULT_MAX_MORPH_VALUES)
        add(info["path"])
        notes = list(info["notes"])
    return {"paths": paths, "notes": notes}
