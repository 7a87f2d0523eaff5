"""The HTML report of a run (``OUT/report.html``): one self-contained file, readable offline.

Everything is inline: CSS in a ``<style>`` element, pictures as base64 PNG ``data:`` URIs, no
scripts, no fonts, no links out of the file. Sections (each an ``<h2>`` with a fixed id), and
what each needs; a section whose inputs are missing is replaced by a note saying why:

- ``summary``: the run record (``run.json``) and the summary numbers of ``metrics.json``;
- ``tracking``: the paper's per-segment distance over frames and its mean per segment, and the
  total ``D`` (``tracking.npz``);
- ``silhouettes``: silhouette mismatch ``|rendered XOR observed| / |observed|`` over frames: from
  ``metrics.json`` when it has a per-frame list, else measured here on up to
  ``mismatch_frames`` evenly spaced frames (estimated surface rendered in every camera);
- ``joint-error``: error of the tracked points against the take's ground truth, per frame and per
  point (synthetic takes);
- ``overlays``: for a few frames (first, middle, last), every camera: the input image (or mask)
  with the estimated surface's outline drawn on it (:data:`CONTOUR_RGB`), observed-but-missed
  pixels tinted blue and rendered-but-not-observed pixels tinted yellow;
- ``surfaces``: the estimated surface at those frames (and the true one when the take has it),
  orthographic renderings coloured by segment;
- ``template``: the template mesh coloured by segment, the labelled hull voxels and the tracking
  sample with the skeleton (``template/template.npz``);
- ``files``: what the run folder holds.

The estimated surface is ``surfaces/surfaces.npz`` when present, else the template posed by the
tracked poses (``poses.npz``; LBS rigid by label), else none. Plots use matplotlib's Agg canvas
directly (no pyplot state), so reports can be written from worker threads.
"""

from __future__ import annotations

import base64
import html
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import rules
from .errors import HullcapError
from .export.gltf import SEGMENT_COLORS
from .io_utils import load_npz, read_json

__all__ = [
    "CONTOUR_RGB",
    "EXTRA_RGB",
    "MISSED_RGB",
    "overlay_picture",
    "render_mesh_ortho",
    "splat_points_ortho",
    "write_report",
]

#: Outline colour of the estimated surface in overlays (RGB); nothing else in an overlay uses it.
CONTOUR_RGB = (255, 0, 0)
#: Tint of observed silhouette pixels the estimate misses, and of rendered pixels nobody observed.
MISSED_RGB = (40, 120, 255)
EXTRA_RGB = (255, 210, 0)

_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 24px auto;
       max-width: 1150px; color: #222; background: #fff; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; }
h2 { font-size: 1.25em; border-bottom: 2px solid #ddd; padding-bottom: 3px; margin-top: 1.8em; }
h3 { font-size: 1.05em; margin: 1.1em 0 0.3em; }
table { border-collapse: collapse; font-size: 0.9em; margin: 0.5em 0; }
td, th { border: 1px solid #ddd; padding: 3px 8px; text-align: left; vertical-align: top; }
th { background: #f4f4f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
img { max-width: 100%; height: auto; display: block; margin: 0.4em 0; border: 1px solid #eee; }
p.alarm { color: #fff; background: #b00020; padding: 8px 12px; font-weight: bold; }
p.note { color: #8a5a00; background: #fff7e0; border-left: 4px solid #f0b400; padding: 6px 10px; }
p.caption { color: #555; font-size: 0.88em; margin-top: 0; }
nav a { margin-right: 12px; }
code { background: #f4f4f4; padding: 0 3px; }
.sub { color: #666; }
details { margin: 0.8em 0; }
summary { cursor: pointer; color: #345; font-weight: 600; }
"""

_SECTIONS = [("summary", "Summary"), ("tracking", "Tracking: per-segment distance"),
             ("silhouettes", "Silhouette mismatch"), ("joint-error", "Joint error (ground truth)"),
             ("overlays", "Overlays"), ("surfaces", "Surfaces"), ("template", "Template, hull, segmentation"),
             ("files", "Files")]


# =============================================================================== pictures
def _png_bytes(rgb: np.ndarray) -> bytes:
    import cv2

    a = np.ascontiguousarray(rgb)
    if a.ndim == 3:
        a = a[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a), [cv2.IMWRITE_PNG_COMPRESSION, 6])
    if not ok:
        raise HullcapError("report: PNG encoding failed")
    return buf.tobytes()


def _data_uri(png: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def _fig_png(fig) -> bytes:
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), dpi=100, layout="constrained")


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


def _grid(tiles: list[np.ndarray], cols: int, pad: int = 4, bg: int = 255, fill: int = 45) -> np.ndarray:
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


def _ortho_camera(center: np.ndarray, view_dir: np.ndarray, extent: float, size: tuple[int, int]):
    """A far camera looking along ``view_dir`` at ``center``: nearly orthographic, ``extent`` m tall."""
    from .cameras import Camera

    D = 60.0
    w, h = size
    f = h * D / extent
    return Camera.look_at("ortho", center - D * view_dir, center, up=(0.0, 0.0, 1.0), f=f, width=w, height=h)


def _view_box(points: np.ndarray, view_dir: np.ndarray, height_px: int) -> tuple[np.ndarray, float, tuple[int, int]]:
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


def _face_labels(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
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
    from .render import render_ids

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    d = np.asarray(view_dir, dtype=np.float64)
    d = d / np.linalg.norm(d)
    center, ext, size = _view_box(v if frame_points is None else frame_points, d, height_px)
    cam = _ortho_camera(center, d, ext, size)
    tri, _ = render_ids(v, f, cam)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
    shade = 0.3 + 0.7 * np.abs(fn @ d)
    if labels is None:
        base = np.full((len(f), 3), 0.75)
    else:
        base = SEGMENT_COLORS[np.clip(_face_labels(f, np.asarray(labels, np.int64)), 0, len(SEGMENT_COLORS) - 1)]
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
    center, ext, (w, h) = _view_box(p if frame_points is None else frame_points, d, height_px)
    img = np.full((h, w, 3), 255, np.uint8)
    if len(p) == 0:
        return img
    cam = _ortho_camera(center, d, ext, (w, h))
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


def _draw_skeleton(img: np.ndarray, points: np.ndarray, view_dir, frame_points: np.ndarray, height_px: int) -> None:
    """Draw the skeleton's bones (black) and points over an image made with the same framing."""
    import cv2

    from .skeleton_spec import load_spec

    d = np.asarray(view_dir, np.float64)
    d = d / np.linalg.norm(d)
    center, ext, size = _view_box(frame_points, d, height_px)
    cam = _ortho_camera(center, d, ext, size)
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


# =============================================================================== run data
@dataclass
class _Run:
    root: Path
    run: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    frames: np.ndarray | None = None
    joint_names: list[str] | None = None
    joints: np.ndarray | None = None
    chi: np.ndarray | None = None
    seg_dist: np.ndarray | None = None
    D: np.ndarray | None = None
    confidence: np.ndarray | None = None
    lost: np.ndarray | None = None
    surf_vertices: np.ndarray | None = None
    surf_faces: np.ndarray | None = None
    surf_frames: np.ndarray | None = None
    template: object = None
    problems: list[str] = field(default_factory=list)


def _load_json(path: Path, problems: list[str]) -> dict:
    if not path.is_file():
        return {}
    try:
        return read_json(path, path.name)
    except HullcapError as exc:  # the report says so and goes on
        problems.append(f"{path.name} cannot be read ({exc})")
        return {}


def _load_npz(path: Path, problems: list[str]) -> dict | None:
    if not path.is_file():
        return None
    try:
        return load_npz(path, path.name)
    except HullcapError as exc:  # truncated or foreign file: the report says so and goes on
        problems.append(str(exc))
        return None


def _load_run(root: Path) -> _Run:
    r = _Run(root)
    r.run = _load_json(root / "run.json", r.problems)
    r.metrics = _load_json(root / "metrics.json", r.problems)
    j = _load_npz(root / "joints.npz", r.problems)
    if j is not None and "names" in j and "positions" in j:
        r.joint_names = [str(n) for n in j["names"]]
        r.joints = j["positions"].astype(np.float64)
    p = _load_npz(root / "poses.npz", r.problems)
    if p is not None:
        r.chi = p.get("chi")
        if "frames" in p:
            r.frames = p["frames"].astype(np.int64)
    t = _load_npz(root / "tracking.npz", r.problems)
    if t is not None:
        r.seg_dist = t.get("segment_distance")
        r.D = t.get("D")
        r.confidence = t.get("confidence")
        r.lost = t.get("lost")
        if r.frames is None and "frames" in t:
            r.frames = t["frames"].astype(np.int64)
    s = _load_npz(root / "surfaces" / "surfaces.npz", r.problems)
    if s is not None and "vertices" in s and "faces" in s:
        r.surf_vertices = s["vertices"]
        r.surf_faces = s["faces"].astype(np.int64)
        r.surf_frames = s["frames"].astype(np.int64) if "frames" in s else None
        if r.frames is None and r.surf_frames is not None:
            r.frames = r.surf_frames
    if (root / "template" / "template.npz").is_file():
        from .template import Template

        try:
            r.template = Template.load(root / "template")
        except HullcapError as exc:
            r.problems.append(str(exc))
    return r


def _open_take(take, run: _Run):
    """(Take or None, note)."""
    from .take import Take, open_take

    if isinstance(take, Take):
        return take, ""
    src = take if take is not None else run.run.get("take")
    if not src:
        return None, "no take given and run.json names none"
    try:
        return open_take(src, check_files=False), ""
    except HullcapError as exc:
        return None, f"the take cannot be opened: {exc}"


def _run_frames(run: _Run, take) -> np.ndarray | None:
    if run.frames is not None:
        return run.frames
    n = next((len(a) for a in (run.joints, run.chi, run.seg_dist, run.surf_vertices) if a is not None), None)
    if n is None:
        return None
    if take is not None and len(take.frames) >= n:
        return np.asarray(take.frames[:n], dtype=np.int64)
    return np.arange(n)


def _estimated_surfaces(run: _Run):
    """(vertices (F, V, 3) or None, faces, labels or None, frames, description)."""
    if run.surf_vertices is not None:
        labels = None
        if run.template is not None and len(run.template.vertices) == run.surf_vertices.shape[1]:
            labels = run.template.vertex_labels
        return run.surf_vertices.astype(np.float64), run.surf_faces, labels, run.surf_frames, \
            "the estimated surfaces (surfaces/surfaces.npz)"
    if run.template is not None and run.chi is not None:
        from .export.gltf import rigid_weights
        from .skinning import lbs

        tpl = run.template
        sk = tpl.skeleton()
        T, _ = sk.fk(np.atleast_2d(run.chi))
        V = lbs(tpl.vertices, rigid_weights(tpl.vertex_labels, len(sk.segment_names)), T)
        return V, tpl.faces, tpl.vertex_labels, run.frames, \
            "the template posed by the tracked poses (no surfaces/ yet; rigid by segment)"
    return None, None, None, None, ""


# =============================================================================== html pieces
def _esc(x) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        if not np.isfinite(v):
            return str(v)
        return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        if len(v) > 8 or any(isinstance(x, (list, dict)) for x in v):
            return f"[{len(v)} items]"
        return ", ".join(_fmt(x) for x in v)
    s = str(v)
    return s if len(s) <= 100 else s[:97] + "…"


def _flatten(d: dict, prefix: str = "", depth: int = 2) -> list[tuple[str, str]]:
    rows = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and depth > 0:
            rows.extend(_flatten(v, key + ".", depth - 1))
        elif isinstance(v, dict):
            rows.append((key, f"{{{len(v)} entries}}"))
        else:
            rows.append((key, _fmt(v)))
    return rows


def _table(rows, header=None) -> str:
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{_esc(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = []
        for i, c in enumerate(row):
            cls = ' class="num"' if i > 0 and isinstance(c, str) and _looks_numeric(c) else ""
            cells.append(f"<td{cls}>{_esc(c)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _looks_numeric(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _img(png: bytes, alt: str, caption: str | None = None) -> str:
    s = f'<img src="{_data_uri(png)}" alt="{_esc(alt)}">'
    if caption:
        s += f'\n<p class="caption">{_esc(caption)}</p>'
    return s


def _note(text: str) -> str:
    return f'<p class="note">{_esc(text)}</p>'


# =============================================================================== sections
def _lost_frames(run: _Run, frames) -> list[int] | None:
    """Frame numbers the tracker reported lost (tracking.npz ``lost``), None when not recorded."""
    if run.lost is None or run.confidence is None:
        return None
    x = frames if frames is not None and len(frames) == len(run.lost) else np.arange(len(run.lost))
    ok = np.isfinite(np.asarray(run.confidence, dtype=np.float64))
    return [int(f) for f, lost, k in zip(x, run.lost, ok) if lost and k]


def _ranges(frames: list[int]) -> str:
    """"3–7, 12, 15–16" for a sorted list of frame numbers (consecutive runs joined)."""
    out, start, prev = [], None, None
    for f in frames + [None]:
        if start is not None and (f is None or f != prev + 1):
            out.append(f"{start}" if start == prev else f"{start}–{prev}")
            start = None
        if f is not None and start is None:
            start = f
        prev = f
    return ", ".join(out)


def _shade_lost(ax, run: _Run, x) -> None:
    """Red bands over the frames the tracker reported lost."""
    if run.lost is None or len(run.lost) != len(x):
        return
    for f, lost in zip(x, run.lost):
        if lost:
            ax.axvspan(f - 0.5, f + 0.5, color="tab:red", alpha=0.15, lw=0)


def _section_summary(run: _Run, take, take_note: str, frames) -> str:
    parts = []
    rr = run.run
    basic = [("run folder", str(run.root))]
    if take is not None:
        basic.append(("take", str(take.root)))
        basic.append(("cameras", f"{len(take.cameras)}: " + ", ".join(take.camera_names)))
        basic.append(("take fps", _fmt(take.fps)))
        src = take.meta.get("source") or {}
        if src:
            basic.append(("source", ", ".join(f"{k}={v}" for k, v in src.items())))
    elif take_note:
        basic.append(("take", take_note))
    if frames is not None and len(frames):
        basic.append(("frames", f"{len(frames)} ({int(frames[0])} … {int(frames[-1])})"))
    params = rr.get("params") if isinstance(rr.get("params"), dict) else rr.get("parameters")
    params = params if isinstance(params, dict) else {}
    for key, label in (("command", "command"), ("method", "method"), ("init_joints", "initial joints"),
                       ("voxel_size", "voxel size (m)"), ("seed", "seed")):
        v = rr.get(key, params.get(key))
        if v is not None and not isinstance(v, (dict, list)):
            basic.append((label, _fmt(v)))
    if isinstance(rr.get("fps"), (int, float)):
        basic.append(("tracking speed (frames/s)", _fmt(rr["fps"])))
    lost = _lost_frames(run, frames)
    if lost is not None:
        basic.append(("frames with tracking lost", (f"{len(lost)}: " + _ranges(lost)) if lost else "none"))
    secs = rr.get("seconds") if isinstance(rr.get("seconds"), dict) else {}
    if isinstance(secs.get("wall"), (int, float)):
        basic.append(("wall time (s)", _fmt(secs["wall"])))
    parts.append(_table(basic))
    scal = [(k, _fmt(v)) for k, v in run.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if scal:
        parts.append("<h3>Metrics (metrics.json)</h3>")
        parts.append(_table(scal, header=("metric", "value")))
    elif not run.metrics:
        parts.append(_note("metrics.json is missing (hullcap eval writes it)."))
    stage = [(k, _fmt(v)) for k, v in secs.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    per = rr.get("seconds_per_frame") if isinstance(rr.get("seconds_per_frame"), dict) else {}
    if stage:
        parts.append("<h3>Time per stage</h3>")
        parts.append(_table([(k, v, _fmt(per[k]) if isinstance(per.get(k), (int, float)) else "")
                             for k, v in stage], header=("stage", "seconds", "per frame")))
    if rr:
        flat = _flatten(rr)
        parts.append(f"<details><summary>Full run record (run.json, {len(flat)} entries)</summary>")
        parts.append(_table(flat, header=("key", "value")))
        parts.append("</details>")
    else:
        parts.append(_note("run.json is missing: no parameters, versions or timings to show."))
    if run.problems:
        parts.append(_note("Unreadable files: " + "; ".join(run.problems)))
    return "\n".join(parts)


def _section_tracking(run: _Run, frames) -> str:
    if run.seg_dist is None:
        return _note("Omitted: tracking.npz with the per-segment distance is missing (no tracking output yet).")
    from .skeleton_spec import segment_names

    sd = np.asarray(run.seg_dist, dtype=np.float64) * 100.0  # cm
    names = segment_names()
    if sd.ndim != 2 or sd.shape[1] != len(names):
        return _note(f"Omitted: segment_distance has shape {sd.shape}, expected (frames, {len(names)}).")
    x = frames if frames is not None and len(frames) == len(sd) else np.arange(len(sd))
    has_d = run.D is not None and np.shape(run.D) == (len(sd),)
    fig = _figure(11.0, 7.4 if has_d else 5.4)
    gs = fig.add_gridspec(3 if has_d else 2, 2, width_ratios=(3, 1.25),
                          height_ratios=(3, 1.3, 1.2) if has_d else (3, 1.3))
    ax = fig.add_subplot(gs[0, 0])
    for i, n in enumerate(names):
        ax.plot(x, sd[:, i], color=SEGMENT_COLORS[i], lw=1.2, label=n)
    ax.plot(x, sd.mean(1), color="k", lw=2.2, label="mean")
    ax.set_ylabel("distance (cm)")
    ax.set_xlabel("frame")
    ax.set_title("per-segment distance between posed template and target hull (colours: the bars)")
    ax.grid(alpha=0.3)
    ax.legend(handles=ax.lines[-1:], fontsize=8, loc="upper left")
    ax2 = fig.add_subplot(gs[1, 0])
    im = ax2.imshow(sd.T, aspect="auto", cmap="magma", interpolation="nearest",
                    extent=(x[0] - 0.5, x[-1] + 0.5, len(names) - 0.5, -0.5))
    ax2.set_yticks(range(len(names)), names, fontsize=6)
    ax2.set_xlabel("frame")
    fig.colorbar(im, ax=ax2, label="cm", fraction=0.03)
    ax3 = fig.add_subplot(gs[:2, 1]) if not has_d else fig.add_subplot(gs[:, 1])
    ax3.barh(range(len(names)), sd.mean(0), color=SEGMENT_COLORS[: len(names)], edgecolor="k", lw=0.4)
    ax3.set_yticks(range(len(names)), names, fontsize=7)
    ax3.invert_yaxis()
    ax3.set_xlabel("mean over frames (cm)")
    ax3.grid(alpha=0.3, axis="x")
    has_c = run.confidence is not None and np.shape(run.confidence) == (len(sd),)
    if has_d:
        ax4 = fig.add_subplot(gs[2, 0])
        ax4.plot(x, np.asarray(run.D, float) * 100.0, color="tab:blue", label="D (cm)")
        ax4.set_ylabel("D (cm)", color="tab:blue")
        ax4.set_xlabel("frame")
        ax4.grid(alpha=0.3)
        if has_c:
            from .track.confidence import LOST_BELOW

            ax5 = ax4.twinx()
            ax5.plot(x, np.asarray(run.confidence, float), color="tab:green", lw=1.4)
            ax5.axhline(LOST_BELOW, color="tab:red", lw=0.8, ls=":")
            ax5.set_ylim(0, 1.05)
            ax5.set_ylabel("confidence", color="tab:green")
            _shade_lost(ax4, run, x)
    _shade_lost(ax, run, x)
    cap = (f"Mean {sd.mean():.2f} cm over {len(sd)} frames and 15 segments; worst segment "
           f"{names[int(np.argmax(sd.mean(0)))]} ({sd.mean(0).max():.2f} cm), worst frame "
           f"{int(x[int(np.argmax(sd.mean(1)))])} ({sd.mean(1).max():.2f} cm).")
    if has_c:
        lost = _lost_frames(run, x) or []
        cap += (f" Confidence (green, the pose against the hull without labels: the share of each segment "
                f"outside the hull and of the hull far from the model) mean {np.nanmean(run.confidence):.2f}; "
                + (f"tracking lost (red bands) in {len(lost)} frames: {_ranges(lost)}." if lost
                   else "no frame lost."))
    return _img(_fig_png(fig), "per-segment distance over frames", cap)


def _metrics_mismatch(run: _Run, n: int) -> np.ndarray | None:
    for k, v in run.metrics.items():
        if "silhouette" in k and "mismatch" in k and isinstance(v, list) and len(v) == n:
            try:
                return np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                continue
    return None


def _masks(take, frame: int, cache: dict) -> list:
    """The take's masks of a frame, read once per report (the overlays reuse the mismatch's)."""
    if frame not in cache:
        cache[frame] = take.masks(frame)
    return cache[frame]


def _section_silhouettes(run: _Run, take, frames, est, mismatch_frames: int, cache: dict) -> str:
    V, F_, _, sframes, what = est
    n = len(frames) if frames is not None else 0
    per_frame = _metrics_mismatch(run, n) if n else None
    per_cam = None
    x = frames
    source = "metrics.json"
    if per_frame is None:
        if take is None:
            return _note("Omitted: no per-frame silhouette mismatch in metrics.json and no take to measure it on.")
        if V is None:
            return _note("Omitted: no estimated surface (surfaces/ or template + poses) to compare with the masks.")
        from .surface.deform import silhouette_mismatch

        sf = sframes if sframes is not None else frames
        if sf is None or len(sf) != len(V):
            return _note("Omitted: the surfaces' frame numbers are unknown.")
        pick = np.unique(np.linspace(0, len(V) - 1, min(len(V), mismatch_frames)).round().astype(int))
        vals, cams = [], []
        for i in pick:
            f = int(sf[i])
            if f not in take.frames:
                continue
            masks = _masks(take, f, cache)
            pc, mean = silhouette_mismatch(V[i], F_, take.cameras, masks)
            vals.append(mean)
            cams.append(pc)
        if not vals:
            return _note("Omitted: none of the surfaces' frames are frames of the take.")
        x = np.asarray([int(sf[i]) for i in pick if int(sf[i]) in take.frames])
        per_frame = np.asarray(vals)
        per_cam = np.asarray(cams)
        source = f"measured here on {len(x)} of {len(V)} frames from {what}"
    if x is None or len(x) != len(per_frame):
        x = np.arange(len(per_frame))
    fig = _figure(11.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    if per_cam is not None and take is not None:
        for c in range(per_cam.shape[1]):
            ax.plot(x, per_cam[:, c] * 100, lw=0.8, alpha=0.6, label=take.camera_names[c])
    ax.plot(x, per_frame * 100, color="k", lw=2.2, marker="o" if len(x) < 40 else None, ms=3, label="mean")
    ax.set_xlabel("frame")
    ax.set_ylabel("|rendered XOR observed| / |observed| (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    cap = (f"Silhouette mismatch ({source}): mean {np.nanmean(per_frame) * 100:.2f} %, "
           f"max {np.nanmax(per_frame) * 100:.2f} % at frame {int(x[int(np.nanargmax(per_frame))])}.")
    return _img(_fig_png(fig), "silhouette mismatch over frames", cap)


def _section_joint_error(run: _Run, take, frames) -> str:
    if run.joints is None:
        return _note("Omitted: joints.npz is missing (no tracking output yet).")
    if take is None or not take.has_groundtruth:
        return _note("Omitted: the take has no ground truth (only synthetic takes do)." if take is not None
                     else "Omitted: no take, so no ground truth to compare with.")
    from .metrics import END_POINTS, joint_errors

    gt_names, gt = take.groundtruth_joints()
    fr = frames if frames is not None else np.arange(len(run.joints))
    if len(fr) != len(run.joints):
        return _note(f"Omitted: {len(run.joints)} tracked frames but {len(fr)} frame numbers.")
    missing = [int(f) for f in fr if int(f) not in take.frames]
    if missing:
        return _note(f"Omitted: frames {missing[:5]} are not frames of the take.")
    gt = gt[[take.frames.index(int(f)) for f in fr]]
    names, err = joint_errors(run.joint_names, run.joints, gt_names, gt)
    err = err * 1000.0
    jsel = [i for i, n in enumerate(names) if n not in END_POINTS]
    esel = [i for i, n in enumerate(names) if n in END_POINTS]
    fig = _figure(11.0, 6.6)
    gs = fig.add_gridspec(2, 1, height_ratios=(1, 1.1))
    ax = fig.add_subplot(gs[0])
    ax.plot(fr, err[:, jsel].mean(1), color="k", lw=2, label="MPJPE (15 joints)")
    ax.plot(fr, err[:, jsel].max(1), color="tab:red", lw=1.2, label="max joint")
    if esel:
        ax.plot(fr, err[:, esel].mean(1), color="tab:blue", lw=1.2, ls="--", label="mean of the 5 ends")
    ax.set_xlabel("frame")
    ax.set_ylabel("error (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _shade_lost(ax, run, fr)
    ax2 = fig.add_subplot(gs[1])
    means = err.mean(0)
    cols = ["#4a6fa5" if n not in END_POINTS else "#a5a5a5" for n in names]
    ax2.bar(range(len(names)), means, color=cols, edgecolor="k", lw=0.4, label="mean")
    ax2.plot(range(len(names)), err.max(0), "k_", ms=12, mew=1.5, label="max")
    ax2.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
    ax2.set_ylabel("error per point (mm)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3, axis="y")
    mp = err[:, jsel].mean()
    cap = (f"MPJPE {mp:.1f} mm over {len(fr)} frames (15 joints, blue); ends (grey) {err[:, esel].mean():.1f} mm; "
           f"worst point {names[int(np.argmax(means))]} ({means.max():.1f} mm mean)." if esel else
           f"MPJPE {mp:.1f} mm over {len(fr)} frames.")
    return _img(_fig_png(fig), "joint error over frames and per joint", cap) + _rotation_error_figure(run)


def _rotation_error_figure(run: _Run) -> str:
    """Per-segment rotation and twist errors from metrics.json (``hullcap eval`` against the true
    meshes); empty when they are not there."""
    rot = run.metrics.get("per_segment_rotation_error_deg")
    twist = run.metrics.get("per_segment_twist_error_deg")
    if not isinstance(rot, dict) or not isinstance(twist, dict) or set(rot) != set(twist):
        return ""
    names = list(rot)
    fig = _figure(11.0, 3.4)
    ax = fig.add_subplot(111)
    x = np.arange(len(names))
    ax.bar(x - 0.2, [rot[n] for n in names], 0.4, color="#4a6fa5", edgecolor="k", lw=0.4, label="whole rotation")
    ax.bar(x + 0.2, [twist[n] for n in names], 0.4, color="#d9a441", edgecolor="k", lw=0.4,
           label="twist about the segment's long axis")
    ax.set_xticks(x, names, rotation=45, ha="right", fontsize=7)
    ax.set_ylabel("rotation error (deg)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    worst = max(names, key=lambda n: rot[n])
    cap = (f"Segment rotations against the true meshes: {run.metrics.get('segment_rotation_error_deg', np.nan):.1f} deg "
           f"mean, {run.metrics.get('segment_twist_error_deg', np.nan):.1f} of it twist, which the joint errors above "
           f"cannot see; worst {worst} ({rot[worst]:.1f} deg).")
    return _img(_fig_png(fig), "segment rotation and twist error per segment", cap)


def _pick_frames(frames: np.ndarray, k: int) -> list[int]:
    if frames is None or len(frames) == 0 or k <= 0:
        return []
    idx = np.unique(np.linspace(0, len(frames) - 1, min(k, len(frames))).round().astype(int))
    return [int(i) for i in idx]


def _section_overlays(run: _Run, take, est, picks: list[int], frames, tile_height: int, cache: dict) -> str:
    if take is None:
        return _note("Omitted: no take, so no masks or images to draw on.")
    V, F_, _, sframes, what = est
    if V is None:
        return _note("Omitted: no estimated surface (surfaces/ or template + poses) to outline.")
    from .render import render_silhouettes

    sf = sframes if sframes is not None else frames
    items = []
    for i in picks:
        if i >= len(V) or sf is None:
            continue
        f = int(sf[i])
        if f not in take.frames:
            continue
        items.append((f, V[i]))
    if not items:
        return _note("Omitted: the chosen frames are not frames of the take.")
    C = len(take.cameras)
    data = []
    for f, verts in items:
        rendered = render_silhouettes(verts, F_, take.cameras)
        masks = _masks(take, f, cache)
        imgs = []
        for c in range(C):
            im = take.image(f, c)
            imgs.append(None if im is None else im[..., ::-1])
        data.append((f, rendered, masks, imgs))
    # one crop per camera over every chosen frame, so tiles of a camera line up
    crops = []
    for c, cam in enumerate(take.cameras):
        occ = np.zeros((cam.height, cam.width), bool)
        for _, rendered, masks, _ in data:
            occ |= rendered[c]
            if masks[c] is not None:
                occ |= masks[c]
        ys, xs = np.nonzero(occ)
        if len(xs) == 0:
            crops.append((0, 0, cam.width, cam.height))
            continue
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        m = int(0.08 * max(x1 - x0, y1 - y0)) + 4
        crops.append((max(0, x0 - m), max(0, y0 - m), min(cam.width, x1 + m), min(cam.height, y1 + m)))
    background = "images" if any(im is not None for d in data for im in d[3]) else "masks"
    parts = [(f'<p class="caption">Outline ({_rgb_name(CONTOUR_RGB)}) of {_esc(what)}, rendered in every '
              f"camera; observed silhouette pixels the estimate misses are tinted blue, rendered pixels "
              f"outside the observed silhouette yellow. Background: the take's {background}.</p>")]
    cols = min(4, C)
    for f, rendered, masks, imgs in data:
        tiles = []
        for c, cam in enumerate(take.cameras):
            obs = masks[c]
            mm = ""
            if obs is not None and obs.any():
                mm = f"  {np.count_nonzero(obs ^ rendered[c]) / obs.sum() * 100:.1f}%"
            elif obs is None:
                mm = "  (no mask)"
            tiles.append(overlay_picture(imgs[c], obs, rendered[c], crop=crops[c], height=tile_height,
                                         label=f"{cam.name}{mm}", thickness=1))
        parts.append(f"<h3>Frame {f}</h3>")
        parts.append(_img(_png_bytes(_grid(tiles, cols)), f"overlay frame {f}",
                          "Per camera: name and silhouette mismatch |rendered XOR observed| / |observed|."))
    return "\n".join(parts)


def _rgb_name(rgb) -> str:
    return {(255, 0, 0): "red"}.get(tuple(rgb), f"rgb{tuple(rgb)}")


def _titled(img: np.ndarray, title: str) -> np.ndarray:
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


def _legend_strip(names: list[str], height: int) -> np.ndarray:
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


def _panel(rows: list[list[tuple[str, np.ndarray]]], legend: list[str] | None) -> np.ndarray:
    """Titled pictures in rows (each cell padded to the largest), a segment legend on the right."""
    cells = [_titled(im, t) for row in rows for t, im in row]
    h = max(c.shape[0] for c in cells)
    w = max(c.shape[1] for c in cells)
    ncol = max(len(r) for r in rows)
    grid = _grid(cells if all(len(r) == ncol for r in rows) else
                 [c for r in rows for c in ([_titled(im, t) for t, im in r]
                                            + [np.full((h, w, 3), 255, np.uint8)] * (ncol - len(r)))],
                 ncol, bg=255, fill=255)
    if legend:
        leg = _legend_strip(legend, min(grid.shape[0], 420))
        pad = np.full((grid.shape[0] - leg.shape[0], leg.shape[1], 3), 255, np.uint8) \
            if grid.shape[0] > leg.shape[0] else None
        leg = np.vstack([leg, pad]) if pad is not None else leg[: grid.shape[0]]
        grid = np.hstack([grid, leg])
    return grid


def _view_dirs(points20: np.ndarray | None, fallback_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(front, side) view directions: looking at the subject's front and at its right side."""
    from .skeleton import body_frame
    from .skeleton_spec import point_names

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


def _section_surfaces(run: _Run, take, est, picks, height_px: int) -> str:
    V, F_, labels, sframes, what = est
    if V is None:
        return _note("Omitted: no estimated surface (surfaces/ or template + poses).")
    gt_meshes = None
    if take is not None and (take.groundtruth_dir / "meshes.npz").is_file():
        try:
            z = load_npz(take.groundtruth_dir / "meshes.npz", "ground-truth meshes file",
                         ["vertices", "faces", "labels"], numeric=["vertices", "faces", "labels"])
            gt_meshes = (z["vertices"], z["faces"].astype(np.int64), z["labels"].astype(np.int64))
        except HullcapError:  # unreadable ground truth: show the estimate alone
            gt_meshes = None
    from .skeleton_spec import segment_names

    names = segment_names()
    rows = []
    for i in picks:
        if i >= len(V):
            continue
        f = int(sframes[i]) if sframes is not None else i
        pts = None
        if run.joints is not None and i < len(run.joints) and run.joint_names is not None:
            from .skeleton_spec import point_names

            if run.joint_names == point_names():
                pts = run.joints[i]
        front, side = _view_dirs(pts, V[i])
        gt_v = None
        if gt_meshes is not None and take is not None and f in take.frames:
            gt_v = gt_meshes[0][take.frames.index(f)].astype(np.float64)
        frame_pts = V[i] if gt_v is None else np.vstack([V[i], gt_v])
        pics = [("estimated, front", render_mesh_ortho(V[i], F_, labels, front, height_px, frame_pts)),
                ("estimated, side", render_mesh_ortho(V[i], F_, labels, side, height_px, frame_pts))]
        if gt_v is not None:
            pics += [("true, front", render_mesh_ortho(gt_v, gt_meshes[1], gt_meshes[2], front, height_px, frame_pts)),
                     ("true, side", render_mesh_ortho(gt_v, gt_meshes[1], gt_meshes[2], side, height_px, frame_pts))]
        rows.append((f, pics))
    if not rows:
        return _note("Omitted: no surface at the chosen frames.")
    picture = _panel([[(f"frame {f}: {t}", im) for t, im in pics] for f, pics in rows],
                     names if labels is not None else None)
    return _img(_png_bytes(picture), "estimated surfaces", f"{what[0].upper() + what[1:]}"
                + (", beside the true meshes of the synthetic take" if gt_meshes is not None else "")
                + "; coloured by segment, near-orthographic views from the subject's front and right.")


def _section_template(run: _Run, height_px: int) -> str:
    tpl = run.template
    if tpl is None:
        return _note("Omitted: template/template.npz is missing (no template built yet).")
    from .skeleton_spec import segment_names

    names = segment_names()
    front, side = _view_dirs(tpl.points, tpl.vertices)
    vox = tpl.voxel_centers
    frame_pts = np.vstack([tpl.vertices, vox]) if len(vox) else tpl.vertices
    pal = SEGMENT_COLORS
    vl = np.clip(tpl.voxel_labels, 0, len(pal) - 1)
    pics = [("template mesh, front", render_mesh_ortho(tpl.vertices, tpl.faces, tpl.vertex_labels, front, height_px,
                                                        frame_pts)),
            ("template mesh, side", render_mesh_ortho(tpl.vertices, tpl.faces, tpl.vertex_labels, side, height_px,
                                                       frame_pts))]
    if len(vox):
        pics += [("labelled hull voxels, front", splat_points_ortho(vox, pal[vl], front, height_px,
                                                                    0.5 * tpl.voxel_size, frame_pts)),
                 ("labelled hull voxels, side", splat_points_ortho(vox, pal[vl], side, height_px,
                                                                   0.5 * tpl.voxel_size, frame_pts))]
        samp = tpl.sample_centers
        img = splat_points_ortho(samp, pal[np.clip(tpl.sample_labels, 0, len(pal) - 1)], front, height_px,
                                 1.2 * tpl.voxel_size, frame_pts)
        _draw_skeleton(img, tpl.points, front, frame_pts, height_px)
        pics.append((f"sample ({len(samp)} voxels) + skeleton", img))
    picture = _panel([pics], names)
    counts = np.bincount(tpl.vertex_labels, minlength=len(names))
    cap = (f"Template of frame {tpl.frame}: {len(tpl.vertices)} vertices, {len(tpl.faces)} faces; "
           f"{len(vox)} hull voxels of {tpl.voxel_size * 100:.1f} cm; sample of {len(tpl.sample)} voxels. "
           f"Smallest segment: {names[int(np.argmin(counts))]} ({int(counts.min())} vertices).")
    parts = [_img(_png_bytes(picture), "template, hull and segmentation", cap)]
    seg_rows = [(n, str(int(counts[i])), str(int(np.count_nonzero(tpl.voxel_labels == i))),
                 str(int(np.count_nonzero(tpl.sample_labels == i)))) for i, n in enumerate(names)]
    parts.append(_table(seg_rows, header=("segment", "vertices", "hull voxels", "sample voxels")))
    return "\n".join(parts)


def _section_files(root: Path, out: Path) -> str:
    rows = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and p != out and not p.name.startswith("."):
            rows.append((str(p.relative_to(root)), f"{p.stat().st_size / 1024:.1f} kB"))
    if not rows:
        return _note("The run folder is empty.")
    if len(rows) > 60:
        rows = rows[:60] + [(f"… {len(rows) - 60} more", "")]
    return _table(rows, header=("file", "size"))


# =============================================================================== entry point
def write_report(run_dir, take=None, out=None, *, overlay_frames: int = 3, mismatch_frames: int = 60,
                 tile_height: int = 260, picture_height: int = 360) -> Path:
    """Write the self-contained HTML report of a run folder; returns its path.

    run_dir: the run folder (docs/outputs.md); take: the take (path or :class:`hullcap.take.Take`;
    default: ``run.json``'s ``take``); out: the HTML file or a folder for ``report.html``
    (default ``run_dir/report.html``). overlay_frames: how many frames get overlays and surface
    pictures (evenly spaced, first and last included); mismatch_frames: at most this many frames
    are rendered to measure the silhouette mismatch when metrics.json has no per-frame values;
    tile_height / picture_height: pixel heights of the overlay tiles and the renderings.
    Missing parts (no surfaces, no ground truth, no take) are left out with a note. Written
    atomically.
    """
    from . import __version__
    from .io_utils import atomic_path
    from .runstatus import warn_if_incomplete

    t0 = time.perf_counter()
    root = Path(run_dir)
    if not root.is_dir():
        raise HullcapError(f"{root}: run folder does not exist")
    if out is None:
        out_path = root / "report.html"
    else:
        out_path = Path(out)
        if out_path.is_dir() or out_path.suffix.lower() not in (".html", ".htm"):
            out_path = out_path / "report.html"
    run = _load_run(root)
    tk, take_note = _open_take(take, run)
    frames = _run_frames(run, tk)
    est = _estimated_surfaces(run)
    if est[0] is not None and est[3] is None:
        est = est[:3] + (frames if frames is not None and len(frames) == len(est[0]) else None,) + est[4:]
    picks = _pick_frames(est[3] if est[3] is not None else frames, overlay_frames)

    status = warn_if_incomplete(root)
    body = {}
    body["summary"] = _section_summary(run, tk, take_note, frames)
    if not status["complete"]:
        body["summary"] = (f'<p class="alarm">Incomplete run: {_esc("; ".join(status["problems"]))}. This report '
                           "covers the finished part only; re-run the same command to finish it.</p>"
                           + body["summary"])
    body["tracking"] = _section_tracking(run, frames)
    cache: dict = {}
    body["silhouettes"] = _section_silhouettes(run, tk, frames, est, mismatch_frames, cache)
    body["joint-error"] = _section_joint_error(run, tk, frames)
    body["overlays"] = _section_overlays(run, tk, est, picks, frames, tile_height, cache)
    body["surfaces"] = _section_surfaces(run, tk, est, picks, picture_height)
    body["template"] = _section_template(run, picture_height)
    body["files"] = _section_files(root, out_path)

    title = f"hullcap report: {root.resolve().name}"
    nav = " ".join(f'<a href="#{sid}">{_esc(t)}</a>' for sid, t in _SECTIONS)
    doc = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_esc(title)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{_esc(title)}</h1>",
        (f'<p class="sub">hullcap {_esc(__version__)}; written {_esc(time.strftime("%Y-%m-%d %H:%M:%S"))} '
         f"in {{SECONDS}} s.</p>"),
        f"<nav>{nav}</nav>",
    ]
    for sid, t in _SECTIONS:
        doc.append(f'<section id="{sid}">')
        doc.append(f"<h2>{_esc(t)}</h2>")
        doc.append(body[sid])
        doc.append("</section>")
    doc += ["</body>", "</html>", ""]
    text = "\n".join(doc).replace("{SECONDS}", f"{time.perf_counter() - t0:.1f}")
    with atomic_path(out_path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return out_path


# =============================================================================== CLI
def configure_parser(p) -> None:
    p.add_argument("run", help="run folder (from hullcap run / hullcap track)")
    p.add_argument("--take", help="the take (default: the one recorded in run.json)")
    p.add_argument("--out", help="report file or folder (default: RUN/report.html)")
    p.add_argument("--frames", type=rules.nonneg_int, default=3, help="frames with overlays and surface pictures (default 3)")


def cli_main(args) -> int:
    path = write_report(args.run, take=args.take, out=args.out, overlay_frames=args.frames)
    print(path)
    return 0
