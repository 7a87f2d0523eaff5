"""A take tracked end to end (paper sections 4-6): :func:`track_take`.

:func:`track_take` builds (or reloads) the segmented template at the first tracked frame, then
for every following frame carves its visual hull (:func:`frame_hull`: cameras whose mask is
declared missing are left out, the run's silhouette tolerance as the template's; or read from a
folder of pre-carved hulls) and tracks it (:meth:`hullcap.track.tracker.Tracker.step`), with
the paper's feedback loop when a ``refine`` step is given; after the last frame, the backward
pass (:func:`hullcap.track.backward.track_backward`) over the low-confidence stretches.

Recorded per frame: the pose, its named points, ``D`` and ``Dst`` (eqs. 5-7), its agreement
with the hull and the time of each stage. Every random step uses a generator seeded by
``(seed, 1, frame)``, so a resumed run gives the same numbers as an uninterrupted one.

Outputs (atomic, see docs/outputs.md): ``joints.npz``, ``poses.npz``, ``tracking.npz``,
``run.json``, ``template/``. ``checkpoint.npz`` holds the finished frames (every
``checkpoint_every`` frames and at the end); a re-run with the same parameters resumes after
them without recomputing them. ``motion.bvh`` is not the tracker's: ``hullcap track`` and
``hullcap run``'s exports write it from ``poses.npz`` (:func:`hullcap.pipeline.write_motion_bvh`).
"""

from __future__ import annotations

import hashlib
import json
import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from ..carve.scene import checked_carve_options, run_scene, save_run_scene, scene_params
from ..errors import HullcapError, RunMismatchError
from ..rules import SEED, SUBJECT_HEIGHT, TOLERANCE_PX, VOXEL_SIZE
from ..template import decide_max_misses
from .apf import APFConfig
from .backward import apply_backward, backward_arrays, track_backward
from .confidence import confidence, is_lost
from .modelcheck import RunChecks
from .options import TrackOptions
from .framehulls import ReadAhead, frame_hull
from .order import directions, in_time, n_forward, previous, tracking_order
from .tracker import STAGES, Tracker
from .views import frame_views, template_views

__all__ = ["CHECKPOINT", "RUN_FORMAT", "TrackResult", "frame_hull", "track_take"]

CHECKPOINT = "checkpoint.npz"
RUN_FORMAT = "hullcap-run"


@dataclass
class TrackResult:
    """What :func:`track_take` produced.

    Attributes
    ----------
    out, frames : Path, list of int
        The run folder; the take frame numbers (F).
    chi, joints : ndarray, shape (F, 42) and (F, 20, 3)
        The poses and their named points, metres.
    D, Dst, seconds : ndarray, shape (F,), (F, 15) and (F, 6)
        Distances (eqs. 7 and 5), metres; seconds per stage (:data:`~hullcap.track.tracker.STAGES`).
    computed : int
        Frames computed by this call (the others came from the checkpoint).
    fps, run : float, dict
        Tracked frames per second (stage time of all tracked frames); the run record (run.json).
    confidence : ndarray, shape (F,), optional
        Per frame (:mod:`hullcap.track.confidence`).
    """

    out: Path
    frames: list
    chi: np.ndarray
    joints: np.ndarray
    D: np.ndarray
    Dst: np.ndarray
    seconds: np.ndarray
    computed: int
    fps: float
    run: dict
    confidence: np.ndarray | None = None


def track_take(take, out, *, frames=None, method: str = "apf-lm", init_joints=None,
               config: APFConfig | None = None, seed: int = 0, voxel_size: float = 0.01,
               options: TrackOptions | None = None, template=None, hulls=None,
               tolerance_px: float | None = None, max_misses: int | None = None, refine=None,
               subject_height: float = 0.0, init_frame: int | None = None, progress: bool = True,
               carve_options: dict | None = None) -> TrackResult:
    """Track the skeleton through ``take`` into ``out``.

    Parameters
    ----------
    take, out : hullcap.take.Take or path, and path
        The take (or its folder) and the run folder.
    frames : None, str or list of int
        None (all), ``"A:B"`` (take frame numbers, B excluded) or a list; the first is the
        template frame.
    method : str
        "apf" or "apf-lm" (overrides ``config.method``).
    init_joints : None, str, path or ndarray
        The template frame's 20 points: None / "auto" (automatic fit), "truth" (a synthetic
        take's ground truth), a joints JSON path (``groundtruth/init_joints.json`` format) or a
        (20, 3) array, metres.
    config : APFConfig, optional
        The search settings (M = 10, N = 100 by default).
    seed, voxel_size : int, float
        Every random step's seed (per frame ``default_rng((seed, 1, frame))``); metres.
    options : TrackOptions, optional
        The per-frame choices.
    template : hullcap.template.Template or path, optional
        A prebuilt template (or its folder, from ``hullcap template``) of the first tracked
        frame instead of building one (``init_joints`` is then unused).
    hulls : path, optional
        A folder of pre-carved frames (``<frame:06d>.npz`` from
        :func:`hullcap.carve.carve_take`) used where present.
    tolerance_px : float, optional
        The carving's silhouette tolerance, pixels (None: 1, the pipeline's default).
    max_misses : int, optional
        0 (every camera must see a voxel), 1 (all but one) or None (1 when the masks have holes,
        :func:`hullcap.carve.masks_with_holes`, checked on 3 frames, with a
        :class:`~hullcap.errors.HullcapWarning`; run.json's ``holes_check`` gives the figures),
        for the template and every frame alike.
    refine : callable, optional
        The feedback step (``options.feedback``, required then and only then):
        ``refine(chi (42,), cameras, masks) -> chi (42,)``, the surface stage's refined pose of
        a tracked one (:func:`hullcap.pipeline.surface_refiner`).
    subject_height : float
        The subject's standing height (m) for the automatic initialisation (0: the hull's).
    init_frame : int, optional
        The template frame (default the first selected): the frames after it are tracked forwards,
        then those before it backwards (:mod:`hullcap.track.order`); the outputs are in time order.
    progress : bool
        A progress bar.
    carve_options : dict, optional — more CarveOptions fields, static scenery included (:func:`hullcap.carve.scene.run_scene`)

    Returns
    -------
    TrackResult
        Re-running with the same parameters resumes from ``out/checkpoint.npz`` (finished frames
        are not recomputed); other parameters raise :class:`~hullcap.errors.RunMismatchError`.

    References
    ----------
    Paper sections 2-3 (the template, :func:`hullcap.template.build_template`), 4-5 (each
    frame: :meth:`hullcap.track.tracker.Tracker.step`, eqs. 1-8), 6 (the feedback loop,
    ``refine``).
    """
    from ..carve import DEFAULT_TOLERANCE_PX
    from ..folders import FolderLock, check_output_folder
    from ..take import Take, open_take

    tol = DEFAULT_TOLERANCE_PX if tolerance_px is None else float(_checked("tolerance_px", tolerance_px, TOLERANCE_PX))
    seed, voxel_size = _checked("seed", seed, SEED), _checked("voxel_size", voxel_size, VOXEL_SIZE)
    height = float(_checked("subject_height", subject_height, SUBJECT_HEIGHT))
    # the settings are checked before the run folder is touched
    cfg = replace(APFConfig() if config is None else config, method=method, seed=int(seed))
    cfg.validate()
    carve = checked_carve_options(carve_options, voxel_size, tol, "track")
    opts = TrackOptions() if options is None else options
    opts.validate()
    if bool(opts.feedback) != (refine is not None):
        raise HullcapError("track: the feedback loop (options.feedback) needs a refine step, and a refine step "
                           "needs options.feedback" )

    t_start = time.perf_counter()
    tk = take if isinstance(take, Take) else open_take(take)
    out = check_output_folder(out, inputs=[tk.root] + ([init_joints] if isinstance(init_joints, (str, Path))
                                                       and Path(init_joints).is_file() else []))
    with FolderLock(out, "track"):
        return _track_locked(tk, out, frames=frames, method=method, init_joints=init_joints, cfg=cfg, seed=seed,
                             voxel_size=voxel_size, opts=opts, template=template, hulls=hulls, tol=tol,
                             max_misses=max_misses, refine=refine, progress=progress, t_start=t_start,
                             subject_height=height, init_frame=init_frame, carve=carve)


def _track_locked(tk, out: Path, *, frames, method, init_joints, cfg: APFConfig, seed, voxel_size,
                  opts: TrackOptions, template, hulls, tol: float, max_misses, refine, progress: bool,
                  t_start: float, subject_height: float, init_frame, carve: dict) -> TrackResult:
    """:func:`track_take` once its take is open, its folder checked and locked: the run's
    settings and template, then the forward and backward passes."""
    out.mkdir(parents=True, exist_ok=True)
    times = _select_frames(tk, frames)
    max_misses, holes = decide_max_misses(tk, times, voxel_size, tol, max_misses)
    sel = tracking_order(times, init_frame)
    given, joints_arg, joints_desc = _given_template(template, sel, voxel_size, init_joints)
    scene = run_scene(tk, times, carve, voxel_size, tol, int(max_misses))
    carve = (carve, scene if scene is not None and scene.n_voxels else None)  # (options, the scenery removed)
    params = {"take": str(Path(tk.root).resolve()), "first_frame": sel[0], "method": method,
              "init_joints": joints_desc, "seed": int(seed), "voxel_size": float(voxel_size),
              "tolerance_px": tol, "max_misses": int(max_misses), "apf": _config_dict(cfg),
              "options": {k: v for k, v in asdict(opts).items() if k != "checkpoint_every"}, **scene_params(*carve)}
    # only when set: older runs' fingerprints stand
    params.update({"subject_height": subject_height} if subject_height and given is None else {},
                  **({"init_frame": sel[0]} if sel != times else {}))
    fingerprint = _fingerprint(params)
    t0 = time.perf_counter()
    tpl, ckpt = _template_and_checkpoint(tk, out, sel, given, joints_arg, fingerprint, params, seed=seed,
                                         voxel_size=voxel_size, max_misses=max_misses, tol=tol,
                                         subject_height=subject_height, carve=carve)
    save_run_scene(out, scene)  # once the template (and the checks) stand
    t_template = time.perf_counter() - t0
    views0 = template_views(tk, tpl, voxel_size) if opts.views else None
    run = _TakeRun(tk, out, sel, Tracker(tpl, cfg, opts, seed, views=views0), tpl, params, fingerprint, ckpt,
                   seed=seed, voxel_size=voxel_size, hulls=hulls, tol=tol, max_misses=int(max_misses),
                   holes=holes, t_template=t_template, refine=refine, carve=carve)
    bw = run.track(progress)
    return run.finish(bw, t_start)


def _given_template(template, sel: list[int], voxel_size: float, init_joints):
    """``(given, joints_arg, joints_desc)``: the prebuilt template (None: build one from
    ``init_joints``), checked against the run, and how the run records its joints."""
    from ..template import Template

    if template is None:
        return (None, *_joints_arg(init_joints))
    given = template if isinstance(template, Template) else Template.load(template)
    if given.frame != sel[0]:
        f = given.frame
        raise HullcapError(f"track: the template was built at frame {f}, but tracking starts at frame {sel[0]}; "
                           f"pass --frames starting at {f}, or --frames holding it and --init-frame {f}")
    if abs(given.voxel_size - voxel_size) > 1e-12:
        raise HullcapError(f"track: the template's voxels are {given.voxel_size} m, not {voxel_size} m")
    digest = hashlib.sha256(np.ascontiguousarray(given.voxel_labels).tobytes()
                            + np.ascontiguousarray(given.points).tobytes()
                            + np.ascontiguousarray(given.sample).tobytes()).hexdigest()[:16]
    return given, None, {"template": digest}


def _template_and_checkpoint(tk, out: Path, sel: list[int], given, joints_arg, fingerprint: str, params: dict, *,
                             seed, voxel_size: float, max_misses, tol: float, subject_height: float = 0.0,
                             carve=({}, None)):
    """``(template, checkpoint)``: the template (the given one, the one a previous run of these
    parameters left, or built and saved now) and the checkpoint it resumes (None: start over)."""
    from ..template import Template, build_template

    tpl_dir = out / "template"
    tpl = None
    ckpt = _load_checkpoint(out / CHECKPOINT, fingerprint, params, sel)
    if ckpt is not None and (tpl_dir / "template.npz").is_file():
        tpl = Template.load(tpl_dir)
        if tpl.frame != sel[0] or abs(tpl.voxel_size - voxel_size) > 1e-12:
            tpl = None
    if given is not None:
        tpl = given
        tpl.save(tpl_dir)
    elif tpl is None:
        tpl = build_template(tk, frame=sel[0], voxel_size=voxel_size, max_misses=int(max_misses), joints=joints_arg,
                             seed=seed, tolerance_px=tol, subject_height=subject_height, carve_options=carve[0],
                             scene=carve[1])
        tpl.save(tpl_dir)
        ckpt = None
    return tpl, ckpt


class _TakeRun:
    """One take's tracking in its locked folder: the per-frame arrays (resumed from the
    checkpoint), the run record, the checkpoint and outputs, the forward and backward passes."""

    def __init__(self, tk, out: Path, sel: list[int], tracker: Tracker, tpl, params: dict, fingerprint: str, ckpt,
                 *, seed, voxel_size: float, hulls, tol: float, max_misses: int, holes, t_template: float, refine, carve):
        self.tk, self.out, self.sel, self.tracker, self.tpl, self.params = tk, out, sel, tracker, tpl, params
        self.fingerprint, self.ckpt, self.holes, self.t_template, self.refine = fingerprint, ckpt, holes, t_template, refine
        self.seed, self.voxel_size, self.hulls, self.tol, self.max_misses = seed, voxel_size, hulls, tol, max_misses
        self.carve = carve  # (CarveOptions fields, StaticScene or None)
        self.opts, self.sk = tracker.options, tracker.sk
        S, nd = tracker.n_segments, self.sk.n_dofs
        F = self.F = len(sel)
        self.n_forward = n_forward(sel)  # the frames from the template frame on; those before it follow
        self.chi, self.D, self.Dst, self.sec = np.zeros((F, nd)), np.zeros(F), np.zeros((F, S)), np.zeros((F, len(STAGES)))
        self.outside, self.unexplained = np.full((F, S), np.nan), np.full(F, np.nan)
        self.severed = np.zeros(F, bool)  # the frame's hull kept a severed part (carve_frame's fallback)
        self.n0 = 0
        self.checks = RunChecks(F, S)  # the skeleton against the silhouettes, per frame
        if ckpt is not None:
            self.checks.resume(out / CHECKPOINT, ckpt[0])
            n0 = self.n0 = ckpt[0]
            (self.chi[:n0], self.D[:n0], self.Dst[:n0], self.sec[:n0], self.outside[:n0], self.unexplained[:n0],
             self.severed[:n0]) = ckpt[1:8]

    def hull(self, k: int, masks=None):
        """The hull of the k-th selected frame (:func:`frame_hull`; ``masks``: already read)."""
        return frame_hull(self.tk, self.sel[k], self.voxel_size, self.hulls, self.tol, masks, self.max_misses, *self.carve)

    def run_record(self, n_done: int, sec=None, D=None) -> dict:
        """run.json after ``n_done`` frames (``sec``, ``D``: the frames' seconds and distances,
        default the forward pass's)."""
        sec = self.sec if sec is None else sec
        D = self.D if D is None else D
        tk, sel, tpl = self.tk, self.sel, self.tpl
        tot = sec[:n_done].sum(axis=0)
        per = sec[:n_done].mean(axis=0) if n_done else tot
        tracked = float(sec[1:n_done].sum()) if n_done > 1 else 0.0
        fps = (n_done - 1) / tracked if tracked > 0 else 0.0
        return {"format": RUN_FORMAT, "command": "track", "take": str(tk.root), "out": str(self.out),
                "take_abs": str(Path(tk.root).resolve()), "made_in": str(Path.cwd()),
                "frames": {"first": min(sel[:n_done], default=sel[0]), "last": max(sel[:n_done]) if n_done else None,
                           "count": n_done, "selected": self.F},
                "complete": False,  # set by the final record only (hullcap.runfolder.run_status)
                "params": self.params, "seed": int(self.seed), "versions": _versions(),
                "template": {"frame": tpl.frame, "joints": tpl.info.get("joints"),
                             "seconds": tpl.info.get("seconds"), "n_voxels": len(tpl.voxel_labels),
                             "n_sample": len(tpl.sample)},
                "seconds": {"template_and_setup": self.t_template, **{s: float(v) for s, v in zip(STAGES, tot)},
                            "total_tracking": float(tot.sum())},
                "seconds_per_frame": {s: float(v) for s, v in zip(STAGES, per)},
                "fps": fps, "frames_computed_this_run": n_done - self.n0,
                "mean_D_cm": float(D[:n_done].mean() * 100.0) if n_done else None,
                "severed_fallback_frames": [int(sel[k]) for k in np.flatnonzero(self.severed[:n_done])],
                "holes_check": self.holes}

    def checkpoint(self, n_done: int, bw: dict | None = None) -> tuple:
        """Save the checkpoint and the outputs after ``n_done`` frames; ``(final arrays, run record)``."""
        from ..io_utils import save_npz

        # the forward results, and the backward pass's frames (bw) once it ran: a longer re-run
        # continues from the forward poses, as an uninterrupted run would have
        extra = {} if bw is None else {f"bw_{k}": v for k, v in bw.items()}
        save_npz(self.out / CHECKPOINT, fingerprint=np.array(self.fingerprint),
                 params=np.array(json.dumps(self.params, default=str)),
                 frames=np.asarray(self.sel[:n_done], np.int64), chi=self.chi[:n_done], D=self.D[:n_done],
                 Dst=self.Dst[:n_done], seconds=self.sec[:n_done], outside=self.outside[:n_done],
                 unexplained=self.unexplained[:n_done], severed=self.severed[:n_done],
                 model=self.checks.rows[:n_done], **extra)
        final = apply_backward((self.chi, self.D, self.Dst, self.sec, self.outside, self.unexplained), bw, n_done)
        self.model = self.checks.final(bw, n_done, self.sk.points(final[0][:n_done]), self.tk.cameras,
                                       lambda k: self.tk.masks(self.sel[k]))
        rec = self.run_record(n_done, final[3], final[1])
        if bw is not None:
            rec["backward"] = {"stretches": int(bw["n_stretches"]), "retracked_frames": int(len(bw["index"])),
                               "replaced_frames": [int(self.sel[k]) for k in bw["index"][bw["kept"]]]}
        t = in_time(self.sel, n_done)
        _write_outputs(self.out, self.sk, [self.sel[k] for k in t], *[a[t] for a in final[:6]], self.severed[t], rec,
                       self.model[t])
        return final, rec

    def track(self, progress: bool) -> dict | None:
        """The forward pass over the frames not done yet, then the backward pass; returns the
        backward pass's arrays (:func:`hullcap.track.backward.backward_arrays`; None when off)."""
        bar = task = None
        if progress and self.n0 < self.F:
            from rich.progress import Progress

            bar = Progress(transient=False)
            bar.start()
            task = bar.add_task("tracking", total=self.F, completed=self.n0)
        reader = ReadAhead(self.tk, self.sel)
        try:
            self.forward(reader, bar, task)
            return self.backward(bar)
        finally:
            reader.close()
            if bar is not None:
                bar.stop()

    def forward(self, reader: ReadAhead, bar=None, task=None) -> None:
        """Track the frames after the checkpoint's in order, checkpointing every ``checkpoint_every``."""
        tk, sel, tracker, chi, D = self.tk, self.sel, self.tracker, self.chi, self.D
        n_checkpointed = self.n0
        reader.request(self.n0)
        for i in range(self.n0, self.F):
            f = sel[i]
            rng = np.random.default_rng([int(self.seed) % 2**32, 1, int(f) % 2**32])
            t0 = time.perf_counter()
            masks = reader.take(i)  # every frame's: the model check, the views and the feedback read them
            reader.request(i + 1)
            hull = self.hull(i, masks)
            t_carve = time.perf_counter() - t0
            views = frame_views(tk, f, hull, self.voxel_size, masks) if tracker.use_views else None
            if i == 0:
                r = tracker.first(hull, rng, views=views)
            else:
                p1, p2 = previous(i, self.n_forward)
                r = tracker.step(hull, chi[p1], chi[p2], rng, D_recent=D[1:i], views=views)
            r.seconds["carve"] = t_carve
            if self.refine is not None and i > 0:
                t0 = time.perf_counter()
                r = tracker.feed_back(r, hull, self.refine(r.chi, tk.cameras, masks), views=views)
                r.seconds["icp"] += time.perf_counter() - t0
            chi[i], D[i], self.Dst[i] = r.chi, r.D, r.Dst
            self.outside[i], self.unexplained[i] = r.info["outside"], r.info["unexplained"]
            self.severed[i] = "severed_fallback" in hull.info
            self.checks.check(i, r.points, tk.cameras, masks, hull if i == 0 else None,
                              str(self.tpl.info.get("joints", "auto")), f"{tk.root} frame {f}")
            self.sec[i] = [r.seconds[s] for s in STAGES]
            if (i + 1 - n_checkpointed) >= self.opts.checkpoint_every:
                self.checkpoint(i + 1)
                n_checkpointed = i + 1
            if bar is not None:
                bar.update(task, advance=1, description=f"tracking (D {100 * r.D:.2f} cm)")

    def backward(self, bar=None) -> dict | None:
        """The backward pass's arrays: the checkpoint's when the run had finished, else computed
        after checkpointing the forward pass (None when ``options.backward`` is off)."""
        tk, sel, tracker, opts, F = self.tk, self.sel, self.tracker, self.opts, self.F
        bw = self.ckpt[8] if self.ckpt is not None and self.n0 == F else None
        if not opts.backward or bw is not None:
            return bw
        self.checkpoint(F)  # the forward pass is safe before the backward one starts
        back_task = None
        if bar is not None:
            back_task = bar.add_task("re-tracking low-confidence frames backwards", total=None)
        refine = self.refine
        res = {"stretches": [], "index": [], "kept": [], "results": []}
        for idx in directions(self.n_forward, F):  # each direction on its own, from the template frame out
            def views_of(j, hull, idx=idx):
                return frame_views(tk, sel[int(idx[j])], hull, self.voxel_size)

            fb = None if refine is None else (lambda r, hull, j, idx=idx, views_of=views_of: tracker.feed_back(
                r, hull, refine(r.chi, tk.cameras, tk.masks(sel[int(idx[j])])), views=views_of(j, hull)))
            part = track_backward(tracker, lambda j, idx=idx: self.hull(int(idx[j])), [sel[k] for k in idx],
                                  self.chi[idx], self.D[idx], self.outside[idx], self.unexplained[idx], seed=self.seed,
                                  below=opts.backward_below, lead=opts.backward_lead, feed_back=fb,
                                  views_of=views_of if tracker.use_views else None,
                                  progress=None if back_task is None else
                                  (lambda k, n: bar.update(back_task, completed=k, total=n)))
            res["stretches"] += [(int(idx[a]), int(idx[b])) for a, b in part["stretches"]]
            res["index"], res["kept"] = [*res["index"], idx[part["index"]]], [*res["kept"], part["kept"]]
            res["results"] += part["results"]
        res["index"], res["kept"] = np.concatenate(res["index"]), np.concatenate(res["kept"])
        return backward_arrays(res, F, self.sk.n_dofs, tracker.n_segments)

    def finish(self, bw: dict | None, t_start: float) -> TrackResult:
        """The final checkpoint and the complete run record; the :class:`TrackResult`."""
        from ..io_utils import write_json

        final, rec = self.checkpoint(self.F, bw)
        rec["seconds"]["wall"] = time.perf_counter() - t_start
        rec["complete"] = True
        write_json(self.out / "run.json", rec)
        t = in_time(self.sel, self.F)
        chi_f, D_f, Dst_f, sec_f, out_f, unex_f = (a[t] for a in final)
        return TrackResult(out=self.out, frames=[self.sel[k] for k in t], chi=chi_f, joints=self.sk.points(chi_f),
                           D=D_f, Dst=Dst_f, seconds=sec_f, computed=self.F - self.n0, fps=rec["fps"], run=rec,
                           confidence=confidence(out_f, unex_f, self.model[t]))


def _versions() -> dict:
    import numba
    import scipy

    from .. import __version__

    return {"hullcap": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__}


def _config_dict(cfg: APFConfig) -> dict:
    d = asdict(cfg)
    if d.get("std_scale") is not None:
        d["std_scale"] = [float(v) for v in np.asarray(d["std_scale"]).ravel()]
    return d


def _joints_arg(init_joints):
    """(argument for build_template, JSON-able description)."""
    if init_joints is None or (isinstance(init_joints, str) and init_joints == "auto"):
        return "auto", "auto"
    if isinstance(init_joints, str) and init_joints in ("truth", "groundtruth"):
        return "groundtruth", "groundtruth"
    if isinstance(init_joints, (str, Path)):
        from ..take import read_joints_doc

        p = Path(init_joints)
        read_joints_doc(p)  # a malformed file fails here, before any frame is carved
        digest = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
        return str(p), {"file": str(p.resolve()), "sha256": digest}
    arr = np.asarray(init_joints, dtype=np.float64)
    return arr, {"array_sha256": hashlib.sha256(arr.tobytes()).hexdigest()[:16]}


def _checked(name: str, value, rule):
    """A :func:`track_take` argument checked by its :mod:`hullcap.rules` rule (as the config's)."""
    from ..rules import Invalid, show

    try:
        return rule.coerce(value)
    except Invalid as exc:
        raise HullcapError(f"track: {name} = {show(value)}: expected {rule.expected(name)}"
                           + (f" {exc.hint}" if exc.hint else "")) from None


def _select_frames(take, frames) -> list[int]:
    from ..take import parse_frames

    if frames is None or isinstance(frames, str):
        return list(parse_frames(frames, take.frames))
    sel = [int(f) for f in frames]
    bad = [f for f in sel if f not in take.frames]
    if bad:
        raise HullcapError(f"{take.root}: frames {bad[:5]} are not in the take ({take.frames[0]}..{take.frames[-1]})")
    if not sel or sorted(set(sel)) != sel:
        raise HullcapError("track: frames must be a non-empty increasing list of take frame numbers")
    return sel


def _fingerprint(params: dict) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()


def _load_checkpoint(path: Path, fingerprint: str, params: dict, frames: list[int]):
    """The finished prefix of ``frames`` from a checkpoint: (n, chi, D, Dst, seconds, outside,
    unexplained, severed, backward) or None; ``backward``: the backward pass's arrays (None when
    it has not run)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            fp = str(z["fingerprint"])
            old = json.loads(str(z["params"]))
            done = [int(f) for f in z["frames"]]
            arrays = (z["chi"].copy(), z["D"].copy(), z["Dst"].copy(), z["seconds"].copy())
            # the agreement arrays came later: a checkpoint without them resumes with NaN there
            F0 = len(arrays[0])
            fit = (z["outside"].copy() if "outside" in z else np.full((F0, arrays[2].shape[1]), np.nan),
                   z["unexplained"].copy() if "unexplained" in z else np.full(F0, np.nan),
                   z["severed"].copy() if "severed" in z else np.zeros(F0, bool))
            # the backward pass's frames, when it ran (see track_take)
            bw = {k[3:]: z[k].copy() for k in z.files if k.startswith("bw_")} or None
    except Exception as exc:
        raise HullcapError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc}); delete it to start over") from exc
    if fp != fingerprint:
        diff = sorted(k for k in set(old) | set(params) if old.get(k) != params.get(k))
        raise RunMismatchError(f"{path}: the run in this folder used other parameters ({', '.join(diff)}); "
                               f"use another --out or delete the folder to start over")
    n = 0
    while n < min(len(done), len(frames)) and done[n] == frames[n]:
        n += 1
    if n == 0:
        raise HullcapError(f"{path}: the run in this folder starts at frame {done[0] if done else '?'}, "
                           f"not at {frames[0]}; use another --out")
    if n < len(done):
        # a re-run never discards finished frames: fewer or other frames go to another folder
        raise HullcapError(f"{path.parent}: holds {len(done)} finished frames ({done[0]}..{done[-1]}); the frames "
                           f"asked for ({len(frames)}: {frames[0]}..{frames[-1]}) would discard "
                           f"{len(done) - n} of them. Use another --out for a shorter or different range, or ask "
                           f"for the frames already done (and more, to extend the run)")
    chi, D, Dst, sec = arrays
    return n, chi[:n], D[:n], Dst[:n], sec[:n], fit[0][:n], fit[1][:n], fit[2][:n], bw


def _write_outputs(out: Path, sk, frames, chi, D, Dst, seconds, outside, unexplained, severed, run: dict, model):
    """joints.npz, poses.npz, tracking.npz and run.json of ``frames`` (:class:`hullcap.runfolder.RunFolder`)."""
    from ..runfolder import RunFolder

    conf = confidence(outside, unexplained, model) if len(D) else np.zeros(0)
    RunFolder(out).write_tracking_outputs(sk, frames, chi, D, Dst, seconds, STAGES, outside, unexplained, conf,
                                          is_lost(conf), severed, run, model=model)
