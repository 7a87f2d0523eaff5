"""BVH reading/writing, forward kinematics and resampling, on the real CMU and Neo_ clips."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hullcap import bvh
from hullcap.errors import HullcapError, MotionError

CMU_CLIPS = ["01_01", "07_01", "08_02", "09_11", "13_26", "49_08", "55_01"]
NEO_CLIPS = ["135_01_neo", "135_02_neo", "85_03_neo", "85_04_neo", "85_12_neo", "85_14_neo"]


def clip_path(shared_data, name):
    base = shared_data / "motion" / "cmu"
    return base / "other-skeleton" / f"{name}.bvh" if name.endswith("_neo") else base / f"{name}.bvh"


@pytest.fixture(scope="module")
def walk(shared_data):
    return bvh.read_bvh(clip_path(shared_data, "07_01"))


SMALL = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Chest
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 5 0
\t\t}
\t}
}
MOTION
Frames: 2
Frame Time: 0.04
0 90 0 0 0 0 10 20 30
1 90 0 5 0 0 10 20 30
"""


# --------------------------------------------------------------------------- reading / writing


def test_read_cmu_and_neo_headers(shared_data, walk):
    assert walk.n_joints == 31 and walk.n_channels == 96 and walk.n_frames == 317
    assert walk.frame_time == pytest.approx(0.0083333)
    assert walk.names[:3] == ["Hips", "LHipJoint", "LeftUpLeg"]
    assert walk.channels[0] == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(ch == ("Zrotation", "Yrotation", "Xrotation") for ch in walk.channels[1:])
    assert walk.parents[walk.joint_index("LeftLeg")] == walk.joint_index("LeftUpLeg")
    np.testing.assert_allclose(walk.offsets[walk.joint_index("LeftLeg")], [2.36836, -6.50702, 0.0])
    np.testing.assert_allclose(walk.end_sites[walk.joint_index("LeftToeBase")], [0.0, 0.0, 1.00661])
    assert walk.end_sites[walk.joint_index("LeftLeg")] is None
    assert walk.values[1, walk.column("Hips", "Yposition")] == pytest.approx(15.7583)
    neo = bvh.read_bvh(clip_path(shared_data, "85_03_neo"))
    assert neo.n_joints == 22 and neo.n_channels == 69 and neo.n_frames == 735
    assert neo.names[0] == "Neo_Hips" and neo.fps == pytest.approx(30.0, rel=1e-5)


@pytest.mark.parametrize("name", CMU_CLIPS + NEO_CLIPS)
def test_write_read_round_trip_is_exact(shared_data, tmp_path, name):
    m = bvh.read_bvh(clip_path(shared_data, name))
    out = tmp_path / f"{name}.bvh"
    bvh.write_bvh(out, m)
    back = bvh.read_bvh(out)
    assert back.equals(m)
    assert back.values.dtype == np.float64 and np.array_equal(back.values, m.values)
    # writing what was read back gives the same bytes (the format is a fixed point)
    out2 = tmp_path / "again.bvh"
    bvh.write_bvh(out2, back)
    assert out2.read_bytes() == out.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, out2.name])  # no temp files left


def test_round_trip_keeps_full_precision(tmp_path):
    m = bvh.parse_bvh(SMALL, "small")
    rng = np.random.default_rng(3)
    vals = rng.normal(scale=100.0, size=m.values.shape)
    vals[0, 0] = -0.0
    vals[1, 1] = 1e-300
    m2 = m.copy(values=vals, frame_time=1.0 / 120.0)
    bvh.write_bvh(tmp_path / "p.bvh", m2)
    back = bvh.read_bvh(tmp_path / "p.bvh")
    assert back.equals(m2) and back.frame_time == 1.0 / 120.0
    assert math.copysign(1.0, back.values[0, 0]) == -1.0


def test_write_refuses_non_finite_and_leaves_old_file(tmp_path):
    m = bvh.parse_bvh(SMALL, "small")
    path = tmp_path / "keep.bvh"
    bvh.write_bvh(path, m)
    before = path.read_bytes()
    bad = m.values.copy()
    bad[1, 3] = np.nan
    with pytest.raises(MotionError, match="finite"):
        bvh.write_bvh(path, m.copy(values=bad))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.bvh"]


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)


@pytest.mark.parametrize(
    "old, new, pattern, line_of",
    [
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 0 0 10 20", "has 8 values.*9 channels", "1 90 0 5 0 0 10 20"),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 0 0 10 20 30 40", "has 10 values", "1 90 0 5 0 0 10 20 30 40"),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 0 0 1.2.3 20 30", "bad number '1.2.3'", "1.2.3"),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 nan 0 10 20 30", "bad number 'nan'", " nan "),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 1_0 0 10 20 30", "bad number '1_0'", "1_0"),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 __import__('os') 0 10 20 30", "bad number", "__import__"),
        ("1 90 0 5 0 0 10 20 30", "1 90 0 5 1e999 0 10 20 30", "float range", "1e999"),
        ("1 90 0 5 0 0 10 20 30\n", "", "truncated motion.*Frames: 2.*only 1", "0 90 0 0 0 0 10 20 30"),
        ("Frames: 2", "Frames: 1", "frame lines beyond", "1 90 0 5 0 0 10 20 30"),
        ("Zrotation Xrotation Yrotation", "Zrotation Xrotation Wrotation", "unknown channel name 'Wrotation'", "Wrotation"),
        ("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation", "declares 3 channels but lists 2", "End Site"),
        ("CHANNELS 3 Zrotation", "CHANNELS 2 Zrotation", "declares 2 channels but lists more", "CHANNELS 2"),
        ("CHANNELS 3 Zrotation", "CHANNELS x Zrotation", "bad channel count", "CHANNELS x"),
        ("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation Zrotation", "repeats channel", "Xrotation Zrotation"),
        ("OFFSET 0 10 0", "OFFSET 0 ten 0", "bad number 'ten' for OFFSET of 'Chest'", "OFFSET 0 ten 0"),
        ("OFFSET 0 10 0", "OFFSET 0 10", "OFFSET of 'Chest' has 2 numbers", "OFFSET 0 10"),
        ("OFFSET 0 5 0", "OFFSET 0 5 0 7", "expected '}', found '7'", "OFFSET 0 5 0 7"),
        ("OFFSET 0 10 0", "OFFSET 0 10 0 7", "unexpected '7' in joint 'Chest'", "OFFSET 0 10 0 7"),
        ("Frame Time: 0.04", "Frame Time: 0", "Frame Time must be positive", "Frame Time"),
        ("Frame Time: 0.04", "Frame Time: fast", "bad number 'fast'", "Frame Time"),
        ("Frames: 2", "Frames: two", "bad frame count", "Frames:"),
        ("Frames: 2", "Framez: 2", "expected 'Frames: N'", "Framez"),
        ("JOINT Chest", "JOINT Hips", "duplicate joint name 'Hips'", "JOINT Hips"),
        ("JOINT Chest", "BONE Chest", "unexpected 'BONE'", "BONE"),
    ],
)
def test_malformed_bvh_raises_motion_error_naming_file_and_line(old, new, pattern, line_of):
    assert old in SMALL
    text = SMALL.replace(old, new, 1)
    with pytest.raises(MotionError, match=pattern) as info:
        bvh.parse_bvh(text, "bad.bvh")
    msg = str(info.value)
    assert msg.startswith(f"bad.bvh:{_line_of(text, line_of)}:"), msg
    assert isinstance(info.value, HullcapError)


@pytest.mark.parametrize(
    "text, pattern",
    [
        (SMALL.split("MOTION")[0], "no MOTION section"),
        ("MOTION\nFrames: 0\nFrame Time: 0.1\n", "empty hierarchy"),
        (SMALL.replace("HIERARCHY", "HIERARCHIE"), "expected 'HIERARCHY'"),
        (SMALL.replace("\t}\n}\nMOTION", "\t}\nMOTION"), "unexpected end of hierarchy"),
        (SMALL.replace("ROOT Hips", "ROOT"), "joint without a name|expected"),
    ],
)
def test_malformed_structure(text, pattern):
    with pytest.raises(MotionError, match=pattern):
        bvh.parse_bvh(text, "bad.bvh")


def test_missing_file_is_a_motion_error(tmp_path):
    with pytest.raises(MotionError, match="nope.bvh"):
        bvh.read_bvh(tmp_path / "nope.bvh")


def test_parser_tolerates_layout_variants():
    text = SMALL.replace("ROOT Hips\n{", "ROOT Hips {").replace("xrotation", "Xrotation")
    text = text.replace("Zrotation Yrotation Xrotation", "zrotation YROTATION Xrotation").replace("\n", "\r\n")
    text = text.replace("Frame Time: 0.04", "Frame Time:   0.04\n")
    m = bvh.parse_bvh(text + "\n\n", "variant")
    ref = bvh.parse_bvh(SMALL, "small")
    assert m.equals(ref)


# --------------------------------------------------------------------------- forward kinematics


def _reference_fk(motion: bvh.Motion, frame: int, scale: float):
    """Per-frame, per-joint FK with scipy Euler rotations: the plain twin of bvh.fk."""
    C = bvh.up_rotation("y")
    Rg, pg = [], []
    starts = motion.channel_starts
    for j, ch in enumerate(motion.channels):
        vals = motion.values[frame, starts[j]:starts[j] + len(ch)]
        seq = "".join(c[0] for c in ch if c.endswith("rotation"))
        ang = [v for c, v in zip(ch, vals) if c.endswith("rotation")]
        R = Rotation.from_euler(seq, ang, degrees=True).as_matrix() if seq else np.eye(3)
        t = motion.offsets[j].copy()
        for c, v in zip(ch, vals):
            if c.endswith("position"):
                t["XYZ".index(c[0])] += v
        p = motion.parents[j]
        if p < 0:
            Rg.append(C @ R)
            pg.append(scale * (C @ t))
        else:
            Rg.append(Rg[p] @ R)
            pg.append(pg[p] + Rg[p] @ (scale * t))
    return np.array(Rg), np.array(pg)


def test_fk_matches_per_frame_reference(walk, shared_data):
    neo = bvh.read_bvh(clip_path(shared_data, "85_12_neo"))
    for m, frames, s in ((walk, [1, 100, 316], bvh.CMU_UNIT), (neo, [0, 500], 0.01)):
        res = bvh.fk(m, scale=s)
        for f in frames:
            R, p = _reference_fk(m, f, s)
            np.testing.assert_allclose(res.frames[f, :, :3, :3], R, atol=1e-12)
            np.testing.assert_allclose(res.positions[f], p, atol=1e-12)
        # frames are rigid
        Rg = res.frames[..., :3, :3]
        assert np.abs(Rg @ np.swapaxes(Rg, -1, -2) - np.eye(3)).max() < 1e-12
        assert np.allclose(np.linalg.det(Rg), 1.0)


def test_fk_known_answer_and_channel_subsets():
    text = """HIERARCHY
ROOT A
{
OFFSET 0 0 0
CHANNELS 4 Xposition Yposition Zposition Yrotation
JOINT B
{
OFFSET 1 0 0
CHANNELS 2 Xrotation Zposition
JOINT C
{
OFFSET 0 2 0
End Site
{
OFFSET 0 0 3
}
}
}
}
MOTION
Frames: 1
Frame Time: 0.5
1 2 3 90 90 0.5
"""
    m = bvh.parse_bvh(text, "subset")
    assert m.channels == [("Xposition", "Yposition", "Zposition", "Yrotation"), ("Xrotation", "Zposition"), ()]
    res = bvh.fk(m, scale=1.0)
    # BVH: Ry(90) takes x to -z, so B sits at (1, 2, 3) + Ry(90) (1, 0, 0.5) = (1.5, 2, 2)
    b_bvh = np.array([1.5, 2.0, 2.0])
    # C: B's frame is Ry(90) Rx(90); offset (0, 2, 0) -> Rx(90): (0, 0, 2) -> Ry(90): (2, 0, 0)
    c_bvh = b_bvh + [2.0, 0.0, 0.0]
    # end site (0, 0, 3) in C's frame (= B's) -> Rx(90): (0, -3, 0) -> Ry(90): (0, -3, 0)
    e_bvh = c_bvh + [0.0, -3.0, 0.0]
    to_world = bvh.up_rotation("y")
    np.testing.assert_allclose(res.positions[0, 1], to_world @ b_bvh, atol=1e-12)
    np.testing.assert_allclose(res.positions[0, 2], to_world @ c_bvh, atol=1e-12)
    np.testing.assert_allclose(res.end_sites[0, 2], to_world @ e_bvh, atol=1e-12)
    assert np.isnan(res.end_sites[0, 0]).all()
    # the file is also z-up-able: identity axes
    np.testing.assert_allclose(bvh.fk(m, scale=2.0, up="z").positions[0, 2], 2.0 * c_bvh, atol=1e-12)
    with pytest.raises(MotionError):
        bvh.fk(m, up="x")


def test_up_rotation_is_proper_and_maps_rest_facing():
    C = bvh.up_rotation("y")
    assert np.allclose(C @ C.T, np.eye(3)) and np.linalg.det(C) == pytest.approx(1.0)
    np.testing.assert_array_equal(C @ [0, 1, 0], [0, 0, 1])  # up
    np.testing.assert_array_equal(C @ [0, 0, 1], [0, 1, 0])  # BVH facing -> +y
    np.testing.assert_array_equal(C @ [1, 0, 0], [-1, 0, 0])  # BVH +x is the subject's left


def test_guess_scale(shared_data, walk):
    assert bvh.guess_scale(walk) == bvh.CMU_UNIT
    assert bvh.guess_scale(bvh.read_bvh(clip_path(shared_data, "85_03_neo"))) == 0.01
    # the same skeleton in inches and millimetres
    for unit in (0.0254, 0.001, 1.0):
        m = walk.copy()
        m.offsets = walk.offsets * bvh.CMU_UNIT / unit
        m.end_sites = [None if e is None else e * bvh.CMU_UNIT / unit for e in walk.end_sites]
        assert bvh.guess_scale(m) == unit


@pytest.mark.parametrize("name", CMU_CLIPS)
def test_fk_of_cmu_clips_is_plausible(shared_data, name):
    m = bvh.select_frames(bvh.read_bvh(clip_path(shared_data, name)), 1, None)  # frame 0: T-pose
    res = bvh.fk(m)  # scale guessed
    assert res.scale == bvh.CMU_UNIT
    assert np.isfinite(res.frames).all()
    root = res.positions[:, 0]
    hip = float(np.median(root[:, 2]))
    assert 0.8 < hip < 1.1, hip
    speed = np.linalg.norm(np.diff(root, axis=0), axis=1).mean() / m.frame_time
    assert speed < 5.0, speed
    feet = [m.joint_index(n) for n in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")]
    lowest = float(res.positions[:, feet, 2].min())
    assert -0.05 < lowest < 0.05, lowest  # feet reach the floor (z = 0) at some point
    top = float(np.nanmax(res.end_sites[:, m.joint_index("Head"), 2]))
    assert 1.4 < top < 2.3, top  # head end site above a standing or jumping body's feet


@pytest.mark.parametrize("name", NEO_CLIPS)
def test_fk_of_neo_clips_is_plausible(shared_data, name):
    m = bvh.select_frames(bvh.read_bvh(clip_path(shared_data, name)), 0, None, 5)
    res = bvh.fk(m)
    assert res.scale == 0.01 and np.isfinite(res.frames).all()
    rest = bvh.rest_fk(m)
    hip_rest = rest.positions[0, 0, 2] - np.nanmin(rest.end_sites[0, :, 2])
    assert 0.8 < hip_rest < 1.1, hip_rest
    feet = [m.joint_index(n) for n in ("Neo_LeftToeBase", "Neo_RightToeBase")]
    assert -0.05 < res.positions[:, feet, 2].min() < 0.05


def test_fk_world_conventions(walk):
    rest = bvh.rest_fk(walk, scale=bvh.CMU_UNIT)
    p = rest.positions[0]
    assert p[walk.joint_index("LeftUpLeg"), 0] < -0.05 < 0.05 < p[walk.joint_index("RightUpLeg"), 0]
    assert p[walk.joint_index("Head"), 2] > p[0, 2] + 0.4
    toe_end = rest.end_sites[0, walk.joint_index("LeftToeBase")]
    assert toe_end[1] > p[walk.joint_index("LeftFoot"), 1] + 0.1  # feet point forward (+y)
    # walking 07_01: the pelvis faces where the subject goes
    res = bvh.fk(bvh.select_frames(walk, 1, None), scale=bvh.CMU_UNIT)
    root = res.positions[:, 0]
    step = root[-1] - root[0]
    step[2] = 0.0
    facing = res.frames[:, 0, :3, 2].mean(axis=0)  # BVH +z (forward) in the world
    facing[2] = 0.0
    cos = float(step @ facing / np.linalg.norm(step) / np.linalg.norm(facing))
    assert cos > 0.98, cos
    assert np.linalg.norm(step) == pytest.approx(3.6, abs=0.3)


# --------------------------------------------------------------------------- frames and resampling


def test_select_frames(walk):
    m = bvh.select_frames(walk, 1, None)
    assert m.n_frames == 316 and np.array_equal(m.values, walk.values[1:])
    m = bvh.select_frames(walk, 10, 50, 4)
    assert m.n_frames == 10 and m.frame_time == pytest.approx(4 * walk.frame_time)
    assert np.array_equal(m.values, walk.values[10:50:4])
    assert bvh.select_frames(walk, -5, None).n_frames == 5
    assert walk.n_frames == 317  # the input is untouched
    with pytest.raises(MotionError, match="select nothing"):
        bvh.select_frames(walk, 400, 500)
    with pytest.raises(MotionError, match="step"):
        bvh.select_frames(walk, 0, 10, 0)


def test_resample_to_30fps_follows_the_clip(walk):
    m = bvh.select_frames(walk, 1, None)
    r = bvh.resample(m, 30)
    duration = (m.n_frames - 1) * m.frame_time
    assert r.n_frames == int(math.floor(duration * 30 + 0.01)) + 1 == 79
    assert r.frame_time == 1.0 / 30
    a = bvh.fk(m, scale=bvh.CMU_UNIT).positions
    b = bvh.fk(r, scale=bvh.CMU_UNIT).positions
    # 120 -> 30 fps takes (almost: the file says 0.0083333 s) every 4th frame
    err = np.abs(b - a[4 * np.arange(r.n_frames)]).max()
    assert err < 1e-3, err


def test_resample_between_frames_interpolates_positions(walk):
    m = bvh.select_frames(walk, 1, None)
    r = bvh.resample(m, 47)
    a = bvh.fk(m, scale=bvh.CMU_UNIT).positions
    b = bvh.fk(r, scale=bvh.CMU_UNIT).positions
    x = np.arange(r.n_frames) * r.frame_time / m.frame_time
    i0 = np.minimum(np.floor(x).astype(int), m.n_frames - 2)
    u = (x - i0)[:, None, None]
    lerp = a[i0] * (1 - u) + a[i0 + 1] * u
    err = np.linalg.norm(b - lerp, axis=-1)
    assert err.max() < 3e-3, err.max()  # rotation slerp vs position lerp over 8 ms
    # written Euler angles stay continuous (no +-180 flips)
    rot_cols = [c for j, ch in enumerate(m.channels) for k, c in enumerate(range(m.channel_starts[j], m.channel_starts[j] + len(ch))) if ch[k].endswith("rotation")]
    assert np.abs(np.diff(r.values[:, rot_cols], axis=0)).max() <= np.abs(np.diff(m.values[:, rot_cols], axis=0)).max() + 1.0


def test_resample_identity_and_exact_frames(walk):
    m = bvh.select_frames(walk, 1, 41)
    same = bvh.resample(m, 1.0 / m.frame_time)
    assert same.equals(m)
    up = bvh.resample(m.copy(frame_time=0.01), 200)
    assert up.n_frames == 79
    np.testing.assert_array_equal(up.values[::2], m.values)  # input frames come through as they are
    down = bvh.resample(up, 100)
    np.testing.assert_allclose(down.values, m.values, atol=1e-9)
    with pytest.raises(MotionError):
        bvh.resample(m, 0)


def test_resample_slerps_across_180_degrees():
    m = bvh.parse_bvh(SMALL, "small")
    vals = np.zeros((2, 9))
    vals[:, 3] = [170.0, 190.0]  # Hips Zrotation crossing 180
    vals[:, 6] = [170.0, -170.0]  # Chest Zrotation, the same rotation written wrapped
    r = bvh.resample(m.copy(values=vals, frame_time=1.0), 2.0)
    assert r.n_frames == 3
    assert r.values[1, 3] == pytest.approx(180.0)
    chest = Rotation.from_euler("ZXY", r.values[1, 6:9], degrees=True)
    assert np.degrees((chest * Rotation.from_euler("Z", 180, degrees=True).inv()).magnitude()) < 1e-9
    # half-way rotation of a single-axis channel set (2 channels) is interpolated linearly
    text = SMALL.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 2 Zrotation Xrotation")
    text = text.replace("10 20 30", "10 20")
    m2 = bvh.parse_bvh(text, "two")
    v2 = np.zeros((2, 8))
    v2[:, 6] = [0.0, 40.0]
    r2 = bvh.resample(m2.copy(values=v2, frame_time=1.0), 2.0)
    assert r2.values[1, 6] == pytest.approx(20.0)
