"""Shaded colour images of a mesh: per-face albedo, smooth normals, Lambert lighting, composited.

The coverage is the triangle-id buffer of :func:`hullcap.render.render_ids_many` (the same rule as
the silhouettes, so the painted pixels are exactly the mask). The colour of a covered pixel is

    I = albedo(face) * (ambient + key * max(0, n . l) + head * max(0, n . v))

with ``n`` the perspective-correct interpolation of the area-weighted vertex normals, ``l`` a fixed
world light from above and ``v`` the direction to the camera (a headlight, so that no side of the
body is black). Pixels outside the body keep the background image.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import HullcapError
from .api import check_mesh, render_ids_many

#: Light from above and in front (world, z up), and the weights of the three terms.
KEY_LIGHT = (0.35, -0.25, 1.0)
AMBIENT, KEY, HEAD = 0.22, 0.5, 0.38


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit normals (V, 3) of a mesh: the sum of the (area-weighted) normals of the faces at each
    vertex; faces counter-clockwise seen from outside, so the normals point out."""
    V, Fc = check_mesh(vertices, faces)
    fn = np.cross(V[Fc[:, 1]] - V[Fc[:, 0]], V[Fc[:, 2]] - V[Fc[:, 0]])
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, Fc[:, k], fn)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def shade_views(vertices: np.ndarray, faces: np.ndarray, face_albedo: np.ndarray, cameras: Sequence[Camera],
                backgrounds: Sequence[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The mesh shaded and drawn over each camera's background.

    vertices (V, 3) metres; faces (F, 3); face_albedo (F, 3) linear RGB in 0..1; backgrounds: one
    (H, W, 3) uint8 RGB image per camera, of that camera's size. Returns per camera ``(image, mask)``:
    the composited (H, W, 3) uint8 RGB image and the (H, W) bool coverage. A covered pixel whose
    shaded colour happens to equal the background there is changed by one grey level, so the
    pixels that differ from the background are exactly the mask.
    """
    cameras = list(cameras)
    face_albedo = np.asarray(face_albedo, dtype=np.float64)
    if face_albedo.shape != (len(faces), 3):
        raise HullcapError(f"shade: face_albedo must have shape ({len(faces)}, 3), got {face_albedo.shape}")
    if len(backgrounds) != len(cameras):
        raise HullcapError(f"shade: {len(backgrounds)} backgrounds for {len(cameras)} cameras")
    V, Fc = check_mesh(vertices, faces)
    normals = vertex_normals(V, Fc)
    key = np.asarray(KEY_LIGHT, dtype=np.float64)
    key /= np.linalg.norm(key)
    out = []
    for cam, bg, (tri, _depth, bary) in zip(cameras, backgrounds, render_ids_many(V, Fc, cameras, barycentric=True)):
        bg = np.asarray(bg)
        if bg.shape != (cam.height, cam.width, 3) or bg.dtype != np.uint8:
            raise HullcapError(f"shade: camera {cam.name}: background must be ({cam.height}, {cam.width}, 3) uint8, "
                               f"got {bg.shape} {bg.dtype}")
        mask = tri >= 0
        t = tri[mask]
        b = bary[mask].astype(np.float64)
        fv = Fc[t]
        n = np.einsum("pk,pkd->pd", b, normals[fv])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        p = np.einsum("pk,pkd->pd", b, V[fv])
        view = cam.center[None, :] - p
        view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
        light = AMBIENT + KEY * np.clip(n @ key, 0.0, None) + HEAD * np.clip(np.sum(n * view, axis=1), 0.0, None)
        colour = np.clip(face_albedo[t] * light[:, None], 0.0, 1.0)
        # linear -> sRGB-like display values
        px = np.round(255.0 * colour ** (1 / 2.2)).astype(np.uint8)
        same = np.all(px == bg[mask], axis=1)
        px[same] = np.where(px[same] < 128, px[same] + 1, px[same] - 1)
        img = bg.copy()
        img[mask] = px
        out.append((img, mask))
    return out
