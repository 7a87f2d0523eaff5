"""Report section ``overlays``: for a few frames, every camera's image (or mask) with the
estimated surface's outline drawn on it.
"""

from __future__ import annotations

import numpy as np

from ..html import esc, html_img, html_note
from ..pictures import CONTOUR_RGB, overlay_picture, png_bytes, rgb_name, tile_grid
from ..rundata import RunData, take_masks


def overlays_section(run: RunData, take, est, picks: list[int], frames, tile_height: int, cache: dict) -> str:
    if take is None:
        return html_note("Omitted: no take, so no masks or images to draw on.")
    V, F_, _, sframes, what = est
    if V is None:
        return html_note("Omitted: no estimated surface (surfaces/ or template + poses) to outline.")
    from ...render import render_silhouettes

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
        return html_note("Omitted: the chosen frames are not frames of the take.")
    C = len(take.cameras)
    data = []
    for f, verts in items:
        rendered = render_silhouettes(verts, F_, take.cameras)
        masks = take_masks(take, f, cache)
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
    parts = [(f'<p class="caption">Outline ({rgb_name(CONTOUR_RGB)}) of {esc(what)}, rendered in every '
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
        parts.append(html_img(png_bytes(tile_grid(tiles, cols)), f"overlay frame {f}",
                          "Per camera: name and silhouette mismatch |rendered XOR observed| / |observed|."))
    return "\n".join(parts)
