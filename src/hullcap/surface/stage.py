"""The surface stage of a run: a time-consistent mesh sequence from the tracked motion.

For every tracked frame: LBS of the template by the tracked pose (eq. 10), deformation to the
silhouettes (eq. 11), per-segment rigid refinement (eq. 12) and a refined pose (the skeleton
fitted to the refined segments' joints). Reads what ``hullcap track`` wrote in a run folder
(``template/``, ``poses.npz``) and writes ``surfaces/`` and ``surface_metrics.json``; the
refined poses and joints replace ``poses.npz`` / ``joints.npz`` and the tracking-only ones are
kept as ``poses_tracking.npz`` / ``joints_tracking.npz``.

Each finished frame is kept in ``surfaces/frames/<frame>.npz``, so a re-run resumes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit, prange

from ..errors import HullcapError
from ..io_utils import load_npz


@dataclass
class SurfaceOptions:
    """Parameters of the surface stage (paper defaults: alpha 0.01, 8 iterations).

    ``refactor_every``, ``cg_steps``: eq. 11's system is factorized every ``refactor_every``
    iterations, the ones between solved by ``cg_steps`` preconditioned CG steps (1: every
    iteration factorized, exact; :class:`hullcap.surface.deform.SilhouetteDeformer`).
    """

    alpha: float = 0.01
    iterations: int = 8
    refactor_every: int = 1
    cg_steps: int = 3
    refine: bool = True       # eq. 12 refinement and refined poses
    ply: bool = True          # one PLY per frame besides surfaces.npz


def _joint_points_from_segments(sk, T: np.ndarray) -> np.ndarray:
    """(20, 3) named points moved by independent per-segment transforms T (15, 4, 4).

    A joint is shared by its segment and the parent: both place it, and the two agree only when
    T comes from forward kinematics; the mean of the two is the least-squares compromise.
    Posing is written out as ``R @ p + t`` (matmul), not :func:`hullcap.rigid.pose_points`
    (einsum): the two round differently.
    """
    rest = sk.rest_points
    Rt = lambda s, p: T[s, :3, :3] @ p + T[s, :3, 3]  # noqa: E731
    out = np.empty_like(rest)
    for i, s in enumerate(sk.point_segment):
        p = Rt(s, rest[i])
        par = sk.parents[s]
        is_joint = sk.point_names[i] == sk.spec["segments"][s]["joint"]
        if is_joint and par >= 0:
            p = 0.5 * (p + Rt(par, rest[i]))
        out[i] = p
    return out


class FrameSurface:
    """The per-frame surface step of one template: skin weights (eq. 9), the silhouette
    deformer (eq. 11) and the rigid refinement (eq. 12), built once; calling it on a pose gives
    that frame's surfaces and refined pose. Used by :func:`surface_run` for every tracked frame
    and by the tracker's feedback loop (``TrackOptions.feedback``: the refined pose of frame t
    starts frame t + 1, the paper's loop).

    Parameters
    ----------
    template : hullcap.template.Template
    options : SurfaceOptions, optional

    Notes
    -----
    The refined pose replaces the tracked one only where the template skinned by it matches the
    silhouettes no worse than skinned by the tracked pose: unconditional refinement hurt the
    frames tracking already had right (docs/design-notes/outputs.md).

    References
    ----------
    Paper section 6: :func:`hullcap.surface.weights.skin_weights` (eq. 9),
    :func:`hullcap.surface.deform.pose_template` (eq. 10),
    :class:`hullcap.surface.deform.SilhouetteDeformer` (eq. 11),
    :func:`hullcap.surface.reference.refine_pose` (eq. 12).
    """

    def __init__(self, template, options: SurfaceOptions | None = None):
        from ..skeleton import Skeleton
        from .deform import SilhouetteDeformer
        from .weights import skeleton_bones, skin_weights

        self.options = opt = options or SurfaceOptions()
        self.sk = Skeleton.from_points(template.points)
        self.v0, self.faces, self.labels = template.vertices, template.faces, template.vertex_labels
        self.W = skin_weights(self.v0, self.faces, self.labels, skeleton_bones(self.sk))
        self.deformer = SilhouetteDeformer(self.v0, self.faces, alpha=opt.alpha, iterations=opt.iterations,
                                           refactor_every=opt.refactor_every, cg_steps=opt.cg_steps)

    def __call__(self, chi: np.ndarray, cameras, masks) -> dict:
        """For pose ``chi`` (42,) and one frame's ``cameras`` and ``masks``: ``{"skinned" (V, 3),
        "deformed" (V, 3) m, "chi" (42,) the refined pose (``chi`` itself without refinement),
        "seconds": {"skin", "render+match+solve", "refine"}}``."""
        from .deform import pose_template, silhouette_mismatch
        from .reference import refine_pose

        chi = np.asarray(chi, dtype=np.float64)
        t0 = time.perf_counter()
        T = self.sk.fk(chi[None])[0][0]
        v_skin = pose_template(self.v0, self.W, T)
        t1 = time.perf_counter()
        v_def, info = self.deformer.deform(v_skin, cameras, masks)
        t2 = time.perf_counter()
        chi_ref, kept = chi, False
        # the first iteration rendered the skinned mesh (closed: the same silhouettes)
        per_cam_skin, _ = silhouette_mismatch(v_skin, self.faces, cameras, masks, rendered=info.rendered_input)
        if self.options.refine:
            T_ref, _ = refine_pose(self.v0, v_def, self.labels, self.W, T_init=T)
            cand = self.sk.fit_points(_joint_points_from_segments(self.sk, T_ref), chi0=chi, robust=False)
            # the refined pose must explain the silhouettes at least as well as the tracked one,
            # both skinned (label-free, and it follows the joint error: see the class docstring)
            v_ref = pose_template(self.v0, self.W, self.sk.fk(cand[None])[0][0])
            per_cam_ref, _ = silhouette_mismatch(v_ref, self.faces, cameras, masks)
            if np.nanmean(per_cam_ref) <= np.nanmean(per_cam_skin):
                chi_ref, kept = cand, True
        t3 = time.perf_counter()
        return {"skinned": v_skin, "deformed": v_def, "chi": chi_ref, "refined": kept,
                "mismatch_skinned": per_cam_skin,
                "seconds": {"skin": t1 - t0, "render+match+solve": t2 - t1, "refine": t3 - t2}}


@njit(parallel=True, cache=True)
def _touch_parallel(n):
    """A trivial parallel kernel: running it loads numba's threading layer."""
    s = 0
    for i in prange(n):
        s += i
    return s


def _frame_workers(n_todo: int) -> int:
    """Surface frames run side by side (threads) when numba may use more than one thread (not in
    a ``hullcap batch`` worker, which is given one) and its threading layer is thread-safe
    (OpenMP or TBB; the workqueue fallback must not be entered from two threads at once); else
    one at a time."""
    import numba

    threads = numba.get_num_threads()
    if n_todo < 2 or threads < 2:
        return 1
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel kernel has run yet: run one to load the layer
        _touch_parallel(4)
        layer = numba.threading_layer()
    return min(2, threads, n_todo) if layer in ("omp", "tbb") else 1


def _open_tracked_run(rf, take):
    """(take, template) of a tracked run folder ``rf`` (:class:`hullcap.runfolder.RunFolder`);
    ``take`` None: the one its ``run.json`` names."""
    from ..take import open_take

    run = rf.root
    if not rf.is_tracked():
        raise HullcapError(f"{run}: not a tracked run (needs poses.npz and template/; run hullcap track first)")
    record = rf.record()
    if take is None:
        if not record.get("take"):
            raise HullcapError(f"{run}/run.json does not say which take was tracked")
        take, reason = rf.take_path()
        if take is None:
            raise HullcapError(f"{reason}; pass the take folder explicitly")
    if not hasattr(take, "cameras"):
        take = open_take(take)
    return take, rf.template()


def _surface_frame_step(rf, step: FrameSurface, take, frames: list[int], chi_track: np.ndarray, gt):
    """``one_frame(i)``: compute frame ``frames[i]``'s surface from its tracked pose, save it
    (:meth:`hullcap.runfolder.RunFolder.write_surface_frame`) and return its stage seconds."""
    from .deform import silhouette_mismatch, surface_distance

    faces = step.faces

    def one_frame(i: int) -> dict:
        """Compute and save frame i; returns its stage seconds."""
        f = frames[i]
        masks = take.masks(f)
        cams = take.cameras
        out = step(chi_track[i], cams, masks)
        v_def, chi_ref = out["deformed"], out["chi"]
        t3 = time.perf_counter()
        per_cam, _ = silhouette_mismatch(v_def, faces, cams, masks)
        rec = {"vertices": v_def.astype(np.float32), "chi": chi_ref, "mismatch": per_cam,
               "mismatch_skinned": out["mismatch_skinned"], "refined": np.array(out["refined"])}
        if gt is not None:
            gi = take.frames.index(f)
            gv, gf = gt["vertices"][gi].astype(np.float64), gt["faces"]
            rec["error_to_gt"] = np.array([surface_distance(v_def, gv, gf).mean(),
                                           surface_distance(gv, v_def, faces).mean()])
        rf.write_surface_frame(f, **rec)
        t4 = time.perf_counter()
        return {**out["seconds"], "metrics": t4 - t3}

    return one_frame


def _run_frames(one_frame, todo: list[int], progress: bool) -> tuple[dict, float, int]:
    """Run ``one_frame`` on the frame indices ``todo``: ``(seconds per stage summed over them,
    wall seconds, frames run side by side)``."""
    timing = {"skin": 0.0, "render+match+solve": 0.0, "refine": 0.0, "metrics": 0.0}
    bar = None
    if progress and todo:
        from rich.progress import Progress

        bar = Progress(transient=False)
        bar.start()
        task = bar.add_task("surfaces", total=len(todo))
    try:
        # frames are independent given their poses: two at a time where numba's threading layer
        # allows kernels to be entered from several threads (the solver releases the GIL too)
        workers = _frame_workers(len(todo))
        t_wall = time.perf_counter()
        if workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(workers) as pool:
                results = pool.map(one_frame, todo)
                for sec in results:
                    for k, v in sec.items():
                        timing[k] += v
                    if bar is not None:
                        bar.update(task, advance=1)
        else:
            for i in todo:
                for k, v in one_frame(i).items():
                    timing[k] += v
                if bar is not None:
                    bar.update(task, advance=1)
        timing_wall = time.perf_counter() - t_wall
    finally:
        if bar is not None:
            bar.stop()
    return timing, timing_wall, workers


def _surface_metrics(take, frames: list[int], recs: list[dict], mism: np.ndarray, mism_skin: np.ndarray) -> dict:
    """The stage's measures: silhouette mismatch (deformed and skinned) per frame and camera, the
    refined frames and, against a synthetic take's meshes, the surface error in mm both ways."""
    with np.errstate(invalid="ignore"):
        per_frame = np.nanmean(mism, axis=1)
        per_frame_skin = np.nanmean(mism_skin, axis=1)
    metrics = {
        "silhouette_mismatch": float(np.nanmean(per_frame)),
        "silhouette_mismatch_skinned": float(np.nanmean(per_frame_skin)),
        "per_frame_silhouette_mismatch": [float(x) for x in per_frame],
        "per_camera_silhouette_mismatch": {c.name: float(np.nanmean(mism[:, k])) for k, c in enumerate(take.cameras)},
        "surface_frames": frames,
        "refined_frames": [f for f, r in zip(frames, recs) if "refined" in r and bool(r["refined"])],
    }
    if all("error_to_gt" in r for r in recs):
        err = np.stack([r["error_to_gt"] for r in recs]) * 1000.0
        metrics["surface_error_mm"] = float(err[:, 0].mean())
        metrics["surface_error_reverse_mm"] = float(err[:, 1].mean())
        metrics["per_frame_surface_error_mm"] = [float(x) for x in err[:, 0]]
    return metrics


def surface_run(run_dir: str | Path, take=None, *, options: SurfaceOptions | None = None,
                progress: bool = False) -> dict:
    """Run the surface stage on a tracked run folder.

    Parameters
    ----------
    run_dir : str or Path
        A run folder the tracker wrote (``template/``, ``poses.npz``); the stage keeps the
        tracker's motion as the ``"tracking"`` kind and writes ``surfaces/``, the refined motion
        over the ``"final"`` kind and ``surface_metrics.json`` (:class:`hullcap.runfolder.RunFolder`).
    take : Take or str or Path, optional
        The tracked take (default: the one ``run.json`` names).
    options : SurfaceOptions, optional
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The surface metrics (also written to ``run_dir/surface_metrics.json``): silhouette
        mismatch per frame and camera, ``surface_error_mm`` against true meshes, ``surface_seconds``.

    References
    ----------
    Paper section 6, per frame by :class:`FrameSurface`: skin weights (eq. 9), LBS (eq. 10),
    silhouette deformation (eq. 11), per-segment refinement (eq. 12).
    """
    from ..runfolder import RunFolder

    opt = options or SurfaceOptions()
    rf = RunFolder(run_dir)
    take, tpl = _open_tracked_run(rf, take)
    # poses.npz straight from the tracker (no "stage" mark) is the tracking-only motion: keep it
    rf.keep_tracking_motion()
    z = rf.poses("tracking", ["chi", "frames", "dof_names"], optional=())
    chi_track, frames = z["chi"].astype(np.float64), [int(f) for f in z["frames"].ravel()]
    dof_names = [str(n) for n in z["dof_names"].ravel()]
    step = FrameSurface(tpl, opt)
    sk, faces, labels, W = step.sk, step.faces, step.labels, step.W
    gt = None
    if take.has_groundtruth and (take.groundtruth_dir / "meshes.npz").is_file():
        gt = load_npz(take.groundtruth_dir / "meshes.npz", "ground-truth meshes file", ["vertices", "faces"],
                      optional=(), numeric=["vertices", "faces"])
    rf.surface_frames_dir.mkdir(parents=True, exist_ok=True)
    todo = [i for i, f in enumerate(frames) if not rf.surface_frame_path(f).is_file()]
    one_frame = _surface_frame_step(rf, step, take, frames, chi_track, gt)
    timing, timing_wall, workers = _run_frames(one_frame, todo, progress)

    # gather the per-frame results into the run's outputs
    recs = [rf.surface_frame(f) for f in frames]
    verts = np.stack([r["vertices"] for r in recs])
    chi_ref = np.stack([r["chi"] for r in recs])
    mism = np.stack([r["mismatch"] for r in recs])
    mism_skin = np.stack([r["mismatch_skinned"] for r in recs])
    rf.write_surfaces(verts, faces, frames, labels, W)
    if opt.ply:
        rf.write_surface_plys(frames, verts, faces)
    if opt.refine:
        rf.write_refined_motion(sk, chi_ref, dof_names, frames, float(take.fps))
    metrics = _surface_metrics(take, frames, recs, mism, mism_skin)
    # per stage: summed over the frames computed now (with two frames at a time, more than the
    # wall time, which is "wall"); "workers": frames computed side by side
    metrics["surface_seconds"] = {**timing, "wall": timing_wall, "workers": workers}
    rf.write_surface_metrics(metrics)
    return metrics
