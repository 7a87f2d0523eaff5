"""The HTML report of a run (``OUT/report.html``): one self-contained file, readable offline.

Everything is inline: CSS in a ``<style>`` element, pictures as base64 PNG ``data:`` URIs, no
scripts, no fonts, no links out of the file. Sections (each an ``<h2>`` with a fixed id, one
module of :mod:`hullcap.report.sections` each), and what each needs; a section whose inputs are
missing is replaced by a note saying why:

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
- ``files``: what the run folder holds (numbered files of one family on one row).

The estimated surface is ``surfaces/surfaces.npz`` when present, else the template posed by the
tracked poses (``poses.npz``; LBS rigid by label), else none. The run folder is read through
:class:`hullcap.runfolder.RunFolder` (:mod:`.rundata`); pictures are :mod:`.pictures`, figures
:mod:`.plots`, the page :mod:`.html` and :mod:`.document` (``hullcap report``: :mod:`hullcap.cli.report`).
"""

from .document import write_report
from .pictures import (
    CONTOUR_RGB,
    EXTRA_RGB,
    MISSED_RGB,
    overlay_picture,
    render_mesh_ortho,
    splat_points_ortho,
)

__all__ = [
    "CONTOUR_RGB",
    "EXTRA_RGB",
    "MISSED_RGB",
    "overlay_picture",
    "render_mesh_ortho",
    "splat_points_ortho",
    "write_report",
]
