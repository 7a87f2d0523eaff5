"""Template mesh: surfaces from voxel occupancy, repair and checks, IO, 15-part segmentation."""

from .planes import BOUNDARY_ADJUST, SegmentGeometry
from .segment import (
    segment_by_bones,
    segment_by_planes,
    segment_geometry,
    segment_template,
)
from .smooth import decimate, taubin_smooth
from .surface import (
    face_areas,
    is_closed_manifold,
    largest_component,
    load_mesh,
    manifold_report,
    mesh_from_occupancy,
    mesh_volume,
    repair_mesh,
    save_mesh,
    vertex_areas,
    voxelize_mesh,
)
from .topology import edge_graph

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
