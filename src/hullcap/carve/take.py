"""Carving a take's frames into a folder of hull files (``hullcap carve``)."""

from __future__ import annotations

from pathlib import Path

from .checks import check_take_rig
from .frame import carve_frame
from .options import DEFAULT_TOLERANCE_PX, SCENE_DEFAULTS, CarveOptions

__all__ = ["SCENE_FILE", "carve_take"]

#: The static scenery removed from a folder of hulls (:class:`hullcap.carve.scene.StaticScene`).
SCENE_FILE = "scene.npz"


def carve_take(take_path, out, *, frames: str | None = None, progress: bool = False,
               options: CarveOptions | None = None, **settings) -> list[Path]:
    """Carve the selected frames of a take into ``out/<frame:06d>.npz`` (one
    :class:`~hullcap.carve.hull.Hull` each, :func:`hullcap.carve.frame.carve_frame`).

    Frames already written are not recomputed (a re-run resumes); each file is written atomically.
    With ``options.static`` the static scenery of the selected frames
    (:func:`hullcap.carve.scene.static_scene`) is removed from every frame and saved, with the
    static components kept, as ``out/scene.npz`` (only when some is removed; a resumed carve
    reuses it).

    Parameters
    ----------
    take_path : str, Path or hullcap.take.Take
        The take folder (docs/take-format.md), or the take.
    out : str or Path
        The output folder (:func:`hullcap.folders.check_output_folder`).
    frames : str, optional
        ``START:STOP`` of the take's frame numbers (default all).
    progress : bool
        Show a progress bar.
    options : CarveOptions, optional
        Default: ``CarveOptions(tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS)``.
    **settings
        :class:`CarveOptions` fields that override ``options``.

    Returns
    -------
    list of Path
        The files of all selected frames.

    References
    ----------
    The volumetric models of the paper's Section 2, one per frame.
    """
    from ..folders import check_output_folder
    from ..take import Take, open_take, parse_frames

    opts = CarveOptions.resolve(options, settings, tolerance_px=DEFAULT_TOLERANCE_PX, **SCENE_DEFAULTS)
    take = take_path if isinstance(take_path, Take) else open_take(take_path)
    out = check_output_folder(out, inputs=[take.root])
    check_take_rig(take, opts.max_misses)
    sel = parse_frames(frames, take.frames)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{f:06d}.npz" for f in sel]
    todo = [(f, p) for f, p in zip(sel, paths) if not p.is_file()]
    it = todo
    if progress and todo:
        from rich.progress import track

        it = track(todo, description="carving")
    scene = None
    if opts.static and todo:
        from .scene import StaticScene, static_scene

        if (out / SCENE_FILE).is_file():  # a resumed carve keeps its scenery
            scene = StaticScene.load_npz(out / SCENE_FILE)
        elif len(todo) == len(sel):  # (resumed without one: it removed nothing)
            scene = static_scene(take, sel, opts)
            scene = scene if scene.n_voxels else None
            if scene is not None:
                scene.save_npz(out / SCENE_FILE)
    for f, p in it:
        carve_frame(take, f, options=opts, remove=scene).save_npz(p)
    return paths
