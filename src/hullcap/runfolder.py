"""A run folder on disk: the name, format, reader and writer of every file a run holds.

The counterpart of :mod:`hullcap.take` (a take is what a run reads; a run folder is what it
writes). Layout (see docs/outputs.md)::

    OUT/
      run.json                   the run record (tracker; the pipeline adds its stage times)
      checkpoint.npz             the tracker's resume state (its own format, hullcap.track.run)
      template/                  template.npz, template.ply (hullcap.template.Template)
      joints.npz                 names (20,), positions (frames, 20, 3) m [, frames]
      poses.npz                  chi (frames, 42), dof_names (42,), frames (frames,) [, stage]
      tracking.npz               segment_distance (frames, 15) m, D, frames, confidence, lost, …
      motion.bvh                 the motion as BVH (hullcap.export_bvh)
      joints_tracking.npz        the tracker's joints.npz, kept when the surface stage refines it
      poses_tracking.npz         the tracker's poses.npz, likewise
      surfaces/surfaces.npz      vertices (frames, V, 3), faces, frames, labels, weights
      surfaces/<frame:06d>.ply   one mesh per frame
      surfaces/frames/<frame:06d>.npz   the surface stage's per-frame results (resume)
      surface_metrics.json       the surface stage's measures
      metrics.json               what ``hullcap eval`` computed
      joints.csv, metrics.csv, animation.glb, report.html   exports
      joints.trc, joints.c3d     marker trajectories (hullcap.export.markers)

The motion comes in two kinds (:meth:`RunFolder.motion_files`): ``"final"`` (``poses.npz`` /
``joints.npz``: the refined motion where the surface stage ran, else the tracker's) and
``"tracking"`` (``poses_tracking.npz`` / ``joints_tracking.npz``: the tracker's own, which the
surface stage keeps before it replaces the final files). A run is complete when the tracker wrote
its final record and, where the surface stage started, every tracked frame has its surface
(:func:`run_status`). Every file is written atomically (:mod:`hullcap.io_utils`).
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np

from .errors import HullcapError, HullcapWarning
from .io_utils import atomic_path, load_npz, read_json, save_npz, write_json

__all__ = ["DEFAULT_FPS", "MOTION_KINDS", "RunFolder", "load_points", "run_status", "warn_if_incomplete"]

#: frames per second the exports assume when neither the caller nor the run's take says
DEFAULT_FPS = 30.0

RECORD = "run.json"
CHECKPOINT = "checkpoint.npz"
TEMPLATE = "template"
JOINTS = "joints.npz"
POSES = "poses.npz"
TRACKING = "tracking.npz"
BVH = "motion.bvh"
SURFACES = "surfaces"
SURFACE_METRICS = "surface_metrics.json"
METRICS = "metrics.json"
JOINTS_CSV = "joints.csv"
METRICS_CSV = "metrics.csv"
GLB = "animation.glb"
TRC = "joints.trc"
C3D = "joints.c3d"
REPORT = "report.html"
SCENE = "scene.npz"

#: The two kinds of motion a run folder holds: the final one and the tracker's own.
MOTION_KINDS = ("final", "tracking")


def load_points(path: Path) -> tuple[list[str], np.ndarray]:
    """Named points of a ``joints.npz`` file (a run's, or a take's ground truth).

    Parameters
    ----------
    path : Path
        An ``.npz`` file with ``names`` (P,) and ``positions`` (frames, P, 3).

    Returns
    -------
    names : list of str
        The P point names.
    positions : ndarray
        (frames, P, 3) float64, metres.
    """
    path = Path(path)
    z = load_npz(path, "joints file", ["names", "positions"], numeric=["positions"])
    names, pos = z["names"].ravel(), z["positions"]
    if pos.ndim != 3 or pos.shape[1:] != (names.size, 3):
        raise HullcapError(f"{path}: 'positions' has shape {pos.shape}, expected (frames, {names.size}, 3) for its "
                           f"{names.size} names")
    return [str(n) for n in names], pos.astype(np.float64)


class RunFolder:
    """The files of one run folder ``root`` (see the module docstring for the layout).

    Parameters
    ----------
    root : str or Path
        The run folder (``hullcap run TAKE --out ROOT``); nothing is read on construction.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunFolder({str(self.root)!r})"

    # ------------------------------------------------------------------ paths
    @property
    def record_path(self) -> Path:
        return self.root / RECORD

    @property
    def checkpoint_path(self) -> Path:
        return self.root / CHECKPOINT

    @property
    def template_dir(self) -> Path:
        return self.root / TEMPLATE

    @property
    def tracking_path(self) -> Path:
        return self.root / TRACKING

    @property
    def bvh_path(self) -> Path:
        return self.root / BVH

    @property
    def surfaces_dir(self) -> Path:
        return self.root / SURFACES

    @property
    def surfaces_path(self) -> Path:
        return self.root / SURFACES / "surfaces.npz"

    @property
    def surface_frames_dir(self) -> Path:
        return self.root / SURFACES / "frames"

    @property
    def surface_metrics_path(self) -> Path:
        return self.root / SURFACE_METRICS

    @property
    def metrics_path(self) -> Path:
        return self.root / METRICS

    @property
    def joints_csv_path(self) -> Path:
        return self.root / JOINTS_CSV

    @property
    def metrics_csv_path(self) -> Path:
        return self.root / METRICS_CSV

    @property
    def glb_path(self) -> Path:
        return self.root / GLB

    @property
    def trc_path(self) -> Path:
        return self.root / TRC

    @property
    def c3d_path(self) -> Path:
        return self.root / C3D

    @property
    def scene_path(self) -> Path:
        """The static scenery removed from every hull (:class:`hullcap.carve.scene.StaticScene`)."""
        return self.root / SCENE

    @property
    def report_path(self) -> Path:
        return self.root / REPORT

    def motion_files(self, kind: str = "final") -> dict[str, Path]:
        """``{"poses": path, "joints": path}`` of the motion of ``kind`` (:data:`MOTION_KINDS`)."""
        if kind not in MOTION_KINDS:
            raise HullcapError(f"motion kind {kind!r}: expected one of {', '.join(MOTION_KINDS)}")
        suffix = "" if kind == "final" else "_tracking"
        return {"poses": self.root / f"poses{suffix}.npz", "joints": self.root / f"joints{suffix}.npz"}

    def poses_path(self, kind: str = "final") -> Path:
        return self.motion_files(kind)["poses"]

    def joints_path(self, kind: str = "final") -> Path:
        return self.motion_files(kind)["joints"]

    def surface_frame_path(self, frame: int) -> Path:
        """``surfaces/frames/<frame:06d>.npz``: one frame's surface-stage results."""
        return self.surface_frames_dir / f"{frame:06d}.npz"

    def surface_ply_path(self, frame: int) -> Path:
        """``surfaces/<frame:06d>.ply``: one frame's surface mesh."""
        return self.surfaces_dir / f"{frame:06d}.ply"

    # -------------------------------------------------------------- presence
    def has_template(self) -> bool:
        return (self.template_dir / "template.npz").is_file()

    def has_poses(self, kind: str = "final") -> bool:
        return self.poses_path(kind).is_file()

    def has_joints(self, kind: str = "final") -> bool:
        return self.joints_path(kind).is_file()

    def has_tracking(self) -> bool:
        return self.tracking_path.is_file()

    def has_surfaces(self) -> bool:
        return self.surfaces_path.is_file()

    def is_tracked(self) -> bool:
        """Whether the tracker's outputs the surface stage starts from are there (poses, template/)."""
        return self.has_poses() and self.template_dir.is_dir()

    # --------------------------------------------------------------- readers
    def record(self) -> dict:
        """The run record (``run.json``); ``{}`` when there is none. HullcapError when unreadable."""
        return read_json(self.record_path, RECORD) if self.record_path.is_file() else {}

    def take_path(self) -> tuple[Path | None, str]:
        """The take this run was made from, found wherever the record lets it be found.

        ``run.json`` ``"take"`` is the path as the user typed it (maybe relative to the directory
        ``hullcap run`` started in, which need not be the current one). Tried in order: the
        recorded path if absolute; ``"take_abs"`` (the tracker's absolute path); ``params.take``
        (older records hold the resolved path there); the recorded path against ``"made_in"``
        (the directory the run was made from), against the directory implied by a relative
        ``"out"``, then against the run folder's parent. The current directory is never used:
        it says nothing about where the run was made.

        Returns
        -------
        path : Path or None
            The take folder (one holding ``take.json``), None when none of the candidates is.
        reason : str
            Empty when found; else why not, naming the recorded path and the places tried.
        """
        rec = self.record()
        take = rec.get("take")
        if take is None or take == "":
            return None, f"{self.record_path} names no take"
        if not isinstance(take, str):
            raise HullcapError(f"{self.record_path}: 'take' must be the take folder's path, got {take!r}")
        tried = []
        for cand in _take_candidates(self.root, rec, Path(take)):
            if cand in tried:
                continue
            tried.append(cand)
            if (cand / "take.json").is_file():
                return cand, ""
        where = ", ".join(str(c) for c in tried)
        return None, f"{self.record_path} records the take {take!r}, which is not there (looked in {where})"

    def find_take(self, left_out: str) -> Path | None:
        """:meth:`take_path`, with a :class:`~hullcap.errors.HullcapWarning` naming the recorded
        path and saying what is ``left_out`` when the take is gone (a run without its take still
        shows, but never silently without the parts that need it)."""
        path, reason = self.take_path()
        if path is None and self.record_path.is_file() and self.record().get("take"):
            warnings.warn(f"{reason}: {left_out}; pass the take folder explicitly to include them",
                          HullcapWarning, stacklevel=2)
        return path

    def metrics(self) -> dict:
        """``metrics.json`` (``hullcap eval``); ``{}`` when there is none."""
        return dict(read_json(self.metrics_path, METRICS)) if self.metrics_path.is_file() else {}

    def surface_metrics(self) -> dict:
        """``surface_metrics.json`` (the surface stage); ``{}`` when there is none."""
        p = self.surface_metrics_path
        return read_json(p, SURFACE_METRICS) if p.is_file() else {}

    def template(self):
        """The run's :class:`hullcap.template.Template` (``template/``)."""
        from .template import Template

        return Template.load(self.template_dir)

    def points(self, kind: str = "final") -> tuple[list[str], np.ndarray]:
        """Names (20) and positions (frames, 20, 3) m of the motion of ``kind`` (:func:`load_points`)."""
        return load_points(self.joints_path(kind))

    def poses(self, kind: str = "final", keys=("chi",), *, optional=("frames",),
              numeric=("chi", "frames")) -> dict[str, np.ndarray]:
        """Arrays of the poses file of ``kind``: ``keys`` required, those of ``optional`` it holds.

        Returns
        -------
        dict
            ``chi`` (frames, 42) pose parameters, ``dof_names`` (42,), ``frames`` (frames,) take
            frame numbers, ``stage`` (``"surface"`` in the surface stage's refined poses).
        """
        return load_npz(self.poses_path(kind), "poses file", list(keys), optional=optional, numeric=list(numeric))

    def tracking(self, *, optional=None, numeric=("segment_distance", "confidence", "frames", "lost")
                 ) -> dict[str, np.ndarray]:
        """Arrays of ``tracking.npz`` (``optional``: the names wanted, None: all); see docs/outputs.md.

        Returns
        -------
        dict
            ``segment_distance`` (frames, 15) m (the paper's per-segment distance), ``D``
            (frames,), ``frames``, ``confidence`` (frames,) in [0, 1], ``lost`` (frames,) bool,
            ``outside`` (frames, 15), ``unexplained``, ``severed_fallback``, ``seconds``, …
        """
        return load_npz(self.tracking_path, "tracking file", [], optional=optional, numeric=list(numeric))

    def take_fps(self, left_out: str | None = None) -> float | None:
        """The frames per second of the run's take: ``take.json``'s ``fps`` of the take that
        ``run.json`` names, found by :meth:`take_path` (``run.json``'s own ``fps`` is the tracking
        speed, not this); None when the record, the take or its ``fps`` is not there, with the
        warning of :meth:`find_take` when ``left_out`` says what the caller then does without it.
        HullcapError when that ``fps`` is not a positive number."""
        if not self.record_path.is_file():
            return None
        take = self.find_take(left_out) if left_out is not None else self.take_path()[0]
        tj = take / "take.json" if take is not None else None
        if tj is None or not tj.is_file():
            return None
        fps = read_json(tj, "take.json").get("fps")
        if fps is None:
            return None
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or not fps > 0:
            raise HullcapError(f"{tj}: 'fps' must be a positive number, got {fps!r}")
        return float(fps)

    def frames(self) -> np.ndarray | None:
        """(frames,) int64 take frame numbers of the run (``poses.npz``, else ``tracking.npz``);
        None when neither records them."""
        for p in (self.poses_path(), self.tracking_path):
            if p.is_file():
                z = load_npz(p, f"{p.stem} file", [], optional=["frames"], numeric=["frames"])
                if "frames" in z:
                    return z["frames"].astype(np.int64).ravel()
        return None

    def surfaces(self, keys=("vertices",), *, optional=("frames", "weights"),
                 numeric=("vertices", "frames", "weights")) -> dict[str, np.ndarray]:
        """Arrays of ``surfaces/surfaces.npz``: ``vertices`` (frames, V, 3) m, ``faces`` (T, 3),
        ``frames``, ``labels`` (V,), ``weights`` (V, 15) skin weights."""
        return load_npz(self.surfaces_path, "surfaces file", list(keys), optional=optional, numeric=list(numeric))

    def surface_frame(self, frame: int) -> dict[str, np.ndarray]:
        """One frame's surface-stage results (``surfaces/frames/<frame:06d>.npz``): ``vertices``
        (V, 3) float32, ``chi`` (42,), ``mismatch`` (cameras,), ``mismatch_skinned``, and
        ``refined``, ``error_to_gt`` (2,) m where recorded."""
        return load_npz(self.surface_frame_path(frame), "surface frame file",
                        ["vertices", "chi", "mismatch", "mismatch_skinned"])

    def arrays(self, path: Path, keys=()) -> dict[str, np.ndarray]:
        """Every array of one of the run's ``.npz`` files, named by its file name in messages
        (the readers that show what a folder holds: report, viewer); ``keys`` required."""
        path = Path(path)
        return load_npz(path, path.name, list(keys))

    def status(self) -> dict:
        """:func:`run_status` of this folder."""
        return run_status(self.root)

    # --------------------------------------------------------------- writers
    def write_motion(self, skeleton, chi: np.ndarray, frames) -> None:
        """The tracker's ``joints.npz`` and ``poses.npz`` (in that order).

        Parameters
        ----------
        skeleton : hullcap.skeleton.Skeleton
            Gives the point names, the points of ``chi`` and the dof names.
        chi : ndarray
            (frames, 42) pose parameters.
        frames : sequence of int
            (frames,) take frame numbers.
        """
        frames_a = np.asarray(frames, dtype=np.int64)
        P = skeleton.points(chi) if len(chi) else np.zeros((0, len(skeleton.point_names), 3))
        save_npz(self.joints_path(), names=np.array(skeleton.point_names), positions=P, frames=frames_a)
        save_npz(self.poses_path(), chi=chi, dof_names=np.array(skeleton.dof_names), frames=frames_a)

    def write_tracking(self, skeleton, frames, segment_distance, D, seconds, stages, outside, unexplained,
                       confidence, lost, severed, model=None) -> None:
        """The tracker's ``tracking.npz``.

        Parameters
        ----------
        skeleton : hullcap.skeleton.Skeleton
            Gives the segment names.
        frames : sequence of int
            (F,) take frame numbers.
        segment_distance : ndarray
            (F, 15) m, the paper's per-segment distance; ``D`` (F,) its total.
        seconds : ndarray
            (F, len(stages)) seconds per stage; ``stages`` the stage names.
        outside, unexplained, confidence, lost, severed : ndarray
            (F, 15), (F,), (F,), (F,) bool, (F,) bool: the tracking confidence
            (:mod:`hullcap.track.confidence`) and the frames carved allowing one miss.
        model : ndarray, optional
            (F, 18) the skeleton's check against the silhouettes per frame
            (:func:`hullcap.track.modelcheck.frame_terms`), saved as ``model_limb_out`` (F, 15),
            ``model_silhouette_unexplained``, ``model_handedness`` and ``model_asymmetry`` (F,).
        """
        extra = {} if model is None else {"model_limb_out": model[:, :-3], "model_silhouette_unexplained": model[:, -3],
                                          "model_handedness": model[:, -2], "model_asymmetry": model[:, -1]}
        save_npz(self.tracking_path, segment_distance=segment_distance, D=D,
                 frames=np.asarray(frames, dtype=np.int64), segment_names=np.array(skeleton.segment_names),
                 seconds=seconds, stages=np.array(stages), outside=outside, unexplained=unexplained,
                 confidence=confidence, lost=lost, severed_fallback=np.asarray(severed, bool), **extra)

    def write_bvh(self, skeleton, chi: np.ndarray, fps: float) -> None:
        """``motion.bvh`` of poses ``chi`` (frames, 42) at ``fps`` (:func:`hullcap.export_bvh.export_bvh`)."""
        from .export_bvh import export_bvh

        export_bvh(self.bvh_path, skeleton, chi, fps)

    def write_record(self, record: dict) -> None:
        """``run.json``."""
        write_json(self.record_path, record)

    def write_tracking_outputs(self, skeleton, frames, chi, D, segment_distance, seconds, stages, outside,
                               unexplained, confidence, lost, severed, record: dict, model=None) -> None:
        """Everything the tracker writes at a checkpoint and at its end, in its order:
        ``joints.npz``, ``poses.npz`` (:meth:`write_motion`), ``tracking.npz``
        (:meth:`write_tracking`) and ``run.json``. ``motion.bvh`` is an export
        (:meth:`write_bvh`), written once tracking is done."""
        self.write_motion(skeleton, chi, frames)
        self.write_tracking(skeleton, frames, segment_distance, D, seconds, stages, outside, unexplained,
                            confidence, lost, severed, model)
        self.write_record(record)

    def keep_tracking_motion(self) -> None:
        """Copy the tracker's ``poses.npz`` / ``joints.npz`` to the ``"tracking"`` kind before the
        surface stage replaces them; a ``poses.npz`` with a ``stage`` mark is already refined, so
        an existing copy is kept then."""
        from_tracker = "stage" not in load_npz(self.poses_path(), "poses file", ["chi"], optional=["stage"])
        if from_tracker or not self.has_poses("tracking"):
            final, tracking = self.motion_files("final"), self.motion_files("tracking")
            for name in ("poses", "joints"):
                with atomic_path(tracking[name]) as tmp:
                    shutil.copyfile(final[name], tmp)

    def write_surface_frame(self, frame: int, **arrays) -> None:
        """One frame's surface-stage results (see :meth:`surface_frame`)."""
        save_npz(self.surface_frame_path(frame), **arrays)

    def write_surfaces(self, vertices, faces, frames, labels, weights) -> None:
        """``surfaces/surfaces.npz``: vertices (F, V, 3), faces int32, frames, labels int16,
        weights float32 (V, 15)."""
        save_npz(self.surfaces_path, vertices=vertices, faces=faces.astype(np.int32), frames=np.array(frames),
                 labels=labels.astype(np.int16), weights=weights.astype(np.float32))

    def write_surface_plys(self, frames, vertices, faces) -> None:
        """``surfaces/<frame:06d>.ply`` of each frame not written yet (vertices (F, V, 3) m)."""
        from .mesh.surface import save_mesh

        for f, v in zip(frames, vertices):
            p = self.surface_ply_path(f)
            if not p.is_file():
                save_mesh(p, v.astype(np.float64), faces)

    def write_refined_motion(self, skeleton, chi: np.ndarray, dof_names, frames, fps: float) -> None:
        """The surface stage's refined motion over the ``"final"`` kind: ``poses.npz`` (marked
        ``stage="surface"``), ``joints.npz`` (no ``frames``) and ``motion.bvh``."""
        points = skeleton.fk(chi)[1]
        save_npz(self.poses_path(), chi=chi, dof_names=np.array(dof_names), frames=np.array(frames),
                 stage=np.array("surface"))
        save_npz(self.joints_path(), names=np.array(skeleton.point_names), positions=points)
        self.write_bvh(skeleton, chi, fps)

    def write_surface_metrics(self, metrics: dict) -> None:
        write_json(self.surface_metrics_path, metrics)

    def write_metrics(self, metrics: dict) -> None:
        write_json(self.metrics_path, metrics)


def _take_candidates(root: Path, rec: dict, take: Path):
    """Absolute paths the recorded take ``take`` may be at (see :meth:`RunFolder.take_path`)."""
    if take.is_absolute():
        yield take
    for key in ("take_abs",):
        if isinstance(rec.get(key), str) and Path(rec[key]).is_absolute():
            yield Path(rec[key])
    params = rec.get("params")
    if isinstance(params, dict) and isinstance(params.get("take"), str) and Path(params["take"]).is_absolute():
        yield Path(params["take"])
    if take.is_absolute():
        return
    made_in = rec.get("made_in")
    if isinstance(made_in, str) and Path(made_in).is_absolute():
        yield Path(made_in) / take
    out = rec.get("out")
    here = root.resolve()
    if isinstance(out, str) and out and not Path(out).is_absolute():
        n = len(Path(out).parts)
        if n < len(here.parts) and here.parts[-n:] == Path(out).parts:
            yield here.parents[n - 1] / take
    yield here.parent / take


def run_status(run_dir: str | Path) -> dict:
    """Whether a run folder holds a finished run, or what an interruption left of one.

    A run is complete when the tracker wrote its final record (``run.json`` ``"complete": true``,
    or, in a record without that key, every selected frame tracked) and, where the surface stage
    started (``surfaces/frames/``), every tracked frame has its surface. ``hullcap eval`` and
    ``hullcap report`` warn and mark their output when it is not, so that two tracked frames of
    seven never pass for a result.

    Returns
    -------
    dict
        ``complete`` bool; ``tracked`` / ``selected``: frames tracked and frames the run was
        asked for (None when ``run.json`` does not say); ``surfaces``: frames with a surface
        (None when the stage did not start); ``problems``: one sentence per unfinished stage
        (empty when complete).
    """
    rf = RunFolder(run_dir)
    rec = {}
    try:
        rec = json.loads(rf.record_path.read_text(encoding="utf-8"))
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
    surf_dir = rf.surface_frames_dir
    surfaces = None
    if surf_dir.is_dir():
        surfaces = sum(1 for p in surf_dir.glob("*.npz") if not p.name.startswith("."))
        if tracked is not None and surfaces < tracked:
            problems.append(f"{surfaces} of {tracked} frames have a surface")
    return {"complete": not problems, "tracked": tracked, "selected": selected, "surfaces": surfaces,
            "problems": problems}


def warn_if_incomplete(run_dir: str | Path, status: dict | None = None) -> dict:
    """:func:`run_status`, with a :class:`~hullcap.errors.HullcapWarning` naming the folder when
    the run is not complete.

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    status : dict, optional
        A :func:`run_status` result already at hand.

    Returns
    -------
    dict
        The :func:`run_status` result.
    """
    status = run_status(run_dir) if status is None else status
    if not status["complete"]:
        warnings.warn(f"{run_dir}: the run is incomplete ({'; '.join(status['problems'])}): what follows covers "
                      "the finished part only; re-run the same command to finish it", HullcapWarning, stacklevel=2)
    return status
