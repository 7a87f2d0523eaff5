"""A run folder's glTF: ``animation.glb`` of its template, tracked poses and surfaces.

:func:`write_run_glb` reads the run (:class:`hullcap.runfolder.RunFolder`) and writes it with
:func:`hullcap.export.gltf.write_animation_glb`. A take whose surfaces exceed the morph-value
budget of one file (:data:`~hullcap.export.gltf.DEFAULT_MAX_MORPH_VALUES`) is split into
consecutive self-contained parts (``animation.glb``, ``animation_part2.glb``, …) with a
warning, so that every frame keeps its surface.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import HullcapError, HullcapWarning
from ..runfolder import DEFAULT_FPS
from .gltf import DEFAULT_MAX_MORPH_VALUES, write_animation_glb

__all__ = ["part_paths", "write_run_glb"]


def write_run_glb(run_dir, out=None, *, weights: str | np.ndarray = "auto", fps: float | None = None,
                  max_morph_values: int = DEFAULT_MAX_MORPH_VALUES) -> dict:
    """``animation.glb`` of a run folder: the template, the tracked poses, and the surfaces.

    Reads ``template/template.npz`` (mesh, labels, the 20 rest points), ``poses.npz`` (``chi``,
    ``frames``) and ``surfaces/surfaces.npz`` when present (used when its frames are the poses').

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    out : str or Path, optional
        The GLB path (default ``run_dir/animation.glb``).
    weights : str or ndarray
        ``"auto"`` (a ``weights`` array in surfaces.npz if any, else the paper's bone-heat
        weights of :func:`hullcap.surface.weights.skin_weights`), ``"rigid"`` (by label) or a
        (V, 15) array.
    fps : float, optional
        The animation rate, frames per second (None: the ``fps`` of the take recorded in
        ``run.json``, else 30; ``run.json``'s own ``fps`` is the tracking speed, not this).
    max_morph_values : int
        The most morph values (frames × vertices) one file holds: a longer take with surfaces is
        split into consecutive parts of ``max_morph_values // V`` frames (at least one), written
        to ``out`` and :func:`part_paths` beside it, with a HullcapWarning (see the module
        docstring). Stale parts of an earlier, longer export beside ``out`` are removed.

    Returns
    -------
    dict
        The info of :func:`write_animation_glb` for the first file, with ``morph_targets`` the
        total over the files, ``paths`` every file written (in frame order) and ``parts`` each
        file's own info.

    References
    ----------
    The skin is eq. 9's weights (:func:`hullcap.surface.weights.skin_weights`) under eq. 10's
    blending (LBS, :func:`hullcap.surface.deform.pose_template`), as glTF skinning does it.
    """
    from ..runfolder import RunFolder
    from ..skeleton import Skeleton

    rf = RunFolder(run_dir)
    tpl = rf.template()
    pp = rf.poses_path()
    if not pp.is_file():
        raise HullcapError(f"{pp}: missing (run hullcap track first)")
    z = rf.poses()
    chi = z["chi"].astype(np.float64)
    frames = z["frames"].astype(np.int64) if "frames" in z else np.arange(len(chi))
    if fps is None:
        fps = rf.take_fps(f"the animation runs at {DEFAULT_FPS:g} frames/s, not the take's rate")
    fps = float(fps or DEFAULT_FPS)
    sk = Skeleton.from_points(tpl.points)
    T, _ = sk.fk(chi)
    T = np.asarray(T).reshape(len(chi), len(sk.segment_names), 4, 4)
    surfaces = None
    W = None
    sp = rf.surfaces_path
    notes = []
    if sp.is_file():
        z = rf.surfaces()
        sfr = z["frames"].astype(np.int64) if "frames" in z else None
        if "weights" in z and isinstance(weights, str) and weights == "auto":
            W = z["weights"].astype(np.float64)
        if (sfr is not None and np.array_equal(sfr, frames) and z["vertices"].ndim == 3
                and z["vertices"].shape[1:] == (len(tpl.vertices), 3)):
            surfaces = z["vertices"].astype(np.float64)
        else:
            notes.append(f"{sp}: frames or vertex count differ from the poses'; surfaces left out")
    if isinstance(weights, str):
        if weights == "rigid":
            W = None
        elif weights == "auto":
            if W is None:
                from ..surface.weights import skeleton_bones, skin_weights

                W = skin_weights(tpl.vertices, tpl.faces, tpl.vertex_labels, skeleton_bones(sk))
        else:
            raise HullcapError(f"weights={weights!r}: expected 'auto', 'rigid' or an array")
    else:
        W = np.asarray(weights, dtype=np.float64)
    info = _write_glb_parts(Path(rf.glb_path if out is None else out), tpl, T, W, fps, surfaces, frames,
                            max_morph_values)
    info["notes"] = notes + info["notes"]
    return info


def _write_glb_parts(out: Path, tpl, T: np.ndarray, W, fps: float, surfaces, frames: np.ndarray,
                     max_morph_values: int) -> dict:
    """``out`` and, when the surfaces exceed ``max_morph_values``, its parts (see
    :func:`write_run_glb`); the info dict that function returns."""
    chunks = _frame_chunks(len(frames), len(tpl.vertices), max_morph_values) if surfaces is not None \
        else [slice(0, len(frames))]
    paths = part_paths(out, len(chunks))
    V = len(tpl.vertices)
    if surfaces is not None and len(frames) * V > max_morph_values:
        one = " (one frame alone exceeds it: each file holds one)" if V > max_morph_values else ""
        warnings.warn(f"{out}: {len(frames)} frames x {V} vertices of surfaces exceed "
                      f"max_morph_values={max_morph_values} for one file; written as {len(chunks)} glTF "
                      f"files of at most {chunks[0].stop} frames each ({paths[0].name} ... "
                      f"{paths[-1].name}){one}", HullcapWarning, stacklevel=2)
    parts = []
    for i, (sl, path) in enumerate(zip(chunks, paths)):
        part = None if len(chunks) == 1 else {
            "index": i + 1, "of": len(chunks), "frames": [int(frames[sl][0]), int(frames[sl][-1])],
            "time_offset_s": float((frames[sl][0] - frames[0]) / fps), "files": [p.name for p in paths]}
        parts.append(write_animation_glb(path, tpl.vertices, tpl.faces, tpl.vertex_labels, tpl.points,
                                         T[sl], W, fps, None if surfaces is None else surfaces[sl],
                                         frames=frames[sl], max_morph_values=max(max_morph_values, V), part=part))
    _remove_stale_parts(out, len(chunks))
    info = dict(parts[0])
    info["notes"] = list(info["notes"])
    if len(parts) > 1:
        info.update(frames=len(frames), morph_targets=sum(p["morph_targets"] for p in parts),
                    paths=[p["path"] for p in parts], parts=parts)
        info["notes"].append(f"surfaces split into {len(parts)} files: " + ", ".join(p.name for p in paths))
    else:
        info.update(paths=[info["path"]], parts=[parts[0]])
    return info


def _frame_chunks(n_frames: int, n_vertices: int, max_morph_values: int) -> list[slice]:
    """Consecutive frame slices of at most ``max_morph_values // n_vertices`` frames (at least
    one frame each): the parts whose morph targets each fit one file's budget."""
    if max_morph_values < 1:
        raise HullcapError(f"max_morph_values={max_morph_values}: must be a positive number of values")
    per = max(1, max_morph_values // max(1, n_vertices))
    return [slice(a, min(a + per, n_frames)) for a in range(0, n_frames, per)] or [slice(0, 0)]


def part_paths(out, n: int) -> list[Path]:
    """The ``n`` files of a take split into parts: ``out`` itself first, then
    ``<stem>_part2<suffix>`` … ``<stem>_part<n><suffix>`` beside it."""
    out = Path(out)
    return [out] + [out.with_name(f"{out.stem}_part{k}{out.suffix}") for k in range(2, n + 1)]


def _remove_stale_parts(out: Path, n: int) -> None:
    """Delete ``<stem>_part<k><suffix>`` beside ``out`` for k > n: parts an earlier export of a
    longer take left, which would otherwise read as part of this one."""
    import re

    pat = re.compile(rf"{re.escape(out.stem)}_part(\d+){re.escape(out.suffix)}")
    if not out.parent.is_dir():
        return
    for p in out.parent.iterdir():
        mm = pat.fullmatch(p.name)
        if mm and int(mm.group(1)) > n and p.is_file():
            p.unlink()
