"""Template mesh: surfaces from voxel occupancy, repair and checks, IO, 15-part segmentation."""

from .segment import (
    BOUNDARY_ADJUST,
    SegmentGeometry,
    segment_by_bones,
    segment_by_planes,
    segment_geometry,
    segment_template,
)
from .surface import (
    decimate,
    edge_graph,
    face_areas,
    is_closed_manifold,
    largest_component,
    load_mesh,
    manifold_report,
    mesh_from_occupancy,
    mesh_volume,
    repair_mesh,
    save_mesh,
    taubin_smooth,
    vertex_areas,
    voxelize_mesh,
)

__all__ = [
    "BOUNDARY_ADJUST",
    "SegmentGeometry",
    "decimate",
    "edge_graph",
    "face_areas",
    "is_closed_manifold",
    "largest_component",
    "load_mesh",
    "manifold_report",
    "mesh_from_occupancy",
    "mesh_volume",
    "repair_mesh",
    "save_mesh",
    "segment_by_bones",
    "segment_by_planes",
    "segment_geometry",
    "segment_template",
    "taubin_smooth",
    "vertex_areas",
    "voxelize_mesh",
]
