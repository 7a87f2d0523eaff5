"""The synthetic studio: a posed body in a camera rig -> a take with exact ground truth.

A BVH clip is retargeted onto the MakeHuman body (optionally reshaped), skinned per frame,
rendered into every camera of a rig, optionally degraded by named, seeded noise, and written as a
take (docs/take-format.md) with its ground truth: the 20 named points per frame, the frame-0
points as a user's joints file, the meshes and their per-vertex part labels.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cameras import Camera
from .errors import HullcapError, TakeError

#: The take frame rate a clip is resampled to unless asked otherwise (frames per second).
TAKE_FPS = 30.0

# --------------------------------------------------------------------------- camera rigs

#: Built-in rigs. A ring looks at the centre of the action from ``radius`` metres; heights
#: alternate so that no two views are coplanar with the subject (better hulls, like real studios).
RIGS: dict[str, dict] = {
    "ring8": dict(count=8, radius=5.5, heights=(1.3, 2.6), size=(1000, 1000), dist=(0, 0, 0, 0, 0)),
    "ring4": dict(count=4, radius=5.5, heights=(1.6, 2.4), size=(1000, 1000), dist=(0, 0, 0, 0, 0)),
    # Like the Utrecht room: 4 cameras high in the corners, small images, strong barrel distortion.
    "corners4": dict(count=4, radius=4.5, heights=(2.6, 2.6), size=(644, 486), dist=(-0.25, 0.08, 0, 0, 0),
                     phase=45.0),
}


def make_rig(name: str, center=(0.0, 0.0), *, area_radius: float = 2.2, area_height: float = 2.3) -> list[Camera]:
    """Cameras of a built-in rig around ``center`` (x, y in metres, on the floor z = 0).

    The focal length of each camera is the largest that keeps the whole capture volume (a vertical
    cylinder of ``area_radius`` and ``area_height`` around the centre) inside its image.
    """
    if name not in RIGS:
        raise HullcapError(f"unknown rig {name!r}; built-in rigs: {', '.join(RIGS)} (or give a camera file)")
    spec = RIGS[name]
    w, h = spec["size"]
    cx, cy = float(center[0]), float(center[1])
    target = np.array([cx, cy, area_height * 0.45])
    # points of the capture cylinder, to size the focal length
    ang = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([cx + area_radius * np.cos(ang), cy + area_radius * np.sin(ang)], 1)
    cyl = np.vstack([np.column_stack([ring, np.full(64, z)]) for z in (0.0, area_height)])
    cams = []
    for i in range(spec["count"]):
        a = np.deg2rad(spec.get("phase", 0.0) + 360.0 * i / spec["count"])
        eye = [cx + spec["radius"] * np.cos(a), cy + spec["radius"] * np.sin(a), spec["heights"][i % 2]]
        cam = Camera.look_at(f"cam{i:02d}", eye, target, f=1.0, width=w, height=h)
        xy = cam.to_camera(cyl)
        xy = xy[:, :2] / xy[:, 2:3]
        # principal point at the image centre: the focal that maps the widest normalized offset to the border
        margin = 0.97
        f = margin * min((w / 2) / np.abs(xy[:, 0]).max(), (h / 2) / np.abs(xy[:, 1]).max())
        if np.any(spec["dist"]):
            f *= 0.92  # barrel distortion pulls the border in; leave room
        cams.append(Camera.look_at(f"cam{i:02d}", eye, target, f=f, width=w, height=h, dist=np.array(spec["dist"], float)))
    return cams


# --------------------------------------------------------------------------- noise

@dataclass
class Noise:
    """Named, seeded degradations of a take. All zero means clean masks and exact cameras."""

    erode: int = 0          # px; positive erodes, negative dilates the silhouettes
    blobs: int = 0          # false-positive blobs per mask
    holes: int = 0          # holes punched inside the silhouette per mask
    missing_camera: str | None = None  # camera whose frames go missing
    missing_fraction: float = 0.0
    calib_deg: float = 0.0  # rotation error of each written camera (degrees)
    calib_mm: float = 0.0   # centre error of each written camera (millimetres)

    @classmethod
    def parse(cls, items: list[str] | None) -> "Noise":
        """From ``["erode=2", "blobs=3", "holes=2", "missing=cam03:0.1", "calib=0.5:5"]`` (or comma-joined)."""
        n = cls()
        for item in [p for it in (items or []) for p in it.split(",") if p.strip()]:
            key, _, val = item.partition("=")
            key = key.strip()
            try:
                if key in ("erode", "dilate"):
                    n.erode = int(val) * (1 if key == "erode" else -1)
                elif key == "blobs":
                    n.blobs = int(val)
                elif key == "holes":
                    n.holes = int(val)
                elif key == "missing":
                    cam, _, frac = val.partition(":")
                    n.missing_camera, n.missing_fraction = cam, float(frac or 0.1)
                elif key == "calib":
                    deg, _, mm = val.partition(":")
                    n.calib_deg, n.calib_mm = float(deg), float(mm or 0.0)
                else:
                    raise HullcapError(f"--noise {item!r}: unknown noise (erode, dilate, blobs, holes, missing, calib)")
            except ValueError:
                raise HullcapError(f"--noise {item!r}: bad value") from None
        return n

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items()}

    @property
    def masks_are_exact(self) -> bool:
        return self.erode == 0 and self.blobs == 0 and self.holes == 0


def degrade_mask(mask: np.ndarray, noise: Noise, rng: np.random.Generator) -> np.ndarray:
    """Apply erosion/dilation, false-positive blobs and holes to one bool mask (H, W)."""
    import cv2

    out = mask.astype(np.uint8)
    if noise.erode:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(noise.erode) + 1,) * 2)
        out = (cv2.erode if noise.erode > 0 else cv2.dilate)(out, k)
    h, w = mask.shape
    scale = max(h, w) / 1000.0
    for _ in range(noise.blobs):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.uniform(3, 15) * scale) + 1, int(rng.uniform(3, 15) * scale) + 1)
        cv2.ellipse(out, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    if noise.holes:
        ys, xs = np.nonzero(mask)
        for _ in range(noise.holes if len(xs) else 0):
            i = int(rng.integers(0, len(xs)))
            ax = (int(rng.uniform(2, 8) * scale) + 1, int(rng.uniform(2, 8) * scale) + 1)
            cv2.ellipse(out, (int(xs[i]), int(ys[i])), ax, float(rng.uniform(0, 180)), 0, 360, 0, -1)
    return out.astype(bool)


def perturb_camera(cam: Camera, deg: float, mm: float, rng: np.random.Generator) -> Camera:
    """The camera with its orientation off by ``deg`` degrees and its centre by ``mm`` millimetres."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = Rotation.from_rotvec(np.deg2rad(deg) * axis).as_matrix()
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    C = cam.center + d * mm / 1000.0
    R = dR @ cam.R
    return cam.copy(R=R, t=-R @ C)


# --------------------------------------------------------------------------- the take

@dataclass
class SynthResult:
    out: Path
    frames: int
    cameras: list[Camera]
    seconds: float
    outside: dict[str, list[int]] = field(default_factory=dict)  # camera -> frames leaving its view


def parse_shape(items: list[str] | None) -> dict[str, float]:
    """``["gender=0.2", "weight=0.7"]`` (or comma-joined) -> slider dict for :func:`hullcap.body.load_body`."""
    out: dict[str, float] = {}
    for item in [p for it in (items or []) for p in it.split(",") if p.strip()]:
        k, _, v = item.partition("=")
        if k not in ("gender", "muscle", "weight", "height"):
            raise HullcapError(f"--shape {item!r}: unknown slider (gender, muscle, weight, height)")
        try:
            val = float(v)
        except ValueError:
            raise HullcapError(f"--shape {item!r}: value must be a number in 0..1") from None
        if not 0.0 <= val <= 1.0:
            raise HullcapError(f"--shape {item!r}: value must be in 0..1")
        out[k] = val
    return out


def clip_defaults(motion_path, frames: str | None, fps: float | None) -> tuple[str, float]:
    """``(frames, fps)`` with the defaults filled in for the clip at ``motion_path``.

    A CMU-style clip starts with a T-pose frame (``"1:"`` skips it) and is resampled to
    :data:`TAKE_FPS`; a ``motion.bvh`` that hullcap wrote (:func:`hullcap.export_bvh.is_skeleton_bvh`)
    keeps its rest pose in the offsets, so its frame 0 is motion, and its own rate keeps the take
    frame for frame with the run.
    """
    if frames is not None and fps is not None:
        return frames, fps
    from .bvh import read_bvh
    from .export_bvh import is_skeleton_bvh

    motion = read_bvh(motion_path)
    own = is_skeleton_bvh(motion)
    if frames is None:
        frames = "0:" if own else "1:"
    if fps is None:
        fps = motion.fps if own else TAKE_FPS
    return frames, fps


def pose_clip(motion_path: str | Path, frames: tuple[int | None, int | None] = (1, None), fps: float | None = TAKE_FPS,
              shape: dict | None = None, name_map: dict | None = None):
    """Retarget a clip onto the (shaped) body and skin it.

    Returns ``(body, vertices (F, V, 3), points (F, 20, 3), source_frames (F,))``: the posed mesh
    and the named points per frame, in metres, z up, with the clip's frames ``START:STOP`` (clip
    rate, STOP excluded) resampled to ``fps``. A clip in hullcap's own BVH hierarchy (a run's
    ``motion.bvh``, :func:`hullcap.export_bvh.is_skeleton_bvh`) stands at the body's points: it is
    retargeted with ``alignment="points"`` and ``placement="clip"`` (the run's world positions).
    """
    from .body import load_body
    from .bvh import read_bvh, resample, select_frames
    from .export_bvh import is_skeleton_bvh, skeleton_end_points
    from .retarget import retarget
    from .skinning import lbs

    motion = read_bvh(motion_path)
    start, stop = frames
    motion = select_frames(motion, start, stop)
    clip_fps = 1.0 / motion.frame_time
    src = np.arange(motion.values.shape[0], dtype=float)
    if fps is not None and abs(fps - clip_fps) > 1e-6:
        motion = resample(motion, fps)
        src = np.arange(motion.values.shape[0]) * (clip_fps / fps)
    src = src + (start or 0)
    if motion.values.shape[0] < 1:
        raise TakeError(f"{motion_path}: frames {start}:{stop} select no frame of the clip")
    body = load_body(**(shape or {}))
    if is_skeleton_bvh(motion):  # hullcap's own motion.bvh: its joints are the body's points
        res = retarget(motion, body.rig, name_map=name_map, alignment="points",
                       end_points=skeleton_end_points(body), placement="clip")
    else:
        res = retarget(motion, body.rig, name_map=name_map)
    verts = lbs(body.vertices, body.weights, res.skinning)
    points = body.points(res.skinning)
    return body, verts, points, src


def outside_views(cameras: list[Camera], vertices: np.ndarray, stride: int = 7) -> dict[str, list[int]]:
    """For each camera, the frames in which some vertex of the posed mesh leaves its image."""
    out: dict[str, list[int]] = {}
    for cam in cameras:
        bad = []
        for f in range(vertices.shape[0]):
            uv, z = cam.project_with_depth(vertices[f, ::stride])
            if np.any(z <= 0) or not np.all(cam.in_image(uv)):
                bad.append(f)
        if bad:
            out[cam.name] = bad
    return out


def _take_cameras(rig: str, points: np.ndarray, verts: np.ndarray, units: str | None = None) -> list[Camera]:
    """The take's exact cameras: a built-in rig (:data:`RIGS`) around the clip's capture area,
    or the calibration file ``rig`` (its translations in ``units``, see :func:`load_cameras`)."""
    from .calibration import load_cameras

    if rig not in RIGS:
        return load_cameras(rig, units=units)
    root_xy = points[:, 0, :2]
    center = 0.5 * (root_xy.min(0) + root_xy.max(0))
    # the capture area holds every vertex of every frame, with a margin
    reach = np.linalg.norm(verts[:, ::5, :2] - center, axis=2).max()
    top = verts[..., 2].max()
    return make_rig(rig, center, area_radius=max(1.5, reach + 0.15), area_height=max(2.2, top + 0.15))


def _missing_frames(noise: Noise, cameras: list[Camera], n_frames: int, rng: np.random.Generator) -> dict[str, list[int]]:
    """``{camera: frames}`` whose masks ``noise.missing_camera`` loses (drawn from ``rng``)."""
    missing: dict[str, list[int]] = {}
    if noise.missing_camera:
        names = [c.name for c in cameras]
        cam = noise.missing_camera
        if cam.isdigit():
            cam = names[int(cam)]
        if cam not in names:
            raise HullcapError(f"--noise missing={noise.missing_camera}: no such camera ({', '.join(names)})")
        k = max(1, int(round(noise.missing_fraction * n_frames)))
        missing[cam] = sorted(int(f) for f in rng.choice(n_frames, size=min(k, n_frames), replace=False))
    return missing


def _write_groundtruth(gt: Path, body, verts: np.ndarray, points: np.ndarray, true_cameras, info: dict) -> None:
    """A synthetic take's ``groundtruth/``: joints, frame-0 joints file, meshes, the exact cameras
    when the written ones are perturbed (``true_cameras``, else None) and ``info.json``."""
    from .calibration import write_cameras_json
    from .io_utils import save_npz, write_json
    from .skeleton_spec import point_names
    from .take import write_joints_json

    names = point_names()
    save_npz(gt / "joints.npz", names=np.array(names), positions=points.astype(np.float64))
    write_joints_json(gt / "init_joints.json", names, points[0], frame=0)
    save_npz(gt / "meshes.npz", vertices=verts.astype(np.float32), faces=body.faces.astype(np.int32),
             labels=body.labels.astype(np.int16), segment_names=np.array(body.segment_names))
    if true_cameras is not None:
        write_cameras_json(gt / "cameras_true.json", true_cameras)
    write_json(gt / "info.json", info)


def _colour_setup(body, cameras, background, seed: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """(face albedo (F, 3), one RGB plate per camera) of the colour frames."""
    from .render.backdrop import camera_plates, face_albedo

    return face_albedo(body.faces, body.labels, body.segment_names, seed), camera_plates(background, cameras)


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    """An (H, W, 3) uint8 RGB image as a PNG, atomically."""
    import cv2

    from .io_utils import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[:, :, ::-1])):
            raise TakeError(f"{path}: could not write image")


def _write_colour(stage: Path, f: int, verts: np.ndarray, faces: np.ndarray, cameras, colour, missing) -> None:
    """Frame ``f``'s shaded colour image of every camera (``images/<camera>/<frame>.png``)."""
    from .render.shade import shade_views
    from .take import mask_path

    for cam, (img, _mask) in zip(cameras, shade_views(verts, faces, colour[0], cameras, colour[1])):
        if f not in missing.get(cam.name, ()):
            _write_rgb(mask_path(stage, cam.name, f, "images"), img)


def _render_frames(stage: Path, verts: np.ndarray, faces: np.ndarray, cameras, noise: Noise, seeds: np.ndarray,
                   missing: dict, colour, progress: bool) -> None:
    """Every frame's masks (degraded by ``noise`` with the per-(frame, camera) ``seeds``) and, with
    ``colour`` (:func:`_colour_setup`), its colour images, on two threads."""
    from .render import render_silhouettes
    from .take import mask_path, write_mask

    def do_frame(f: int) -> None:
        masks = render_silhouettes(verts[f], faces, cameras, closed=True)
        if colour is not None:
            _write_colour(stage, f, verts[f], faces, cameras, colour, missing)
        for ci, (cam, m) in enumerate(zip(cameras, masks)):
            if f in missing.get(cam.name, ()):
                continue
            if not noise.masks_are_exact:
                m = degrade_mask(m, noise, np.random.default_rng(seeds[f, ci]))
            write_mask(mask_path(stage, cam.name, f), m)

    n_frames = verts.shape[0]
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = pool.map(do_frame, range(n_frames))
        if progress:
            from rich.progress import track

            futures = track(futures, total=n_frames, description="rendering frames" if colour else "rendering masks")
        for _ in futures:
            pass


def synthesize(motion: str | Path, out: str | Path, *, frames: tuple[int | None, int | None] = (1, None),
               fps: float | None = TAKE_FPS, rig: str = "ring8", shape: dict | None = None, noise: Noise | None = None,
               seed: int = 0, images: bool = False, background: str | Path | None = None,
               name_map: dict | None = None, overwrite: bool = False, progress: bool = False,
               units: str | None = None) -> SynthResult:
    """Render a synthetic take into ``out`` (see docs/take-format.md).

    A take already in ``out`` is replaced only with ``overwrite``, and only once the new one is
    complete (:func:`hullcap.folders.staged_take`).

    Parameters
    ----------
    motion : str or Path
        A BVH clip.
    out : str or Path
        The take folder to write.
    frames : (int or None, int or None)
        Clip frames ``(START, STOP)`` at the clip's rate, STOP excluded (None: open end).
    fps : float, optional
        The take's frame rate, frames per second; the clip is resampled to it.
    rig : str
        A built-in rig name (:data:`RIGS`) or a calibration file loaded with
        :func:`hullcap.calibration.load_cameras` (used as is).
    shape : dict, optional
        Body sliders (:func:`parse_shape`).
    noise : Noise, optional
        The degradations of masks and cameras (None: clean masks, exact cameras).
    seed : int
        The noise's randomness.
    images : bool
        Also write shaded colour frames (``images/``, :func:`hullcap.render.shade.shade_views`)
        composited over ``background``; the masks are the same with or without them.
    background : str or Path, optional
        The empty-room plate(s) of the colour frames: an image, a video or a folder
        (:func:`hullcap.render.backdrop.camera_plates`); None: a plain grey backdrop. The plates
        used are written to ``groundtruth/plates/<camera>.png``.
    name_map : dict, optional
        Clip joint -> body bone names, or a built-in map's name (None: the best-matching built-in
        map; :func:`hullcap.retarget.resolve_name_map`).
    overwrite : bool
        Replace a take already in ``out``.
    progress : bool
        Show a progress bar.
    units : {"m", "mm", "cm"}, optional
        The unit of a calibration file's translations (``load_cameras(units=)``); None: the
        format's own, and a TOML rig metres can not explain is refused with a units hint.

    Returns
    -------
    SynthResult
        The folder, frame count, cameras (the exact ones), seconds, and per camera the frames
        where the body leaves its view.
    """
    from .calibration import write_cameras_json
    from .folders import check_take_destination, staged_take
    from .take import write_take_meta

    t0 = time.perf_counter()
    inputs = [motion] + ([] if rig in RIGS else [rig]) + ([background] if background is not None else [])
    if background is not None and not images:
        raise HullcapError("--background is the plate of the colour frames: give --images with it")
    out = check_take_destination(out, overwrite=overwrite, inputs=inputs)
    noise = noise or Noise()
    rng = np.random.default_rng(seed)
    body, verts, points, src = pose_clip(motion, frames, fps, shape, name_map)
    n_frames = verts.shape[0]

    cameras = _take_cameras(rig, points, verts, units)
    outside = outside_views(cameras, verts)
    if outside:
        raise TakeError(f"{motion}: the subject leaves the views of the rig: "
                        + "; ".join(f"{c}: {len(fs)} frames (first {fs[0]})" for c, fs in outside.items()))
    written_cams = cameras
    if noise.calib_deg or noise.calib_mm:
        written_cams = [perturb_camera(c, noise.calib_deg, noise.calib_mm, rng) for c in cameras]
    missing = _missing_frames(noise, cameras, n_frames, rng)

    seeds = rng.integers(0, 2**31, size=(n_frames, len(cameras)))
    colour = _colour_setup(body, cameras, background, seed) if images else None

    with staged_take(out, overwrite=overwrite, inputs=inputs) as stage:
        frame_ids = list(range(n_frames))
        _render_frames(stage, verts, body.faces, cameras, noise, seeds, missing, colour, progress)
        write_cameras_json(stage / "cameras.json", written_cams)
        if colour is not None:
            for cam, plate in zip(cameras, colour[1]):
                _write_rgb(stage / "groundtruth" / "plates" / f"{cam.name}.png", plate)
        _write_groundtruth(stage / "groundtruth", body, verts, points, cameras if written_cams is not cameras else None,
                           {"motion": str(motion), "source_frames": [float(s) for s in src],
                            "shape": shape or {}, "noise": noise.as_dict(), "seed": seed})
        write_take_meta(stage, fps=float(fps or 1.0 / 1.0), frames=frame_ids, cameras=written_cams,
                        missing=missing, source={"kind": "synthetic", "motion": Path(motion).name, "rig": rig},
                        groundtruth=True)
    return SynthResult(out=out, frames=n_frames, cameras=cameras, seconds=time.perf_counter() - t0, outside=outside)
