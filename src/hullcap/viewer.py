"""``hullcap view OUT``: a local web viewer of a run folder (viser).

Axes: the layers are given in hullcap's world (z up, metres) under root frames
(:data:`LAYER_ROOTS`) turned by :func:`scene_rotation`, so that three.js's world, after viser's
own root turn for a +z-up scene (:func:`viser_root_rotation`), is the frame of ``animation.glb``
and ``motion.bvh``: +Y up, the body's front +Z, hullcap ``(x, y, z)`` at ``(−x, z, y)``
(:data:`hullcap.export.gltf.Y_UP_ROTATION`). The viewer and the exports face the same way.

The scene shows, in metres: the cameras of the take as frusta, the
tracked surface of the current frame coloured by segment (one mesh per segment, so colours
are exact and a frame change only replaces vertex arrays in place), the tracked skeleton
(the 20 points of the spec joined along the spec tree), the ground-truth skeleton and mesh
of a synthetic take in other colours, and the template's sampled hull voxels (frame 0).
The GUI has a frame slider, play/pause with an fps box, and a visibility toggle per layer.

Open the printed address in a browser; the server runs until interrupted.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from .errors import HullcapError
from .io_utils import load_npz

__all__ = ["LAYER_ROOTS", "RunViewer", "open_run_take", "open_viewer", "scene_rotation", "serve_run",
           "serve_until_interrupted", "skeleton_edges", "viser_root_rotation"]

#: the scene's layer roots: frames turned by :func:`scene_rotation`, every layer's nodes under one
LAYER_ROOTS = ("/cameras", "/surface", "/skeleton", "/groundtruth", "/hull")

#: tracked skeleton, ground-truth skeleton and ground-truth mesh colours (RGB 0..255)
SKELETON_COLOR = (20, 20, 20)
GT_SKELETON_COLOR = (230, 30, 200)
GT_MESH_COLOR = (120, 200, 120)
#: frames per second the viewer plays a run at when its take (and so the take's rate) is gone
PLAYBACK_FPS = 25.0


def skeleton_edges(spec: dict | None = None) -> np.ndarray:
    """(E, 2) int indices into the spec's point list joining the points along the segment tree.

    A non-root segment contributes (parent's joint, own joint) and a segment with an ``end``
    point (joint, end), so the 15 segments of the packaged spec give 19 edges over 20 points.
    """
    from .skeleton_spec import load_spec

    spec = load_spec() if spec is None else spec
    points = list(spec["points"])
    seg = {s["name"]: s for s in spec["segments"]}
    edges = []
    for s in spec["segments"]:
        if s.get("parent") is not None:
            edges.append((points.index(seg[s["parent"]]["joint"]), points.index(s["joint"])))
        if s.get("end") is not None:
            edges.append((points.index(s["joint"]), points.index(s["end"])))
    return np.asarray(edges, dtype=np.int64)


def viser_root_rotation(up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 3) three.js world <- viser world that viser's ``scene.set_up_direction(up)`` sets.

    viser's rule (``viser/_scene_api.py``): the least rotation taking ``up`` onto three.js's +Y,
    then a turn about +Y putting the world's (1, 1, 1) diagonal, flattened, along three.js's
    (-1, 0, -1) (towards its default camera). tests/test_viewer.py checks it against the
    orientation viser sends.
    """
    from scipy.spatial.transform import Rotation

    d = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(d, y)
    if np.allclose(axis, 0.0, rtol=1e-3, atol=1e-5):
        axis = np.cross(d, (np.arange(3) == np.argmin(np.abs(d))).astype(np.float64))
    R = Rotation.from_rotvec(np.arccos(np.clip(d @ y, -1.0, 1.0)) * axis / np.linalg.norm(axis)).as_matrix()
    cur = R @ np.full(3, 1.0 / np.sqrt(3.0)) * np.array([1.0, 0.0, 1.0])
    cur /= np.linalg.norm(cur)
    want = np.array([-1.0, 0.0, -1.0]) / np.sqrt(2.0)
    return Rotation.from_rotvec([0.0, np.arctan2(np.cross(cur, want)[1], cur @ want), 0.0]).as_matrix() @ R


def scene_rotation() -> np.ndarray:
    """(3, 3) viser world <- hullcap world: the layer roots' turn, ``V^T C`` (V :func:`viser_root_rotation`
    of +z, C the glTF's axes), so a hullcap point lands in three.js's world at ``C p``."""
    from .export.gltf import Y_UP_ROTATION

    return viser_root_rotation((0.0, 0.0, 1.0)).T @ Y_UP_ROTATION


def _reorder_points(names, positions: np.ndarray, wanted: list[str], where: Path) -> np.ndarray:
    names = [str(n) for n in names]
    missing = [n for n in wanted if n not in names]
    if missing:
        raise HullcapError(f"{where}: points {missing} of the skeleton spec are missing")
    return np.asarray(positions, dtype=np.float64)[:, [names.index(n) for n in wanted]]


def _wxyz(R: np.ndarray) -> np.ndarray:
    """(4,) the w, x, y, z quaternion of rotation R (3, 3)."""
    import viser.transforms as vtf

    return np.asarray(vtf.SO3.from_matrix(R).wxyz)


def _camera_pose(cam) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(wxyz, position, vertical fov rad, aspect) of a hullcap camera for viser.

    viser frusta use the OpenCV camera axes, so the node's rotation is the camera-to-world
    rotation ``R.T`` and its position the centre ``-R.T t``. The fov spans the image's pixel
    edges (height pixels), ignoring distortion and principal-point offset.
    """
    import viser.transforms as vtf

    wxyz = vtf.SO3.from_matrix(cam.R.T).wxyz
    fov = 2.0 * np.arctan2(cam.height / 2.0, cam.K[1, 1])
    return np.asarray(wxyz), cam.center, float(fov), cam.width / cam.height


def open_run_take(run_dir: str | Path, take=None):
    """The take the viewer shows with run folder ``run_dir``: ``take`` (a
    :class:`hullcap.take.Take` or folder), else the one its ``run.json`` records
    (:meth:`hullcap.runfolder.RunFolder.find_take`: found wherever the run was made from; a
    HullcapWarning saying what is left out when it is gone); None without one."""
    from .runfolder import RunFolder
    from .take import Take, open_take

    if isinstance(take, Take):
        return take
    if take is None:
        take = RunFolder(run_dir).find_take("the viewer shows the run without its cameras and ground truth, "
                                            f"at {PLAYBACK_FPS:g} frames/s")
        if take is None:
            return None
    return open_take(take, check_files=False)


class RunViewer:
    """A viser server showing one run folder.

    Attributes: ``server`` (viser.ViserServer), ``frames`` (F,) take frame numbers of the run,
    ``index`` the current frame index, ``handles`` dict node name -> viser scene handle,
    ``gui`` dict name -> GUI handle (``frame``, ``play``, ``fps``, ``show_<layer>``).
    """

    def __init__(self, run_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, take=None,
                 verbose: bool = False) -> None:
        import viser

        from .export.gltf import SEGMENT_COLORS
        from .skeleton_spec import load_spec

        self.run_dir = Path(run_dir)
        if not self.run_dir.is_dir():
            raise HullcapError(f"{self.run_dir}: run folder does not exist")
        spec = load_spec()
        self.point_names = list(spec["points"])
        self.segment_names = [s["name"] for s in spec["segments"]]
        self.edges = skeleton_edges(spec)
        self._colors = np.round(np.asarray(SEGMENT_COLORS) * 255).astype(np.uint8)
        self._load_run()
        self.take = self._open_take(take)
        self._load_groundtruth()

        self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        self.handles: dict[str, object] = {}
        self.gui: dict[str, object] = {}
        self.index = 0
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._build_scene()
        self._build_gui()
        self._player = threading.Thread(target=self._play_loop, name="hullcap-view-play", daemon=True)
        self._player.start()

    # ------------------------------------------------------------------ data
    def _load_run(self) -> None:
        from .runfolder import RunFolder

        d = self.run_dir
        rf = RunFolder(d)
        self.joints = None  # (F, 20, 3)
        self.surface = None  # (F, V, 3)
        frames = None
        jp = rf.joints_path()
        if jp.is_file():
            z = rf.arrays(jp, ("names", "positions"))
            self.joints = _reorder_points(z["names"], z["positions"], self.point_names, jp)
        sp = rf.surfaces_path
        if sp.is_file():
            z = rf.arrays(sp, ("vertices", "faces"))
            self.surface = np.asarray(z["vertices"], dtype=np.float32)
            self.faces = np.asarray(z["faces"], dtype=np.int64)
            self.surface_labels = z.get("labels")
            if "frames" in z:
                frames = np.asarray(z["frames"], dtype=np.int64)
        if self.joints is None and self.surface is None:
            raise HullcapError(f"{d}: neither joints.npz nor surfaces/surfaces.npz found (not a run folder?)")
        if frames is None and rf.has_poses():
            frames = np.asarray(rf.arrays(rf.poses_path(), ("frames",))["frames"], dtype=np.int64)
        n = len(self.joints) if self.joints is not None else len(self.surface)
        if self.joints is not None and self.surface is not None and len(self.surface) != n:
            raise HullcapError(f"{sp}: {len(self.surface)} frames but joints.npz has {n}")
        self.frames = frames if frames is not None and len(frames) == n else np.arange(n)
        self.template = None
        if rf.has_template():
            self.template = rf.template()
        if self.surface is not None and self.surface_labels is None and self.template is not None \
                and len(self.template.vertex_labels) == self.surface.shape[1]:
            self.surface_labels = self.template.vertex_labels

    def _open_take(self, take):
        return open_run_take(self.run_dir, take)

    def _load_groundtruth(self) -> None:
        self.gt_joints = self.gt_mesh = None
        if self.take is None or not self.take.has_groundtruth:
            return
        take_frames = list(self.take.frames)
        if any(int(f) not in take_frames for f in self.frames):
            return
        rows = [take_frames.index(int(f)) for f in self.frames]
        names, pos = self.take.groundtruth_joints()
        if len(pos) == len(take_frames):
            self.gt_joints = _reorder_points(names, pos, self.point_names, self.take.groundtruth_dir)[rows]
        mp = self.take.groundtruth_dir / "meshes.npz"
        if mp.is_file():
            z = load_npz(mp, mp.name, ["vertices", "faces"])
            if len(z["vertices"]) == len(take_frames):
                self.gt_mesh = (np.asarray(z["vertices"][rows], np.float32), np.asarray(z["faces"], np.int64))

    # ----------------------------------------------------------------- scene
    def _segment_parts(self) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Per segment (label, vertex indices used, faces re-indexed into them)."""
        if self.surface_labels is None or len(self.surface_labels) != self.surface.shape[1]:
            return [(-1, np.arange(self.surface.shape[1]), self.faces)]
        lab = np.asarray(self.surface_labels, np.int64)
        lf = lab[self.faces]
        flab = np.where(lf[:, 1] == lf[:, 2], lf[:, 1], lf[:, 0])  # majority of the three
        parts = []
        for s in np.unique(flab):
            f = self.faces[flab == s]
            used, inv = np.unique(f, return_inverse=True)
            parts.append((int(s), used, inv.reshape(-1, 3).astype(np.uint32)))
        return parts

    def _segment_color(self, s: int) -> tuple[int, int, int]:
        if s < 0 or s >= len(self._colors):
            return (170, 170, 170)
        return tuple(int(c) for c in self._colors[s])

    def _skeleton_points(self, joints: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(joints[self.edges], dtype=np.float32)  # (E, 2, 3)

    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=8.0, height=8.0, plane="xy", cell_size=0.5, section_size=1.0)
        wxyz = _wxyz(scene_rotation())
        for root in LAYER_ROOTS:
            self.handles[root] = sc.add_frame(root, wxyz=wxyz, show_axes=False)
        ref = self.joints[0] if self.joints is not None else self.surface[0]
        center = ref.mean(axis=0)
        self._layers: dict[str, list[str]] = {}

        if self.take is not None:
            dists = [np.linalg.norm(c.center - center) for c in self.take.cameras]
            scale = float(np.clip(0.06 * np.median(dists), 0.05, 1.0))
            names = []
            for cam in self.take.cameras:
                wxyz, pos, fov, aspect = _camera_pose(cam)
                name = "/cameras/" + cam.name.replace("/", "_")
                self.handles[name] = sc.add_camera_frustum(
                    name, fov=fov, aspect=aspect, scale=scale, thickness=0.1 * scale,
                    color=(60, 60, 200), wxyz=wxyz, position=pos)
                names.append(name)
            self._layers["cameras"] = names

        if self.surface is not None:
            self._parts = self._segment_parts()
            names = []
            for s, used, faces in self._parts:
                label = self.segment_names[s] if 0 <= s < len(self.segment_names) else "surface"
                name = f"/surface/{label}"
                self.handles[name] = sc.add_mesh_simple(
                    name, vertices=self.surface[0][used], faces=faces, color=self._segment_color(s),
                    side="double")
                names.append(name)
            self._layers["surface"] = names

        if self.joints is not None:
            self.handles["/skeleton/bones"] = sc.add_line_segments(
                "/skeleton/bones", self._skeleton_points(self.joints[0]), SKELETON_COLOR, thickness=0.012)
            self.handles["/skeleton/points"] = sc.add_point_cloud(
                "/skeleton/points", self.joints[0].astype(np.float32), SKELETON_COLOR, point_size=0.03,
                point_shape="circle")
            self._layers["skeleton"] = ["/skeleton/bones", "/skeleton/points"]

        if self.gt_joints is not None:
            self.handles["/groundtruth/bones"] = sc.add_line_segments(
                "/groundtruth/bones", self._skeleton_points(self.gt_joints[0]), GT_SKELETON_COLOR, thickness=0.012)
            self.handles["/groundtruth/points"] = sc.add_point_cloud(
                "/groundtruth/points", self.gt_joints[0].astype(np.float32), GT_SKELETON_COLOR, point_size=0.03,
                point_shape="circle")
            self._layers["ground truth skeleton"] = ["/groundtruth/bones", "/groundtruth/points"]
        if self.gt_mesh is not None:
            self.handles["/groundtruth/mesh"] = sc.add_mesh_simple(
                "/groundtruth/mesh", vertices=self.gt_mesh[0][0], faces=self.gt_mesh[1].astype(np.uint32),
                color=GT_MESH_COLOR, wireframe=True, opacity=0.35, visible=False)
            self._layers["ground truth mesh"] = ["/groundtruth/mesh"]

        if self.template is not None and len(self.template.sample):
            lab = self.template.sample_labels.astype(np.int64)
            col = self._colors[np.clip(lab, 0, len(self._colors) - 1)]
            self.handles["/hull/sample"] = sc.add_point_cloud(
                "/hull/sample", self.template.sample_centers.astype(np.float32), col,
                point_size=float(self.template.voxel_size), visible=False)
            self._layers["hull sample (frame 0)"] = ["/hull/sample"]

        self._frame_view(center, ref)

    def _frame_view(self, center: np.ndarray, ref: np.ndarray) -> None:
        """Initial camera: in front of the subject (spec frame: x right, y forward), a bit above."""
        forward = np.array([0.0, -1.0, 0.0])
        if self.joints is not None:
            pn = self.point_names
            right = self.joints[0][pn.index("right_hip")] - self.joints[0][pn.index("left_hip")]
            f = np.cross([0.0, 0.0, 1.0], right)
            if np.linalg.norm(f) > 1e-6:
                forward = f / np.linalg.norm(f)
        height = float(np.ptp(ref[:, 2])) or 1.7
        side = np.cross([0.0, 0.0, 1.0], forward)
        eye = center + (1.3 * forward + 0.4 * side) * max(height, 1.0) + np.array([0.0, 0.0, 0.3 * height])
        M = scene_rotation()  # the layers' turn (about z): the camera sees them from the same side
        self.server.initial_camera.look_at = M @ center
        self.server.initial_camera.position = M @ eye
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    # ------------------------------------------------------------------- gui
    def _build_gui(self) -> None:
        g = self.server.gui
        n = len(self.frames)
        fps = float(self.take.fps) if self.take is not None else PLAYBACK_FPS
        self.gui["frame"] = g.add_slider("frame index", min=0, max=max(n - 1, 1), step=1, initial_value=0,
                                         disabled=n < 2)
        self.gui["take_frame"] = g.add_text("take frame", initial_value=str(int(self.frames[0])), disabled=True)
        self.gui["play"] = g.add_checkbox("play", initial_value=False)
        self.gui["fps"] = g.add_number("fps", initial_value=round(fps, 3), min=0.1, max=240.0, step=0.1)
        self.gui["frame"].on_update(lambda _e: self.set_frame(int(self.gui["frame"].value)))
        with g.add_folder("layers"):
            for layer, names in self._layers.items():
                visible = all(self.handles[nm].visible for nm in names)
                box = g.add_checkbox(layer, initial_value=visible)
                box.on_update(lambda _e, box=box, names=names: self._show(names, box.value))
                self.gui[f"show_{layer}"] = box
        if self.take is not None and self.joints is not None:
            with g.add_folder("skeleton over a camera"):
                cams = [c.name for c in self.take.cameras]
                self.gui["camera"] = g.add_dropdown("camera", cams, initial_value=cams[0])
                self.gui["camera_image"] = g.add_image(self.skeleton_picture(0, 0), label="tracked skeleton",
                                                       format="jpeg")
                self.gui["camera"].on_update(lambda _e: self._refresh_picture())
        if "surface" in self._layers:
            op = g.add_slider("surface opacity", min=0.1, max=1.0, step=0.05, initial_value=1.0)
            op.on_update(lambda _e: self._set_opacity(float(op.value)))
            self.gui["surface_opacity"] = op

    def skeleton_picture(self, camera: int, index: int, height: int = 320) -> np.ndarray:
        """(h, w, 3) uint8 RGB: the tracked skeleton of frame ``index`` projected into camera
        ``camera`` over its image, or its mask (:func:`hullcap.report.sections.skeleton.skeleton_tile`)."""
        from .report.sections.skeleton import skeleton_crop, skeleton_tile

        cam, f = self.take.cameras[camera], int(self.frames[index])
        mask = None if f in self.take.missing.get(cam.name, ()) else self.take.mask(f, camera)
        im = self.take.image(f, camera)
        uv = cam.project(self.joints[index])
        return skeleton_tile(None if im is None else im[..., ::-1], mask, uv, (cam.height, cam.width),
                             skeleton_crop(cam, mask, uv), height, cam.name)[0]

    def _refresh_picture(self) -> None:
        if "camera" in self.gui:
            names = [c.name for c in self.take.cameras]
            self.gui["camera_image"].image = self.skeleton_picture(names.index(self.gui["camera"].value), self.index)

    def _show(self, names: list[str], visible: bool) -> None:
        for nm in names:
            self.handles[nm].visible = bool(visible)

    def _set_opacity(self, value: float) -> None:
        # opacity None keeps the mesh opaque (depth-written) so the skeleton inside stays hidden
        for nm in self._layers["surface"]:
            self.handles[nm].opacity = None if value >= 1.0 else value

    def set_frame(self, index: int) -> None:
        """Show frame ``index`` (0..F-1 into :attr:`frames`): replaces vertex/point arrays in place."""
        index = int(np.clip(index, 0, len(self.frames) - 1))
        with self._lock:
            self.index = index
            h = self.handles
            if self.surface is not None:
                v = self.surface[index]
                for (_s, used, _f), nm in zip(self._parts, self._layers["surface"]):
                    h[nm].vertices = v[used]
            if self.joints is not None:
                h["/skeleton/bones"].points = self._skeleton_points(self.joints[index])
                h["/skeleton/points"].points = self.joints[index].astype(np.float32)
            if self.gt_joints is not None:
                h["/groundtruth/bones"].points = self._skeleton_points(self.gt_joints[index])
                h["/groundtruth/points"].points = self.gt_joints[index].astype(np.float32)
            if self.gt_mesh is not None:
                h["/groundtruth/mesh"].vertices = self.gt_mesh[0][index]
            self.gui["take_frame"].value = str(int(self.frames[index]))
            self._refresh_picture()
            if int(self.gui["frame"].value) != index:
                self.gui["frame"].value = index  # its callback re-enters set_frame, a no-op change

    def _play_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            fps = float(self.gui["fps"].value or 1.0)
            dt = 1.0 / max(fps, 0.1)
            if self.gui["play"].value and len(self.frames) > 1:
                self.set_frame((self.index + 1) % len(self.frames))
                next_t += dt
                self._stop.wait(max(0.0, next_t - time.monotonic()))
            else:
                next_t = time.monotonic()
                self._stop.wait(0.05)

    def close(self) -> None:
        """Stop playback and the server."""
        self._stop.set()
        self._player.join(timeout=2.0)
        self.server.stop()


def open_viewer(run_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, take=None,
                verbose: bool = False) -> RunViewer:
    """Start a viewer of ``run_dir`` and return it (its ``server`` already serves in a thread).

    take: a :class:`hullcap.take.Take` or take folder; default the ``take`` of ``run.json``
    (cameras and ground truth are left out when it cannot be found). HullcapError when the
    folder holds neither ``joints.npz`` nor ``surfaces/surfaces.npz``.
    """
    return RunViewer(run_dir, host=host, port=port, take=take, verbose=verbose)


def serve_run(run_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, take=None):
    """Serve ``run_dir`` at ``http://host:port/``; returns the running ``viser.ViserServer``.

    The viewer (:class:`RunViewer`) stays reachable as ``server.hullcap_viewer``; the server
    serves from its own thread until ``server.stop()`` (or process exit).
    """
    viewer = open_viewer(run_dir, host=host, port=port, take=take)
    viewer.server.hullcap_viewer = viewer  # keeps the playback thread's owner reachable
    return viewer.server


def serve_until_interrupted(run_dir: str | Path, *, host: str = "127.0.0.1", port: int = 8080, take=None,
                            ready=None) -> None:
    """``hullcap view``: serve ``run_dir`` (:func:`open_viewer`) until Ctrl-C, then close it.

    Parameters
    ----------
    run_dir : path
        The run folder.
    host, port, take
        As :func:`open_viewer`'s.
    ready : callable, optional
        Called with the :class:`RunViewer` once it serves (the command prints its address).
    """
    viewer = open_viewer(run_dir, host=host, port=port, take=take)
    if ready is not None:
        ready(viewer)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.close()
