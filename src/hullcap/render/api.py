"""The rendering entry points: silhouettes and triangle-id/depth buffers of a mesh in calibrated cameras.

Checks the mesh, projects it, clips what needs clipping, and runs the raster kernels on as many
threads as the job is worth.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError
from ..threads import numba_threads
from .project import camera_arrays, project_kernel
from .raster import finish_kernel, raster_depth_kernel, raster_mask_kernel
from .triangles import clip_kernel


# =============================================================================== public API
def check_mesh(vertices, faces):
    """Vertices (V, 3) float64 and faces (F, 3) int64, both contiguous; HullcapError when malformed.

    Returns
    -------
    V : (V, 3) float64 world points in metres
    Fc : (F, 3) int64 vertex indices, each in ``[0, V)``
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise HullcapError(f"render: vertices must have shape (V, 3), got {V.shape}")
    if not np.all(np.isfinite(V)):
        raise HullcapError("render: vertices contain non-finite values")
    Fc = np.asarray(faces)
    if Fc.size == 0:
        Fc = Fc.reshape(0, 3)
    if Fc.ndim != 2 or Fc.shape[1] != 3 or not np.issubdtype(Fc.dtype, np.integer):
        raise HullcapError(f"render: faces must be an integer array of shape (F, 3), got {Fc.dtype} {Fc.shape}")
    Fc = np.ascontiguousarray(Fc, dtype=np.int64)
    if Fc.size and (Fc.min() < 0 or Fc.max() >= len(V)):
        raise HullcapError(f"render: face indices must lie in [0, {len(V)}), got [{Fc.min()}, {Fc.max()}]")
    return V, Fc


def check_near(near):
    """The near-plane distance in metres as a float; HullcapError unless finite and positive."""
    near = float(near)
    if not near > 0.0 or not np.isfinite(near):
        raise HullcapError(f"render: near must be a positive distance in metres, got {near}")
    return near


# Work (items) per thread below which a kernel runs on fewer threads: a parallel region costs
# milliseconds when another process holds a core, more than these few-millisecond jobs.
_PROJECT_PER_THREAD = 400_000  # vertices × cameras
_RASTER_PER_THREAD = 60_000  # faces × cameras
_FINISH_PER_THREAD = 2_000_000  # pixels


def _threads_for(work, per_thread):
    """Run numba kernels on ``min(all, work / per_thread)`` threads (at least one); yields the count."""
    return numba_threads(int(work // per_thread))


def _prepare(vertices, faces, cameras, near):
    V, Fc = check_mesh(vertices, faces)
    near = check_near(near)
    Rs, ts, Ks, ds, rmax2, sizes = camera_arrays(cameras)
    has_dist = np.array([cam.has_distortion for cam in cameras], dtype=np.bool_)
    C = len(cameras)
    offs = np.zeros(C + 1, dtype=np.int64)
    offs[1:] = np.cumsum(sizes[:, 0] * sizes[:, 1])
    with _threads_for(C * len(V), _PROJECT_PER_THREAD) as nt:
        nchunks = max(1, -(-2 * nt // C)) if nt > 1 else 1
        P, nbad = project_kernel(V, Rs, ts, Ks, ds, rmax2, has_dist, near, nchunks)
    clip_cams = nbad.reshape(C, nchunks).sum(axis=1) > 0
    extras = clip_kernel(V, Fc, P, clip_cams, Rs, ts, Ks, ds, rmax2, has_dist, sizes, near)
    return {"faces": Fc, "P": P, "sizes": sizes, "offs": offs, "extras": extras}


def _bands(nt, C):
    """Bands per camera: a task per thread at least; each band re-does the setup of every triangle."""
    return max(1, -(-nt // C)) if nt > 1 else 1


def render_silhouettes(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], *,
                       near: float = 0.01, closed: bool = False) -> list[np.ndarray]:
    """Silhouette masks of a triangle mesh in every camera.

    vertices: (V, 3) world points in metres; faces: (F, 3) vertex indices; cameras: C cameras;
    near: near-plane distance in metres (geometry closer than this to a camera is clipped away);
    closed: the mesh is closed with outward (counter-clockwise) faces and no camera is inside it or
    cuts it with its near plane: then only the faces turned towards a camera are drawn, which gives
    the same silhouette (a ray into a closed surface enters it through a front face; on a contour
    edge the front and back face agree under the tie rule) in about half the time.
    Returns C bool masks of shape (height, width) of each camera (views of one buffer).
    """
    cameras = list(cameras)
    if not cameras:
        return []
    p = _prepare(vertices, faces, cameras, near)
    eX, eY, ebb, _, _, eface, eoff = p["extras"]
    out = np.zeros(int(p["offs"][-1]), dtype=np.bool_)
    if len(p["faces"]):
        with _threads_for(len(cameras) * len(p["faces"]), _RASTER_PER_THREAD) as nt:
            raster_mask_kernel(p["faces"], p["P"], eX, eY, ebb, eoff, p["sizes"], p["offs"],
                                _bands(nt, len(cameras)), bool(closed) and not len(eface), out)
    o = p["offs"]
    return [out[o[c]:o[c + 1]].reshape(cam.height, cam.width) for c, cam in enumerate(cameras)]


def render_silhouette(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 0.01,
                      closed: bool = False) -> np.ndarray:
    """Silhouette mask (height, width) bool of a mesh (V, 3) / (F, 3) in one camera; see :func:`render_silhouettes`."""
    return render_silhouettes(vertices, faces, [camera], near=near, closed=closed)[0]


def render_ids_many(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], *, near: float = 0.01,
                    barycentric: bool = False) -> list[tuple[np.ndarray, ...]]:
    """Triangle-id and depth buffers in every camera; per camera the tuple of :func:`render_ids`."""
    cameras = list(cameras)
    if not cameras:
        return []
    p = _prepare(vertices, faces, cameras, near)
    eX, eY, ebb, eIZ, eBZ, eface, eoff = p["extras"]
    F = len(p["faces"])
    if F + len(eface) >= 2**31:
        raise HullcapError(f"render: {F} faces is too many for an int32 id buffer")
    n = int(p["offs"][-1])
    tri = np.full(n, -1, dtype=np.int32)
    depth = np.empty(n, dtype=np.float32)  # holds 1/z where tri >= 0 until finish_kernel
    bary = np.empty((n if barycentric else 0, 3), dtype=np.float32)
    if F:
        with _threads_for(len(cameras) * F, _RASTER_PER_THREAD) as nt:
            raster_depth_kernel(p["faces"], p["P"], eX, eY, ebb, eIZ, eoff, p["sizes"], p["offs"],
                                 _bands(nt, len(cameras)), depth, tri)
    with _threads_for(n * (4 if barycentric else 1), _FINISH_PER_THREAD):
        finish_kernel(p["faces"], p["P"], p["sizes"], p["offs"], eX, eY, eIZ, eBZ, eface,
                       bool(barycentric), tri, depth, bary)
    o = p["offs"]
    res = []
    for c, cam in enumerate(cameras):
        sh = (cam.height, cam.width)
        item = (tri[o[c]:o[c + 1]].reshape(sh), depth[o[c]:o[c + 1]].reshape(sh))
        if barycentric:
            item = item + (bary[o[c]:o[c + 1]].reshape(sh + (3,)),)
        res.append(item)
    return res


def render_ids(vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 0.01,
               barycentric: bool = False) -> tuple[np.ndarray, ...]:
    """Z-buffer of a mesh in one camera.

    vertices: (V, 3) metres; faces: (F, 3). Returns ``tri`` (H, W) int32, the face index seen at each
    pixel centre (-1 = empty), and ``depth`` (H, W) float32, its camera z in metres (inf = empty);
    with ``barycentric=True`` also ``bary`` (H, W, 3) float32, perspective-correct barycentric
    coordinates of the seen point with respect to ``faces[tri]`` (zeros where empty), so the
    3D point is ``bary @ vertices[faces[tri]]``.
    """
    return render_ids_many(vertices, faces, [camera], near=near, barycentric=barycentric)[0]
