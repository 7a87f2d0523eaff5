""":func:`write_report`: the report's sections assembled into one self-contained HTML file.
"""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import HullcapError
from .html import esc, html_document
from .rundata import (
    estimated_surfaces,
    load_run,
    open_report_take,
    pick_frames,
    run_frames,
)
from .sections.files import files_section
from .sections.joint_error import joint_error_section
from .sections.overlays import overlays_section
from .sections.scene import scene_section
from .sections.silhouettes import silhouettes_section
from .sections.skeleton import skeleton_section
from .sections.summary import summary_section
from .sections.surfaces import surfaces_section
from .sections.template import template_section
from .sections.tracking import tracking_section


def write_report(run_dir, take=None, out=None, *, overlay_frames: int = 3, mismatch_frames: int = 60,
                 tile_height: int = 260, picture_height: int = 360) -> Path:
    """Write the self-contained HTML report of a run folder.

    Missing parts (no surfaces, no ground truth, no take) are left out with a note; an
    incomplete run gets a warning and a banner. Written atomically.

    Parameters
    ----------
    run_dir : str or Path
        The run folder (docs/outputs.md, :class:`hullcap.runfolder.RunFolder`).
    take : str, Path or hullcap.take.Take, optional
        The take (default: ``run.json``'s ``take``).
    out : str or Path, optional
        The HTML file or a folder for ``report.html`` (default ``run_dir/report.html``).
    overlay_frames : int
        How many frames get overlays and surface pictures (evenly spaced, first and last included).
    mismatch_frames : int
        At most this many frames are rendered to measure the silhouette mismatch when
        metrics.json has no per-frame values.
    tile_height, picture_height : int
        Pixel heights of the overlay tiles and of the renderings.

    Returns
    -------
    Path
        The report written.
    """
    from .. import __version__
    from ..io_utils import atomic_path
    from ..runfolder import RunFolder, warn_if_incomplete

    t0 = time.perf_counter()
    root = Path(run_dir)
    if not root.is_dir():
        raise HullcapError(f"{root}: run folder does not exist")
    if out is None:
        out_path = RunFolder(root).report_path
    else:
        out_path = Path(out)
        if out_path.is_dir() or out_path.suffix.lower() not in (".html", ".htm"):
            out_path = out_path / "report.html"
    run = load_run(root)
    tk, take_note = open_report_take(take, run)
    frames = run_frames(run, tk)
    est = estimated_surfaces(run)
    if est[0] is not None and est[3] is None:
        est = est[:3] + (frames if frames is not None and len(frames) == len(est[0]) else None,) + est[4:]
    picks = pick_frames(est[3] if est[3] is not None else frames, overlay_frames)

    status = warn_if_incomplete(root)
    body = {}
    body["summary"] = summary_section(run, tk, take_note, frames)
    if not status["complete"]:
        body["summary"] = (f'<p class="alarm">Incomplete run: {esc("; ".join(status["problems"]))}. This report '
                           "covers the finished part only; re-run the same command to finish it.</p>"
                           + body["summary"])
    body["tracking"] = tracking_section(run, frames)
    cache: dict = {}
    body["silhouettes"] = silhouettes_section(run, tk, frames, est, mismatch_frames, cache)
    body["joint-error"] = joint_error_section(run, tk, frames)
    body["overlays"] = overlays_section(run, tk, est, picks, frames, tile_height, cache)
    body["skeleton"] = skeleton_section(run, tk, frames, tile_height, cache)
    body["surfaces"] = surfaces_section(run, tk, est, picks, picture_height)
    body["template"] = template_section(run, picture_height)
    body["scene"] = scene_section(run, tk, tile_height)
    body["files"] = files_section(root, out_path)

    doc = html_document(f"hullcap report: {root.resolve().name}", __version__, body)
    text = doc.replace("{SECONDS}", f"{time.perf_counter() - t0:.1f}")
    with atomic_path(out_path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return out_path
