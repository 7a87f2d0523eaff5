"""``hullcap import`` of the media layout: captures written the way Pose2Sim, EasyMocap and
anipose write them (per-camera videos or image folders, ``Calib.toml`` / ``intri.yml`` +
``extri.yml``), built from a synthetic take and checked against its ground truth: the imported
cameras reproject the true joints to the same pixels, the masks are the source masks (or, by
background subtraction, overlap them), and the hull explains every camera's mask."""

from __future__ import annotations

import argparse
import shutil
import sys
import types
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from hullcap.calibration import transform_world, write_calib_toml, write_easymocap
from hullcap.cameras import Camera
from hullcap.carve import carve, silhouette_coverage
from hullcap.cli import import_ as import_cli
from hullcap.errors import CalibrationError, HullcapError, HullcapWarning, TakeError
from hullcap.importers import import_media, match_cameras, name_key
from hullcap.synth import synthesize
from hullcap.take import open_take

BODY_BGR = (40, 60, 220)  # red in RGB: a segmenter given BGR would see blue


@pytest.fixture(scope="module")
def truth(shared_data, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("truth") / "take"
    synthesize(shared_data / "motion/cmu/07_01.bvh", out, frames=(1, 13), fps=30, rig="ring4", seed=0)
    return out


def plate(w: int, h: int, seed: int) -> np.ndarray:
    """A smooth, coloured empty room (H, W, 3) uint8 BGR."""
    rng = np.random.default_rng(seed)
    small = rng.integers(60, 190, (max(2, h // 60), max(2, w // 60), 3)).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def composite(mask: np.ndarray, room: np.ndarray) -> np.ndarray:
    out = room.copy()
    out[mask] = BODY_BGR
    return out


def joints_px_error(a: list[Camera], b: list[Camera], points: np.ndarray) -> float:
    return max(float(np.abs(ca.project(points) - cb.project(points)).max()) for ca, cb in zip(a, b))


def write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def pose2sim_capture(take, root: Path, *, names=None, video_names=None, mask_names=None, cams=None) -> Path:
    """Pose2Sim layout: calibration/Calib.toml, videos/<cam>.mp4 (mask footage), masks/<cam>/<N>.png
    with unpadded 1-based numbers."""
    names = names or [f"cam{i + 1:02d}" for i in range(len(take.cameras))]
    video_names = video_names or [f"cam_{i + 1}" for i in range(len(take.cameras))]
    mask_names = mask_names or [f"cam{i + 1}" for i in range(len(take.cameras))]
    (root / "calibration").mkdir(parents=True)
    (root / "videos").mkdir()
    cams = cams or [c.copy(name=n) for c, n in zip(take.cameras, names)]
    write_calib_toml(root / "calibration" / "Calib.toml", cams)
    for c, vn, mn in zip(take.cameras, video_names, mask_names):
        d = root / "masks" / mn
        d.mkdir(parents=True)
        frames = []
        for k, f in enumerate(take.frames):
            m = np.where(take.mask(f, c.name), 255, 0).astype(np.uint8)
            cv2.imwrite(str(d / f"{k + 1}.png"), m)
            frames.append(np.repeat(m[..., None], 3, 2))
        if vn is not None:
            write_video(root / "videos" / f"{vn}.mp4", frames)
    return root


def check_masks_equal(take, imported) -> None:
    assert len(imported.frames) == len(take.frames)
    for f0, f1 in zip(take.frames, imported.frames):
        for c0, c1 in zip(take.cameras, imported.cameras):
            assert np.array_equal(take.mask(f0, c0.name), imported.mask(f1, c1.name)), (c1.name, f1)


# ---------------------------------------------------------------------------- matching

def test_name_keys_and_matching():
    for a in ("cam01", "cam_01", "cam1", "Camera1", "CAM-1", "01", "1", "c1", "port_1", "view 1"):
        assert name_key(a) == "#1", a
    for a in ("int_cam01_img", "sesh_2022-09-19_16_16_50_in_class_jsm_synced_Cam1", "cam01_video"):
        assert name_key(a) == "#1", a  # Pose2Sim scene calibration, FreeMoCap session names
    assert name_key("left") == "left" and name_key("cam01") != name_key("cam10") and name_key("abc1") == "abc1"
    pairs, how = match_cameras(["cam01", "cam02", "cam10"], ["Camera10", "cam_2", "CAM-1"], where="x")
    assert how == "name" and pairs == {"cam01": "CAM-1", "cam02": "cam_2", "cam10": "Camera10"}
    pairs, how = match_cameras(["a", "b", "c"], ["v10", "v2", "v1"], where="x")
    assert how == "order" and pairs == {"a": "v1", "b": "v2", "c": "v10"}
    with pytest.raises(TakeError, match=r"'cam1', 'cam_01' are the same camera"):
        match_cameras(["cam01", "cam02"], ["cam1", "cam_01", "cam2"], where="SRC")
    with pytest.raises(TakeError, match=r"camera\(s\) 'cam03' have no media"):
        match_cameras(["cam01", "cam02", "cam03"], ["cam1", "cam2"], where="SRC")
    with pytest.raises(TakeError, match="3 cameras but 2 media, and no name in common"):
        match_cameras(["a", "b", "c"], ["x", "y"], where="SRC")
    with pytest.raises(TakeError, match=r"media 'cam9' match no camera"):
        match_cameras(["cam01", "cam02"], ["cam1", "cam9"], where="SRC")


# ---------------------------------------------------------------------------- Pose2Sim

def test_pose2sim_videos_and_unpadded_masks(truth, tmp_path, capsys):
    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap")
    p = argparse.ArgumentParser()
    import_cli.configure(p)
    args = p.parse_args([str(src), "--out", str(tmp_path / "out"), "--masks", str(src / "masks/{camera}/{frame}.png"),
                         "--no-images"])
    assert import_cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "cameras matched to media by name" in printed and "cam01   cam_1" in printed
    imp = open_take(tmp_path / "out")
    names, P = take.groundtruth_joints()
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    check_masks_equal(take, imp)
    assert imp.fps == pytest.approx(30.0)  # the videos' rate
    meta_src = __import__("json").loads((tmp_path / "out" / "take.json").read_text())["source"]
    assert meta_src["layout"] == "media" and meta_src["match"]["by"] == "name"


def test_padded_pattern_and_masks_without_media(truth, tmp_path):
    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap", video_names=[None] * 4)
    for p in sorted((src / "masks").glob("*/*.png")):
        p.rename(p.with_name(f"{int(p.stem):06d}.png"))
    out = import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame:06d}.png"))
    imp = open_take(out)
    check_masks_equal(take, imp)
    assert imp.frames == [1, 2, 3]


def test_mask_of_the_wrong_size_names_camera_and_frame(truth, tmp_path):
    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap")
    bad = src / "masks" / "cam3" / "2.png"
    cv2.imwrite(str(bad), np.zeros((500, 400), np.uint8))
    with pytest.raises(TakeError, match=r"camera 'cam03' frame 2: mask is 400x500 but the camera is 1000x1000"):
        import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame}.png"), images=False)
    assert not (tmp_path / "out" / "take.json").exists()


def test_ambiguous_media_and_count_mismatch(truth, tmp_path):
    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap")
    shutil.copyfile(src / "videos" / "cam_2.mp4", src / "videos" / "Camera2.mp4")
    with pytest.raises(TakeError, match="are the same camera"):
        import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame}.png"))
    (src / "videos" / "Camera2.mp4").unlink()
    (src / "videos" / "cam_4.mp4").unlink()
    with pytest.raises(TakeError, match=r"camera\(s\) 'cam04' have no media"):
        import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame}.png"))


def test_units_of_a_toml_in_millimetres(truth, tmp_path):
    take = open_take(truth)
    mm = [c.copy(name=f"cam{i + 1:02d}", t=c.t * 1000) for i, c in enumerate(take.cameras)]
    src = pose2sim_capture(take, tmp_path / "cap", cams=mm)
    pattern = str(src / "masks/{camera}/{frame}.png")
    with pytest.raises(CalibrationError, match='units="mm"'):
        import_media(src, tmp_path / "out", masks=pattern)
    imp = open_take(import_media(src, tmp_path / "out", masks=pattern, units="mm", images=False))
    _, P = take.groundtruth_joints()
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5


def test_calibration_of_another_size(truth, tmp_path):
    take = open_take(truth)
    half = []
    for i, c in enumerate(take.cameras):
        K = c.K.copy()
        K[:2, :2] *= 0.5
        K[:2, 2] = 0.5 * (K[:2, 2] + 0.5) - 0.5
        half.append(c.copy(name=f"cam{i + 1:02d}", K=K, width=500, height=500))
    src = pose2sim_capture(take, tmp_path / "cap", cams=half)
    pattern = str(src / "masks/{camera}/{frame}.png")
    with pytest.warns(HullcapWarning, match="calibrated at 500x500; its media are 1000x1000"):
        out = import_media(src, tmp_path / "out", masks=pattern, images=False)
    _, P = take.groundtruth_joints()
    assert joints_px_error(take.cameras, open_take(out).cameras, P.reshape(-1, 3)) < 0.5
    wide = [c.copy(width=1000, height=500, K=np.diag([400.0, 400.0, 1.0]) + np.array([[0, 0, 499.5], [0, 0, 249.5], [0, 0, 0]]))
            for c in half]
    shutil.rmtree(src)
    src = pose2sim_capture(take, tmp_path / "cap", cams=wide)
    with pytest.raises(CalibrationError, match="calibrated at 1000x500 but its media are 1000x1000, another aspect ratio"):
        import_media(src, tmp_path / "out2", masks=pattern)


def test_camera_frame_world_turned_up_and_floored(truth, tmp_path):
    take = open_take(truth)
    c0 = take.cameras[0]
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = c0.R, c0.t  # the world of camera 0's frame
    own = [c.copy(name=f"cam{i + 1:02d}") for i, c in enumerate(transform_world(take.cameras, S))]
    src = pose2sim_capture(take, tmp_path / "cap", cams=own)
    pattern = str(src / "masks/{camera}/{frame}.png")
    with pytest.warns(HullcapWarning, match=r"world is camera 'cam01''s frame .* pass --up=-y"):
        import_media(src, tmp_path / "plain", masks=pattern, images=False)
    check_masks_equal(take, open_take(tmp_path / "plain"))  # the support check searched the whole room
    with pytest.raises(CalibrationError, match="--floor needs a z-up world"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import_media(src, tmp_path / "bad", masks=pattern, floor=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # turned z up: no warning
        imp = open_take(import_media(src, tmp_path / "out", masks=pattern, up="cameras", floor=True, images=False))
    # the similarity from the true world to the imported one, from one camera; every camera agrees
    M = imp.cameras[0].R.T @ take.cameras[0].R
    for a, b in zip(take.cameras, imp.cameras):
        assert np.abs(b.R.T @ a.R - M).max() < 1e-9
    tilt = np.degrees(np.arccos(np.clip((M @ [0, 0, 1])[2], -1, 1)))
    assert tilt < 3.0, tilt  # the imported world is z up
    names, P = take.groundtruth_joints()
    d = imp.cameras[0].center - M @ take.cameras[0].center
    Pn = P[0] @ M.T + d
    feet = Pn[[names.index("left_toe_end"), names.index("right_toe_end")], 2]
    assert np.abs(feet).min() < 0.05, feet  # the floor is under the feet
    assert joints_px_error(take.cameras, imp.cameras, np.zeros((1, 3))) > 1.0  # a moved world ...
    assert max(float(np.abs(a.project(P[0]) - b.project(Pn)).max()) for a, b in zip(take.cameras, imp.cameras)) < 0.5


def test_sample_worlds_are_said(shared_data):
    """The tools' own files: anipose/FreeMoCap (mm, camera-built worlds) and Caliscope are not z up
    and say which --up to pass; Qualisys / Pose2Sim scene worlds are z up and say nothing."""
    from hullcap.calibration import check_rig_scale, load_cameras, world_up_warning

    s = shared_data / "calibration-samples"
    for f, units in (("freemocap/freemocap_test_data_camera_calibration.toml", "mm"),
                     ("aniposelib/calib_motobs_7cam.toml", "mm"),
                     ("caliscope/tests_sessions_4_cam_recording_config.toml", None)):
        cams = load_cameras(s / f, units=units)
        check_rig_scale(cams, f, units)
        with pytest.warns(HullcapWarning, match=r"is not z up .* pass --up=[+-][xyz]"):
            world_up_warning(cams, f)
    for f in ("pose2sim_session_2024/Calib.qca.txt", "pose2sim_singleperson_2025/Calib_scene.toml"):
        cams = load_cameras(s / f)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert world_up_warning(cams, f) is None
        with pytest.raises(CalibrationError, match="pass --units m"):
            check_rig_scale([c.copy(t=c.t * 1e-3) for c in cams], f, "mm")


# ---------------------------------------------------------------------------- EasyMocap

def easymocap_capture(take, root: Path, *, unit: float = 1.0) -> Path:
    """EasyMocap layout: intri.yml without H_/W_ (as EasyMocap writes it), extri.yml, images/<NN>/<000000>.png
    (the body composited over the room), background/<NN>.png (empty-room stills)."""
    root.mkdir(parents=True)
    cams = [c.copy(name=f"{i + 1:02d}", t=c.t * unit) for i, c in enumerate(take.cameras)]
    write_easymocap(root, cams)
    fs = cv2.FileStorage(str(root / "intri.yml"), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for c in cams:
        fs.write("", c.name)
    fs.endWriteStruct()
    for c in cams:
        fs.write(f"K_{c.name}", c.K)
        fs.write(f"dist_{c.name}", c.dist.reshape(1, 5))
    fs.release()
    (root / "background").mkdir()
    for i, (c, cc) in enumerate(zip(take.cameras, cams)):
        room = plate(c.width, c.height, seed=i)
        cv2.imwrite(str(root / "background" / f"{cc.name}.png"), room)
        d = root / "images" / cc.name
        d.mkdir(parents=True)
        for k, f in enumerate(take.frames):
            cv2.imwrite(str(d / f"{k:06d}.png"), composite(take.mask(f, c.name), room))
    return root


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return np.count_nonzero(a & b) / max(1, np.count_nonzero(a | b))


def test_easymocap_images_sizes_from_media_and_background(truth, tmp_path):
    take = open_take(truth)
    src = easymocap_capture(take, tmp_path / "cap")
    imp = open_take(import_media(src, tmp_path / "out", background=src / "background"))
    assert [(c.width, c.height) for c in imp.cameras] == [(1000, 1000)] * 4
    _, P = take.groundtruth_joints()
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    assert imp.frames == [0, 1, 2] and imp.fps == 30.0
    for f0, f1 in zip(take.frames, imp.frames):
        for c0, c1 in zip(take.cameras, imp.cameras):
            assert iou(take.mask(f0, c0.name), imp.mask(f1, c1.name)) > 0.97, (c1.name, f1)
    assert imp.image(imp.frames[0], "01") is not None


def test_easymocap_in_millimetres_suggests_units(truth, tmp_path):
    take = open_take(truth)
    src = easymocap_capture(take, tmp_path / "cap", unit=1000.0)
    with pytest.raises(CalibrationError, match=r"a median [\d,.]+ m apart .*: pass --units mm"):
        import_media(src, tmp_path / "out", background=src / "background")
    with pytest.raises(CalibrationError, match=r"read with --units cm .*: pass --units mm"):
        import_media(src, tmp_path / "out", background=src / "background", units="cm")


def test_segmenter_wiring(truth, tmp_path, monkeypatch):
    take = open_take(truth)
    src = easymocap_capture(take, tmp_path / "cap")
    monkeypatch.setitem(sys.modules, "hullcap.segment", None)  # not installed
    with pytest.raises(HullcapError, match="pass --masks PATTERN .* or --background PLATES") as ei:
        import_media(src, tmp_path / "out")
    assert str(src) in str(ei.value)
    fake = types.ModuleType("hullcap.segment")
    fake.segmenter_available = lambda: (False, "install hullcap[video]")
    seen = []

    def person_masks(frames):
        for rgb in frames:
            assert rgb.dtype == np.uint8 and rgb.ndim == 3
            seen.append(rgb.shape)
            yield (rgb[..., 0] > 200) & (rgb[..., 2] < 60)  # red body, read as RGB

    fake.person_masks = person_masks
    monkeypatch.setitem(sys.modules, "hullcap.segment", fake)
    with pytest.raises(HullcapError, match="unavailable: install hullcap\\[video\\]"):
        import_media(src, tmp_path / "out")
    fake.segmenter_available = lambda: (True, "")
    imp = open_take(import_media(src, tmp_path / "out", images=False))
    assert len(seen) == 4 * len(take.frames)
    check_masks_equal(take, imp)


# ---------------------------------------------------------------------------- the floor

def portrait_rig() -> list[Camera]:
    """4 portrait 1080x1920 cameras around the origin, 5.5 m away."""
    cams = []
    for i in range(4):
        a = np.deg2rad(90.0 * i + 20.0)
        eye = [5.5 * np.cos(a), 5.5 * np.sin(a), 1.6 + 0.6 * (i % 2)]
        cams.append(Camera.look_at(f"cam{i + 1:02d}", eye, [0, 0, 0.95], f=2400.0, width=1080, height=1920))
    return cams


def test_four_portrait_videos_and_a_calib_toml(shared_data, tmp_path, capsys):
    """A folder of 4 portrait 1080x1920 videos + a Pose2Sim Calib.toml imports with one command, its
    hull covers >= 95 % of each camera's mask, and a second person in two of the views is dropped."""
    rig = tmp_path / "rig.toml"
    write_calib_toml(rig, portrait_rig())
    truth = synthesize(shared_data / "motion/cmu/07_01.bvh", tmp_path / "truth", frames=(1, 9), fps=30, rig=str(rig)).out
    take = open_take(truth)
    _, P = take.groundtruth_joints()
    cams = take.cameras
    src = tmp_path / "capture"
    (src / "background").mkdir(parents=True)
    shutil.copyfile(rig, src / "Calib.toml")
    others = {}
    for i, c in enumerate(cams):
        room = plate(c.width, c.height, seed=10 + i)
        write_video(src / "background" / f"cam{i + 1:02d}.mp4", [room] * 5)
        frames = []
        for f in take.frames:
            m = take.mask(f, c.name)
            if i in (1, 2):  # a second person beside the subject, seen by these two cameras only
                cols = np.flatnonzero(m.any(0))
                shift = cols.max() - cols.min() + 60
                shift = shift if cols.max() + shift < c.width else -shift
                other = np.roll(m, shift, axis=1)
                others[c.name, f] = other & ~m
                m = m | other
            frames.append(composite(m, room))
        write_video(src / f"cam{i + 1:02d}.mp4", frames)
    p = argparse.ArgumentParser()
    import_cli.configure(p)
    out = tmp_path / "out"
    assert import_cli.main(p.parse_args([str(src), "--out", str(out), "--background", str(src / "background"),
                                         "--no-images"])) == 0
    said = capsys.readouterr().out
    assert "cam02: dropped" in said and "cam03: dropped" in said and "cam01: dropped" not in said
    imp = open_take(out)
    assert [(c.width, c.height) for c in imp.cameras] == [(1080, 1920)] * 4
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    for f0, f1 in zip(take.frames, imp.frames):
        masks = imp.masks(f1)
        for c, m in zip(take.cameras, masks):
            assert iou(take.mask(f0, c.name), m) > 0.95, (c.name, f1)
            if (c.name, f0) in others:  # the second person is dropped
                assert np.count_nonzero(m & others[c.name, f0]) < 0.01 * np.count_nonzero(others[c.name, f0])
        hull = carve(imp.cameras, masks, voxel_size=0.01, max_misses=0)
        cov = silhouette_coverage(hull, imp.cameras, masks)
        assert cov.min() >= 0.95, cov


def test_capture_errors(truth, tmp_path):
    from hullcap.importers import detect_layout, import_capture

    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap")
    pattern = str(src / "masks/{camera}/{frame}.png")
    assert detect_layout(src) == "media"
    parser = argparse.ArgumentParser()
    import_cli.configure(parser)
    assert parser.parse_args([str(src), "--out", "o", "--up=-y", "--units", "mm"]).up == "-y"
    with pytest.raises(TakeError, match=r"unknown field \{cam\}"):
        import_media(src, tmp_path / "out", masks=str(src / "masks/{cam}/{frame}.png"))
    with pytest.raises(TakeError, match="no file matches"):
        import_media(src, tmp_path / "out", masks=str(src / "nothing/{camera}/{frame}.png"))
    (src / "masks" / "cam2" / "2.png").rename(tmp_path / "2.png")
    with pytest.raises(TakeError, match=r"frame 2 is missing for camera 'cam02' \(its masks are frames 1..3"):
        import_media(src, tmp_path / "out", masks=pattern)
    (tmp_path / "2.png").rename(src / "masks" / "cam2" / "2.png")
    with pytest.raises(TakeError, match="selects no frame"):
        import_media(src, tmp_path / "out", masks=pattern, frames="50:60")
    with pytest.raises(HullcapError, match="only apply to the media layout"):
        import_capture(src, tmp_path / "out", layout="dancer", masks=pattern)
    write_easymocap(src, [c.copy(name=f"cam{i + 1:02d}") for i, c in enumerate(take.cameras)])
    with pytest.raises(CalibrationError, match="several calibrations .*pick one with --calibration"):
        import_media(src, tmp_path / "out", masks=pattern)
    out = import_media(src, tmp_path / "out", masks=pattern, calibration=src / "calibration" / "Calib.toml",
                       frames="2:4", images=False)
    assert open_take(out).frames == [2, 3]
    bare = tmp_path / "bare"
    shutil.copytree(src / "videos", bare)
    with pytest.raises(CalibrationError, match="no calibration found"):
        import_media(bare, tmp_path / "out2", masks=pattern)


def test_pose2sim_demo_rig_with_mask_videos(shared_data, tmp_path, monkeypatch, capsys):
    """The Pose2Sim demo's 4 portrait 1088x1920 Qualisys cameras (its Calib_qualisys.toml, the world
    moved under the rig's centre), videos in videos/ and silhouettes as one mask video per camera;
    then, through ``hullcap`` itself, no silhouette source is exit status 2."""
    from hullcap.calibration import load_cameras, similarity_transform
    from hullcap.cli import main

    real = load_cameras(shared_data / "calibration-samples/pose2sim_session_2024/Calib_qualisys.toml")
    rig = tmp_path / "Calib.toml"
    write_calib_toml(rig, transform_world(real, similarity_transform(translation=[0.94, 0.02, 0.0])))
    take = open_take(synthesize(shared_data / "motion/cmu/07_01.bvh", tmp_path / "truth", frames=(1, 9), fps=30,
                                rig=str(rig)).out)
    src = tmp_path / "S01"
    (src / "calibration").mkdir(parents=True)
    (src / "videos").mkdir()
    (src / "masks").mkdir()
    shutil.copyfile(rig, src / "calibration" / "Calib.toml")
    for i, c in enumerate(take.cameras):
        room = plate(c.width, c.height, seed=20 + i)
        ms = [take.mask(f, c.name) for f in take.frames]
        write_video(src / "videos" / f"{c.name}.mp4", [composite(m, room) for m in ms])
        write_video(src / "masks" / f"{c.name}.mp4", [np.repeat(np.where(m, 255, 0).astype(np.uint8)[..., None], 3, 2)
                                                      for m in ms])
    out = tmp_path / "out"
    imp = open_take(import_media(src, out, masks=str(src / "masks/{camera}.mp4"), images=False))
    assert [(c.width, c.height) for c in imp.cameras] == [(1088, 1920)] * 4
    _, P = take.groundtruth_joints()
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    for f0, f1 in zip(take.frames, imp.frames):
        masks = imp.masks(f1)
        for c, m in zip(take.cameras, masks):
            assert iou(take.mask(f0, c.name), m) > 0.97, (c.name, f1)
        cov = silhouette_coverage(carve(imp.cameras, masks, voxel_size=0.01, max_misses=0), imp.cameras, masks)
        assert cov.min() >= 0.95, cov
    monkeypatch.setitem(sys.modules, "hullcap.segment", None)
    assert main(["import", str(src), "--out", str(tmp_path / "seg")]) == 2
    assert "no silhouettes to import" in capsys.readouterr().err


def test_silhouettes_and_projection_matrices_in_text(truth, tmp_path):
    """camXX/N.png silhouettes (unpadded, no videos) with one P matrix per camera in a text file, and
    the same rig as one KITTI-style file (``P0: 12 numbers`` lines), matched in sorted order."""
    from hullcap.calibration import detect_format

    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap", video_names=[None] * 4)
    (src / "calibration" / "Calib.toml").unlink()
    lines = []
    for i, c in enumerate(take.cameras):
        P = -3.7 * c.P  # a projection matrix is defined up to scale and sign
        rows = "\n".join(" ".join(f"{v:.17g}" for v in r) for r in P)
        (src / "calibration" / f"cam{i + 1}.txt").write_text(f"# camera {i + 1}\n{rows}\n")
        lines.append(f"P{i}: " + " ".join(f"{v:.17g}" for v in P.ravel()))
    assert detect_format(src / "calibration") == "projection-text"
    _, P = take.groundtruth_joints()
    imp = open_take(import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame}.png")))
    assert [c.name for c in imp.cameras] == ["cam1", "cam2", "cam3", "cam4"]
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    check_masks_equal(take, imp)
    kitti = tmp_path / "calib.txt"
    kitti.write_text("\n".join(lines) + "\n")
    imp = open_take(import_media(src, tmp_path / "out2", masks=str(src / "masks/{camera}/{frame}.png"),
                                 calibration=kitti))
    assert [c.name for c in imp.cameras] == ["P0", "P1", "P2", "P3"]
    assert joints_px_error(take.cameras, imp.cameras, P.reshape(-1, 3)) < 0.5
    kitti.write_text(lines[0] + "\n1 2 3\n")
    with pytest.raises(CalibrationError, match="line 2: 3 numbers left over"):
        import_media(src, tmp_path / "out3", masks=str(src / "masks/{camera}/{frame}.png"), calibration=kitti)


def test_masks_numbered_from_one_over_images_from_zero(truth, tmp_path):
    """EasyMocap images 000000.png... with masks 1.png...: the first mask is the first image."""
    take = open_take(truth)
    src = easymocap_capture(take, tmp_path / "cap")
    for i, c in enumerate(take.cameras):
        d = tmp_path / "sil" / f"{i + 1:02d}"
        d.mkdir(parents=True)
        for k, f in enumerate(take.frames):
            cv2.imwrite(str(d / f"{k + 1}.png"), np.where(take.mask(f, c.name), 255, 0).astype(np.uint8))
    imp = open_take(import_media(src, tmp_path / "out", masks=str(tmp_path / "sil/{camera}/{frame}.png")))
    assert imp.frames == [1, 2, 3]
    check_masks_equal(take, imp)
    for k, f in enumerate(imp.frames):
        assert np.array_equal(imp.image(f, "02"), cv2.imread(str(src / "images" / "02" / f"{k:06d}.png")))


def test_per_camera_folders_with_one_video_or_named_images(truth, tmp_path):
    """cam01/recording.mp4 folders, and image folders whose names put the frame first
    (000000_cam1.png): the frame is the number that changes."""
    from hullcap.importers.media import scan_media

    take = open_take(truth)
    src = pose2sim_capture(take, tmp_path / "cap", video_names=[None] * 4)
    for i, c in enumerate(take.cameras):
        d = src / "videos" / f"Camera{i + 1}"
        d.mkdir()
        write_video(d / "recording.mp4", [np.repeat(np.where(take.mask(f, c.name), 255, 0).astype(np.uint8)[..., None],
                                                    3, 2) for f in take.frames])
    media = scan_media(src)
    assert [(m.name, m.kind, m.count) for m in media] == [(f"Camera{i}", "video", 3) for i in range(1, 5)]
    imp = open_take(import_media(src, tmp_path / "out", masks=str(src / "masks/{camera}/{frame}.png")))
    check_masks_equal(take, imp)
    shutil.rmtree(src / "videos")
    for i, c in enumerate(take.cameras):
        d = src / "images" / f"cam{i + 1}"
        d.mkdir(parents=True)
        for k, f in enumerate(take.frames):
            cv2.imwrite(str(d / f"{k:06d}_cam{i + 1}.png"), composite(take.mask(f, c.name), plate(1000, 1000, i)))
    media = scan_media(src)
    assert [m.frames for m in media] == [[0, 1, 2]] * 4


# ---------------------------------------------------------------------------- the learned segmenter, end to end

def test_colour_videos_without_masks_or_plate_import_with_the_segmenter(shared_data, tmp_path):
    """Issue 23's plate-less route as a user runs it: colour videos of the synthetic body composited
    over a real empty room (the Utrecht plate) + a Pose2Sim Calib.toml, imported with no --masks and
    no --background: the shipped segmenter's masks match the exact ones and the hull covers them."""
    from hullcap.segment import segmenter_available

    ok, why = segmenter_available()
    if not ok:
        pytest.skip(why)
    src_take = tmp_path / "take"
    synthesize(shared_data / "motion/cmu/07_01.bvh", src_take, frames=(1, 49), fps=30, rig="ring4", seed=0,
               images=True, background=shared_data / "real/utrecht-4cam/cam1/background.avi")
    take = open_take(src_take)
    root = tmp_path / "cap"
    (root / "calibration").mkdir(parents=True)
    (root / "videos").mkdir()
    cams = [c.copy(name=f"cam{i + 1:02d}") for i, c in enumerate(take.cameras)]
    write_calib_toml(root / "calibration" / "Calib.toml", cams)
    for c, cc in zip(take.cameras, cams):
        frames = [take.image(f, c.name) for f in take.frames]
        # lossless frames so the comparison measures the segmenter, not the codec
        d = root / "videos" / cc.name
        d.mkdir()
        for k, im in enumerate(frames):
            cv2.imwrite(str(d / f"{k:06d}.png"), im)
    imp = open_take(import_media(root, tmp_path / "out"))
    assert len(imp.frames) == len(take.frames)
    scores = [iou(take.mask(f0, c0.name), imp.mask(f1, c1.name))
              for f0, f1 in zip(take.frames, imp.frames) for c0, c1 in zip(take.cameras, imp.cameras)]
    assert np.mean(scores) >= 0.92, f"mean IoU {np.mean(scores):.3f}"
    assert np.min(scores) >= 0.75, f"worst frame IoU {np.min(scores):.3f}"
