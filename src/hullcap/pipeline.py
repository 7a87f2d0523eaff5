"""One take end to end: ``hullcap run`` (track → surface → metrics → exports → report).

:func:`run_take` is the whole command as one importable function. Every stage resumes: the
tracker keeps a checkpoint of finished frames, the surface stage one file per finished frame,
and the exports are rewritten from those (all atomically), so re-running the same command after
an interruption finishes the take without recomputing what was done.

Parameters come from a TOML config (``hullcap config --default`` prints every one with its
default); command-line options override it.
"""

from __future__ import annotations

import time
from pathlib import Path

from .config import config_tree, load_config, run_settings, scene_options, warn_unread
from .surface.stage import SurfaceOptions
from .track.apf import APFConfig
from .track.options import TrackOptions


def run_take(take, out, *, frames: str | None = None, config: dict | str | Path | None = None, seed: int | None = None,
             method: str | None = None, init_joints=None, hulls=None, progress: bool = True,
             subject_height: float | None = None, init_frame: int | None = None, volume=None) -> dict:
    """Run every stage on ``take`` into ``out`` (``hullcap run``): track, surface, metrics,
    exports, report.

    Every value is checked before any work starts (:func:`hullcap.config.config_tree`), so a
    wrong [surface] value is an error up front, not after tracking; a value the run does not
    read is named in a warning.

    Parameters
    ----------
    take : hullcap.take.Take or str or Path
        The take (or its folder, :func:`hullcap.take.open_take`).
    out : str or Path
        The run folder (:class:`hullcap.runfolder.RunFolder`), locked while the run lasts.
    frames : str, optional
        ``"A:B"`` take frame numbers, B excluded (default all); the first is the template frame.
    config : dict or str or Path, optional
        ``{section: {key: value}}`` over :func:`hullcap.config.default_config` (missing keys keep
        their defaults), or a TOML file's path (:func:`hullcap.config.load_config`).
    seed, method, init_joints : optional
        Override the config's [run] values (see :func:`hullcap.track.run.track_take`).
    subject_height : float, optional
        Overrides the config's [template] subject_height (metres, 0: the hull's height).
    init_frame : int, optional
        The template frame, tracked from forwards and backwards (see
        :func:`hullcap.track.run.track_take`; default the first).
    hulls : str or Path, optional
        A folder of pre-carved frames (:func:`hullcap.carve.carve_take`), used where present.
    progress : bool
        Progress bars and the closing summary.
    volume : sequence of 6 floats, optional
        The capture volume ``x0, y0, z0, x1, y1, z1`` (metres) over the config's [carve] volume.

    Returns
    -------
    dict
        The metrics, as ``hullcap eval`` computes them (:func:`hullcap.metrics.evaluate_run`).

    References
    ----------
    The stages, each naming its paper equations: :func:`hullcap.track.run.track_take`
    (sections 2-5: template, labels, sampling, eqs. 1-8), with the feedback step
    :func:`surface_refiner` (section 6); :func:`hullcap.surface.stage.surface_run` (section 6,
    eqs. 9-12); :func:`hullcap.metrics.evaluate_run` (section 7).
    """
    from .folders import FolderLock, check_output_folder
    from .take import open_take

    source = str(config) if isinstance(config, (str, Path)) else "config"
    cfg = load_config(config) if isinstance(config, (str, Path)) else config_tree(config, "config")
    if subject_height is not None:
        cfg = config_tree({**cfg, "template": {**cfg["template"], "subject_height": subject_height}}, "run_take")
    warn_unread(cfg, "run", source)
    if volume is not None:
        from .carve import check_volume

        cfg = {**cfg, "carve": {**cfg["carve"], "volume": list(check_volume(volume))}}
    r = run_settings(cfg, "run_take", seed=seed, method=method, init_joints=init_joints)
    init = r["init_joints"]
    r["init_joints"] = init if isinstance(init, str) or init is None else (
        str(init) if isinstance(init, Path) else "array")  # run.json's record of it
    take_obj = take if hasattr(take, "cameras") else open_take(take)
    out = check_output_folder(out, inputs=[take_obj.root])
    cfg = {**cfg, "run": r}  # what this run uses, overrides included: run.json records it
    search = APFConfig(**{**cfg.get("search", {}), "method": r["method"], "seed": r["seed"]})
    topt = TrackOptions(**cfg.get("tracking", {}))
    from . import warmup

    with FolderLock(out, "run"):
        compiling = warmup.start()  # a first run: the second core compiles the later stages' kernels
        try:
            return _run_locked(take_obj, out, cfg, search, topt, init, frames=frames, hulls=hulls,
                               progress=progress, init_frame=init_frame)
        finally:
            warmup.stop(compiling)


def _run_locked(take_obj, out: Path, cfg: dict, search: APFConfig, topt: TrackOptions, init, *, frames, hulls,
                progress: bool, init_frame=None) -> dict:
    """:func:`run_take`'s stages, once its folder is checked and locked."""
    from .export.gltf_run import write_run_glb
    from .export.markers import write_run_markers
    from .export.tables import write_run_tables
    from .metrics import evaluate_run
    from .report import write_report
    from .surface.stage import surface_run
    from .track.run import track_take

    r = cfg["run"]
    t0 = time.perf_counter()
    init = None if isinstance(init, str) and init == "auto" else init
    track_take(take_obj, out, frames=frames, method=r["method"], init_joints=init, config=search, options=topt,
               seed=r["seed"], voxel_size=r["voxel_size"], tolerance_px=r["tolerance_px"], hulls=hulls,
               subject_height=cfg["template"]["subject_height"], init_frame=init_frame,
               refine=surface_refiner(out) if topt.feedback else None, progress=progress,
               carve_options=scene_options(cfg))
    stages = {"track": time.perf_counter() - t0}
    if r["surface"]:
        t1 = time.perf_counter()
        surface_run(out, take_obj, options=SurfaceOptions(**cfg.get("surface", {})), progress=progress)
        stages["surface"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    metrics = evaluate_run(out, take_obj.root if take_obj.has_groundtruth else None)
    stages["metrics"] = time.perf_counter() - t1
    if r["exports"]:
        t1 = time.perf_counter()
        write_motion_bvh(out, take_obj.fps)
        write_run_tables(out)
        write_run_markers(out, take_obj.fps)
        write_run_glb(out, fps=take_obj.fps)
        stages["exports"] = time.perf_counter() - t1
    if r["report"]:
        t1 = time.perf_counter()
        write_report(out, take_obj)
        stages["report"] = time.perf_counter() - t1
    _record_stages(out, stages, cfg)
    if progress:
        _print_summary(out, metrics, stages)
    return metrics


def surface_refiner(run_dir):
    """The feedback step of :func:`hullcap.track.run.track_take` (``TrackOptions.feedback``).

    Parameters
    ----------
    run_dir : path
        The run folder: the template that ``track_take`` saves in ``run_dir/template`` before its
        first tracked frame is loaded at the first call.

    Returns
    -------
    callable
        ``refine(chi (42,), cameras, masks) -> chi (42,)``: the pose refined by the surface stage
        (:class:`hullcap.surface.stage.FrameSurface`: skinning, silhouette deformation, per-segment
        refinement and the skeleton fitted to it).

    References
    ----------
    Paper section 6 (eqs. 10-12), whose refined pose starts the next frame.
    """
    from .template import Template

    step = []

    def refine(chi, cameras, masks):
        if not step:
            from .surface.stage import FrameSurface

            step.append(FrameSurface(Template.load(Path(run_dir) / "template")))
        return step[0](chi, cameras, masks)["chi"]

    return refine


def track_and_write_bvh(take, out, *, options: TrackOptions | None = None, **track):
    """``hullcap track``: :func:`hullcap.track.run.track_take` (with the surface stage's feedback
    step, :func:`surface_refiner`, when ``options.feedback``), then ``motion.bvh``
    (:func:`write_motion_bvh`) from the tracked poses.

    Parameters
    ----------
    take, out : path
        The take folder and the run folder.
    options : TrackOptions, optional
        The per-frame choices.
    **track
        The other keywords of ``track_take`` (not ``refine``).

    Returns
    -------
    hullcap.track.run.TrackResult
    """
    from .take import open_take
    from .track.run import track_take

    feedback = options is not None and options.feedback
    res = track_take(take, out, options=options, refine=surface_refiner(out) if feedback else None, **track)
    write_motion_bvh(res.out, open_take(take).fps)
    return res


def write_motion_bvh(run_dir, fps: float) -> Path:
    """Write ``run_dir/motion.bvh``: the run's poses (``poses.npz``: the tracker's, or the
    surface stage's refined ones) as BVH of its template's skeleton.

    Parameters
    ----------
    run_dir : path
        A tracked run folder (``poses.npz``, ``template/``).
    fps : float
        The take's frames per second.

    Returns
    -------
    Path
        The file (:func:`hullcap.export_bvh.export_bvh`, written atomically).
    """
    from .runfolder import RunFolder
    from .template import Template

    rf = RunFolder(run_dir)
    rf.write_bvh(Template.load(rf.template_dir).skeleton(), rf.poses()["chi"], fps)
    return rf.bvh_path


def _record_stages(out: Path, stages: dict, cfg: dict) -> None:
    """Add the run's stage times and full config to run.json (written by the tracker)."""
    from .runfolder import RunFolder

    rf = RunFolder(out)
    rec = rf.record()
    rec["pipeline_seconds"] = {k: round(v, 3) for k, v in stages.items()}
    rec["config"] = cfg
    rf.write_record(rec)


def _print_summary(out: Path, metrics: dict, stages: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"hullcap run: {out}")
    t.add_column("measure")
    t.add_column("value", justify="right")
    for key in ("frames", "mpjpe_mm", "tracking_mpjpe_mm", "ends_mm", "max_joint_error_mm", "segment_distance_cm",
                "silhouette_mismatch", "surface_error_mm"):
        if key in metrics:
            v = metrics[key]
            t.add_row(key, f"{v:.2f}" if isinstance(v, float) else str(v))
    for k, v in stages.items():
        t.add_row(f"time: {k}", f"{v:.1f} s")
    Console().print(t)
