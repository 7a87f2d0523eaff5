"""Readers of other tools' calibration files, checked against the same rig in another format.

Qualisys ``.qca.txt`` against Pose2Sim's own TOML conversion of it (the same numbers: tight
tolerances) and against an independent calibration of the same rig in the same world frame.
"""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.calibration import detect_format, load_cameras, read_calib_toml
from hullcap.errors import CalibrationError
from hullcap.rigcheck import rig_problems, rig_size

QCA_PAIRS = [("pose2sim_session_2024/Calib.qca.txt", "pose2sim_session_2024/Calib_qualisys.toml"),
             ("pose2sim_batch_2024/Calib.qca.txt", "pose2sim_batch_2024/Calib.toml")]


def _centre(c) -> np.ndarray:
    return -c.R.T @ c.t


def _angle_deg(Ra, Rb) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1))))


@pytest.fixture
def samples(shared_data):
    return shared_data / "calibration-samples"


@pytest.mark.parametrize("qca,toml", QCA_PAIRS)
def test_qualisys_matches_pose2sim_conversion(samples, qca, toml):
    """K, R, t and image size of every camera equal Pose2Sim's conversion (K exact to 1e-9 px,
    R to 1e-12, t and centres to 1e-12 m: the same arithmetic in another order)."""
    assert detect_format(samples / qca) == "qualisys"
    ours, ref = load_cameras(samples / qca), read_calib_toml(samples / toml)
    assert [c.name for c in ours] == [c.name for c in ref]
    for a, b in zip(ours, ref):
        assert (a.width, a.height) == (b.width, b.height) == (1088, 1920)
        np.testing.assert_allclose(a.K, b.K, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.R, b.R, atol=1e-12, rtol=0)
        np.testing.assert_allclose(a.t, b.t, atol=1e-12, rtol=0)
        np.testing.assert_allclose(_centre(a), _centre(b), atol=1e-12, rtol=0)
    assert not any(p.error for p in rig_problems(ours))


def test_qualisys_folder_is_detected(samples):
    assert detect_format(samples / "pose2sim_session_2024") in ("qualisys", "calib-toml")
    assert detect_format(samples / "pose2sim_singleperson_2025" / "Calib.qca.txt") == "qualisys"


def test_qualisys_agrees_with_an_independent_calibration(samples):
    """The board + scene calibration of the same rig and world (README: 5-14 cm, 0.9-2.7 degrees
    apart): the world axes, the mm->m scale and the camera axes all hold, not only Pose2Sim's copy."""
    d = samples / "pose2sim_singleperson_2025"
    ours, ref = load_cameras(d / "Calib.qca.txt"), read_calib_toml(d / "Calib_scene.toml")
    assert len(ours) == len(ref) == 4
    for a, b in zip(ours, ref):
        assert np.linalg.norm(_centre(a) - _centre(b)) < 0.2
        assert _angle_deg(a.R, b.R) < 4.0
        assert (a.width, a.height) == (b.width, b.height)


def _qca(tmp_path, camera: str):
    p = tmp_path / "bad.qca.txt"
    p.write_text(f"<?xml version='1.0'?>\n<calibration><cameras>{camera}</cameras></calibration>\n")
    return p


GOOD_CAM = ('<camera serial="c1" model="none"><fov_video left="0" right="639" top="0" bottom="479"/>'
            '<transform x="0" y="-3000" z="1000" r11="1" r12="0" r13="0" r21="0" r22="0" r23="-1" '
            'r31="0" r32="1" r33="0"/><intrinsic focalLengthU="32000" focalLengthV="32000" '
            'centerPointU="20480" centerPointV="15360"/></camera>')


def test_qualisys_synthetic_camera(tmp_path):
    (c,) = load_cameras(_qca(tmp_path, GOOD_CAM))
    assert (c.width, c.height) == (640, 480)
    np.testing.assert_allclose(c.K, [[500, 0, 320], [0, 500, 240], [0, 0, 1]])
    np.testing.assert_allclose(_centre(c), [0, -3, 1], atol=1e-12)


@pytest.mark.parametrize("edit,words", [
    (lambda s: s.replace(' r11="1"', ' r11="2"'), "not a rotation"),
    (lambda s: s.replace(' x="0"', ' x="abc"'), "x> is not numeric"),
    (lambda s: s.replace(' x="0"', ' x="nan"'), "non-finite"),
    (lambda s: s.replace('<fov_video left="0" right="639" top="0" bottom="479"/>', ""), "missing <fov_video>"),
    (lambda s: s.replace(' focalLengthU="32000"', ""), "lacks focalLengthU"),
    (lambda s: s.replace('right="639"', 'right="-5"'), "not positive"),
    (lambda s: s.replace('model="none"', 'model="Miqus M3"'), "no video cameras"),
    (lambda s: s + s, "appears twice"),
    (lambda s: s[:40], "malformed Qualisys XML"),
])
def test_qualisys_bad_files(tmp_path, edit, words):
    p = _qca(tmp_path, edit(GOOD_CAM))
    with pytest.raises(CalibrationError, match=words) as exc:
        load_cameras(p)
    assert str(p) in str(exc.value)


def test_qualisys_entities_refused(tmp_path):
    p = tmp_path / "x.qca.txt"
    p.write_text('<?xml version="1.0"?><!DOCTYPE l [<!ENTITY a "aaaa">]><calibration><cameras>'
                 '<camera>&a;</camera></cameras></calibration>')
    with pytest.raises(CalibrationError, match="DOCTYPE"):
        load_cameras(p)


# ------------------------------------------------------------------------- units (anipose / FreeMoCap mm)
MM_TOMLS = ["aniposelib/calib_12cam-allen-mouse_calibration.toml", "aniposelib/calib_7cam-allen-mouse_calibration.toml",
            "aniposelib/calib_motobs_7cam.toml", "freemocap/freemocap_test_data_camera_calibration.toml"]


@pytest.mark.parametrize("name", MM_TOMLS)
def test_millimetre_toml_refused_without_units(samples, name):
    with pytest.raises(CalibrationError, match=r'millimetres.*units="mm".*--units mm') as exc:
        load_cameras(samples / name)
    assert str(samples / name) in str(exc.value)


@pytest.mark.parametrize("name", MM_TOMLS)
def test_millimetre_toml_with_units_mm(samples, name):
    """units="mm": t / 1000, so the rig passes the rig check with centres metres apart."""
    raw = load_cameras(samples / name, units="m")
    cams = load_cameras(samples / name, units="mm")
    assert not any(p.error for p in rig_problems(cams))
    assert 0.3 < rig_size(cams) < 10
    for a, b in zip(raw, cams):
        np.testing.assert_allclose(b.t, a.t / 1000, rtol=1e-12)
        np.testing.assert_allclose(b.R, a.R)
        np.testing.assert_allclose(b.K, a.K)
    cm = load_cameras(samples / name, units="cm")
    np.testing.assert_allclose(cm[0].t, raw[0].t / 100, rtol=1e-12)


def test_metre_toml_loads_without_units(samples):
    cams = load_cameras(samples / "pose2sim_session_2024/Calib_qualisys.toml")
    assert 0.3 < rig_size(cams) < 50


def test_units_option_checked(samples, tmp_path):
    with pytest.raises(CalibrationError, match="units='km' is not one of m, cm, mm"):
        load_cameras(samples / MM_TOMLS[0], units="km")
    with pytest.raises(CalibrationError, match="units do not apply to the qualisys format"):
        load_cameras(samples / QCA_PAIRS[0][0], units="mm")


def test_synth_rig_units_cli(samples, tmp_path, capsys):
    """``hullcap synth --rig FILE``: a mm TOML is refused naming --units mm; the flag is accepted."""
    from cli_helpers import assert_error, digest, run_cli
    from hullcap.demo import demo_clip_path

    rig = samples / MM_TOMLS[-1]
    before = digest(rig)
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", rig,
                      "--out", tmp_path / "take")
    assert_error(rc, err, "synth", str(rig), "millimetres", "--units mm")
    assert not (tmp_path / "take").exists()
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", rig,
                      "--units", "mm", "--out", tmp_path / "take")
    # the calibration is taken; FreeMoCap's world is camera 0's frame, so the walk leaves its views
    assert "millimetres" not in err and "Traceback" not in err, err
    assert rc == 0 or "leaves the views of the rig" in err, err
    assert digest(rig) == before


# ------------------------------------------------------------------------------------- Caliscope
CALISCOPE = ["caliscope/tests_sessions_4_cam_recording_camera_array.toml",
             "caliscope/tests_sessions_4_cam_recording_config.toml"]


def test_caliscope_files_load_into_a_plausible_rig(samples):
    """Both layouts of the same session: the same 4 cameras, metres, passing the rig check.
    (The anipose export in the folder is another rig, of fisheye cameras.)"""
    a, b = (load_cameras(samples / n) for n in CALISCOPE)
    assert [detect_format(samples / n) for n in CALISCOPE] == ["caliscope"] * 2
    assert [c.name for c in a] == [c.name for c in b] == ["cam_0", "cam_1", "cam_2", "cam_3"]
    for x, y in zip(a, b):
        np.testing.assert_allclose(x.P, y.P, atol=1e-9)
        assert (x.width, x.height) == (1280, 720)
    assert not rig_problems(a)
    assert 0.3 < rig_size(a) < 5


def _caliscope(tmp_path, body: str):
    p = tmp_path / "camera_array.toml"
    p.write_text(body)
    return p


CAM = ('[cameras.{i}]\ncam_id = {i}\nignore = {ign}\nsize = [640, 480]\n'
       'matrix = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]\n'
       'distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n{ext}\n')
EXT = 'rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\ntranslation = [{x}, 0.0, 2.0]'


def test_caliscope_ignore_and_errors(tmp_path):
    two = CAM.format(i=0, ign="false", ext=EXT.format(x=0.0)) + CAM.format(i=1, ign="true", ext="")
    assert [c.name for c in load_cameras(_caliscope(tmp_path, two))] == ["cam_0"]
    p = _caliscope(tmp_path, CAM.format(i=0, ign="false", ext=""))
    with pytest.raises(CalibrationError, match=r"camera 'cam_0': has no extrinsics.*ignore = true"):
        load_cameras(p)
    p = _caliscope(tmp_path, CAM.format(i=0, ign="true", ext=EXT.format(x=0.0)))
    with pytest.raises(CalibrationError, match="every camera is marked ignore = true"):
        load_cameras(p)
    bad = CAM.format(i=0, ign="false", ext=EXT.format(x=0.0)).replace("[1.0, 0.0, 0.0], [0.0, 1.0", "[1.0, 0.0, 0.0], [0.0, -1.0")
    with pytest.raises(CalibrationError, match="rotation is not a rotation"):
        load_cameras(_caliscope(tmp_path, bad))
    with pytest.raises(CalibrationError, match="malformed TOML"):
        load_cameras(_caliscope(tmp_path, "cam_id = 0\n[cameras.0\n"))
