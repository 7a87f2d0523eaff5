"""Calibration readers/writers: decomposition, world transforms, real calibrations, round trips, errors."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial.transform import Rotation

from hullcap.calibration import (
    FORMAT_VERSION,
    Y_UP_TO_Z_UP,
    decompose_projection,
    detect_format,
    load_cameras,
    read_calib_toml,
    read_cameras_json,
    read_easymocap,
    read_opencv_storage,
    read_projection_folder,
    read_projection_xml,
    read_utrecht_folder,
    similarity_transform,
    transform_world,
    write_calib_toml,
    write_cameras_json,
    write_easymocap,
)
from hullcap.cameras import Camera
from hullcap.errors import CalibrationError

INRIA_SIZE = (780, 582)
UTRECHT_SIZE = (644, 486)


# ---------------------------------------------------------------------------- helpers
def random_rig(rng: np.random.Generator, n: int = 4, dist: bool = True) -> list[Camera]:
    """``n`` cameras on a 3–5 m ring around the origin at 1–3 m height, looking at (0, 0, 1)."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.3, 0.3)
        r = rng.uniform(3.0, 5.0)
        eye = [r * np.cos(a), r * np.sin(a), rng.uniform(1.0, 3.0)]
        w, h = int(rng.integers(400, 1920)), int(rng.integers(300, 1080))
        d = [rng.uniform(-0.3, 0.1), rng.uniform(-0.05, 0.1), *rng.uniform(-1e-3, 1e-3, 2),
             rng.uniform(-0.02, 0.02)] if dist else None
        cam = Camera.look_at(f"cam{i:02d}", eye, [0, 0, 1.0] + rng.normal(scale=0.2, size=3),
                             f=rng.uniform(0.8, 1.5) * w, width=w, height=h, dist=d)
        K = cam.K.copy()
        K[1, 1] *= rng.uniform(0.97, 1.03)
        K[:2, 2] += rng.uniform(-20, 20, 2)
        cams.append(cam.copy(K=K))
    return cams


def assert_same_cameras(a: list[Camera], b: list[Camera], atol: float = 0.0) -> None:
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b):
        assert (x.width, x.height) == (y.width, y.height), x.name
        for nm in ("K", "R", "t", "dist"):
            if atol == 0.0:
                np.testing.assert_array_equal(getattr(x, nm), getattr(y, nm), err_msg=f"{x.name}.{nm}")
            else:
                np.testing.assert_allclose(getattr(x, nm), getattr(y, nm), rtol=0, atol=atol,
                                           err_msg=f"{x.name}.{nm}")


def axes_meeting_point(cams: list[Camera]) -> np.ndarray:
    """Least-squares point closest to all optical axes."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for c in cams:
        f = c.R[2]
        P = np.eye(3) - np.outer(f, f)
        A += P
        b += P @ c.center
    return np.linalg.solve(A, b)


def axis_distance(cam: Camera, p: np.ndarray) -> float:
    v = p - cam.center
    f = cam.R[2]
    return float(np.linalg.norm(v - (v @ f) * f))


# ---------------------------------------------------------------------------- decomposition
def test_decompose_projection_recovers_random_cameras():
    rng = np.random.default_rng(10)
    worst = dict(K=0.0, R=0.0, t=0.0)
    for _ in range(300):
        f = rng.uniform(200, 5000)
        K = np.array([[f, rng.uniform(-5, 5), rng.uniform(0, 2000)],
                      [0, f * rng.uniform(0.8, 1.2), rng.uniform(0, 1500)], [0, 0, 1]])
        R = Rotation.random(random_state=rng).as_matrix()
        t = rng.normal(scale=3.0, size=3)
        lam = rng.uniform(1e-4, 1e4) * rng.choice([-1.0, 1.0])
        P = lam * K @ np.hstack([R, t[:, None]])
        K2, R2, t2 = decompose_projection(P)
        assert K2[2, 2] == 1.0 and K2[1, 0] == K2[2, 0] == K2[2, 1] == 0.0
        assert K2[0, 0] > 0 and K2[1, 1] > 0
        assert np.linalg.det(R2) == pytest.approx(1.0, abs=1e-12)
        worst["K"] = max(worst["K"], float(np.abs(K2 - K).max() / f))
        worst["R"] = max(worst["R"], float(np.abs(R2 - R).max()))
        worst["t"] = max(worst["t"], float(np.abs(t2 - t).max() / max(1.0, np.abs(t).max())))
    assert worst["K"] < 1e-11 and worst["R"] < 1e-11 and worst["t"] < 1e-10, worst


def test_decompose_projection_puts_points_in_front():
    # P and -P are the same projective camera; the decomposition must choose positive depth
    cam = Camera.look_at("c", [3.0, -4.0, 2.0], [0, 0, 1], f=700.0, width=640, height=480)
    X = np.array([[0.2, 0.1, 1.2, 1.0]])
    for P in (cam.P, -cam.P):
        K, R, t = decompose_projection(P)
        assert (R @ X[0, :3] + t)[2] > 0
        np.testing.assert_allclose(R, cam.R, atol=1e-12)


@pytest.mark.parametrize("P, words", [
    (np.zeros((3, 4)), "singular"),
    (np.hstack([np.ones((3, 3)), np.ones((3, 1))]), "singular"),
    (np.full((3, 4), np.nan), "non-finite"),
    (np.eye(3), "3x4"),
])
def test_decompose_projection_rejects_bad_matrices(P, words):
    with pytest.raises(CalibrationError, match=words):
        decompose_projection(P, where="thing.xml")


# ---------------------------------------------------------------------------- world transforms
def test_transform_world_keeps_images():
    rng = np.random.default_rng(11)
    cams = random_rig(rng, 3)
    X = rng.uniform([-1, -1, 0], [1, 1, 2], (200, 3))
    for _ in range(10):
        Q = Rotation.random(random_state=rng).as_matrix()
        s = rng.uniform(0.001, 1000)
        d = rng.normal(scale=5, size=3)
        S = similarity_transform(Q, s, d)
        moved = transform_world(cams, S)
        Xn = s * X @ Q.T + d
        for a, b in zip(cams, moved):
            np.testing.assert_allclose(b.project(Xn), a.project(X), atol=1e-7)
            np.testing.assert_allclose(b.center, s * Q @ a.center + d, atol=1e-9 * max(1, s))
            np.testing.assert_allclose(b.K, a.K)
            assert np.linalg.det(b.R) == pytest.approx(1.0, abs=1e-9)
        back = transform_world(moved, np.linalg.inv(S))
        assert_same_cameras(back, cams, atol=1e-9)


def test_y_up_constant_is_a_rotation_taking_y_to_z():
    np.testing.assert_allclose(Y_UP_TO_Z_UP[:3, :3] @ [0, 1, 0], [0, 0, 1])
    cams = transform_world(random_rig(np.random.default_rng(0), 2), Y_UP_TO_Z_UP)
    assert len(cams) == 2


@pytest.mark.parametrize("S, words", [
    (np.diag([1.0, 1.0, -1.0, 1.0]), "handedness"),
    (np.diag([1.0, 2.0, 1.0, 1.0]), "similarity"),
    (np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]), "last row"),
    (np.eye(3), "4x4"),
])
def test_transform_world_rejects_non_similarities(S, words):
    with pytest.raises(CalibrationError, match=words):
        transform_world(random_rig(np.random.default_rng(0), 1), S)


# ---------------------------------------------------------------------------- INRIA dancer
def _inria(shared_data: Path) -> Path:
    return shared_data / "real" / "inria-dancer"


def _read_p(path: Path) -> np.ndarray:
    import re

    return np.array(re.sub(r"<[^>]*>", " ", path.read_text()).split(), float).reshape(3, 4)


def test_inria_cameras_load_and_reproduce_p(shared_data):
    d = _inria(shared_data)
    cams = read_projection_folder(d / "calibration", image_size=d)
    assert [c.name for c in cams] == [f"cam{i:02d}" for i in range(8)]
    assert all((c.width, c.height) == INRIA_SIZE for c in cams)
    # same cameras through autodetection, an explicit size, and the single-file reader
    assert_same_cameras(load_cameras(d), cams)
    assert_same_cameras(read_projection_folder(d / "calibration", INRIA_SIZE), cams)
    assert_same_cameras(read_projection_xml(d / "calibration" / "cam03.xml", *INRIA_SIZE), cams[3:4])
    rng = np.random.default_rng(12)
    X = rng.uniform([-1, -2, 0], [1.5, 0, 2], (500, 3))
    for c in cams:
        P = _read_p(d / "calibration" / f"{c.name}.xml")
        ph = np.hstack([X, np.ones((len(X), 1))]) @ P.T
        np.testing.assert_allclose(c.project(X), ph[:, :2] / ph[:, 2:], atol=1e-6)
        assert not c.has_distortion


def _silhouettes(d: Path, cams: list[Camera]) -> list[np.ndarray]:
    out = []
    for c in cams:
        (f,) = sorted(d.glob(f"silh_{c.name}_*.pbm"))
        m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) > 127
        assert m.shape == (c.height, c.width)
        out.append(m)
    return out


def _carve(cams, masks, lo, hi, vs, keep):
    """Plain numpy visual hull: voxels whose centre falls inside ≥ ``keep`` silhouettes.

    A voxel is dropped as soon as it has missed more than ``len(cams) - keep`` silhouettes, so
    later cameras only test the few survivors.
    """
    shape = np.ceil((hi - lo) / vs).astype(int)
    idx = np.arange(int(np.prod(shape)))
    misses = np.zeros(len(idx), np.int16)
    for c, m in zip(cams, masks):
        X = lo + (np.column_stack(np.unravel_index(idx, shape)) + 0.5) * vs
        uv = c.project(X)
        hit = c.in_image(uv)
        u, v = np.rint(uv[hit]).astype(int).T
        hit[hit] = m[v, u]
        misses += ~hit
        alive = misses <= len(cams) - keep
        idx, misses = idx[alive], misses[alive]
    occ = np.zeros(shape, bool)
    occ.ravel()[idx] = True
    return occ


def _hull_coverage(cam: Camera, mask: np.ndarray, P: np.ndarray, vs: float) -> tuple[float, float]:
    """(share of silhouette pixels the hull's projection covers, share of the projection outside).

    Each voxel is drawn as 4×4×4 sub-points (≤ 1.5 px apart here) and the drawing closed by one pixel.
    """
    sub = ((np.indices((4, 4, 4)).reshape(3, -1).T + 0.5) / 4 - 0.5) * vs
    uv = cam.project((P[:, None, :] + sub[None]).reshape(-1, 3))
    u, v = np.rint(uv[cam.in_image(uv)]).astype(int).T
    img = np.zeros(mask.shape, np.uint8)
    img[v, u] = 1
    drawn = cv2.morphologyEx(img, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool)
    return float((drawn & mask).sum() / mask.sum()), float((drawn & ~mask).sum() / drawn.sum())


def test_inria_silhouettes_agree_with_calibration(shared_data):
    d = _inria(shared_data)
    cams = load_cameras(d)
    masks = _silhouettes(d, cams)
    # the box comes from the cameras: around the point their axes meet, from below the floor up
    meet = axes_meeting_point(cams)
    vs = 0.03
    lo = np.array([meet[0] - 2, meet[1] - 2, -0.15])
    hi = np.array([meet[0] + 2, meet[1] + 2, 2.2])
    occ = _carve(cams, masks, lo, hi, vs, keep=7)
    lab, n = ndimage.label(occ)
    sizes = np.bincount(lab.ravel())[1:]
    assert sizes.max() > 0.99 * sizes.sum()  # one figure, not several blobs
    P = lo + (np.argwhere(lab == np.argmax(sizes) + 1) + 0.5) * vs
    bottom, top = P[:, 2].min() - vs / 2, P[:, 2].max() + vs / 2
    assert abs(bottom) < 0.06  # standing on the floor, z ≈ 0
    assert 1.60 <= top - bottom <= 1.72  # measured 1.68 m (feet to one voxel below z = 0)
    extent = P.max(0) - P.min(0)
    assert extent[0] < 1.5 and extent[1] < 1.5  # a person, not a smeared cone
    covers = [_hull_coverage(c, m, P, vs) for c, m in zip(cams, masks)]
    cover = np.array([cv for cv, _ in covers])
    spill = np.array([sp for _, sp in covers])
    assert cover.min() >= 0.90, cover  # measured 0.930-0.993
    assert spill.max() < 0.35, spill  # measured 0.077-0.264: a coarse hull is a bit fat

    # cameras are sensibly placed around the figure: above it, all around, looking at it
    centre = P.mean(0)
    heights = np.array([c.center[2] for c in cams])
    assert np.all(heights > 1.0) and np.all(heights < 5.0)
    az = np.sort([np.arctan2(*(c.center - centre)[1::-1]) for c in cams])
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * np.pi]))
    assert gaps.max() < np.radians(120)  # measured largest gap 83 degrees
    for c in cams:
        v = centre - c.center
        assert np.degrees(np.arccos(v @ c.R[2] / np.linalg.norm(v))) < 25  # measured ≤ 13.8
        assert 2.5 < np.linalg.norm(v) < 6.0  # measured 2.94-5.57 m
        assert c.in_image(c.project(centre[None]))[0]


# ---------------------------------------------------------------------------- Utrecht
def _utrecht(shared_data: Path) -> Path:
    return shared_data / "real" / "utrecht-4cam"


def test_utrecht_cameras_convert_to_metres_z_up(shared_data):
    d = _utrecht(shared_data)
    cams = read_utrecht_folder(d)
    assert [c.name for c in cams] == ["cam1", "cam2", "cam3", "cam4"]
    assert all((c.width, c.height) == UTRECHT_SIZE for c in cams)  # read from camN/video.avi
    assert_same_cameras(load_cameras(d), cams)
    assert_same_cameras(read_utrecht_folder(d, UTRECHT_SIZE), cams)
    assert_same_cameras(load_cameras(d / "cam2" / "config.xml"), cams[1:2])
    rng = np.random.default_rng(13)
    X = rng.uniform([-1, -2, 0], [1.5, 0, 2], (500, 3))  # metres, z up
    flip = np.diag([1.0, -1.0, -1.0])
    for c in cams:
        fs = cv2.FileStorage(str(d / c.name / "config.xml"), cv2.FILE_STORAGE_READ)
        K, dist, rvec, tvec = (fs.getNode(k).mat().astype(np.float64)
                               for k in ("CameraMatrix", "DistortionCoeffs", "Rotation", "Translation"))
        fs.release()
        # the same points in the file's frame: millimetres, checkerboard axes (-z up)
        ref, _ = cv2.projectPoints((1000.0 * X @ flip.T).reshape(-1, 1, 3), rvec, tvec, K, dist)
        np.testing.assert_allclose(c.project(X), ref.reshape(-1, 2), atol=1e-6)
        assert c.has_distortion
        assert np.linalg.det(c.R) == pytest.approx(1.0, abs=1e-9)


def test_utrecht_cameras_look_at_a_common_point(shared_data):
    cams = read_utrecht_folder(_utrecht(shared_data))
    meet = axes_meeting_point(cams)  # measured (0.39, -1.10, 1.46)
    assert np.linalg.norm(meet[:2]) < 1.5 and 0.5 < meet[2] < 2.2
    for c in cams:
        assert axis_distance(c, meet) < 0.6  # measured ≤ 0.43 m
        assert 1.2 < c.center[2] < 3.0  # above the floor (measured 1.65-2.11 m)
        assert 3.0 < np.linalg.norm(c.center - meet) < 6.0
        # the checkerboard frame's origin (on the floor) is seen, in the lower part of the image
        (uv,) = c.project(np.zeros((1, 3)))
        assert c.in_image(uv[None])[0] and uv[1] > c.height / 2
        # a point 1 m above the origin appears above it in the image: z is up
        (up,) = c.project(np.array([[0.0, 0.0, 1.0]]))
        assert up[1] < uv[1] - 30


def test_opencv_storage_options(tmp_path, shared_data):
    src = _utrecht(shared_data) / "cam1" / "config.xml"
    (cam,) = read_opencv_storage(src, unit_scale=1.0, world_flip=False, name="raw")
    fs = cv2.FileStorage(str(src), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(cam.t, fs.getNode("Translation").mat().ravel())  # mm, untouched
    fs.release()
    assert cam.name == "raw" and (cam.width, cam.height) == UTRECHT_SIZE
    # a YAML file in metres with a 3x3 rotation and its own image size; no video beside it
    rig = random_rig(np.random.default_rng(14), 1)
    c = rig[0]
    f = tmp_path / "camA.yml"
    fs = cv2.FileStorage(str(f), cv2.FILE_STORAGE_WRITE)
    fs.write("CameraMatrix", c.K)
    fs.write("DistortionCoeffs", c.dist.reshape(1, 5))
    fs.write("Rotation", c.R)
    fs.write("Translation", c.t.reshape(3, 1))
    fs.write("image_width", c.width)
    fs.write("image_height", c.height)
    fs.release()
    (got,) = read_opencv_storage(f, unit_scale=1.0, world_flip=False)
    assert_same_cameras([got], [c.copy(name="camA")], atol=1e-15)
    assert detect_format(f) == "opencv"


# ---------------------------------------------------------------------------- round trips
def test_cameras_json_exact_round_trip(tmp_path):
    cams = random_rig(np.random.default_rng(15), 5)
    p = write_cameras_json(tmp_path / "cameras.json", cams, world_note="synthetic ring")
    assert_same_cameras(read_cameras_json(p), cams)  # bit-exact
    got, note = read_cameras_json(p, return_note=True)
    assert note == "synthetic ring"
    doc = json.loads(p.read_text())
    assert doc["format"] == "hullcap-cameras" and doc["version"] == FORMAT_VERSION
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cameras.json"]  # no temp file left
    assert_same_cameras(load_cameras(tmp_path), cams)
    doc["version"] = FORMAT_VERSION + 1
    p.write_text(json.dumps(doc))
    with pytest.raises(CalibrationError, match="newer"):
        read_cameras_json(p)


def test_real_cameras_survive_json(tmp_path, shared_data):
    cams = load_cameras(_inria(shared_data)) + load_cameras(_utrecht(shared_data))
    p = write_cameras_json(tmp_path / "c.json", cams)
    assert_same_cameras(read_cameras_json(p), cams)


def test_easymocap_round_trip(tmp_path):
    cams = random_rig(np.random.default_rng(16), 4)
    cams[1] = cams[1].copy(name="01")  # numeric-looking names stay strings
    intri, extri = write_easymocap(tmp_path, cams)
    assert intri.name == "intri.yml" and extri.name == "extri.yml"
    assert_same_cameras(read_easymocap(tmp_path), cams, atol=1e-9)
    assert_same_cameras(read_easymocap(intri), cams, atol=1e-9)
    assert_same_cameras(load_cameras(tmp_path), cams, atol=1e-9)
    assert detect_format(intri) == "easymocap"
    moved = read_easymocap(tmp_path, world=Y_UP_TO_Z_UP)
    X = np.array([[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(moved[0].project(X @ Y_UP_TO_Z_UP[:3, :3].T), cams[0].project(X), atol=1e-8)


def _easymocap_text(K, dist, rvec, t, *, rot=None, names=("1",), size=True) -> tuple[str, str]:
    """EasyMocap-style files written by hand (``%YAML:1.0``, unquoted numeric names, 1x5 dist)."""
    def mat(key, a, rows, cols):
        vals = ", ".join(repr(float(v)) for v in np.ravel(a))
        return f"{key}: !!opencv-matrix\n  rows: {rows}\n  cols: {cols}\n  dt: d\n  data: [{vals}]\n"

    head = "%YAML:1.0\n---\nnames:\n" + "".join(f"  - {n}\n" for n in names)
    intri, extri = head, head
    for n in names:
        intri += mat(f"K_{n}", K, 3, 3) + mat(f"dist_{n}", dist, 1, 5)
        if size:
            intri += f"H_{n}: 480\nW_{n}: 640\n"
        extri += mat(f"R_{n}", rvec, 3, 1) + mat(f"T_{n}", t, 3, 1)
        if rot is not None:
            extri += mat(f"Rot_{n}", rot, 3, 3)
    return intri, extri


def test_easymocap_hand_written_files(tmp_path):
    c = random_rig(np.random.default_rng(17), 1)[0]
    rvec = cv2.Rodrigues(c.R)[0]
    intri, extri = _easymocap_text(c.K, c.dist, rvec, c.t)
    (tmp_path / "intri.yml").write_text(intri)
    (tmp_path / "extri.yml").write_text(extri)
    (got,) = read_easymocap(tmp_path)
    assert got.name == "1" and (got.width, got.height) == (640, 480)
    np.testing.assert_allclose(got.R, c.R, atol=1e-12)
    # no H_/W_: the size must be given
    intri, extri = _easymocap_text(c.K, c.dist, rvec, c.t, size=False)
    (tmp_path / "intri.yml").write_text(intri)
    with pytest.raises(CalibrationError, match="intri.yml.*image size"):
        read_easymocap(tmp_path)
    (got,) = read_easymocap(tmp_path, image_size=(800, 600))
    assert (got.width, got.height) == (800, 600)
    # Rot_ and R_ that disagree
    bad_rot = Rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix() @ c.R
    intri, extri = _easymocap_text(c.K, c.dist, rvec, c.t, rot=bad_rot)
    (tmp_path / "intri.yml").write_text(intri)
    (tmp_path / "extri.yml").write_text(extri)
    with pytest.raises(CalibrationError, match="extri.yml.*'1'.*different rotations"):
        read_easymocap(tmp_path)


def test_calib_toml_round_trip(tmp_path):
    cams = random_rig(np.random.default_rng(18), 3)
    cams[0] = cams[0].copy(dist=np.r_[cams[0].dist[:4], 0.0])  # 4-term, as Pose2Sim writes
    p = write_calib_toml(tmp_path / "Calib.toml", cams)
    text = p.read_text()
    assert "[metadata]" in text and "fisheye = false" in text
    assert_same_cameras(read_calib_toml(p), cams, atol=1e-9)
    assert_same_cameras(load_cameras(p), cams, atol=1e-9)
    assert_same_cameras(load_cameras(tmp_path), cams, atol=1e-9)


POSE2SIM_TOML = """\
[cam_01]
name = "cam_01"
size = [ 1920.0, 1080.0]
matrix = [ [ 1237.0284339307132, 0.0, 951.8049061116914], [ 0.0, 1239.2592485704645, 528.5344016190471], [ 0.0, 0.0, 1.0]]
distortions = [ -0.13060079196920754, 0.13400864981470154, 0.00018961778799407008, -0.0010206183805026338]
rotation = [ 0.9618561526427922, 1.5294483485830126, 0.5242193500626191]
translation = [ -0.6270525677142821, -0.486046176284735, 1.664813522720072]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""


def test_calib_toml_pose2sim_example_and_fisheye(tmp_path):
    p = tmp_path / "Calib_scene.toml"
    p.write_text(POSE2SIM_TOML)
    (cam,) = read_calib_toml(p)
    assert cam.name == "cam_01" and (cam.width, cam.height) == (1920, 1080)
    np.testing.assert_allclose(cam.dist[:2], [-0.13060079196920754, 0.13400864981470154])
    assert cam.dist[4] == 0.0
    rvec = [0.9618561526427922, 1.5294483485830126, 0.5242193500626191]
    ref, _ = cv2.projectPoints(np.array([[0.1, 0.2, 0.3]]), np.array(rvec), np.array(
        [-0.6270525677142821, -0.486046176284735, 1.664813522720072]), cam.K, cam.dist)
    np.testing.assert_allclose(cam.project(np.array([[0.1, 0.2, 0.3]])), ref.reshape(1, 2), atol=1e-6)
    p.write_text(POSE2SIM_TOML.replace("fisheye = false", "fisheye = true"))
    with pytest.raises(CalibrationError, match="Calib_scene.toml.*'cam_01'.*fisheye"):
        read_calib_toml(p)


# ---------------------------------------------------------------------------- malformed input
def _fmt_num(v: float) -> str:
    return ".nan" if np.isnan(v) else repr(float(v))


def _bad_file(d: Path, fmt: str, K, R, t, size=(640, 480)) -> tuple[Path, dict[str, Path]]:
    """Write K, R, t (possibly invalid) in ``fmt`` without validation.

    Returns the path to read and, per fault kind, the file that holds that part.
    """
    K, R, t = (np.asarray(a, float) for a in (K, R, t))
    w, h = size
    if fmt == "json":
        p = d / "cameras.json"
        doc = {"format": "hullcap-cameras", "version": 1, "cameras": [
            {"name": "camX", "width": w, "height": h, "K": K.tolist(), "dist": [0.0] * 5,
             "R": R.tolist(), "t": t.tolist()}]}
        p.write_text(json.dumps(doc))  # NaN is written as the JSON extension token NaN
        return p, dict(K=p, R=p, t=p)
    if fmt == "toml":
        import tomli_w

        p = d / "Calib.toml"
        p.write_text(tomli_w.dumps({"camX": {
            "name": "camX", "size": [float(w), float(h)], "matrix": K.tolist(), "distortions": [0.0] * 4,
            "rotation": R.tolist(), "translation": t.tolist(), "fisheye": False}}))
        return p, dict(K=p, R=p, t=p)
    if fmt == "easymocap":
        def mat(key, a, rows, cols):
            vals = ", ".join(_fmt_num(v) for v in np.ravel(a))
            return f"{key}: !!opencv-matrix\n  rows: {rows}\n  cols: {cols}\n  dt: d\n  data: [{vals}]\n"

        head = "%YAML:1.0\n---\nnames:\n  - camX\n"
        (d / "intri.yml").write_text(head + mat("K_camX", K, 3, 3) + mat("dist_camX", np.zeros(5), 1, 5)
                                     + f"H_camX: {h}\nW_camX: {w}\n")
        (d / "extri.yml").write_text(head + mat("Rot_camX", R, 3, 3) + mat("T_camX", t, 3, 1))
        return d / "intri.yml", dict(K=d / "intri.yml", R=d / "extri.yml", t=d / "extri.yml")
    if fmt == "opencv":
        p = d / "camX.xml"
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        fs.write("CameraMatrix", K)
        fs.write("DistortionCoeffs", np.zeros((1, 5)))
        fs.write("Rotation", R)
        fs.write("Translation", t.reshape(3, 1))
        fs.release()
        return p, dict(K=p, R=p, t=p)
    if fmt == "p":
        return _p_file(d / "camX.xml", K @ np.hstack([R, t[:, None]])), {}
    raise AssertionError(fmt)


def _p_file(path: Path, P) -> Path:
    path.write_text('<?xml version="1.0" ?>\n<camera>\n' + " ".join(repr(float(v)) for v in np.ravel(P))
                    + "\n</camera>\n")
    return path


def _read(fmt: str, path: Path):
    return {"json": read_cameras_json, "easymocap": read_easymocap, "toml": read_calib_toml,
            "p": lambda p: read_projection_xml(p, 640, 480),
            "opencv": lambda p: read_opencv_storage(p, (640, 480), unit_scale=1.0, world_flip=False)}[fmt](path)


@pytest.mark.parametrize("fmt", ["json", "easymocap", "toml", "p", "opencv"])
def test_good_hand_written_files_read(tmp_path, fmt):
    cam = random_rig(np.random.default_rng(19), 1, dist=False)[0]
    path, _ = _bad_file(tmp_path, fmt, cam.K, cam.R, cam.t)
    (got,) = _read(fmt, path)
    np.testing.assert_allclose(got.K, cam.K, atol=1e-9)
    np.testing.assert_allclose(got.R, cam.R, atol=1e-12)
    np.testing.assert_allclose(got.t, cam.t, atol=1e-12)


@pytest.mark.parametrize("fmt", ["json", "easymocap", "toml", "p", "opencv"])
@pytest.mark.parametrize("fault", ["missing", "truncated", "nan", "singular_K", "not_rotation"])
def test_malformed_files_raise_calibration_error_naming_the_file(tmp_path, fmt, fault):
    cam = random_rig(np.random.default_rng(19), 1, dist=False)[0]
    K, R, t = cam.K.copy(), cam.R.copy(), cam.t.copy()
    part = {"nan": "t", "singular_K": "K", "not_rotation": "R"}.get(fault)
    if fault == "nan":
        t[1] = np.nan
    elif fault == "singular_K":
        K[:2, :2] = 0.0
    elif fault == "not_rotation":
        if fmt == "p":
            pytest.skip("a P matrix always decomposes into a rotation")
        R = R * 1.1
    path, holders = _bad_file(tmp_path, fmt, K, R, t)
    culprit = holders.get(part, path)
    if fault == "missing":
        path.unlink()
    elif fault == "truncated":
        raw = path.read_bytes()
        path.write_bytes(raw[: int(len(raw) * 0.6)])
    with pytest.raises(CalibrationError) as info:
        _read(fmt, path)
    msg = str(info.value)
    assert str(culprit) in msg, msg
    if part is not None:
        assert "camX" in msg, msg
        assert {"t": "non-finite", "K": "singular", "R": "rotation"}[part] in msg, msg


def test_other_input_errors(tmp_path, shared_data):
    with pytest.raises(CalibrationError, match="nowhere.json.*not found"):
        load_cameras(tmp_path / "nowhere.json")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(CalibrationError, match="notes.txt.*unknown calibration format"):
        load_cameras(tmp_path / "notes.txt")
    with pytest.raises(CalibrationError, match="no calibration layout"):
        load_cameras(tmp_path)
    # a P file without an image of its camera nearby needs a size
    p = _p_file(tmp_path / "camZ.xml", Camera.look_at("z", [3, 0, 1], [0, 0, 1], f=500.0, width=64, height=48).P)
    with pytest.raises(CalibrationError, match="camZ.xml.*'camZ'.*width and height"):
        read_projection_xml(p)
    assert load_cameras(p, image_size=(64, 48))[0].width == 64
    with pytest.raises(CalibrationError, match="12"):
        read_projection_xml(_p_file(tmp_path / "short.xml", np.ones(11)), 64, 48)
    # options that do not apply to the format
    cams = random_rig(np.random.default_rng(20), 2)
    write_cameras_json(tmp_path / "j" / "cameras.json", cams)
    with pytest.raises(CalibrationError, match="unit_scale"):
        load_cameras(tmp_path / "j", unit_scale=0.001)
    assert len(load_cameras(tmp_path / "j", image_size=None)) == 2  # None options are dropped
    # duplicate names
    with pytest.raises(CalibrationError, match="twice"):
        write_cameras_json(tmp_path / "dup.json", [cams[0], cams[0]])
    # the Utrecht intrinsics-only file has no pose
    with pytest.raises(CalibrationError, match="intrinsics.xml.*Rotation"):
        load_cameras(_utrecht(shared_data) / "cam1" / "intrinsics.xml")
