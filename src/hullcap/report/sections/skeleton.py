"""Report section ``skeleton``: the tracked skeleton drawn over every camera's image (or mask)
for the template frame and the least confident frames, so that a wrong skeleton (too large,
a limb off its silhouette, left and right swapped) can be seen; each tile names the camera and
the share of the skeleton's bone points that fall outside that camera's silhouette
(:func:`hullcap.track.modelcheck.check_model`).

Left limbs are drawn in :data:`LEFT_RGB`, right ones in :data:`RIGHT_RGB`, the torso and head in
:data:`MID_RGB`; joints are :data:`JOINT_RGB` dots.
"""

from __future__ import annotations

import numpy as np

from ..html import esc, html_img, html_note
from ..pictures import png_bytes, tile_grid
from ..rundata import RunData, take_masks

__all__ = ["JOINT_RGB", "LEFT_RGB", "MID_RGB", "RIGHT_RGB", "frames_to_show", "skeleton_crop", "skeleton_section",
           "skeleton_tile"]

LEFT_RGB = (40, 200, 255)
RIGHT_RGB = (255, 90, 40)
MID_RGB = (250, 250, 250)
JOINT_RGB = (255, 0, 255)


def frames_to_show(confidence, n_low: int = 2) -> list[int]:
    """Indices: the template frame (0) and the ``n_low`` least confident other frames (NaN last)."""
    if confidence is None or len(confidence) == 0:
        return [0]
    c = np.nan_to_num(np.asarray(confidence, dtype=np.float64), nan=np.inf)
    low = [int(i) for i in np.argsort(c[1:], kind="stable")[:n_low] + 1 if np.isfinite(c[i])]
    return [0] + sorted(low)


def skeleton_tile(base: np.ndarray | None, mask: np.ndarray | None, uv: np.ndarray, shape: tuple[int, int],
                  crop: tuple[int, int, int, int], height: int, label: str = "") -> tuple[np.ndarray, np.ndarray]:
    """One tile: the skeleton's pixels ``uv`` (20, 2) drawn over ``base`` (H, W, 3) RGB, or the
    ``mask`` (subject light grey) when there is no image, cut to ``crop`` ``(x0, y0, x1, y1)``
    and scaled to ``height`` rows. Returns ``(tile (h, w, 3) uint8, uv in the tile (20, 2))``."""
    import cv2

    from ...skeleton_spec import point_names
    from ...track.modelcheck import bone_segments

    H, W = shape
    if base is not None:
        img = np.array(base, dtype=np.uint8, copy=True)
    else:
        img = np.full((H, W, 3), 45, np.uint8)
        if mask is not None:
            img[np.asarray(mask, bool)] = 185
    x0, y0, x1, y1 = crop
    img = img[y0:y1, x0:x1]
    s = float(height) / max(y1 - y0, 1)
    img = np.ascontiguousarray(cv2.resize(img, (max(1, round((x1 - x0) * s)), int(height)),
                                          interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR))
    # pixel centres: full-resolution centre i lands at (i - x0 + 0.5) * s - 0.5 in the tile
    t_uv = (np.asarray(uv, dtype=np.float64) - (x0, y0) + 0.5) * s - 0.5
    names = point_names()
    bones, _ = bone_segments(names)
    pt = np.round(t_uv).astype(np.int64)
    for a, b in bones:
        side = names[b]
        col = LEFT_RGB if side.startswith("left_") else RIGHT_RGB if side.startswith("right_") else MID_RGB
        cv2.line(img, tuple(map(int, pt[a])), tuple(map(int, pt[b])), col, 2, cv2.LINE_AA)
    for p in pt:
        cv2.circle(img, tuple(map(int, p)), 3, JOINT_RGB, -1, cv2.LINE_8)
    if label:
        (tw, th), bl = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        cv2.rectangle(img, (0, 0), (tw + 6, th + bl + 6), (20, 20, 20), -1)
        cv2.putText(img, label, (3, th + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return img, t_uv


def skeleton_crop(cam, mask, uv) -> tuple[int, int, int, int]:
    """The box around the silhouette and the projected skeleton (8 % margin), in the image."""
    xs, ys = [uv[:, 0]], [uv[:, 1]]
    if mask is not None and mask.any():
        yy, xx = np.nonzero(mask)
        xs.append(xx)
        ys.append(yy)
    x, y = np.concatenate(xs), np.concatenate(ys)
    x0, x1, y0, y1 = np.floor(x.min()), np.ceil(x.max()) + 1, np.floor(y.min()), np.ceil(y.max()) + 1
    m = int(0.08 * max(x1 - x0, y1 - y0)) + 4
    return (int(max(0, x0 - m)), int(max(0, y0 - m)), int(min(cam.width, x1 + m)), int(min(cam.height, y1 + m)))


def skeleton_pictures(take, frame: int, points: np.ndarray, masks, tile_height: int):
    """The tiles of one frame: ``[(camera name, tile, uv in the tile (20, 2), share of bone points
    outside this camera's silhouette or None)]`` for the skeleton ``points`` (20, 3) metres."""
    from ...track.modelcheck import check_model

    r = check_model(points, take.cameras, masks)
    out = []
    for c, cam in enumerate(take.cameras):
        uv = cam.project(points)
        im = take.image(frame, c)
        base = None if im is None else im[..., ::-1]
        frac = None if masks[c] is None else float(np.nanmean(r["outside"][c]))
        label = f"{cam.name}" + ("  (no mask)" if frac is None else f"  {100 * frac:.0f}% out")
        tile, t_uv = skeleton_tile(base, masks[c], uv, (cam.height, cam.width), skeleton_crop(cam, masks[c], uv),
                                   tile_height, label)
        out.append((cam.name, tile, t_uv, frac))
    return out


def skeleton_section(run: RunData, take, frames, tile_height: int, cache: dict) -> str:
    """The section's HTML: one grid of tiles per shown frame (:func:`frames_to_show`)."""
    if take is None:
        return html_note("Omitted: no take, so no masks or images to draw on.")
    if run.joints is None or frames is None or len(frames) != len(run.joints):
        return html_note("Omitted: no tracked joints (joints.npz) for the run's frames.")
    parts = [('<p class="caption">The tracked skeleton projected into every camera: left limbs light blue, '
              "right limbs orange, joints magenta, over the take's images or masks. Shown: the template frame "
              "and the least confident frames. Per camera: the share of the skeleton's bone points outside "
              "its silhouette (a correct skeleton: 0 %).</p>")]
    conf = run.confidence if run.confidence is not None and len(run.confidence) == len(frames) else None
    for i in frames_to_show(conf):
        f = int(frames[i])
        if f not in take.frames:
            continue
        tiles = skeleton_pictures(take, f, run.joints[i], take_masks(take, f, cache), tile_height)
        c_txt = "" if conf is None else f" (confidence {float(conf[i]):.2f})"
        parts.append(f"<h3>Frame {f}{esc(c_txt)}</h3>")
        parts.append(html_img(png_bytes(tile_grid([t[1] for t in tiles], min(4, len(tiles)))),
                              f"skeleton frame {f}", "Per camera: name and bone points outside its silhouette."))
    return "\n".join(parts)
