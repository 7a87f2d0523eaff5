"""Rim correspondences: the mesh's contour vertices paired with the observed silhouette contours.

A rim vertex in a camera is a vertex on the contour generator (it has a face turned towards the
camera and one turned away) whose projection sits on the outline of the rendered silhouette
(1.5 px along its outward 2D normal is background, 0.5 px inwards is covered). Its outward 2D
normal is the image of its 3D normal. Along that normal, both ways up to ``max_distance_px``, the
observed silhouette's signed distance (:class:`ContourField`, bilinear) is sampled every
``step_px`` for the nearest inside→outside zero crossing whose slope is at least ``min_slope``
(the observed contour faces the same way); none found: no constraint. The per-camera work is
numba (:func:`_rim_kernel` over all cameras and :func:`_search_kernel`, serial, releasing the
GIL so that the surface stage's two frame threads run them side by side);
:func:`rim_reference` and :func:`search_reference` are the numpy twins the tests compare with.
These pairs are the constraints of eq. 11 (:mod:`hullcap.surface.deform`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit

from ..cameras import Camera, camera_arrays, project_point_nb
from ..errors import HullcapError
from ..render import render_silhouettes


__all__ = [
    "vertex_normals",
    "ContourField",
    "Rims",
    "rim_correspondences",
    "rims_all",
    "as_field",
    "bilinear_reference",
    "search_reference",
    "rim_reference",
]

def _face_normals(v, faces):
    return np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of an outward-oriented mesh."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = _face_normals(v, f)
    idx = f.ravel()
    n = np.empty_like(v)
    for k in range(3):
        n[:, k] = np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=len(v))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


# --------------------------------------------------------------------------------- contours
class ContourField:
    """Signed distance (px) to the contour of a silhouette mask, cropped around the mask.

    Negative inside, positive outside; the contour is the zero level, half-way between the
    centres of an inside and an outside pixel (Euclidean distance transforms of both sides,
    ``cv2.DIST_MASK_PRECISE``, shifted by half a pixel). Only a box around the mask (``margin``
    px) is kept: ``sdf (h, w) float32`` with pixel ``(x0, y0)`` at its corner. Sampling is
    bilinear with coordinates clamped to the box, so beyond it values are those of its edge:
    a silhouette cut by the image border has no contour there.
    """

    def __init__(self, mask: np.ndarray, margin: int = 24):
        m = np.asarray(mask, dtype=bool)
        if m.ndim != 2:
            raise HullcapError(f"silhouette mask must be 2D (height, width), got shape {m.shape}")
        self.shape = m.shape
        rows = np.flatnonzero(m.any(axis=1))
        cols = np.flatnonzero(m.any(axis=0))
        self.empty = len(rows) == 0
        if self.empty:
            self.x0 = self.y0 = 0
            self.sdf = np.full((1, 1), 1e6, dtype=np.float32)
            return
        H, W = m.shape
        y0, y1 = max(0, rows[0] - margin), min(H, rows[-1] + 1 + margin)
        x0, x1 = max(0, cols[0] - margin), min(W, cols[-1] + 1 + margin)
        crop = m[y0:y1, x0:x1].astype(np.uint8)
        d_in = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        d_out = cv2.distanceTransform(1 - crop, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        self.sdf = np.ascontiguousarray(np.where(crop > 0, 0.5 - d_in, d_out - 0.5), dtype=np.float32)
        self.x0, self.y0 = int(x0), int(y0)

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Bilinear signed distance (px) at pixel coordinates ``uv (..., 2)``; returns shape (...)."""
        uv = np.asarray(uv, dtype=np.float64)
        return bilinear_reference(self.sdf, uv[..., 0] - self.x0, uv[..., 1] - self.y0)


def bilinear_reference(img, x, y):
    """Bilinear interpolation of ``img (h, w)`` at float64 ``x, y`` (clamped to the image)."""
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    i = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    j = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    fx = x - i
    fy = y - j
    i1 = np.minimum(i + 1, w - 1)
    j1 = np.minimum(j + 1, h - 1)
    a = img[j, i].astype(np.float64)
    b = img[j, i1].astype(np.float64)
    c = img[j1, i].astype(np.float64)
    d = img[j1, i1].astype(np.float64)
    return (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy


@njit(cache=True, inline="always")
def _bilinear_nb(img, x, y):
    h, w = img.shape
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    i = min(int(np.floor(x)), max(w - 2, 0))
    j = min(int(np.floor(y)), max(h - 2, 0))
    fx = x - i
    fy = y - j
    i1 = min(i + 1, w - 1)
    j1 = min(j + 1, h - 1)
    a = np.float64(img[j, i])
    b = np.float64(img[j, i1])
    c = np.float64(img[j1, i])
    d = np.float64(img[j1, i1])
    return (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy


def _search_grid(max_d, step):
    """The search offsets (px): ``k × step`` for ``|k| ≤ floor(max_d / step)``, symmetric about 0."""
    m = int(np.floor(max_d / step + 1e-9))
    return step * np.arange(-m, m + 1)


def search_reference(uv, n2, sdf, x0, y0, max_d, step, min_slope):
    """Reference contour search: ``found (R,) bool`` and signed offsets ``(R,)`` px along n2."""
    s = _search_grid(max_d, step)
    x = uv[:, 0:1] + s[None, :] * n2[:, 0:1] - x0
    y = uv[:, 1:2] + s[None, :] * n2[:, 1:2] - y0
    d = bilinear_reference(sdf, x, y)
    a, b = d[:, :-1], d[:, 1:]
    cross = (a <= 0) & (b > 0) & ((b - a) >= min_slope * step)
    frac = np.where(cross, -a / np.where(cross, b - a, 1.0), 0.0)
    s_cross = s[None, :-1] + frac * step
    score = np.where(cross, np.abs(s_cross), np.inf)
    k = np.argmin(score, axis=1) if len(s) > 1 else np.zeros(len(uv), np.int64)
    rows = np.arange(len(uv))
    if len(s) < 2:
        return np.zeros(len(uv), bool), np.zeros(len(uv))
    found = np.isfinite(score[rows, k])
    return found, np.where(found, s_cross[rows, k], 0.0)


@njit(cache=True)
def _crossing(sdf, u, v, a, b, x0, y0, s0, s1, v0, v1, min_slope, step):
    """Offset of an inside→outside crossing between samples (s0, v0) and (s1, v1), or NaN."""
    if v0 <= 0.0 and v1 > 0.0 and (v1 - v0) >= min_slope * step:
        return s0 + (-v0 / (v1 - v0)) * step
    return np.nan


@njit(cache=True, nogil=True)
def _search_kernel(uv, n2, sdf, x0, y0, max_d, step, min_slope, found, off):
    """Numba twin of :func:`search_reference` (writes ``found`` and ``off``).

    Walks outwards from the vertex, one grid interval on each side per level: a crossing in
    level j lies within [j, j + 1] steps, so the first level with one holds the nearest (the
    inner side wins a tie, as the reference's argmin over increasing offsets does).
    """
    m = int(np.floor(max_d / step + 1e-9))
    for r in range(uv.shape[0]):
        u, v, a, b = uv[r, 0], uv[r, 1], n2[r, 0], n2[r, 1]
        found[r] = False
        off[r] = 0.0
        c0 = _bilinear_nb(sdf, u - x0, v - y0)
        right0, left0 = c0, c0
        for j in range(m):
            s_out = step * (j + 1)
            right1 = _bilinear_nb(sdf, u + s_out * a - x0, v + s_out * b - y0)
            left1 = _bilinear_nb(sdf, u - s_out * a - x0, v - s_out * b - y0)
            # left interval [-(j+1), -j] steps runs from left1 to left0
            sl = _crossing(sdf, u, v, a, b, x0, y0, -s_out, -step * j, left1, left0, min_slope, step)
            sr = _crossing(sdf, u, v, a, b, x0, y0, step * j, s_out, right0, right1, min_slope, step)
            if not np.isnan(sl) or not np.isnan(sr):
                if np.isnan(sr) or (not np.isnan(sl) and abs(sl) <= abs(sr)):
                    off[r] = sl
                else:
                    off[r] = sr
                found[r] = True
                break
            right0, left0 = right1, left1


@dataclass
class Rims:
    """Rim correspondences of one camera.

    vertex_ids (K,): constrained vertices; targets (K, 3): the point of each ray nearest to its
    vertex (metres, the constraint); ray_dirs (K, 3): unit directions of the rays through the
    matched contour points (all start at ``center`` (3,), the camera centre); uv (K, 2): the
    vertex projections; uv_contour (K, 2): the matched contour points; offset_px (K,): signed
    distance along the outward 2D normal from the vertex to its contour point (px, > 0: the
    observed silhouette extends beyond the model); n_rim: rim vertices found before matching.
    """

    vertex_ids: np.ndarray
    targets: np.ndarray
    ray_dirs: np.ndarray
    center: np.ndarray
    uv: np.ndarray
    uv_contour: np.ndarray
    offset_px: np.ndarray
    n_rim: int = 0


def _face_frame(v, faces):
    """Per-face unnormalized normals (F, 3) and ``n·centroid`` (F,), shared by all cameras."""
    fn = _face_normals(v, faces)
    cen = (v[faces[:, 0]] + v[faces[:, 1]] + v[faces[:, 2]]) / 3.0
    return fn, np.einsum("ij,ij->i", fn, cen)


@njit(cache=True, nogil=True)
def _geometry_kernel(v, faces, fn, fnc, vn):
    """Numba twin of :func:`_face_frame` and :func:`vertex_normals` in one pass."""
    vn[:] = 0.0
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1x, e1y, e1z = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        e2x, e2y, e2z = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        fn[f, 0], fn[f, 1], fn[f, 2] = nx, ny, nz
        fnc[f] = (nx * (v[a, 0] + v[b, 0] + v[c, 0]) + ny * (v[a, 1] + v[b, 1] + v[c, 1])
                  + nz * (v[a, 2] + v[b, 2] + v[c, 2])) / 3.0
        for k in range(3):
            i = faces[f, k]
            vn[i, 0] += nx
            vn[i, 1] += ny
            vn[i, 2] += nz
    for i in range(v.shape[0]):
        n = np.sqrt(vn[i, 0] ** 2 + vn[i, 1] ** 2 + vn[i, 2] ** 2)
        n = max(n, 1e-300)
        vn[i, 0] /= n
        vn[i, 1] /= n
        vn[i, 2] /= n


def rim_reference(v, faces, normals, camera, rendered, face_frame=None):
    """Reference rim detection in one camera: ids (R,), projections (R, 2), outward unit 2D normals (R, 2)."""
    fn, fnc = _face_frame(v, faces) if face_frame is None else face_frame
    c = camera.center
    front = fnc - (fn[:, 0] * c[0] + fn[:, 1] * c[1] + fn[:, 2] * c[2]) < 0
    n = len(v)
    nf = np.bincount(faces[front].ravel(), minlength=n)
    nb = np.bincount(faces[~front].ravel(), minlength=n)
    cand = np.flatnonzero((nf > 0) & (nb > 0))
    p = v[cand]
    uv, z = camera.project_with_depth(p)
    # the image of the 3D normal: at the contour generator the normal is perpendicular to the
    # viewing ray, so its image is the silhouette's outward normal
    step = 1e-3 * np.maximum(z, 1e-3)[:, None]
    uv2 = camera.project(p + step * normals[cand])
    n2 = uv2 - uv
    nn = np.sqrt(n2[:, 0] ** 2 + n2[:, 1] ** 2)
    ok = np.isfinite(nn) & (nn > 1e-9) & (z > 0)
    cand, uv, n2 = cand[ok], uv[ok], n2[ok] / nn[ok, None]
    H, W = rendered.shape

    def covered(q):
        i = np.floor(q[:, 0] + 0.5)
        j = np.floor(q[:, 1] + 0.5)
        inside = (i >= 0) & (i < W) & (j >= 0) & (j < H)
        out = np.zeros(len(q), bool)
        out[inside] = rendered[j[inside].astype(np.int64), i[inside].astype(np.int64)]
        return out, inside

    out_cov, out_in = covered(uv + 1.5 * n2)
    in_cov, _ = covered(uv - 0.5 * n2)
    keep = ~out_cov & out_in & in_cov
    return cand[keep], uv[keep], n2[keep]


@njit(cache=True, inline="always")
def _covered_nb(masks, base, H, W, u, v):
    i = np.floor(u + 0.5)
    j = np.floor(v + 0.5)
    if i >= 0 and i < W and j >= 0 and j < H:
        return 1 if masks[base + int(j) * W + int(i)] else 0
    return -1


@njit(cache=True, nogil=True)
def _rim_kernel(v, normals, faces, fn, fnc, centers, Rs, ts, Ks, ds, masks, moffs, sizes,
                flags, uv_out, n2_out):
    """Numba twin of :func:`rim_reference` for every camera.

    Serial on purpose: a camera takes a fraction of a millisecond, and a parallel region of
    that size costs more than it saves whenever another process holds a core.

    masks: the rendered silhouettes flattened and concatenated (camera c at ``moffs[c]``, size
    ``sizes[c] = (W, H)``). Writes ``flags (C, V)`` (rim vertex), ``uv_out``/``n2_out (C, V, 2)``.
    """
    C = centers.shape[0]
    nV = v.shape[0]
    nF = faces.shape[0]
    for c in range(C):
        nf = np.zeros(nV, np.int32)
        nb = np.zeros(nV, np.int32)
        cx, cy, cz = centers[c, 0], centers[c, 1], centers[c, 2]
        for f in range(nF):
            d = fnc[f] - (fn[f, 0] * cx + fn[f, 1] * cy + fn[f, 2] * cz)
            if d < 0:
                for k in range(3):
                    nf[faces[f, k]] += 1
            else:
                for k in range(3):
                    nb[faces[f, k]] += 1
        W = sizes[c, 0]
        H = sizes[c, 1]
        base = moffs[c]
        R, t, K, dist = Rs[c], ts[c], Ks[c], ds[c]
        for i in range(nV):
            flags[c, i] = False
            if nf[i] == 0 or nb[i] == 0:
                continue
            u0, v0, z = project_point_nb(v[i, 0], v[i, 1], v[i, 2], R, t, K, dist)
            if not z > 0:
                continue
            st = 1e-3 * max(z, 1e-3)
            u1, v1, _ = project_point_nb(v[i, 0] + st * normals[i, 0], v[i, 1] + st * normals[i, 1],
                                         v[i, 2] + st * normals[i, 2], R, t, K, dist)
            a = u1 - u0
            b = v1 - v0
            nn = np.sqrt(a * a + b * b)
            if not (nn > 1e-9 and np.isfinite(nn)):
                continue
            a /= nn
            b /= nn
            outside = _covered_nb(masks, base, H, W, u0 + 1.5 * a, v0 + 1.5 * b)
            if outside != 0:  # covered (1) or off the image (-1)
                continue
            if _covered_nb(masks, base, H, W, u0 - 0.5 * a, v0 - 0.5 * b) != 1:
                continue
            flags[c, i] = True
            uv_out[c, i, 0] = u0
            uv_out[c, i, 1] = v0
            n2_out[c, i, 0] = a
            n2_out[c, i, 1] = b


def _camera_pack(cameras):
    cs = np.ascontiguousarray(np.stack([c.center for c in cameras]), dtype=np.float64)
    return (*camera_arrays(cameras), cs)


def _finish_rims(v, camera, fld, ids, uv, n2, max_d, step, min_slope, kernel):
    if kernel == "numba":
        found = np.empty(len(ids), np.bool_)
        off = np.empty(len(ids))
        if len(ids):
            _search_kernel(np.ascontiguousarray(uv), np.ascontiguousarray(n2), fld.sdf, float(fld.x0),
                           float(fld.y0), float(max_d), float(step), float(min_slope), found, off)
    else:
        found, off = search_reference(uv, n2, fld.sdf, fld.x0, fld.y0, max_d, step, min_slope)
    n_rim = len(ids)
    if fld.empty:
        found[:] = False
    ids, uv, n2, off = ids[found], uv[found], n2[found], off[found]
    q2 = uv + off[:, None] * n2
    c = camera.center
    if len(ids):
        _, dirs = camera.rays(q2)
        t = np.einsum("ij,ij->i", v[ids] - c, dirs)
        targets = c + t[:, None] * dirs
    else:
        dirs = np.zeros((0, 3))
        targets = np.zeros((0, 3))
    return Rims(ids, targets, dirs, c.copy(), uv, q2, off, n_rim=n_rim)


def as_field(mask, max_d):
    return mask if isinstance(mask, ContourField) else ContourField(mask, margin=int(np.ceil(max_d)) + 4)


def rims_all(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera], fields: Sequence,
             rendered: Sequence[np.ndarray], *, normals: np.ndarray | None = None,
             max_distance_px: float = 12.0, step_px: float = 0.5, min_slope: float = 0.3,
             kernel: str = "numba") -> list[Rims]:
    """:func:`rim_correspondences` for several cameras at once (one parallel kernel).

    fields: per camera a :class:`ContourField` (or a mask); rendered: the mesh's silhouettes
    in those cameras. kernel: ``"numba"`` or ``"numpy"`` (the reference).
    """
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    cameras = list(cameras)
    fields = [as_field(m, max_distance_px) for m in fields]
    for cam, fld, r in zip(cameras, fields, rendered):
        if fld.shape != (cam.height, cam.width) or np.shape(r) != (cam.height, cam.width):
            raise HullcapError(f"camera {cam.name}: mask of shape {fld.shape} / rendered {np.shape(r)}, "
                               f"expected ({cam.height}, {cam.width})")
    if not cameras:
        return []
    if kernel == "numba":
        fn, fnc, vn = np.empty((len(f), 3)), np.empty(len(f)), np.empty_like(v)
        _geometry_kernel(v, f, fn, fnc, vn)
        ff = (fn, fnc)
        normals = vn if normals is None else normals
    else:
        ff = _face_frame(v, f)
        normals = vertex_normals(v, f) if normals is None else normals
    normals = np.ascontiguousarray(normals, dtype=np.float64)
    if kernel == "numpy":
        per = [rim_reference(v, f, normals, cam, r, ff) for cam, r in zip(cameras, rendered)]
    elif kernel == "numba":
        C, n = len(cameras), len(v)
        Rs, ts, Ks, ds, cs = _camera_pack(cameras)
        masks = np.concatenate([np.asarray(r, dtype=np.bool_).ravel() for r in rendered])
        sizes = np.array([[c.width, c.height] for c in cameras], dtype=np.int64)
        moffs = np.zeros(C, np.int64)
        moffs[1:] = np.cumsum(sizes[:, 0] * sizes[:, 1])[:-1]
        flags = np.empty((C, n), np.bool_)
        uv = np.empty((C, n, 2))
        n2 = np.empty((C, n, 2))
        _rim_kernel(v, normals, f, np.ascontiguousarray(ff[0]), np.ascontiguousarray(ff[1]), cs, Rs, ts,
                    Ks, ds, masks, moffs, sizes, flags, uv, n2)
        per = []
        for c in range(C):
            ids = np.flatnonzero(flags[c])
            per.append((ids, uv[c, ids], n2[c, ids]))
    else:
        raise HullcapError(f"rim search: kernel must be 'numba' or 'numpy', got {kernel!r}")
    return [_finish_rims(v, cam, fld, ids, uv_, n2_, max_distance_px, step_px, min_slope, kernel)
            for cam, fld, (ids, uv_, n2_) in zip(cameras, fields, per)]


def rim_correspondences(vertices: np.ndarray, faces: np.ndarray, camera: Camera, mask, *,
                        rendered: np.ndarray | None = None, normals: np.ndarray | None = None,
                        max_distance_px: float = 12.0, step_px: float = 0.5,
                        min_slope: float = 0.3, kernel: str = "numba") -> Rims:
    """Rim vertices of a mesh in one camera, each paired with the observed contour along its normal.

    vertices (V, 3) m, faces (F, 3) outward; camera; mask: the observed silhouette (H, W) bool
    or a prepared :class:`ContourField`; rendered: the mesh's silhouette in this camera (H, W)
    bool (rendered here when None); normals: (V, 3) vertex normals (computed when None);
    max_distance_px: search range both ways along the 2D normal; step_px: search step;
    min_slope: minimum rate (px/px) at which the observed signed distance grows along the
    outward normal at the crossing (1 = parallel contours; rejects contours facing the other way);
    kernel: ``"numba"`` or ``"numpy"`` (the reference).
    Returns :class:`Rims`: the constraint of a vertex is the point of its ray closest to it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if rendered is None:
        rendered = render_silhouettes(v, f, [camera])[0]
    return rims_all(v, f, [camera], [mask], [rendered], normals=normals, max_distance_px=max_distance_px,
                    step_px=step_px, min_slope=min_slope, kernel=kernel)[0]
