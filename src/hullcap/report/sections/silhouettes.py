"""Report section ``silhouettes``: silhouette mismatch ``|rendered XOR observed| / |observed|``
over frames, from ``metrics.json`` or measured on the estimated surfaces.
"""

from __future__ import annotations

import numpy as np

from ..html import html_img, html_note
from ..plots import fig_png, new_figure
from ..rundata import RunData, metrics_mismatch, take_masks


def silhouettes_section(run: RunData, take, frames, est, mismatch_frames: int, cache: dict) -> str:
    V, F_, _, sframes, what = est
    n = len(frames) if frames is not None else 0
    per_frame = metrics_mismatch(run, n) if n else None
    per_cam = None
    x = frames
    source = "metrics.json"
    if per_frame is None:
        if take is None:
            return html_note("Omitted: no per-frame silhouette mismatch in metrics.json and no take to measure it on.")
        if V is None:
            return html_note("Omitted: no estimated surface (surfaces/ or template + poses) to compare with the masks.")
        from ...surface.deform import silhouette_mismatch

        sf = sframes if sframes is not None else frames
        if sf is None or len(sf) != len(V):
            return html_note("Omitted: the surfaces' frame numbers are unknown.")
        pick = np.unique(np.linspace(0, len(V) - 1, min(len(V), mismatch_frames)).round().astype(int))
        vals, cams = [], []
        for i in pick:
            f = int(sf[i])
            if f not in take.frames:
                continue
            masks = take_masks(take, f, cache)
            pc, mean = silhouette_mismatch(V[i], F_, take.cameras, masks)
            vals.append(mean)
            cams.append(pc)
        if not vals:
            return html_note("Omitted: none of the surfaces' frames are frames of the take.")
        x = np.asarray([int(sf[i]) for i in pick if int(sf[i]) in take.frames])
        per_frame = np.asarray(vals)
        per_cam = np.asarray(cams)
        source = f"measured here on {len(x)} of {len(V)} frames from {what}"
    if x is None or len(x) != len(per_frame):
        x = np.arange(len(per_frame))
    fig = new_figure(11.0, 3.6)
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
    return html_img(fig_png(fig), "silhouette mismatch over frames", cap)
