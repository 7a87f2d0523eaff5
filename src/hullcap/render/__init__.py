"""Rasterization of triangle meshes into calibrated cameras: silhouettes and triangle-id/depth buffers.

Coverage rule (the same everywhere, numba kernels and numpy reference):

- projected vertices are snapped to a fixed-point grid of 1/256 pixel (:data:`SUBPIXEL_BITS`), so the
  edge functions are exact 64-bit integers;
- pixel ``(i, j)`` (``mask[j, i]``) is covered by a triangle iff its centre ``(u, v) = (i, j)`` lies
  strictly inside the projected triangle, or on a *top* or *left* edge (the Direct3D / OpenGL rule,
  with v pointing down). Two triangles sharing an edge therefore never both cover a pixel centre on
  that edge, and never both miss it: a closed mesh has no pinholes and an edge-to-edge tiling covers
  each pixel exactly once. Both orientations of a triangle are drawn, unless a silhouette call
  says the mesh is ``closed`` (then only faces turned to the camera: same mask, about half the work).

Projection: vertices go through the camera's OpenCV distortion and the edges *between projected
vertices* are rasterized as straight lines. A distorted straight 3D edge is a curve; the error is
about ``|curvature| * length**2 / 8`` and vanishes for small triangles (a 2 cm edge 3 m from a
f = 1000 px camera with k1 = -0.3 bows by under 0.005 px near the image corner). The distortion polynomial folds back for
large radii; beyond the radius where the radial map stops increasing (and beyond
:data:`DISTORTION_RADIUS_CAP`), the model is extended linearly along each ray
(:func:`project_vertices`), so points far outside the field of view cannot fold back into the
image. Inside that radius it is exactly :meth:`hullcap.cameras.Camera.project`.

Near plane: triangles are clipped in camera space against ``z = near`` (Sutherland–Hodgman; a vertex
with ``z >= near`` is in front), projected, then clipped in the image against a guard band of
``±2**20`` px so that the fixed-point arithmetic cannot overflow; the clipped polygon is fanned into
triangles. Clip points on an edge shared by two faces are computed from the edge's endpoints in a
canonical order, so clipped neighbours stay watertight. Fully hidden triangles (behind the near
plane, off the image, zero area) are dropped.

Depth is perspective-correct: ``1/z`` is interpolated linearly in the image (exact for a pinhole
camera, and as approximate as the straight edges under distortion) and z-tested as float32; the
nearest triangle wins, a tie goes to the one drawn first (face order; clipped faces after the
rest). Barycentrics are perspective-correct, with respect to ``faces[tri]``, also for clipped
triangles.

Parallelism: the kernels run over (camera, band) tasks; a band is an interleaved set of 8-row blocks,
so each output pixel is written by one thread (deterministic z-buffer, no atomics); results do not
depend on the thread count. Jobs of a few milliseconds (one camera, a small mesh) run on fewer
threads, since a parallel region costs more than that when another process holds a core. All
kernels release the GIL, so calls from several Python threads overlap.

Modules: :mod:`.project` (distortion and projection), :mod:`.triangles` (fixed-point setup,
near-plane and guard-band clipping), :mod:`.raster` (the raster kernels), :mod:`.api` (the entry
points), :mod:`.reference` (the numpy twins).
"""

from .project import DISTORTION_RADIUS_CAP, SUBPIXEL_BITS, distortion_fold_radius, project_vertices
from .api import render_ids, render_ids_many, render_silhouette, render_silhouettes
from .reference import render_ids_reference, render_silhouette_reference

__all__ = [
    "DISTORTION_RADIUS_CAP",
    "SUBPIXEL_BITS",
    "distortion_fold_radius",
    "project_vertices",
    "render_ids",
    "render_ids_many",
    "render_ids_reference",
    "render_silhouette",
    "render_silhouette_reference",
    "render_silhouettes",
]
