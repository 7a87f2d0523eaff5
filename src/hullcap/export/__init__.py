"""Exports of a run: spreadsheet tables (:mod:`.tables`), the animated glTF (:mod:`.gltf`) and
marker trajectories for biomechanics tools (:mod:`.markers`: TRC, C3D); :func:`export_run`
(:mod:`.run`) writes them (``hullcap export``).

The BVH writer is :mod:`hullcap.export_bvh`; the HTML report is :mod:`hullcap.report`.
"""

from .gltf import SEGMENT_COLORS, top_weights, write_animation_glb
from .gltf_run import write_run_glb
from .markers import write_c3d, write_run_markers, write_trc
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
    "write_c3d",
    "write_joints_csv",
    "write_metrics_csv",
    "write_run_glb",
    "write_run_markers",
    "write_run_tables",
    "write_trc",
]
