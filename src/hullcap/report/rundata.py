"""What the report reads of a run folder (through :class:`hullcap.runfolder.RunFolder`) and of
its take, and the choices made from it (frame numbers, the estimated surfaces, the pictured
frames). Unreadable files are noted in :attr:`RunData.problems`, not raised.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import HullcapError, HullcapWarning
from ..runfolder import RunFolder


@dataclass
class RunData:
    """The arrays and records of a run folder the report shows (None where missing); ``problems``:
    one sentence per file that could not be read."""

    root: Path
    run: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    frames: np.ndarray | None = None
    joint_names: list[str] | None = None
    joints: np.ndarray | None = None
    chi: np.ndarray | None = None
    seg_dist: np.ndarray | None = None
    D: np.ndarray | None = None
    confidence: np.ndarray | None = None
    lost: np.ndarray | None = None
    surf_vertices: np.ndarray | None = None
    surf_faces: np.ndarray | None = None
    surf_frames: np.ndarray | None = None
    template: object = None
    problems: list[str] = field(default_factory=list)


def _read_json_noting(path: Path, read, problems: list[str]) -> dict:
    """``read()`` of a JSON file of the run, ``{}`` when it is missing or unreadable (noted)."""
    if not path.is_file():
        return {}
    try:
        return read()
    except HullcapError as exc:  # the report says so and goes on
        problems.append(f"{path.name} cannot be read ({exc})")
        return {}


def _read_npz_noting(rf: RunFolder, path: Path, problems: list[str]) -> dict | None:
    """Every array of an npz file of the run, None when it is missing or unreadable (noted)."""
    if not path.is_file():
        return None
    try:
        return rf.arrays(path)
    except HullcapError as exc:  # truncated or foreign file: the report says so and goes on
        problems.append(str(exc))
        return None


def load_run(root: Path) -> RunData:
    """What the report shows of the run folder ``root``: the record, metrics, final motion,
    tracking arrays, surfaces and template, each left None (or empty) when missing."""
    rf = RunFolder(root)
    r = RunData(root)
    r.run = _read_json_noting(rf.record_path, rf.record, r.problems)
    r.metrics = _read_json_noting(rf.metrics_path, rf.metrics, r.problems)
    j = _read_npz_noting(rf, rf.joints_path(), r.problems)
    if j is not None and "names" in j and "positions" in j:
        r.joint_names = [str(n) for n in j["names"]]
        r.joints = j["positions"].astype(np.float64)
    p = _read_npz_noting(rf, rf.poses_path(), r.problems)
    if p is not None:
        r.chi = p.get("chi")
        if "frames" in p:
            r.frames = p["frames"].astype(np.int64)
    t = _read_npz_noting(rf, rf.tracking_path, r.problems)
    if t is not None:
        r.seg_dist = t.get("segment_distance")
        r.D = t.get("D")
        r.confidence = t.get("confidence")
        r.lost = t.get("lost")
        if r.frames is None and "frames" in t:
            r.frames = t["frames"].astype(np.int64)
    s = _read_npz_noting(rf, rf.surfaces_path, r.problems)
    if s is not None and "vertices" in s and "faces" in s:
        r.surf_vertices = s["vertices"]
        r.surf_faces = s["faces"].astype(np.int64)
        r.surf_frames = s["frames"].astype(np.int64) if "frames" in s else None
        if r.frames is None and r.surf_frames is not None:
            r.frames = r.surf_frames
    if rf.has_template():
        try:
            r.template = rf.template()
        except HullcapError as exc:
            r.problems.append(str(exc))
    return r


def open_report_take(take, run: RunData):
    """(Take or None, note)."""
    from ..take import Take, open_take

    if isinstance(take, Take):
        return take, ""
    src = take
    if src is None:
        if not run.run.get("take"):
            return None, "no take given and run.json names none"
        src, reason = RunFolder(run.root).take_path()
        if src is None:
            left_out = "the report leaves out the cameras, the ground truth and the take's frame rate"
            warnings.warn(f"{reason}: {left_out}; pass --take", HullcapWarning, stacklevel=2)
            return None, f"{reason}: {left_out} (pass --take TAKE to include them)"
    try:
        return open_take(src, check_files=False), ""
    except HullcapError as exc:
        return None, f"the take cannot be opened: {exc}"


def run_frames(run: RunData, take) -> np.ndarray | None:
    if run.frames is not None:
        return run.frames
    n = next((len(a) for a in (run.joints, run.chi, run.seg_dist, run.surf_vertices) if a is not None), None)
    if n is None:
        return None
    if take is not None and len(take.frames) >= n:
        return np.asarray(take.frames[:n], dtype=np.int64)
    return np.arange(n)


def estimated_surfaces(run: RunData):
    """(vertices (F, V, 3) or None, faces, labels or None, frames, description)."""
    if run.surf_vertices is not None:
        labels = None
        if run.template is not None and len(run.template.vertices) == run.surf_vertices.shape[1]:
            labels = run.template.vertex_labels
        return run.surf_vertices.astype(np.float64), run.surf_faces, labels, run.surf_frames, \
            "the estimated surfaces (surfaces/surfaces.npz)"
    if run.template is not None and run.chi is not None:
        from ..export.gltf import rigid_weights
        from ..skinning import lbs

        tpl = run.template
        sk = tpl.skeleton()
        T, _ = sk.fk(np.atleast_2d(run.chi))
        V = lbs(tpl.vertices, rigid_weights(tpl.vertex_labels, len(sk.segment_names)), T)
        return V, tpl.faces, tpl.vertex_labels, run.frames, \
            "the template posed by the tracked poses (no surfaces/ yet; rigid by segment)"
    return None, None, None, None, ""


def lost_frame_numbers(run: RunData, frames) -> list[int] | None:
    """Frame numbers the tracker reported lost (tracking.npz ``lost``), None when not recorded."""
    if run.lost is None or run.confidence is None:
        return None
    x = frames if frames is not None and len(frames) == len(run.lost) else np.arange(len(run.lost))
    ok = np.isfinite(np.asarray(run.confidence, dtype=np.float64))
    return [int(f) for f, lost, k in zip(x, run.lost, ok) if lost and k]


def frame_ranges(frames: list[int]) -> str:
    """"3–7, 12, 15–16" for a sorted list of frame numbers (consecutive runs joined)."""
    out, start, prev = [], None, None
    for f in frames + [None]:
        if start is not None and (f is None or f != prev + 1):
            out.append(f"{start}" if start == prev else f"{start}–{prev}")
            start = None
        if f is not None and start is None:
            start = f
        prev = f
    return ", ".join(out)


def metrics_mismatch(run: RunData, n: int) -> np.ndarray | None:
    for k, v in run.metrics.items():
        if "silhouette" in k and "mismatch" in k and isinstance(v, list) and len(v) == n:
            try:
                return np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                continue
    return None


def take_masks(take, frame: int, cache: dict) -> list:
    """The take's masks of a frame, read once per report (the overlays reuse the mismatch's)."""
    if frame not in cache:
        cache[frame] = take.masks(frame)
    return cache[frame]


def pick_frames(frames: np.ndarray, k: int) -> list[int]:
    if frames is None or len(frames) == 0 or k <= 0:
        return []
    idx = np.unique(np.linspace(0, len(frames) - 1, min(k, len(frames))).round().astype(int))
    return [int(i) for i in idx]
