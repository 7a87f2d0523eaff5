"""Pictures of the report: overlay tiles (the estimated outline on a camera's image or mask),
near-orthographic renderings of meshes and point splats, and the panels that lay them out.

All pictures are (H, W, 3) uint8 RGB arrays; :func:`png_bytes` encodes one for the HTML.
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError
from ..export.gltf import SEGMENT_COLORS

#: Outline colour of the estimated surface in overlays (RGB); nothing else in an overlay uses it.
CONTOUR_RGB = (255, 0, 0)


#: Tint of observed silhouette pixels the estimate misses, and of rendered pixels nobody observed.
MISSED_RGB = (40, 120, 255)


EXTRA_RGB = (255, 210, 0)


def png_bytes(rgb: np.ndarray) -> bytes:
    import cv2

    a = np.ascontiguousarray(rgb)
    if a.ndim == 3:
        a = a[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise HullcapError("report: PNG encoding failed")
    return buf.tobytes()


def overlay_picture(base: np.ndarray | None, observed: np.ndarray | None, estimated: np.ndarray | None, *,
                    crop: tuple[int, int, int, int] | None = None, height: int | None = None,
                    label: str | None = None, thickness: int = 1) -> np.ndarray:
    """One overlay tile: the estimated silhouette's outline on an input image or mask.

    base: (H, W, 3) uint8 RGB image, or None (the observed mask is drawn: subject light grey on
    dark grey); observed: (H, W) bool mask or None; estimated: (H, W) bool rendered silhouette
    or None (no outline). Where both masks are given, observed pixels outside the estimate are
    tinted :data:`MISSED_RGB` and estimated pixels outside the observation :data:`EXTRA_RGB`
    (50 %). crop: ``(x0, y0, x1, y1)`` pixel box (x1, y1 excluded) to cut out; height: resize the
    tile to this many rows (aspect kept). The outline (pixel-exact at scale 1: the boundary
    pixels of ``estimated``) is drawn after resizing in :data:`CONTOUR_RGB`, ``thickness`` px.
    label: text written in the top-left corner. Returns (h, w, 3) uint8 RGB.
    """
    import cv2

    shape = next((np.shape(a)[:2] for a in (base, observed, estimated) if a is not None), None)
    if shape is None:
        raise HullcapError("overlay_picture: needs an image or a mask")
    for nm, a in (("observed", observed), ("estimated", estimated)):
        if a is not None and np.shape(a) != shape:
            raise HullcapError(f"overlay_picture: {nm} mask of shape {np.shape(a)}, expected {shape}")
    if base is None:
        img = np.full(shape + (3,), 45, np.uint8)
        if observed is not None:
            img[np.asarray(observed, bool)] = 185
    else:
        img = np.array(base, dtype=np.uint8, copy=True)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
    if observed is not None and estimated is not None:
        obs, est = np.asarray(observed, bool), np.asarray(estimated, bool)
        for sel, colr in ((obs & ~est, MISSED_RGB), (est & ~obs, EXTRA_RGB)):
            img[sel] = (0.5 * img[sel] + 0.5 * np.asarray(colr)).astype(np.uint8)
    H, W = shape
    x0, y0, x1, y1 = (0, 0, W, H) if crop is None else (max(0, int(crop[0])), max(0, int(crop[1])),
                                                         min(W, int(crop[2])), min(H, int(crop[3])))
    if x1 <= x0 or y1 <= y0:
        raise HullcapError(f"overlay_picture: empty crop {crop}")
    img = img[y0:y1, x0:x1]
    scale = 1.0 if height is None else float(height) / (y1 - y0)
    if height is not None and abs(scale - 1.0) > 1e-9:
        interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
        img = cv2.resize(img, (max(1, round((x1 - x0) * scale)), int(height)), interpolation=interp)
    img = np.ascontiguousarray(img)
    if estimated is not None and np.any(estimated):
        cs, _ = cv2.findContours(np.asarray(estimated, np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        # pixel centres: full-resolution centre i lands at (i - x0 + 0.5) * scale - 0.5 in the tile
        cs = [np.round((c.astype(np.float64) - (x0, y0) + 0.5) * scale - 0.5).astype(np.int32) for c in cs]
        cv2.drawContours(img, cs, -1, CONTOUR_RGB, int(thickness), lineType=cv2.LINE_8)
    if label:
        (tw, th), base_line = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        cv2.rectangle(img, (0, 0), (tw + 6, th + base_line + 6), (20, 20, 20), -1)
        cv2.putText(img, label, (3, th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def tile_grid(tiles: list[np.ndarray], cols: int, pad: int = 4, bg: int = 255, fill: int = 45) -> np.ndarray:
    """Tiles in rows of ``cols``; each centred in a cell of the largest tile's size (``fill`` grey)."""
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    rows = -(-len(tiles) // cols)
    out = np.full((rows * (h + pad) + pad, min(cols, len(tiles)) * (w + pad) + pad, 3), bg, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        out[y:y + h, x:x + w] = fill
        oy, ox = (h - t.shape[0]) // 2, (w - t.shape[1]) // 2
        out[y + oy:y + oy + t.shape[0], x + ox:x + ox + t.shape[1]] = t
    return out


def ortho_camera(center: np.ndarray, view_dir: np.ndarray, extent: float, size: tuple[int, int]):
    """A far camera looking along ``view_dir`` at ``center``: nearly orthographic, ``extent`` m tall."""
    from ..cameras import Camera

    D = 60.0
    w, h = size
    f = h * D / extent
    return Camera.look_at("ortho", center - D * view_dir, center, up=(0.0, 0.0, 1.0), f=f, width=w, height=h)


def view_box(points: np.ndarray, view_dir: np.ndarray, height_px: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Centre, vertical extent (m) and image size to frame ``points`` seen along ``view_dir``."""
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(view_dir, up)
    right /= np.linalg.norm(right)
    lo, hi = points.min(0), points.max(0)
    center = 0.5 * (lo + hi)
    ext_v = float(np.ptp(points @ up)) * 1.08 + 0.02
    ext_h = float(np.ptp(points @ right)) * 1.08 + 0.02
    w = int(np.clip(round(height_px * ext_h / ext_v), 32, 4 * height_px))
    return center, ext_v, (w, height_px)


def face_labels(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    lf = labels[faces]
    # majority of the three vertex labels (the first when all differ)
    return np.where(lf[:, 1] == lf[:, 2], lf[:, 1], lf[:, 0])


def render_mesh_ortho(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray | None, view_dir,
                      height_px: int = 360, frame_points: np.ndarray | None = None) -> np.ndarray:
    """Orthographic-looking rendering (H, W, 3) uint8 RGB of a mesh seen along ``view_dir``.

    vertices (V, 3) m, faces (F, 3); labels: (V,) segment per vertex (colours
    :data:`hullcap.export.gltf.SEGMENT_COLORS`) or None (grey). Lambert shading with the light
    at the eye; white background. frame_points: points the view is framed on (default: vertices).
    """
    from ..render import render_ids

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    d = np.asarray(view_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    center, ext, size = view_box(v if frame_points is None else frame_points, d, height_px)
    cam = ortho_camera(center, d, ext, size)
    tri, _ = render_ids(v, f, cam)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    shade = 0.3 + 0.7 * np.abs(fn @ d)
    if labels is None:
        base = np.full((len(f), 3), 0.75)
    else:
        base = SEGMENT_COLORS[np.clip(face_labels(f, np.asarray(labels, np.int64)), 0, len(SEGMENT_COLORS) - 1)]
    col = np.clip(base * shade[:, None] * 255.0, 0, 255).astype(np.uint8)
    img = np.full(tri.shape + (3,), 255, np.uint8)
    hit = tri >= 0
    img[hit] = col[tri[hit]]
    return img


def splat_points_ortho(points: np.ndarray, colors: np.ndarray, view_dir, height_px: int = 360,
                       radius_m: float = 0.005, frame_points: np.ndarray | None = None) -> np.ndarray:
    """Points (N, 3) m as square splats of ``radius_m`` seen along ``view_dir``, z-buffered and
    shaded by depth; colors (N, 3) 0..1 RGB. Returns (H, W, 3) uint8 RGB, white background."""
    p = np.asarray(points, dtype=np.float64)
    d = np.asarray(view_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    center, ext, (w, h) = view_box(p if frame_points is None else frame_points, d, height_px)
    img = np.full((h, w, 3), 255, np.uint8)
    if len(p) == 0:
        return img
    cam = ortho_camera(center, d, ext, (w, h))
    uv, z = cam.project_with_depth(p)
    r = max(0, int(np.ceil(radius_m * cam.K[1, 1] / 60.0 - 0.5)))
    offs = np.array([(dx, dy) for dx in range(-r, r + 1) for dy in range(-r, r + 1)])
    px = (np.round(uv)[:, None, :] + offs[None]).reshape(-1, 2).astype(np.int64)
    zz = np.repeat(z, len(offs))
    cc = np.repeat(np.arange(len(p)), len(offs))
    ok = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
    px, zz, cc = px[ok], zz[ok], cc[ok]
    lin = px[:, 1] * w + px[:, 0]
    order = np.lexsort((zz, lin))  # by pixel, nearest first
    lin, zz, cc = lin[order], zz[order], cc[order]
    first = np.ones(len(lin), bool)
    first[1:] = lin[1:] != lin[:-1]
    lin, zz, cc = lin[first], zz[first], cc[first]
    span = max(float(np.ptp(z)), 1e-6)
    shade = 1.0 - 0.55 * (zz - z.min()) / span
    col = np.clip(np.asarray(colors, np.float64)[cc] * shade[:, None] * 255, 0, 255).astype(np.uint8)
    img.reshape(-1, 3)[lin] = col
    return img


def draw_skeleton(img: np.ndarray, points: np.ndarray, view_dir, frame_points: np.ndarray, height_px: int) -> None:
    """Draw the skeleton's bones (black) and points over an image made with the same framing."""
    import cv2

    from ..skeleton_spec import load_spec

    d = np.asarray(view_dir, np.float64)
    d = d / np.linalg.norm(d)
    center, ext, size = view_box(frame_points, d, height_px)
    cam = ortho_camera(center, d, ext, size)
    uv = np.round(cam.project(points)).astype(int)
    spec = load_spec()
    names = list(spec["points"])
    seg = {s["name"]: s for s in spec["segments"]}
    for s in spec["segments"]:
        a = names.index(s["joint"])
        ends = [names.index(seg[c["name"]]["joint"]) for c in spec["segments"] if c.get("parent") == s["name"]]
        if s.get("end"):
            ends.append(names.index(s["end"]))
        for b in ends:
            cv2.line(img, tuple(map(int, uv[a])), tuple(map(int, uv[b])), (0, 0, 0), 2, cv2.LINE_AA)
    for p in uv:
        cv2.circle(img, tuple(map(int, p)), 3, (0, 0, 0), -1, cv2.LINE_AA)


def titled(img: np.ndarray, title: str) -> np.ndarray:
    """A picture with a title strip above it (white, black text)."""
    import cv2

    (tw, _), _ = cv2.getTextSize(title, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)
    if tw + 8 > img.shape[1]:  # widen narrow pictures so the title fits
        extra = tw + 8 - img.shape[1]
        img = np.pad(img, ((0, 0), (extra // 2, extra - extra // 2), (0, 0)), constant_values=255)
    strip = np.full((20, img.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, title, ((img.shape[1] - tw) // 2, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                cv2.LINE_AA)
    return np.vstack([strip, img])


def legend_strip(names: list[str], height: int) -> np.ndarray:
    """A column of segment colour swatches with their names, ``height`` rows tall."""
    import cv2

    img = np.full((max(height, 18 * len(names) + 8), 150, 3), 255, np.uint8)
    y0 = (img.shape[0] - 18 * len(names)) // 2
    for i, n in enumerate(names):
        y = y0 + 18 * i
        col = tuple(int(c) for c in np.round(SEGMENT_COLORS[i] * 255))
        cv2.rectangle(img, (4, y + 3), (18, y + 15), col, -1)
        cv2.rectangle(img, (4, y + 3), (18, y + 15), (80, 80, 80), 1)
        cv2.putText(img, n, (24, y + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def picture_panel(rows: list[list[tuple[str, np.ndarray]]], legend: list[str] | None) -> np.ndarray:
    """Titled pictures in rows (each cell padded to the largest), a segment legend on the right."""
    cells = [titled(im, t) for row in rows for t, im in row]
    h = max(c.shape[0] for c in cells)
    w = max(c.shape[1] for c in cells)
    ncol = max(len(r) for r in rows)
    grid = tile_grid(cells if all(len(r) == ncol for r in rows) else
                 [c for r in rows for c in ([titled(im, t) for t, im in r]
                                            + [np.full((h, w, 3), 255, np.uint8)] * (ncol - len(r)))],
                 ncol, bg=255, fill=255)
    if legend:
        leg = legend_strip(legend, min(grid.shape[0], 420))
        pad = np.full((grid.shape[0] - leg.shape[0], leg.shape[1], 3), 255, np.uint8) \
            if grid.shape[0] > leg.shape[0] else None
        leg = np.vstack([leg, pad]) if pad is not None else leg[: grid.shape[0]]
        grid = np.hstack([grid, leg])
    return grid


def view_dirs(points20: np.ndarray | None, fallback_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(front, side) view directions: looking at the subject's front and at its right side."""
    from ..skeleton import body_frame
    from ..skeleton_spec import point_names

    try:
        if points20 is None:
            raise HullcapError("no points")
        Rb = body_frame(np.asarray(points20, np.float64), point_names())
        fwd, right = Rb[:, 1].copy(), Rb[:, 0].copy()
    except HullcapError:
        fwd, right = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    for v in (fwd, right):
        v[2] = 0.0
        v /= max(np.linalg.norm(v), 1e-9)
    return -fwd, -right  # a view direction points from the eye into the scene


def rgb_name(rgb) -> str:
    return {(255, 0, 0): "red"}.get(tuple(rgb), f"rgb{tuple(rgb)}")
