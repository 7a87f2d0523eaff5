"""Report section ``joint-error``: error of the tracked points against a synthetic take's ground
truth, per frame and per point, and the per-segment rotation and twist errors.
"""

from __future__ import annotations

import numpy as np

from ..html import html_img, html_note
from ..plots import fig_png, new_figure, shade_lost
from ..rundata import RunData


def joint_error_section(run: RunData, take, frames) -> str:
    if run.joints is None:
        return html_note("Omitted: joints.npz is missing (no tracking output yet).")
    if take is None or not take.has_groundtruth:
        return html_note("Omitted: the take has no ground truth (only synthetic takes do)." if take is not None
                     else "Omitted: no take, so no ground truth to compare with.")
    from ...metrics import END_POINTS, joint_errors

    gt_names, gt = take.groundtruth_joints()
    fr = frames if frames is not None else np.arange(len(run.joints))
    if len(fr) != len(run.joints):
        return html_note(f"Omitted: {len(run.joints)} tracked frames but {len(fr)} frame numbers.")
    missing = [int(f) for f in fr if int(f) not in take.frames]
    if missing:
        return html_note(f"Omitted: frames {missing[:5]} are not frames of the take.")
    gt = gt[[take.frames.index(int(f)) for f in fr]]
    names, err = joint_errors(run.joint_names, run.joints, gt_names, gt)
    err = err * 1000.0
    jsel = [i for i, n in enumerate(names) if n not in END_POINTS]
    esel = [i for i, n in enumerate(names) if n in END_POINTS]
    fig = new_figure(11.0, 6.6)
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
    shade_lost(ax, run, fr)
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
    return html_img(fig_png(fig), "joint error over frames and per joint", cap) + rotation_error_figure(run)


def rotation_error_figure(run: RunData) -> str:
    """Per-segment rotation and twist errors from metrics.json (``hullcap eval`` against the true
    meshes); empty when they are not there."""
    rot = run.metrics.get("per_segment_rotation_error_deg")
    twist = run.metrics.get("per_segment_twist_error_deg")
    if not isinstance(rot, dict) or not isinstance(twist, dict) or set(rot) != set(twist):
        return ""
    names = list(rot)
    fig = new_figure(11.0, 3.4)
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
    return html_img(fig_png(fig), "segment rotation and twist error per segment", cap)
