"""Whether a run folder holds a finished run, or what an interruption left of one.

A run is complete when the tracker wrote its final record (``run.json`` ``"complete": true``,
or, in a record without that key, every selected frame tracked) and, where the surface stage
started (``surfaces/frames/``), every tracked frame has its surface. :func:`run_status` says so;
``hullcap eval`` and ``hullcap report`` warn and mark their output when a run is not complete,
so that two tracked frames of seven never pass for a result.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

from .errors import HullcapWarning

__all__ = ["run_status", "warn_if_incomplete"]


def run_status(run_dir: str | Path) -> dict:
    """What ``run_dir`` holds: ``{"complete", "tracked", "selected", "surfaces", "problems"}``.

    ``tracked`` / ``selected``: frames tracked and frames the run was asked for (None when
    ``run.json`` does not say); ``surfaces``: frames with a surface (None when the stage did not
    start); ``problems``: one sentence per unfinished stage (empty when complete).
    """
    run_dir = Path(run_dir)
    rec = {}
    try:
        rec = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        pass
    fr = rec.get("frames") if isinstance(rec, dict) else None
    fr = fr if isinstance(fr, dict) else {}
    tracked, selected = fr.get("count"), fr.get("selected")
    tracked = tracked if isinstance(tracked, int) else None
    selected = selected if isinstance(selected, int) else None
    problems = []
    if not rec:
        problems.append("no run.json (the tracker has not finished a checkpoint)")
    done = rec.get("complete") if isinstance(rec, dict) else None
    if done is None and tracked is not None and selected is not None:
        done = tracked >= selected
    if rec and not done:
        if tracked is not None and selected is not None and tracked < selected:
            problems.append(f"{tracked} of {selected} frames tracked")
        else:
            problems.append("tracking did not finish (its backward pass was interrupted)")
    surf_dir = run_dir / "surfaces" / "frames"
    surfaces = None
    if surf_dir.is_dir():
        surfaces = sum(1 for p in surf_dir.glob("*.npz") if not p.name.startswith("."))
        if tracked is not None and surfaces < tracked:
            problems.append(f"{surfaces} of {tracked} frames have a surface")
    return {"complete": not problems, "tracked": tracked, "selected": selected, "surfaces": surfaces,
            "problems": problems}


def warn_if_incomplete(run_dir: str | Path, status: dict | None = None) -> dict:
    """:func:`run_status`, with a :class:`HullcapWarning` naming the folder when it is not complete."""
    status = run_status(run_dir) if status is None else status
    if not status["complete"]:
        warnings.warn(f"{run_dir}: the run is incomplete ({'; '.join(status['problems'])}): what follows covers "
                      "the finished part only; re-run the same command to finish it", HullcapWarning, stacklevel=2)
    return status
