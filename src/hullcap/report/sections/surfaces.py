"""Report section ``surfaces``: the estimated surface (and the true one when the take has it) at
the pictured frames, coloured by segment.
"""

from __future__ import annotations

import numpy as np

from ...errors import HullcapError
from ...io_utils import load_npz
from ..html import html_img, html_note
from ..pictures import picture_panel, png_bytes, render_mesh_ortho, view_dirs
from ..rundata import RunData


def surfaces_section(run: RunData, take, est, picks, height_px: int) -> str:
    V, F_, labels, sframes, what = est
    if V is None:
        return html_note("Omitted: no estimated surface (surfaces/ or template + poses).")
    gt_meshes = None
    if take is not None and (take.groundtruth_dir / "meshes.npz").is_file():
        try:
            z = load_npz(take.groundtruth_dir / "meshes.npz", "ground-truth meshes file",
                         ["vertices", "faces", "labels"], numeric=["vertices", "faces", "labels"])
            gt_meshes = (z["vertices"], z["faces"].astype(np.int64), z["labels"].astype(np.int64))
        except HullcapError:  # unreadable ground truth: show the estimate alone
            gt_meshes = None
    from ...skeleton_spec import segment_names

    names = segment_names()
    rows = []
    for i in picks:
        if i >= len(V):
            continue
        f = int(sframes[i]) if sframes is not None else i
        pts = None
        if run.joints is not None and i < len(run.joints) and run.joint_names is not None:
            from ...skeleton_spec import point_names

            if run.joint_names == point_names():
                pts = run.joints[i]
        front, side = view_dirs(pts, V[i])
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
        return html_note("Omitted: no surface at the chosen frames.")
    picture = picture_panel([[(f"frame {f}: {t}", im) for t, im in pics] for f, pics in rows],
                     names if labels is not None else None)
    return html_img(png_bytes(picture), "estimated surfaces", f"{what[0].upper() + what[1:]}"
                + (", beside the true meshes of the synthetic take" if gt_meshes is not None else "")
                + "; coloured by segment, near-orthographic views from the subject's front and right.")
