"""Exports of a run: spreadsheet tables (:mod:`.tables`) and the animated glTF (:mod:`.gltf`);
:func:`export_run` (:mod:`.run`) writes both (``hullcap export``).

The BVH writer is :mod:`hullcap.export_bvh`; the HTML report is :mod:`hullcap.report`.
"""

from .gltf import SEGMENT_COLORS, top_weights, write_animation_glb, write_run_glb
from .run import export_run
from .tables import (
    read_csv_table,
    write_joints_csv,
    write_metrics_csv,
    write_run_tables,
)

__all__ = [
    "SEGMENT_COLORS",
    "export_run",
    "read_csv_table",
    "top_weights",
    "write_animation_glb",
    "write_joints_csv",
    "write_metrics_csv",
    "write_run_glb",
    "write_run_tables",
]
