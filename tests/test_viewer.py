"""hullcap view: the viser scene of a real run, and a headless-Chromium screenshot of it."""

from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser")

from hullcap.cli import view as view_cli
from hullcap.errors import HullcapError
from hullcap.export.gltf import SEGMENT_COLORS
from hullcap.skeleton_spec import load_spec
from hullcap.viewer import (
    LAYER_ROOTS,
    open_viewer,
    scene_rotation,
    serve_run,
    skeleton_edges,
    viser_root_rotation,
)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run_dir(demo_run):
    """The demo clip's 4-frame run tracked from the truth (conftest's ``demo_run``)."""
    return demo_run


@pytest.fixture(scope="module")
def viewer(run_dir):
    v = open_viewer(run_dir, port=_free_port())
    yield v
    v.close()


def test_skeleton_edges_form_the_spec_tree():
    spec = load_spec()
    e = skeleton_edges(spec)
    n = len(spec["points"])
    assert e.shape == (n - 1, 2)
    # a tree: n-1 edges that connect all n points
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    for a, b in e:
        ra, rb = find(a), find(b)
        assert ra != rb, "cycle in skeleton edges"
        parent[ra] = rb
    assert len({find(i) for i in range(n)}) == 1


def test_scene_nodes(viewer, run_dir):
    import json

    from hullcap.take import open_take

    take = open_take(json.loads((run_dir / "run.json").read_text())["take"], check_files=False)
    names = set(viewer.handles)
    frusta = sorted(n for n in names if n.startswith("/cameras/"))
    assert frusta == sorted(f"/cameras/{c.name}" for c in take.cameras)
    surf = [n for n in names if n.startswith("/surface/")]
    assert len(surf) >= 10  # one mesh per segment present on the surface
    assert {"/skeleton/bones", "/skeleton/points", "/groundtruth/bones", "/hull/sample"} <= names
    assert all(viewer.handles[n].name == n for n in names)
    # frustum pose: position is the camera centre and the rotation maps +z (optical axis) to R's third row
    import viser.transforms as vtf

    for cam in take.cameras:
        h = viewer.handles[f"/cameras/{cam.name}"]
        np.testing.assert_allclose(h.position, cam.center, atol=1e-6)
        Rcw = vtf.SO3(np.asarray(h.wxyz)).as_matrix()
        np.testing.assert_allclose(Rcw @ [0, 0, 1], cam.R[2], atol=1e-6)
        np.testing.assert_allclose(h.fov, 2 * np.arctan(cam.height / 2 / cam.K[1, 1]), rtol=1e-9)
    # every surface face is in exactly one segment mesh
    nf = sum(len(viewer.handles[n].faces) for n in surf)
    with np.load(run_dir / "surfaces" / "surfaces.npz") as z:
        assert nf == len(z["faces"])


def test_frame_slider_updates_mesh_and_skeleton(viewer, run_dir):
    with np.load(run_dir / "surfaces" / "surfaces.npz") as z:
        V = z["vertices"]
    with np.load(run_dir / "joints.npz") as z:
        J = z["positions"]
    parts = {f"/surface/{viewer.segment_names[s]}": used for s, used, _ in viewer._parts}
    name = "/surface/right_forearm"
    before = np.array(viewer.handles[name].vertices)
    np.testing.assert_allclose(before, V[0][parts[name]], atol=1e-6)
    viewer.gui["frame"].value = 3
    assert viewer.index == 3 and viewer.gui["take_frame"].value == "3"
    for n, used in parts.items():
        np.testing.assert_allclose(viewer.handles[n].vertices, V[3][used], atol=1e-6)
    assert np.abs(viewer.handles[name].vertices - before).max() > 1e-3  # the arm moved
    np.testing.assert_allclose(viewer.handles["/skeleton/bones"].points, J[3][viewer.edges], atol=1e-6)
    viewer.gui["frame"].value = 0
    # playback advances the frame (polled; no timing asserted)
    viewer.gui["fps"].value = 200.0
    viewer.gui["play"].value = True
    seen = set()
    deadline = time.monotonic() + 10.0
    while len(seen) < 3 and time.monotonic() < deadline:
        seen.add(viewer.index)
        time.sleep(0.005)
    viewer.gui["play"].value = False
    assert len(seen) >= 3
    # layer toggles hide the nodes
    viewer.gui["show_surface"].value = False
    assert not any(viewer.handles[n].visible for n in parts)
    viewer.gui["show_surface"].value = True
    viewer.set_frame(0)


def test_viser_root_rotation_is_the_one_viser_sends():
    """The three.js root turn viser applies for a +z-up scene, as :func:`viser_root_rotation` says."""
    import viser
    import viser.transforms as vtf

    server = viser.ViserServer(host="127.0.0.1", port=_free_port(), verbose=False)
    try:
        sent = []
        real = server.scene._queue_scene_message
        server.scene._queue_scene_message = lambda m: (sent.append(m), real(m))
        for up in ("+z", (0.0, 0.0, 1.0), (0.3, -0.2, 0.9), "+y"):
            sent.clear()
            server.scene.set_up_direction(up)
            msg = [m for m in sent if type(m).__name__ == "SetOrientationMessage" and m.name == ""]
            assert len(msg) == 1
            vec = {"+z": (0.0, 0.0, 1.0), "+y": (0.0, 1.0, 0.0)}.get(up, up) if isinstance(up, str) else up
            want = vtf.SO3(np.asarray(msg[0].wxyz)).as_matrix()
            assert np.abs(viser_root_rotation(vec) - want).max() < 1e-9, up
    finally:
        server.stop()


def test_viewer_faces_like_the_exports(viewer, run_dir):
    """three.js's world of the viewer is animation.glb's: +Y up, the body's front +Z, hullcap
    ``(x, y, z)`` at ``(-x, z, y)``; every layer hangs under a root turned by ``scene_rotation``."""
    import viser.transforms as vtf

    from hullcap.export.gltf import Y_UP_ROTATION

    three = viser_root_rotation((0.0, 0.0, 1.0)) @ scene_rotation()  # three.js world <- hullcap world
    assert np.abs(three - Y_UP_ROTATION).max() < 1e-12
    assert np.abs(Y_UP_ROTATION - [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]).max() == 0
    for root in LAYER_ROOTS:
        R = vtf.SO3(np.asarray(viewer.handles[root].wxyz)).as_matrix()
        assert np.abs(R - scene_rotation()).max() < 1e-6, root
    layered = [n for n in viewer.handles if n not in LAYER_ROOTS and n != "/ground"]
    assert layered and all(any(n.startswith(r + "/") for r in LAYER_ROOTS) for n in layered), layered
    with np.load(run_dir / "joints.npz") as z:
        names, J = [str(n) for n in z["names"]], z["positions"][0] @ three.T  # three.js world, frame 0
    toe = 0.5 * (J[names.index("left_toe_end")] + J[names.index("right_toe_end")])
    ankle = 0.5 * (J[names.index("left_ankle")] + J[names.index("right_ankle")])
    assert toe[2] - ankle[2] > 0.05  # the feet point to +Z: the body faces +Z
    assert J[names.index("head_top"), 1] - J[names.index("pelvis"), 1] > 0.5  # +Y up
    # the initial camera is in front of the body in the viewer's world too
    cam = viser_root_rotation((0.0, 0.0, 1.0)) @ np.asarray(viewer.server.initial_camera.position)
    assert cam[2] - J[names.index("pelvis"), 2] > 0.5


def test_serve_run_and_errors(run_dir, tmp_path):
    import viser

    server = serve_run(run_dir, port=_free_port())
    try:
        assert isinstance(server, viser.ViserServer)
        assert server.hullcap_viewer.frames.tolist() == [0, 1, 2, 3]
    finally:
        server.hullcap_viewer.close()
    with pytest.raises(HullcapError, match="does not exist"):
        open_viewer(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(HullcapError, match="joints.npz"):
        open_viewer(tmp_path / "empty")
    p = argparse.ArgumentParser()
    view_cli.configure(p)
    a = p.parse_args(["OUT", "--port", "9000", "--host", "0.0.0.0"])
    assert (a.out, a.port, a.host, a.take) == ("OUT", 9000, "0.0.0.0", None)


def _chromium_screenshots(url: str, profile: Path, accept, deadline_s: float = 90.0) -> np.ndarray:
    """Open ``url`` in headless Chromium and return the first screenshot (H, W, 3) RGB that ``accept``s.

    Driven over the DevTools protocol: ``--screenshot`` with ``--virtual-time-budget`` hangs now and
    then on a page holding a websocket open (viser's), so the page is polled until it has rendered.
    Returns the last screenshot when none was accepted before the deadline.
    """
    import base64
    import json
    import urllib.request

    import cv2
    from websockets.sync.client import connect

    dport = _free_port()
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           # WebGL without a GPU: SwiftShader through ANGLE
           "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
           f"--user-data-dir={profile}", "--window-size=1000,700",
           f"--remote-debugging-port={dport}", "about:blank"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    end = time.monotonic() + deadline_s
    try:
        targets = None
        while time.monotonic() < end and targets is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{dport}/json/list", timeout=2) as r:
                    targets = [t for t in json.loads(r.read()) if t.get("type") == "page"] or None
            except OSError:
                time.sleep(0.2)
        assert targets, "chromium did not open its DevTools endpoint"
        img = None
        with connect(targets[0]["webSocketDebuggerUrl"], max_size=2**26, open_timeout=10) as ws:
            ids = iter(range(1, 10**6))

            def call(method, **params):
                i = next(ids)
                ws.send(json.dumps({"id": i, "method": method, "params": params}))
                while True:
                    msg = json.loads(ws.recv(timeout=max(1.0, end - time.monotonic())))
                    if msg.get("id") == i:
                        return msg.get("result", {})

            # the window size includes browser chrome in new headless mode; pin the viewport itself
            call("Emulation.setDeviceMetricsOverride", width=1000, height=700, deviceScaleFactor=1, mobile=False)
            call("Page.navigate", url=url)
            time.sleep(2.0)
            while time.monotonic() < end:
                data = base64.b64decode(call("Page.captureScreenshot", format="png")["data"])
                img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.int64)
                if accept(img):
                    break
                time.sleep(1.0)
        return img
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _segment_pixel_counts(im: np.ndarray) -> dict[int, int]:
    """Pixels within 40/255 of the chromatic segment colours (head, upper arms, thighs)."""
    return {i: int((np.abs(im - SEGMENT_COLORS[i] * 255).max(axis=-1) < 40).sum()) for i in (2, 3, 6, 9, 12)}


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on PATH: the browser rendering test needs it")
def test_headless_chromium_screenshot(viewer, tmp_path):
    import cv2

    viewer.set_frame(0)

    def rendered(im):
        c = _segment_pixel_counts(im)
        return sum(c.values()) > 1500 and sum(v > 50 for v in c.values()) >= 3

    im = _chromium_screenshots(f"http://127.0.0.1:{viewer.server.get_port()}/", tmp_path / "profile", rendered)
    assert im is not None, "no screenshot came back"
    try:
        cv2.imwrite("/tmp/viewer.png", np.ascontiguousarray(im[:, :, ::-1]).astype(np.uint8))
    except cv2.error:
        pass
    assert im.shape == (700, 1000, 3)
    assert im.std() > 10.0
    assert len(np.unique(im.reshape(-1, 3), axis=0)) > 1000
    counts = _segment_pixel_counts(im)
    assert sum(counts.values()) > 1500, counts
    assert sum(v > 50 for v in counts.values()) >= 3, counts
    # seen from the front: the right thigh on the picture's left of the left thigh
    cols = {i: np.nonzero((np.abs(im - SEGMENT_COLORS[i] * 255).max(axis=-1) < 40))[1] for i in (9, 12)}
    if min(len(c) for c in cols.values()) > 50:
        assert cols[12].mean() < cols[9].mean(), {i: c.mean() for i, c in cols.items()}


def test_skeleton_over_a_camera(viewer):
    """The viewer's camera panel: the tracked skeleton drawn over the chosen camera's mask, the
    joints (magenta) where they project; it follows the frame slider and the camera choice."""
    from hullcap.report.sections.skeleton import JOINT_RGB

    img0 = np.asarray(viewer.gui["camera_image"].image)
    assert img0.ndim == 3 and img0.shape[0] == 320
    pic = viewer.skeleton_picture(0, 0)
    assert (np.all(pic == JOINT_RGB, axis=2)).sum() >= 20  # 20 joint dots of a few pixels
    cams = [c.name for c in viewer.take.cameras]
    viewer.gui["camera"].value = cams[2]
    assert not np.array_equal(np.asarray(viewer.gui["camera_image"].image), img0)
    viewer.set_frame(2)
    np.testing.assert_array_equal(np.asarray(viewer.gui["camera_image"].image), viewer.skeleton_picture(2, 2))
    viewer.gui["camera"].value = cams[0]
    viewer.set_frame(0)
