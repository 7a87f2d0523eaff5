"""Report section ``template``: the template mesh coloured by segment, the labelled hull voxels
and the tracking sample with the skeleton (``template/template.npz``).
"""

from __future__ import annotations

import numpy as np

from ...export.gltf import SEGMENT_COLORS
from ..html import html_img, html_note, html_table
from ..pictures import (
    draw_skeleton,
    picture_panel,
    png_bytes,
    render_mesh_ortho,
    splat_points_ortho,
    view_dirs,
)
from ..rundata import RunData


def template_section(run: RunData, height_px: int) -> str:
    tpl = run.template
    if tpl is None:
        return html_note("Omitted: template/template.npz is missing (no template built yet).")
    from ...skeleton_spec import segment_names

    names = segment_names()
    front, side = view_dirs(tpl.points, tpl.vertices)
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
        draw_skeleton(img, tpl.points, front, frame_pts, height_px)
        pics.append((f"sample ({len(samp)} voxels) + skeleton", img))
    picture = picture_panel([pics], names)
    counts = np.bincount(tpl.vertex_labels, minlength=len(names))
    cap = (f"Template of frame {tpl.frame}: {len(tpl.vertices)} vertices, {len(tpl.faces)} faces; "
           f"{len(vox)} hull voxels of {tpl.voxel_size * 100:.1f} cm; sample of {len(tpl.sample)} voxels. "
           f"Smallest segment: {names[int(np.argmin(counts))]} ({int(counts.min())} vertices).")
    parts = [html_img(png_bytes(picture), "template, hull and segmentation", cap)]
    seg_rows = [(n, str(int(counts[i])), str(int(np.count_nonzero(tpl.voxel_labels == i))),
                 str(int(np.count_nonzero(tpl.sample_labels == i)))) for i, n in enumerate(names)]
    parts.append(html_table(seg_rows, header=("segment", "vertices", "hull voxels", "sample voxels")))
    return "\n".join(parts)
