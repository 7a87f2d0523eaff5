"""Bad input as a user meets it: through the CLI, one case per row of docs/errors.md.

Every case runs the cheapest command that reaches the check (``hullcap carve``, ``synth``,
``import``, ``track``, ``run``) on a copy of one tiny synthetic take (3 frames, ring8) broken in
one way, and checks what the issue asks: exit status 2, one ``hullcap CMD: error: ...`` line that
names the file, camera or frame and says what is wrong, no traceback, and every file already in
the output folder unchanged (sha256 before and after).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from hullcap.calibration import load_cameras
from hullcap.carve import Hull, carve_frame
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapWarning
from hullcap.render import render_silhouettes
from hullcap.synth import make_rig
from hullcap.take import mask_path, open_take, write_mask

from cli_helpers import VOXEL, assert_error, copy_of, digest, run_cli, small_take


# ------------------------------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A valid 3-frame take and, in ``hulls/``, its frame 0 carved (what a user already has)."""
    return small_take(tmp_path_factory.mktemp("bad-input"), "ring8")


@pytest.fixture
def take(base, tmp_path) -> Path:
    return copy_of(base / "take", tmp_path / "take")


@pytest.fixture
def out(base, tmp_path) -> Path:
    """An output folder that already holds a carved frame 0."""
    return copy_of(base / "hulls", tmp_path / "out")


def carve_fails(capsys, take: Path, out: Path, *parts, frames: str = "0:2") -> str:
    """``hullcap carve`` into ``out`` (which holds frame 0) fails naming ``parts``; ``out`` unchanged."""
    before = digest(out)
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--frames", frames, "--voxel-size", VOXEL)
    line = assert_error(rc, err, "carve", *parts)
    assert digest(out) == before
    return line


def edit_json(path: Path, change) -> None:
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))  # NaN / Infinity become the JSON extension tokens


def write_png(path: Path, img: np.ndarray) -> None:
    assert cv2.imwrite(str(path), img)


# ------------------------------------------------------------------------------ calibration (take)
def _cam(i, key, fn):
    def change(doc):
        fn(doc["cameras"][i], key)
    return change


CAMERAS_JSON_FAULTS = {
    "missing": (lambda p: p.unlink(), ["calibration file not found"]),
    "malformed": (lambda p: p.write_text(p.read_text()[:700]), ["malformed JSON"]),
    "not_utf8": (lambda p: p.write_bytes(b"\xff\xfe" + p.read_bytes()[2:]), ["malformed JSON"]),
    "other_format": (lambda p: edit_json(p, lambda d: d.update(format="x")), ["not a hullcap cameras.json"]),
    "newer_version": (lambda p: edit_json(p, lambda d: d.update(version=99)), ["newer than this hullcap reads"]),
    "nan": (lambda p: edit_json(p, _cam(2, "t", lambda c, k: c[k].__setitem__(0, float("nan")))),
            ["camera 'cam02'", "t has non-finite values"]),
    "inf": (lambda p: edit_json(p, _cam(4, "K", lambda c, k: c[k][0].__setitem__(2, float("inf")))),
            ["camera 'cam04'", "K has non-finite values"]),
    "singular_K": (lambda p: edit_json(p, _cam(3, "K", lambda c, k: c[k][0].__setitem__(0, 0.0))),
                   ["camera 'cam03'", "K is singular"]),
    "R_reflection": (lambda p: edit_json(p, _cam(1, "R", lambda c, k: c[k].__setitem__(0, [-v for v in c[k][0]]))),
                     ["camera 'cam01'", "R is not a rotation"]),
    "R_not_orthonormal": (lambda p: edit_json(p, _cam(1, "R", lambda c, k: c[k][0].__setitem__(0, 1.1 * c[k][0][0]))),
                          ["camera 'cam01'", "R is not a rotation"]),
    "dist_length": (lambda p: edit_json(p, _cam(5, "dist", lambda c, k: c.__setitem__(k, [-0.1, 0.01, 0.0]))),
                    ["camera 'cam05'", "distortion has 3 coefficients"]),
    "dist_model": (lambda p: edit_json(p, _cam(5, "dist", lambda c, k: c.__setitem__(k, [0, 0, 0, 0, 0, 0.1, 0, 0]))),
                   ["camera 'cam05'", "5-term"]),
    "no_size": (lambda p: edit_json(p, _cam(6, "width", lambda c, k: c.pop(k))), ["camera 'cam06'", 'missing "width"']),
}


@pytest.mark.parametrize("fault", list(CAMERAS_JSON_FAULTS))
def test_take_calibration_faults(capsys, take, out, fault):
    breaker, words = CAMERAS_JSON_FAULTS[fault]
    breaker(take / "cameras.json")
    carve_fails(capsys, take, out, take / "cameras.json", *words)


# ------------------------------------------------------------------------ calibration (each format)
def _raw_cameras(fault: str | None):
    """(name, K, R, t, dist, (w, h)) of two corners4 cameras (distorted), camera 1 broken by ``fault``."""
    cams = make_rig("corners4")[:2]
    out = []
    for i, c in enumerate(cams):
        K, R, t, dist = c.K.copy(), c.R.copy(), c.t.copy(), c.dist.copy()
        if i == 1:
            if fault == "nan":
                t[1] = np.nan
            elif fault == "singular_K":
                K[0, 0] = 0.0
            elif fault == "not_rotation":
                R[0] = -R[0]  # det R = -1: a reflection
            elif fault == "dist_length":
                dist = dist[:3]
        out.append((c.name, K, R, t, dist, (c.width, c.height)))
    return out


def _fs_write(path: Path, items: dict) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in items.items():
        fs.write(k, v)
    fs.release()


def write_calibration(fmt: str, d: Path, fault: str | None) -> tuple[Path, Path]:
    """Write two cameras in ``fmt`` into ``d`` without validation; returns (path to load, file holding
    camera 1's values that ``fault`` breaks)."""
    import tomli_w

    cams = _raw_cameras(fault)
    d.mkdir(parents=True, exist_ok=True)
    if fmt == "toml":
        p = d / "Calib.toml"
        # the rotation as a 3x3 matrix (accepted by the reader) so that a reflection can be written
        p.write_text(tomli_w.dumps({n: {"name": n, "size": [float(s[0]), float(s[1])], "matrix": K.tolist(),
                                        "distortions": dist.tolist(), "rotation": R.tolist(),
                                        "translation": t.tolist(), "fisheye": False}
                                    for n, K, R, t, dist, s in cams}))
        return p, p
    if fmt == "easymocap":
        names = [c[0] for c in cams]
        intri, extri = d / "intri.yml", d / "extri.yml"
        fs = cv2.FileStorage(str(intri), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
        for n, K, R, t, dist, (w, h) in cams:
            fs.write(f"K_{n}", K)
            fs.write(f"dist_{n}", dist.reshape(1, -1))
            fs.write(f"H_{n}", h)
            fs.write(f"W_{n}", w)
        fs.release()
        fs = cv2.FileStorage(str(extri), cv2.FILE_STORAGE_WRITE)
        fs.startWriteStruct("names", cv2.FileNode_SEQ)
        for n in names:
            fs.write("", n)
        fs.endWriteStruct()
        for n, K, R, t, dist, _ in cams:
            fs.write(f"Rot_{n}", R)
            fs.write(f"T_{n}", t.reshape(3, 1))
        fs.release()
        return intri, (intri if fault in ("singular_K", "dist_length") else extri)
    if fmt in ("opencv-xml", "opencv-yaml"):
        n, K, R, t, dist, (w, h) = cams[1]
        p = d / f"{n}.{'xml' if fmt == 'opencv-xml' else 'yml'}"
        _fs_write(p, {"CameraMatrix": K, "DistortionCoeffs": dist.reshape(1, -1), "Rotation": R,
                      "Translation": 1000 * t.reshape(3, 1), "ImageSize": np.array([[w], [h]], float)})
        return p, p
    if fmt == "projection":
        for n, K, R, t, _, (w, h) in cams:
            P = K @ np.hstack([R, t[:, None]])
            (d / f"{n}.xml").write_text('<?xml version="1.0" ?>\n<camera>\n'
                                        + " ".join(repr(float(v)) for v in P.ravel()) + "\n</camera>\n")
            write_png(d / f"{n}.png", np.zeros((h, w), np.uint8))  # the P files carry no image size
        return d, d / f"{cams[1][0]}.xml"
    raise AssertionError(fmt)


FORMATS = ["toml", "easymocap", "opencv-xml", "opencv-yaml", "projection"]
FORMAT_FAULTS = {  # fault -> words of the message
    "missing": ["not found"], "malformed": ["malformed"], "nan": ["non-finite"], "singular_K": ["singular"],
    "not_rotation": ["not a rotation"], "dist_length": ["has 3 "],
}


@pytest.mark.parametrize("fault", list(FORMAT_FAULTS))
@pytest.mark.parametrize("fmt", FORMATS)
def test_calibration_formats_through_synth_rig(capsys, tmp_path, fmt, fault):
    """``hullcap synth --rig FILE`` reads any calibration format; each fault names the file (and camera)."""
    if fmt == "projection" and fault in ("not_rotation", "dist_length"):
        pytest.skip("a P matrix always decomposes into a rotation and has no distortion")
    good, _ = write_calibration(fmt, tmp_path / "good", None)
    assert len(load_cameras(good)) == (1 if fmt.startswith("opencv") else 2)  # the unbroken file reads
    path, culprit = write_calibration(fmt, tmp_path / "bad", None if fault in ("missing", "malformed") else fault)
    if fault == "missing":
        # the whole P-matrix folder; EasyMocap's extri.yml, found beside the intri.yml given
        culprit = {"projection": path, "easymocap": path.parent / "extri.yml"}.get(fmt, path)
        shutil.rmtree(culprit) if culprit.is_dir() else culprit.unlink()
    elif fault == "malformed":
        raw = culprit.read_bytes()
        culprit.write_bytes(raw[: int(0.6 * len(raw))])
    target = tmp_path / "new-take"
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", path,
                      "--out", target)
    line = assert_error(rc, err, "synth", culprit, *FORMAT_FAULTS[fault])
    if fault not in ("missing", "malformed"):
        assert "cam01" in line
    assert not target.exists()  # nothing written


def test_synth_with_bad_rig_leaves_an_existing_take_alone(capsys, base, tmp_path):
    shutil.copytree(base / "take", tmp_path / "take")
    before = digest(tmp_path / "take")
    path, culprit = write_calibration("toml", tmp_path / "bad", "nan")
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", path,
                      "--out", tmp_path / "take", "--overwrite")
    assert_error(rc, err, "synth", culprit, "'cam01'", "non-finite")
    assert digest(tmp_path / "take") == before


# ---------------------------------------------------------------------------- camera count mismatch
def test_calibration_lacks_a_camera_of_the_masks(capsys, take, out):
    edit_json(take / "cameras.json", lambda d: d["cameras"].pop())
    carve_fails(capsys, take, out, take, "camera count mismatch", "take.json lists 8", "cameras.json has 7",
                "not calibrated: cam07")


def test_take_json_lacks_a_calibrated_camera(capsys, take, out):
    edit_json(take / "take.json", lambda d: d["cameras"].remove("cam04"))
    carve_fails(capsys, take, out, "take.json lists 7", "cameras.json has 8", "not in take.json: cam04")


def test_masks_of_a_camera_missing(capsys, take, out):
    shutil.rmtree(take / "masks" / "cam03")
    carve_fails(capsys, take, out, take / "masks" / "cam03", "camera 'cam03' has no masks folder")


def test_masks_of_an_uncalibrated_camera(capsys, take, out):
    shutil.copytree(take / "masks" / "cam00", take / "masks" / "cam08")
    carve_fails(capsys, take, out, take / "masks" / "cam08", "camera 'cam08'", "not in cameras.json")


# ------------------------------------------------------------------------------------------- masks
def test_mask_of_the_wrong_size(capsys, take, out):
    p = mask_path(take, "cam03", 1)
    write_png(p, np.zeros((500, 400), np.uint8))
    carve_fails(capsys, take, out, p, "camera 'cam03'", "frame 1", "400x500", "1000x1000")


def test_mask_that_is_not_an_image(capsys, take, out):
    p = mask_path(take, "cam03", 2)
    p.write_bytes(b"this is not a PNG file" * 50)
    carve_fails(capsys, take, out, p, "not a readable PNG")


def test_truncated_mask(capsys, take, out):
    p = mask_path(take, "cam06", 1)
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    carve_fails(capsys, take, out, p, "truncated PNG", "camera 'cam06'", "frame 1")


def test_mask_with_corrupt_data(capsys, take, out):
    """Header and end intact, compressed data garbled: found when the frame is read, frame 0 kept."""
    p = mask_path(take, "cam02", 1)
    raw = bytearray(p.read_bytes())
    for i in range(100, len(raw) - 100, 40):
        raw[i] ^= 0x5A
    p.write_bytes(bytes(raw))
    carve_fails(capsys, take, out, p, "cannot be read as an image")


# ------------------------------------------------------------------------------------------ frames
def test_frame_missing_in_one_camera(capsys, take, out):
    p = mask_path(take, "cam05", 1)
    p.unlink()
    carve_fails(capsys, take, out, p, "frame 1 is missing for camera 'cam05'", "'missing'")


def test_declared_missing_frame_leaves_the_camera_out(capsys, base, take, tmp_path):
    mask_path(take, "cam05", 0).unlink()
    edit_json(take / "take.json", lambda d: d.update(missing={"cam05": [0]}))
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "out7", "--frames", "0:1", "--voxel-size", VOXEL)
    assert rc == 0, err
    seven = Hull.load_npz(tmp_path / "out7" / "000000.npz")
    eight = Hull.load_npz(base / "hulls" / "000000.npz")
    # one constraint fewer: the 7-camera hull holds the 8-camera one, and is bigger
    assert seven.grid.voxel_size == eight.grid.voxel_size
    cells7 = {tuple(v) for v in np.round((seven.centers - eight.grid.origin) / seven.grid.voxel_size).astype(int)}
    cells8 = {tuple(v) for v in np.round((eight.centers - eight.grid.origin) / eight.grid.voxel_size).astype(int)}
    assert cells8 <= cells7 and len(cells7) > len(cells8)


def test_frame_with_too_few_cameras(capsys, take, out):
    missing = {f"cam{i:02d}": [1] for i in range(1, 8)}
    for cam in missing:
        mask_path(take, cam, 1).unlink()
    edit_json(take / "take.json", lambda d: d.update(missing=missing))
    carve_fails(capsys, take, out, take, "frame 1", "1 camera(s) only", "at least 2")


# ------------------------------------------------------------------------ silhouettes and the volume
def test_empty_silhouette(capsys, take, out):
    write_png(mask_path(take, "cam02", 1), np.zeros((1000, 1000), np.uint8))
    carve_fails(capsys, take, out, take, "frame 1", "silhouette of camera 'cam02' is empty",
                "declare frame 1 missing for 'cam02'")


def test_every_silhouette_empty(capsys, take, out):
    for i in range(8):
        write_png(mask_path(take, f"cam{i:02d}", 1), np.zeros((1000, 1000), np.uint8))
    carve_fails(capsys, take, out, take, "frame 1", "every silhouette is empty")


def test_silhouettes_that_meet_nowhere(capsys, take, out):
    p = mask_path(take, "cam02", 1)
    write_png(p, np.roll(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE), 300, axis=1))
    carve_fails(capsys, take, out, take, "frame 1", "no volume where the silhouettes", "common view")


def _move_subject(take: Path, frame: int, shift) -> None:
    """Re-render frame ``frame``'s masks with the ground-truth body moved by ``shift`` metres."""
    tk = open_take(take)
    with np.load(take / "groundtruth" / "meshes.npz") as z:
        verts, faces = z["vertices"][frame].astype(np.float64), z["faces"]
    for cam, m in zip(tk.cameras, render_silhouettes(verts + np.asarray(shift), faces, tk.cameras, closed=True)):
        write_mask(mask_path(take, cam.name, frame), m)


def test_subject_partly_outside_some_views_warns(capsys, base, take, out):
    """1.7 m off centre the body crosses the border of 3 of the 8 images: carved, with a warning that
    names the frame and the cameras (the hull loses most of its volume, which is why it warns)."""
    _move_subject(take, 1, [1.7, 0.0, 0.0])
    before = digest(out)
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--frames", "0:2", "--voxel-size", VOXEL)
    assert rc == 0, err
    assert "Traceback" not in err
    warn = [ln for ln in err.splitlines() if ln.startswith("hullcap carve: warning: ")]
    assert len(warn) == 1, err
    for part in (take, "frame 1", "cut by the image border", "cam01 (left edge", "cam02 (left edge", "cam06 (right edge"):
        assert str(part) in warn[0], warn[0]
    assert "cam00" not in warn[0] and "cam04" not in warn[0]
    assert {k: v for k, v in digest(out).items() if k in before} == before  # frame 0 untouched
    cut = Hull.load_npz(out / "000001.npz")
    whole = carve_frame(open_take(base / "take"), 1, voxel_size=float(VOXEL))
    assert cut.n_voxels < 0.6 * whole.n_voxels


def test_subject_out_of_a_view_is_an_error(capsys, take, out):
    _move_subject(take, 1, [2.0, 0.0, 0.0])  # entirely outside cam02's image
    carve_fails(capsys, take, out, take, "frame 1", "silhouette of camera 'cam02' is empty",
                "outside its view")


def test_border_specks_do_not_warn(capsys, take, tmp_path):
    """Segmentation specks on the image border (as in the INRIA dancer's masks) are not a cut subject."""
    p = mask_path(take, "cam03", 0)
    m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    m[400:412, 0:3] = 255
    write_png(p, m)
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "o", "--frames", "0:1", "--voxel-size", VOXEL)
    assert rc == 0 and "warning" not in err, err


def test_hull_at_the_edge_of_the_carving_volume_warns(take):
    """A carving volume lower than the subject (z_range) cuts it: the API warns naming the frame."""
    with pytest.warns(HullcapWarning, match=r"frame 0: the hull reaches the edge of the carving volume at z = 1\.00 m"):
        hull = carve_frame(open_take(take), 0, voxel_size=float(VOXEL), z_range=(-0.5, 1.0))
    assert hull.n_voxels > 0 and hull.bounds()[1, 2] < 1.5  # the subject is 1.7 m tall: cut


def test_template_that_lost_part_of_a_limb_warns(capsys, take, tmp_path):
    """A hole in one mask over the left foot at the template frame: the hull loses the foot, the
    template is built, and a warning names the segment and its mirror and says what to do."""
    tk = open_take(take)
    names, gt = tk.groundtruth_joints()
    foot = gt[0, [names.index("left_ankle"), names.index("left_toe_end")]]
    cam = tk.cameras[0]
    path = mask_path(take, cam.name, 0)
    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 0
    uv = cam.project(np.vstack([foot, foot.mean(axis=0)]))
    yy, xx = np.mgrid[:m.shape[0], :m.shape[1]]
    r = 0.9 * np.linalg.norm(uv[1] - uv[0]) + 12
    m[(xx - uv[2, 0]) ** 2 + (yy - uv[2, 1]) ** 2 < r ** 2] = False
    write_mask(path, m)
    # the strict hull (no miss allowed): by default template, like run, sees the hole and allows one
    rc, err = run_cli(capsys, "template", take, "--out", tmp_path / "tpl", "--init-joints",
                      take / "groundtruth" / "init_joints.json", "--max-misses", "0")
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if ln.startswith("hullcap template: warning: ")]
    assert len(warn) == 1, err
    for part in (take, "frame 0", "left_foot has", "for right_foot", "--tolerance-px"):
        assert str(part) in warn[0], warn[0]
    assert (tmp_path / "tpl" / "template.npz").is_file()


def test_good_template_does_not_warn(capsys, take, tmp_path):
    rc, err = run_cli(capsys, "template", take, "--out", tmp_path / "tpl", "--init-joints",
                      take / "groundtruth" / "init_joints.json")
    assert rc == 0 and "warning" not in err, err


# --------------------------------------------------------------------------------------------- BVH
def _bvh_variant(kind: str) -> str:
    src = demo_clip_path().read_text()
    lines = src.splitlines()
    first = lines.index("MOTION") + 3  # the first frame line

    def edit_frame(k, fn):
        ln = lines.copy()
        parts = ln[first + k].split()
        ln[first + k] = " ".join(fn(parts))
        return "\n".join(ln) + "\n"

    root_channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
    if kind == "fewer_declared":
        return src.replace(root_channels, root_channels.replace("6", "5"), 1)
    if kind == "more_declared":
        return src.replace(root_channels, root_channels.replace("6", "7"), 1)
    if kind == "short_frame":
        return edit_frame(5, lambda p: p[:-1])
    if kind == "unknown_channel":
        return src.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Wrotation Xrotation", 1)
    if kind == "non_numeric":
        return edit_frame(2, lambda p: p[:4] + ["abc"] + p[5:])
    if kind == "nan":
        return edit_frame(2, lambda p: p[:4] + ["nan"] + p[5:])
    if kind == "no_channels":
        i = [k for k, ln in enumerate(lines) if "CHANNELS 3" in ln][3]  # LeftFoot's
        return "\n".join(lines[:i] + lines[i + 1:]) + "\n"
    if kind == "truncated":
        return src[: len(src) // 2]
    if kind == "empty":
        return ""
    raise AssertionError(kind)


BVH_CASES = {  # kind -> (line number in the message or None, words)
    "fewer_declared": (5, ["joint 'Hips' declares 5 channels but lists more"]),
    "more_declared": (6, ["joint 'Hips' declares 7 channels but lists 6"]),
    "short_frame": (193, ["frame has 95 values, the hierarchy declares 96 channels"]),
    "unknown_channel": (9, ["unknown channel name 'Wrotation' for joint 'LHipJoint'"]),
    "non_numeric": (190, ["bad number 'abc' in frame data"]),
    "nan": (190, ["bad number 'nan' in frame data"]),
    "no_channels": (187, ["frame has 96 values, the hierarchy declares 93 channels",
                          "joints without CHANNELS: LeftFoot"]),
    "truncated": (None, ["truncated motion: 'Frames: 60' but only 29 frame lines"]),
    "empty": (None, ["no MOTION section"]),
}


@pytest.mark.parametrize("kind", list(BVH_CASES))
def test_bad_bvh_through_synth(capsys, tmp_path, kind):
    p = tmp_path / f"{kind}.bvh"
    p.write_text(_bvh_variant(kind))
    line_no, words = BVH_CASES[kind]
    rc, err = run_cli(capsys, "synth", "--motion", p, "--frames", "0:2", "--out", tmp_path / "t")
    assert_error(rc, err, "synth", f"{p}:{line_no}:" if line_no else f"{p}:", *words)
    assert not (tmp_path / "t").exists()


def test_missing_bvh(capsys, tmp_path):
    rc, err = run_cli(capsys, "synth", "--motion", tmp_path / "nowhere.bvh", "--out", tmp_path / "t")
    assert_error(rc, err, "synth", tmp_path / "nowhere.bvh", "cannot read BVH file")


# --------------------------------------------------------------------------------- takes and frames
@pytest.mark.parametrize("command", ["carve", "track", "run"])
def test_take_without_frames(capsys, take, tmp_path, command):
    edit_json(take / "take.json", lambda d: d.update(frames=[]))
    rc, err = run_cli(capsys, command, take, "--out", tmp_path / "o")
    assert_error(rc, err, command, take / "take.json", "the take has no frames")
    assert not (tmp_path / "o").exists()


def test_frames_option_selecting_nothing(capsys, take, out):
    carve_fails(capsys, take, out, "--frames '7:9'", "selects no frame of the take (0..2)", frames="7:9")


TAKE_JSON_FAULTS = {
    "missing": (lambda p: p.unlink(), ["missing (not a hullcap take"]),
    "malformed": (lambda p: p.write_text('{"format": "hullcap-take", "frames": [0, 1'), ["malformed JSON"]),
    "frames_text": (lambda p: edit_json(p, lambda d: d.update(frames="0:3")), ["'frames' must be a list"]),
    "frame_negative": (lambda p: edit_json(p, lambda d: d.update(frames=[-1, 0, 1])), ["holds -1"]),
    "frames_unsorted": (lambda p: edit_json(p, lambda d: d.update(frames=[1, 0, 2])), ["increasing and unique"]),
    "fps_zero": (lambda p: edit_json(p, lambda d: d.update(fps=0)), ["fps must be positive"]),
    "fps_text": (lambda p: edit_json(p, lambda d: d.update(fps="fast")), ["'fps' must be a number"]),
    "camera_twice": (lambda p: edit_json(p, lambda d: d["cameras"].__setitem__(1, "cam00")),
                     ["['cam00'] appear more than once"]),
    "missing_not_list": (lambda p: edit_json(p, lambda d: d.update(missing={"cam05": 1})),
                         ["'missing/cam05' must be a list"]),
    "missing_unknown_camera": (lambda p: edit_json(p, lambda d: d.update(missing={"cam99": [1]})),
                               ["'missing' must map camera names"]),
    "newer_version": (lambda p: edit_json(p, lambda d: d.update(version=2)), ["newer than this hullcap reads"]),
}


@pytest.mark.parametrize("fault", list(TAKE_JSON_FAULTS))
def test_take_json_faults(capsys, take, out, fault):
    breaker, words = TAKE_JSON_FAULTS[fault]
    breaker(take / "take.json")
    carve_fails(capsys, take, out, take / "take.json", *words)


def test_take_folder_missing(capsys, tmp_path):
    rc, err = run_cli(capsys, "carve", tmp_path / "nowhere", "--out", tmp_path / "o")
    assert_error(rc, err, "carve", tmp_path / "nowhere", "take folder does not exist")


def test_single_frame_take_runs_end_to_end(capsys, base, take, tmp_path):
    """A real single-frame capture is legitimate: ``hullcap run`` gives the template and its surface for
    that one frame; a broken re-run into the same folder then leaves every result as it was."""
    edit_json(take / "take.json", lambda d: d.update(frames=[0]))
    cfg = tmp_path / "fast.toml"
    cfg.write_text('[run]\nvoxel_size = 0.02\ninit_joints = "truth"\n'
                   "[surface]\niterations = 2\nrefine = false\nply = false\n")
    run = tmp_path / "run"
    rc, err = run_cli(capsys, "run", take, "--out", run, "--config", cfg, "--no-progress")
    assert rc == 0, err
    with np.load(run / "joints.npz") as z:
        assert z["positions"].shape == (1, 20, 3) and np.all(np.isfinite(z["positions"]))
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["frames"] == 1 and metrics["mpjpe_mm"] < 20.0
    assert "Frames: 1" in (run / "motion.bvh").read_text()
    assert (run / "report.html").stat().st_size > 0
    before = digest(run)
    p = mask_path(take, "cam04", 0)
    p.write_bytes(p.read_bytes()[:300])
    rc, err = run_cli(capsys, "run", take, "--out", run, "--config", cfg, "--no-progress")
    assert_error(rc, err, "run", p, "truncated PNG")
    assert digest(run) == before


# ---------------------------------------------------------------------------- output that is a file
@pytest.mark.parametrize("command", ["carve", "track", "run", "synth", "import"])
def test_output_folder_that_is_a_file(capsys, base, tmp_path, command):
    target = tmp_path / "results"
    target.write_text("a user's notes, not to be touched\n")
    before = digest(target)
    take = base / "take"
    argv = {
        "carve": ["carve", take, "--out", target],
        "track": ["track", take, "--out", target, "--init-joints", "truth"],
        "run": ["run", take, "--out", target],
        "synth": ["synth", "--motion", demo_clip_path(), "--frames", "0:2", "--out", target],
        "import": ["import", _dancer_capture(base, tmp_path / "capture"), "--out", target, "--no-support-check"],
    }[command]
    rc, err = run_cli(capsys, *argv)
    assert_error(rc, err, command, target, "is a file")
    assert digest(target) == before


# ------------------------------------------------------------------------------ import (dancer layout)
def _dancer_capture(base: Path, d: Path, cams=("cam00", "cam02", "cam04", "cam06"), frames=(0, 1)) -> Path:
    """An INRIA-dancer-layout capture (P matrices + PBM silhouettes) of some of the take's cameras."""
    tk = open_take(base / "take")
    (d / "calibration").mkdir(parents=True)
    for name in cams:
        cam = tk.camera(name)
        (d / "calibration" / f"{name}.xml").write_text(
            '<?xml version="1.0" ?>\n<camera>\n' + " ".join(repr(float(v)) for v in cam.P.ravel()) + "\n</camera>\n")
        for f in frames:
            write_png(d / f"silh_{name}_00001_{f:010d}.pbm", np.where(tk.mask(f, name), 255, 0).astype(np.uint8))
    return d


def test_import_silhouettes_without_calibration(capsys, base, tmp_path):
    src = _dancer_capture(base, tmp_path / "capture")
    (src / "calibration" / "cam04.xml").unlink()
    rc, err = run_cli(capsys, "import", src, "--out", tmp_path / "t", "--no-support-check")
    assert_error(rc, err, "import", "silh_cam04_", "camera 'cam04' has no calibration", "cam04.xml")


def test_import_calibration_without_silhouettes(capsys, base, tmp_path):
    src = _dancer_capture(base, tmp_path / "capture")
    for p in src.glob("silh_cam02_*"):
        p.unlink()
    rc, err = run_cli(capsys, "import", src, "--out", tmp_path / "t", "--no-support-check")
    assert_error(rc, err, "import", src / "calibration" / "cam02.xml", "camera 'cam02'", "no silhouettes")


@pytest.mark.parametrize("fault", ["wrong_size", "truncated"])
def test_failed_reimport_keeps_the_previous_take(capsys, base, tmp_path, fault):
    """``hullcap import --overwrite`` of a broken capture: a wrong size is found before anything is
    written, a truncated last silhouette only while writing; either way the previous take is kept."""
    src = _dancer_capture(base, tmp_path / "capture")
    target = tmp_path / "t"
    rc, err = run_cli(capsys, "import", src, "--out", target, "--no-support-check")
    assert rc == 0, err
    before = digest(target)
    bad = src / "silh_cam06_00001_0000000001.pbm"
    if fault == "wrong_size":
        write_png(bad, np.zeros((500, 400), np.uint8))
        words = ["camera 'cam06'", "400x500", "1000x1000", "frame 1"]
    else:
        bad.write_bytes(bad.read_bytes()[:5000])
        words = ["cannot be read as a silhouette image"]
    rc, err = run_cli(capsys, "import", src, "--out", target, "--no-support-check", "--overwrite")
    assert_error(rc, err, "import", bad, *words)
    assert digest(target) == before
    assert sorted(p.name for p in target.iterdir()) == ["cameras.json", "masks", "take.json"]
    open_take(target)  # still a complete take
