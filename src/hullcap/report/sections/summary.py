"""Report section ``summary``: the run record (``run.json``) and the summary numbers of
``metrics.json``.
"""

from __future__ import annotations

from ..html import flatten_record, fmt_value, html_note, html_table
from ..rundata import RunData, frame_ranges, lost_frame_numbers


def summary_section(run: RunData, take, take_note: str, frames) -> str:
    parts = []
    rr = run.run
    basic = [("run folder", str(run.root))]
    if take is not None:
        basic.append(("take", str(take.root)))
        basic.append(("cameras", f"{len(take.cameras)}: " + ", ".join(take.camera_names)))
        basic.append(("take fps", fmt_value(take.fps)))
        src = take.meta.get("source") or {}
        if src:
            basic.append(("source", ", ".join(f"{k}={v}" for k, v in src.items())))
    elif take_note:
        basic.append(("take", take_note))
    if frames is not None and len(frames):
        basic.append(("frames", f"{len(frames)} ({int(frames[0])} … {int(frames[-1])})"))
    params = rr.get("params") if isinstance(rr.get("params"), dict) else rr.get("parameters")
    params = params if isinstance(params, dict) else {}
    for key, label in (("command", "command"), ("method", "method"), ("init_joints", "initial joints"),
                       ("voxel_size", "voxel size (m)"), ("seed", "seed")):
        v = rr.get(key, params.get(key))
        if v is not None and not isinstance(v, (dict, list)):
            basic.append((label, fmt_value(v)))
    if isinstance(rr.get("fps"), (int, float)):
        basic.append(("tracking speed (frames/s)", fmt_value(rr["fps"])))
    lost = lost_frame_numbers(run, frames)
    if lost is not None:
        basic.append(("frames with tracking lost", (f"{len(lost)}: " + frame_ranges(lost)) if lost else "none"))
    secs = rr.get("seconds") if isinstance(rr.get("seconds"), dict) else {}
    if isinstance(secs.get("wall"), (int, float)):
        basic.append(("wall time (s)", fmt_value(secs["wall"])))
    parts.append(html_table(basic))
    scal = [(k, fmt_value(v)) for k, v in run.metrics.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if scal:
        parts.append("<h3>Metrics (metrics.json)</h3>")
        parts.append(html_table(scal, header=("metric", "value")))
    elif not run.metrics:
        parts.append(html_note("metrics.json is missing (hullcap eval writes it)."))
    stage = [(k, fmt_value(v)) for k, v in secs.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    per = rr.get("seconds_per_frame") if isinstance(rr.get("seconds_per_frame"), dict) else {}
    if stage:
        parts.append("<h3>Time per stage</h3>")
        parts.append(html_table([(k, v, fmt_value(per[k]) if isinstance(per.get(k), (int, float)) else "")
                             for k, v in stage], header=("stage", "seconds", "per frame")))
    if rr:
        flat = flatten_record(rr)
        parts.append(f"<details><summary>Full run record (run.json, {len(flat)} entries)</summary>")
        parts.append(html_table(flat, header=("key", "value")))
        parts.append("</details>")
    else:
        parts.append(html_note("run.json is missing: no parameters, versions or timings to show."))
    if run.problems:
        parts.append(html_note("Unreadable files: " + "; ".join(run.problems)))
    return "\n".join(parts)
