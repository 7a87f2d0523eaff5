"""Closed manifold surfaces from voxel occupancy, and the mesh utilities the template needs.

Conventions: vertices are ``(V, 3) float64`` in metres (world frame, z up), faces are
``(F, 3) int32`` vertex indices, counter-clockwise seen from outside (outward normals, positive
signed volume). A voxel grid is ``occ (X, Y, Z) bool`` with the centre of voxel ``ijk`` at
``origin + (ijk + 0.5) * voxel_size``.

"Closed manifold" here means (see :func:`manifold_report`): no face repeats a vertex or has
(near) zero area, no two faces use the same three vertices, every undirected edge belongs to
exactly two faces which traverse it in opposite directions (consistent orientation), the faces
around every vertex form a single fan (no pinched vertices), all faces form one connected
component, and (when vertices are given) the signed volume is positive (outward orientation).

Connectivity helpers are in :mod:`.topology`, smoothing and decimation in :mod:`.smooth`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..errors import HullcapError
from ..io_utils import atomic_path
from .smooth import decimate, taubin_smooth
from .topology import corner_fans, edge_keys, face_components, half_edges

__all__ = [
    "mesh_from_occupancy",
    "voxelize_mesh",
    "repair_mesh",
    "largest_component",
    "manifold_report",
    "is_closed_manifold",
    "mesh_volume",
    "face_areas",
    "vertex_areas",
    "load_mesh",
    "save_mesh",
]


# Faces whose area is below this fraction of the mean squared edge length count as degenerate.
_DEGENERATE_REL_AREA = 1e-8


# --------------------------------------------------------------------------------------------
# basic measures
# --------------------------------------------------------------------------------------------

def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area of each face, ``(F,)`` in m²."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return 0.5 * np.linalg.norm(cr, axis=1)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Barycentric vertex area, ``(V,)`` in m²: a third of the area of each adjacent face."""
    a = face_areas(vertices, faces) / 3.0
    f = np.asarray(faces)
    return np.bincount(f.ravel(), weights=np.repeat(a, 3), minlength=len(vertices))


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume in m³ (positive for a closed, outward-oriented mesh)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    # Shift to the centroid so the sum of tetrahedra does not lose precision far from the origin.
    c = v.mean(axis=0) if len(v) else np.zeros(3)
    a, b, d = v[f[:, 0]] - c, v[f[:, 1]] - c, v[f[:, 2]] - c
    return float(np.einsum("ij,ij->i", a, np.cross(b, d)).sum() / 6.0)


def manifold_report(faces: np.ndarray, vertices: np.ndarray | None = None) -> dict:
    """Counts of every way ``faces`` fails to be a closed, oriented, connected 2-manifold.

    Returns a dict of ints: ``index_degenerate`` (faces repeating a vertex), ``area_degenerate``
    (near-zero area; only with ``vertices``), ``duplicate_faces``, ``boundary_edges`` (one face),
    ``nonmanifold_edges`` (three or more faces), ``misoriented_edges`` (two faces traversing the
    edge the same way), ``pinched_vertices`` (vertices whose faces form several fans),
    ``components`` (edge-connected face components), ``euler`` (V - E + F over referenced
    vertices) and, with ``vertices``, ``inward`` (1 when the signed volume is not positive).
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    rep: dict = {}
    if len(f) == 0:
        return {"index_degenerate": 0, "area_degenerate": 0, "duplicate_faces": 0,
                "boundary_edges": 0, "nonmanifold_edges": 0, "misoriented_edges": 0,
                "pinched_vertices": 0, "components": 0, "euler": 0, "inward": 1, "faces": 0}
    n = int(f.max()) + 1 if vertices is None else len(vertices)
    rep["faces"] = len(f)
    rep["index_degenerate"] = int(np.sum((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2])
                                         | (f[:, 2] == f[:, 0])))
    if vertices is not None:
        v = np.asarray(vertices, dtype=np.float64)
        area = face_areas(v, f)
        e2 = np.mean(np.sum((v[f[:, 1]] - v[f[:, 0]]) ** 2, axis=1))
        rep["area_degenerate"] = int(np.sum(area < _DEGENERATE_REL_AREA * max(e2, 1e-300)))
    else:
        rep["area_degenerate"] = 0
    fs = np.sort(f, axis=1)
    _, cnt = np.unique(fs, axis=0, return_counts=True)
    rep["duplicate_faces"] = int(np.sum(cnt[cnt > 1]))

    he, face, corner = half_edges(f)
    key = edge_keys(he, n)
    uk, inv, ecount = np.unique(key, return_inverse=True, return_counts=True)
    rep["boundary_edges"] = int(np.sum(ecount == 1))
    rep["nonmanifold_edges"] = int(np.sum(ecount > 2))
    # On an edge with two faces, orientation is consistent iff the two half-edges differ.
    fwd = he[:, 0] < he[:, 1]
    nfwd = np.bincount(inv, weights=fwd.astype(np.float64), minlength=len(uk))
    two = ecount == 2
    rep["misoriented_edges"] = int(np.sum(two & (nfwd != 1)))

    rep["pinched_vertices"] = _count_pinched(f, n)
    ncomp, _ = face_components(f, n)
    rep["components"] = int(ncomp)
    used = np.unique(f)
    rep["euler"] = int(len(used) - len(uk) + len(f))
    if vertices is not None:
        rep["inward"] = int(mesh_volume(vertices, f) <= 0.0)
    return rep


def _count_pinched(faces: np.ndarray, n: int) -> int:
    nfan, lab = corner_fans(faces, n)
    corner_vertex = np.asarray(faces, dtype=np.int64).T.ravel()
    # number of distinct fans per vertex
    pairs = np.unique(np.stack([corner_vertex, lab], 1), axis=0)
    per_v = np.bincount(pairs[:, 0], minlength=n)
    return int(np.sum(per_v > 1))


def is_closed_manifold(faces: np.ndarray, vertices: np.ndarray | None = None) -> bool:
    """True when ``faces`` form one closed, consistently oriented, pinch-free 2-manifold.

    With ``vertices`` it also requires no near-zero-area face and outward orientation
    (positive signed volume). See :func:`manifold_report` for the individual counts.
    """
    r = manifold_report(faces, vertices)
    if r["faces"] == 0:
        return False
    bad = ("index_degenerate", "area_degenerate", "duplicate_faces", "boundary_edges",
           "nonmanifold_edges", "misoriented_edges", "pinched_vertices")
    if any(r[k] for k in bad) or r["components"] != 1:
        return False
    return not r.get("inward", 0)


# --------------------------------------------------------------------------------------------
# cleaning and repair
# --------------------------------------------------------------------------------------------

def _compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices and renumber faces."""
    used = np.unique(faces)
    remap = np.full(len(vertices), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces].astype(np.int32)


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the edge-connected face component with the largest area; drop unused vertices."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return v[:0], f.astype(np.int32)
    ncomp, lab = face_components(f, len(v))
    if ncomp > 1:
        area = np.bincount(lab, weights=face_areas(v, f), minlength=ncomp)
        f = f[lab == int(np.argmax(area))]
    return _compact(v, f)


def _merge_close_vertices(v: np.ndarray, f: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    q = np.round(v / tol).astype(np.int64)
    _, first, inv = np.unique(q, axis=0, return_index=True, return_inverse=True)
    return v[first], inv.ravel()[f]


def _collapse_needles(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Collapse the shortest edge of each zero-area face (collinear slivers) into one vertex."""
    area = face_areas(v, f)
    e2 = np.mean(np.sum((v[f[:, 1]] - v[f[:, 0]]) ** 2, axis=1))
    bad = np.flatnonzero(area < _DEGENERATE_REL_AREA * e2)
    if len(bad) == 0:
        return f
    parent = np.arange(len(v))
    for fi in bad:
        tri = f[fi]
        lens = [np.sum((v[tri[(k + 1) % 3]] - v[tri[k]]) ** 2) for k in range(3)]
        k = int(np.argmin(lens))
        a, b = tri[k], tri[(k + 1) % 3]
        ra, rb = a, b
        while parent[ra] != ra:
            ra = parent[ra]
        while parent[rb] != rb:
            rb = parent[rb]
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    # resolve chains
    for _ in range(64):
        nxt = parent[parent]
        if np.array_equal(nxt, parent):
            break
        parent = nxt
    return parent[f]


def _drop_bad_faces(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    # Faces using the same three vertices are fins or copies: drop all of them.
    _, inv, cnt = np.unique(np.sort(f, axis=1), axis=0, return_inverse=True, return_counts=True)
    f = f[cnt[inv.ravel()] == 1]
    # Edges with three or more faces cannot be fixed locally: remove their faces, fill later.
    he, face, _ = half_edges(f)
    key = edge_keys(he, len(v))
    uk, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    badf = np.unique(face[cnt[inv] > 2])
    if len(badf):
        keep = np.ones(len(f), dtype=bool)
        keep[badf] = False
        f = f[keep]
    return f


def _split_pinched(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give each fan of a pinched vertex its own copy of the vertex."""
    nfan, lab = corner_fans(f, len(v))
    corner_vertex = f.T.ravel()
    pos = np.zeros((nfan, 3))
    pos[lab] = v[corner_vertex]
    nf = len(f)
    newf = lab.reshape(3, nf).T
    return pos, newf.astype(np.int64)


def _orient_consistently(f: np.ndarray, n: int) -> np.ndarray:
    """Flip faces so that every two-face edge is traversed in opposite directions.

    Uses the orientation double cover: nodes ``face+`` and ``face-``; faces that traverse a
    shared edge the same way link ``f+`` with ``g-``, otherwise ``f+`` with ``g+``. Within each
    component of faces, the faces whose ``-`` node joins the first face's ``+`` node are flipped.
    """
    nf = len(f)
    he, face, _ = half_edges(f)
    key = edge_keys(he, n)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    uk, start, cnt = np.unique(ks, return_index=True, return_counts=True)
    pair = start[cnt == 2]
    i0, i1 = order[pair], order[pair + 1]
    f0, f1 = face[i0], face[i1]
    samedir = he[i0, 0] == he[i1, 0]
    a = np.concatenate([f0, f0 + nf])
    b = np.concatenate([np.where(samedir, f1 + nf, f1), np.where(samedir, f1, f1 + nf)])
    g = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(2 * nf, 2 * nf))
    _, lab = connected_components(g, directed=False)
    # For each face component, the reference orientation is the one of its lowest face index.
    _, fl = face_components(f, n)
    ref_face = np.full(fl.max() + 1, nf, dtype=np.int64)
    np.minimum.at(ref_face, fl, np.arange(nf))
    ref_lab = lab[ref_face[fl]]
    flip = lab[np.arange(nf) + nf] == ref_lab
    out = f.copy()
    out[flip] = out[flip][:, ::-1]
    return out


def _boundary_loops(f: np.ndarray) -> list[list[int]]:
    """Loops of boundary half-edges (on a pinch-free, consistently oriented mesh)."""
    he, _, _ = half_edges(f)
    n = int(f.max()) + 1
    fwd = edge_keys(he, n)
    uk, cnt = np.unique(fwd, return_counts=True)
    single = np.isin(fwd, uk[cnt == 1])
    bhe = he[single]
    # A boundary loop runs opposite to the faces' half-edges: reverse them to walk the hole.
    nxt = {}
    for a, b in bhe:
        nxt.setdefault(int(b), []).append(int(a))
    loops, seen = [], set()
    for s in list(nxt.keys()):
        if s in seen:
            continue
        loop, cur = [], s
        while cur not in seen and cur in nxt and nxt[cur]:
            seen.add(cur)
            loop.append(cur)
            cur = nxt[cur].pop()
        if len(loop) >= 3 and cur == s:
            loops.append(loop)
    return loops


def _fill_holes(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Close every boundary loop with a fan around a new vertex at the loop's centroid."""
    loops = _boundary_loops(f)
    if not loops:
        return v, f
    newv, newf = [v], [f]
    nv = len(v)
    for loop in loops:
        c = v[loop].mean(axis=0)
        idx = np.asarray(loop, dtype=np.int64)
        if len(idx) == 3:
            newf.append(idx[None, :])
            continue
        ring = np.stack([idx, np.roll(idx, -1), np.full(len(idx), nv)], axis=1)
        newv.append(c[None, :])
        newf.append(ring)
        nv += 1
    return np.concatenate(newv), np.concatenate(newf)


def repair_mesh(vertices: np.ndarray, faces: np.ndarray, *, max_rounds: int = 6
                ) -> tuple[np.ndarray, np.ndarray]:
    """Make a triangle soup from marching cubes / decimation a closed, outward manifold.

    Steps, repeated until :func:`is_closed_manifold` holds (at most ``max_rounds``): merge
    coincident vertices, collapse zero-area slivers, drop faces that repeat a vertex, duplicate
    faces and faces on edges with three or more faces, keep the largest component, split pinched
    vertices, close boundary loops with fans, orient consistently and outward.
    Returns ``(vertices (V, 3) float64, faces (F, 3) int32)``; raises :class:`HullcapError`
    if nothing closed is left.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0 or len(v) == 0:
        raise HullcapError("cannot repair an empty mesh")
    span = float(np.ptp(v, axis=0).max()) or 1.0
    v, f = _merge_close_vertices(v, f, span * 1e-9)
    for _ in range(max_rounds):
        f = _collapse_needles(v, f)
        f = _drop_bad_faces(v, f)
        if len(f) == 0:
            break
        v, f = largest_component(v, f)
        f = f.astype(np.int64)
        v, f = _split_pinched(v, f)
        f = _orient_consistently(f, len(v))
        v, f = _fill_holes(v, f)
        f = _orient_consistently(f, len(v))
        if mesh_volume(v, f) < 0:
            f = f[:, ::-1]
        v, f = _compact(v, f)
        if is_closed_manifold(f, v):
            return np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int32)
        f = f.astype(np.int64)
    raise HullcapError("mesh repair failed: the surface could not be made a closed manifold")


def mesh_from_occupancy(occ: np.ndarray, origin, voxel_size: float, *,
                        target_vertices: int | None = 15000, smooth_iterations: int = 10,
                        blur_sigma: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Closed manifold surface of a voxel occupancy.

    occ: ``(X, Y, Z) bool``; origin: ``(3,)`` world position of the grid's min corner (m);
    voxel_size: edge of a voxel (m). The occupancy is padded, blurred with a Gaussian of
    ``blur_sigma`` voxels (0 disables; a light blur removes marching-cubes ambiguities and
    one-voxel noise without moving flat walls), cut by marching cubes at 0.5, moved to world
    coordinates (voxel centres at ``origin + (ijk + 0.5) * voxel_size``), reduced to its largest
    component, Taubin-smoothed (``smooth_iterations``), decimated to about ``target_vertices``
    (None keeps all) and repaired into a closed outward manifold.

    Returns ``(vertices (V, 3) float64 in m, faces (F, 3) int32)``. Raises
    :class:`HullcapError` for an empty or ill-shaped occupancy.
    """
    from skimage.measure import marching_cubes

    occ = np.asarray(occ)
    if occ.ndim != 3:
        raise HullcapError(f"occupancy must be a 3D array, got shape {occ.shape}")
    occ = occ.astype(bool)
    if not occ.any():
        raise HullcapError("occupancy is empty: no surface to extract")
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    vs = float(voxel_size)
    if not vs > 0:
        raise HullcapError(f"voxel_size must be positive, got {voxel_size}")
    # Crop to the occupied box (plus a margin for the blur) so the work scales with the body.
    nz = np.argwhere(occ)
    lo, hi = nz.min(axis=0), nz.max(axis=0) + 1
    pad = 2 + int(np.ceil(3 * blur_sigma))
    vol = np.pad(occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]], pad).astype(np.float32)
    if blur_sigma > 0:
        vol = ndi.gaussian_filter(vol, blur_sigma, mode="constant")
    if vol.max() <= 0.5:
        raise HullcapError("occupancy too thin: nothing survives at level 0.5 after blurring "
                           f"(blur_sigma={blur_sigma}); lower blur_sigma")
    verts, faces, _, _ = marching_cubes(vol, level=0.5, gradient_direction="descent",
                                        allow_degenerate=False)
    verts = origin + (verts.astype(np.float64) + (lo - pad) + 0.5) * vs
    faces = faces.astype(np.int64)
    if mesh_volume(verts, faces) < 0:
        faces = faces[:, ::-1]
    v, f = repair_mesh(verts, faces)
    v = taubin_smooth(v, f, smooth_iterations)
    if target_vertices is not None and target_vertices < len(v):
        full_v, full_f = v, f
        try:
            v, f = repair_mesh(*decimate(full_v, full_f, int(target_vertices)))
        except HullcapError:
            # Rarely the decimator leaves an unrepairable tangle: decimate more gently.
            v, f = repair_mesh(*decimate(full_v, full_f, int(target_vertices), agg=3.0))
    return v, f


def voxelize_mesh(vertices: np.ndarray, faces: np.ndarray, voxel_size: float, *,
                  pad: int = 2, closing: int = 2, min_component: int = 27,
                  origin=None, shape=None) -> tuple[np.ndarray, np.ndarray]:
    """Solid voxelization of a (possibly slightly open) surface.

    The surface is sampled densely (spacing below a third of a voxel) to mark a shell of voxels;
    the shell is closed morphologically (``closing`` voxels, sealing holes up to about
    ``2 * closing`` voxels wide, e.g. eye sockets), the interior filled, and the closing undone
    by erosion restricted to the outside; shell voxels are then kept only when their centre lies
    inside the surface (the sign of the offset against the nearest sample's face normal).
    Enclosed empty voxels are filled and 6-connected pieces under ``min_component`` voxels
    dropped.

    vertices: ``(V, 3)`` m; faces: ``(F, 3)`` outward. Returns ``(occ (X, Y, Z) bool,
    origin (3,))``; pass ``origin`` and ``shape`` to voxelize into a given grid.
    """
    from pykdtree.kdtree import KDTree

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    vs = float(voxel_size)
    if origin is None:
        lo = v.min(axis=0) - (pad + closing) * vs
        hi = v.max(axis=0) + (pad + closing) * vs
        origin = lo
        shape = np.ceil((hi - lo) / vs).astype(int)
    origin = np.asarray(origin, dtype=np.float64)
    shape = tuple(int(s) for s in shape)

    # Dense surface samples: subdivide each face on a barycentric lattice fine enough for it.
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    longest = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                               np.linalg.norm(a - c, axis=1)]), axis=0)
    nsub = np.maximum(1, np.ceil(longest / (vs / 3.0)).astype(int))
    normals = np.cross(b - a, c - a)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    pts, nrm = [], []
    for n in np.unique(nsub):
        sel = np.flatnonzero(nsub == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        m = (i + j) <= n
        u, w = (i[m] / n), (j[m] / n)
        p = (a[sel, None, :] * (1 - u - w)[None, :, None] + b[sel, None, :] * u[None, :, None]
             + c[sel, None, :] * w[None, :, None])
        pts.append(p.reshape(-1, 3))
        nrm.append(np.repeat(normals[sel], len(u), axis=0))
    pts = np.concatenate(pts)
    nrm = np.concatenate(nrm)
    ijk = np.floor((pts - origin) / vs).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array(shape)), axis=1)
    shell = np.zeros(shape, dtype=bool)
    shell[tuple(ijk[ok].T)] = True

    st = ndi.generate_binary_structure(3, 1)
    closed = ndi.binary_dilation(shell, st, iterations=closing) if closing > 0 else shell
    solid = ndi.binary_fill_holes(closed)
    if closing > 0:
        # Undo the dilation only where it grew outwards: erode the solid, but never below the
        # interior that the undilated shell encloses.
        solid = ndi.binary_erosion(solid, st, iterations=closing, border_value=0) | shell
    inner = solid & ~shell
    # Shell voxels: inside iff the centre is behind the nearest surface sample.
    sidx = np.argwhere(shell)
    centres = origin + (sidx + 0.5) * vs
    tree = KDTree(pts)
    _, nn = tree.query(centres, k=1)
    nn = nn.astype(np.int64)
    inside = np.einsum("ij,ij->i", centres - pts[nn], nrm[nn]) < 0
    occ = inner
    occ[tuple(sidx[inside].T)] = True
    # The per-voxel sign test can leave enclosed empty voxels and loose specks of a few voxels
    # near thin parts; neither is part of a solid.
    occ = ndi.binary_fill_holes(occ)
    lab, n = ndi.label(occ)
    if n > 1:
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        occ = sizes[lab] >= min(min_component, sizes.max())
    return occ, origin


# --------------------------------------------------------------------------------------------
# IO
# --------------------------------------------------------------------------------------------

_MESH_SUFFIXES = {".ply", ".obj"}


def load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh from PLY or OBJ: ``(vertices (V, 3) float64, faces (F, 3) int32)``.

    Polygons are triangulated; vertices are kept as stored (no merging). Raises
    :class:`HullcapError` naming the file when it is missing, unreadable or has no faces.
    """
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in _MESH_SUFFIXES:
        raise HullcapError(f"{path}: unsupported mesh format {path.suffix!r} (use .ply or .obj)")
    if not path.is_file():
        raise HullcapError(f"{path}: mesh file not found")
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise HullcapError(f"{path}: cannot read mesh ({exc})") from exc
    v = np.asarray(getattr(m, "vertices", np.zeros((0, 3))), dtype=np.float64)
    f = np.asarray(getattr(m, "faces", np.zeros((0, 3))), dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or len(f) == 0:
        raise HullcapError(f"{path}: mesh has no triangles")
    if f.min() < 0 or f.max() >= len(v):
        raise HullcapError(f"{path}: face indices out of range")
    if not np.all(np.isfinite(v)):
        raise HullcapError(f"{path}: non-finite vertex coordinates")
    return v, f.astype(np.int32)


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh, atomically: binary PLY with float64 coordinates, or OBJ.

    vertices ``(V, 3)`` m, faces ``(F, 3)``; the format comes from the suffix (.ply / .obj).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in _MESH_SUFFIXES:
        raise HullcapError(f"{path}: unsupported mesh format {path.suffix!r} (use .ply or .obj)")
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise HullcapError(f"{path}: refusing to write an empty or ill-shaped mesh "
                           f"(vertices {v.shape}, faces {f.shape})")
    if f.min() < 0 or f.max() >= len(v):
        raise HullcapError(f"{path}: face indices out of range for {len(v)} vertices")
    with atomic_path(path) as tmp:
        if suffix == ".ply":
            # trimesh writes float32 coordinates; geometry stays float64 here.
            header = ("ply\nformat binary_little_endian 1.0\ncomment hullcap\n"
                      f"element vertex {len(v)}\nproperty double x\nproperty double y\n"
                      f"property double z\nelement face {len(f)}\n"
                      "property list uchar int vertex_indices\nend_header\n")
            rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
            rec["n"] = 3
            rec["i"] = f
            with open(tmp, "wb") as fh:
                fh.write(header.encode("ascii"))
                fh.write(np.ascontiguousarray(v, dtype="<f8").tobytes())
                fh.write(rec.tobytes())
        else:
            with open(tmp, "w") as fh:
                fh.write("# hullcap\n")
                np.savetxt(fh, v, fmt="v %.17g %.17g %.17g")
                np.savetxt(fh, f + 1, fmt="f %d %d %d")
