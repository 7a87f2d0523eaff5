"""Report section ``tracking``: the paper's per-segment distance over frames and its mean per
segment, the total ``D`` and the tracking confidence (``tracking.npz``).
"""

from __future__ import annotations

import numpy as np

from ...export.gltf import SEGMENT_COLORS
from ..html import html_img, html_note
from ..plots import fig_png, new_figure, shade_lost
from ..rundata import RunData, frame_ranges, lost_frame_numbers


def tracking_section(run: RunData, frames) -> str:
    if run.seg_dist is None:
        return html_note("Omitted: tracking.npz with the per-segment distance is missing (no tracking output yet).")
    from ...skeleton_spec import segment_names

    sd = np.asarray(run.seg_dist, dtype=np.float64) * 100.0  # cm
    names = segment_names()
    if sd.ndim != 2 or sd.shape[1] != len(names):
        return html_note(f"Omitted: segment_distance has shape {sd.shape}, expected (frames, {len(names)}).")
    x = frames if frames is not None and len(frames) == len(sd) else np.arange(len(sd))
    has_d = run.D is not None and np.shape(run.D) == (len(sd),)
    fig = new_figure(11.0, 7.4 if has_d else 5.4)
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
            from ...track.confidence import LOST_BELOW

            ax5 = ax4.twinx()
            ax5.plot(x, np.asarray(run.confidence, float), color="tab:green", lw=1.4)
            ax5.axhline(LOST_BELOW, color="tab:red", lw=0.8, ls=":")
            ax5.set_ylim(0, 1.05)
            ax5.set_ylabel("confidence", color="tab:green")
            shade_lost(ax4, run, x)
    shade_lost(ax, run, x)
    cap = (f"Mean {sd.mean():.2f} cm over {len(sd)} frames and 15 segments; worst segment "
           f"{names[int(np.argmax(sd.mean(0)))]} ({sd.mean(0).max():.2f} cm), worst frame "
           f"{int(x[int(np.argmax(sd.mean(1)))])} ({sd.mean(1).max():.2f} cm).")
    if has_c:
        lost = lost_frame_numbers(run, x) or []
        cap += (f" Confidence (green, the pose against the hull without labels: the share of each segment "
                f"outside the hull and of the hull far from the model; and the skeleton against every camera's "
                f"silhouette: limbs outside, left and right, bone lengths) mean {np.nanmean(run.confidence):.2f}; "
                + (f"tracking lost (red bands) in {len(lost)} frames: {frame_ranges(lost)}." if lost
                   else "no frame lost."))
    return html_img(fig_png(fig), "per-segment distance over frames", cap)
