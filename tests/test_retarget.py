"""Retargeting CMU and Neo_ clips onto the MakeHuman rig: bone directions, lengths, floor, maps."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap import bvh
from hullcap import retarget as rt
from hullcap.body import load_body
from hullcap.errors import MotionError
from hullcap.skinning import lbs, skinning_matrices

# clip, first frame (CMU frame 0 is a T-pose), frame step (keeps the long clips fast)
CLIPS = {
    "07_01": (1, 2),
    "09_11": (1, 1),
    "55_01": (1, 10),
    "85_03_neo": (0, 5),
    "135_01_neo": (0, 5),
}

# rig limb bone -> the clip joints (head, tail) spanning the same bone, spelled out per skeleton
CMU_LIMBS = {
    f"{s}{b}": (f"{s}{b}", f"{s}{t}")
    for s in ("Left", "Right")
    for b, t in (("UpLeg", "Leg"), ("Leg", "Foot"), ("Foot", "ToeBase"), ("Arm", "ForeArm"), ("ForeArm", "Hand"))
}
NEO_LIMBS = {k: (f"Neo_{a}", f"Neo_{b}") for k, (a, b) in CMU_LIMBS.items()}


@pytest.fixture(scope="module")
def body():
    return load_body()


@pytest.fixture(scope="module")
def clips(shared_data):
    out = {}
    for name, (start, step) in CLIPS.items():
        sub = "other-skeleton/" if name.endswith("_neo") else ""
        m = bvh.read_bvh(shared_data / "motion" / "cmu" / f"{sub}{name}.bvh")
        out[name] = bvh.select_frames(m, start, None, step)
    return out


@pytest.fixture(scope="module")
def results(clips, body):
    return {name: rt.retarget(m, body.rig) for name, m in clips.items()}


def _angles(u, v):
    c = np.sum(u * v, axis=-1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.mark.parametrize("name", list(CLIPS))
def test_limb_directions_match_the_clip(name, clips, results, body):
    m, res = clips[name], results[name]
    limbs = NEO_LIMBS if name.endswith("_neo") else CMU_LIMBS
    pos = bvh.fk(m).positions
    rig = body.rig
    tails, heads = res.tails(rig), res.heads
    errs = []
    for bone, (a, b) in limbs.items():
        clip_dir = pos[:, m.joint_index(b)] - pos[:, m.joint_index(a)]
        rig_dir = tails[:, rig.index(bone)] - heads[:, rig.index(bone)]
        errs.append(_angles(clip_dir, rig_dir))
    errs = np.array(errs)
    print(f"{name}: {m.n_frames} frames x {len(limbs)} limb bones, direction error max {errs.max():.2e} deg, mean {errs.mean():.2e} deg")
    assert errs.max() < 0.01
    assert res.aligned[[rig.index(b) for b in limbs]].all()


@pytest.mark.parametrize("name", list(CLIPS))
def test_rig_keeps_its_bone_lengths_and_joints(name, results, body):
    res, rig = results[name], body.rig
    lengths = np.linalg.norm(res.tails(rig) - res.heads, axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(rig.lengths, lengths.shape), atol=1e-9)
    # a child's head rides on its parent exactly as at rest (connected bones stay connected)
    for b, p in enumerate(rig.parents):
        if p >= 0:
            carried = np.einsum("fab,b->fa", res.skinning[:, p, :3, :3], rig.heads[b]) + res.skinning[:, p, :3, 3]
            np.testing.assert_allclose(res.heads[:, b], carried, atol=1e-9)
    # frames are rigid, with the rig's convention, and skinning = posed @ inv(rest)
    R = res.frames[..., :3, :3]
    assert np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max() < 1e-9
    assert np.allclose(np.linalg.det(R), 1.0)
    np.testing.assert_allclose(res.skinning, skinning_matrices(rig.rest_frames(), res.frames), atol=1e-9)
    assert np.isfinite(res.frames).all()


@pytest.mark.parametrize("name", list(CLIPS))
def test_start_near_origin_heading_and_floor(name, clips, results, body):
    m, res, rig = clips[name], results[name], body.rig
    thighs = [rig.index("LeftUpLeg"), rig.index("RightUpLeg")]
    centre = res.heads[:, thighs].mean(axis=1)
    rest_centre = rig.heads[thighs].mean(axis=0)
    np.testing.assert_allclose(centre[0, :2], rest_centre[:2], atol=1e-9)  # starts over the origin
    assert np.linalg.norm(rest_centre[:2]) < 0.02
    # the path is the clip's own, scaled by the leg-length ratio (heading kept)
    pos = bvh.fk(m).positions
    prefix = "Neo_" if name.endswith("_neo") else ""
    clip_centre = 0.5 * (pos[:, m.joint_index(prefix + "LeftUpLeg")] + pos[:, m.joint_index(prefix + "RightUpLeg")])
    np.testing.assert_allclose(centre[:, :2] - centre[0, :2], res.root_scale * (clip_centre[:, :2] - clip_centre[0, :2]), atol=1e-9)
    assert 0.85 < res.root_scale < 1.1
    # skinned feet stand on the floor: the body's lowest point per frame hovers around z = 0
    low = lbs(body.vertices, body.weights, res.skinning)[..., 2].min(axis=1)
    p5, p50 = np.percentile(low, [5, 50])
    print(f"{name}: lowest vertex z per frame: min {low.min():.3f} p5 {p5:.3f} median {p50:.3f} m")
    assert -0.06 < p5 < 0.04 and -0.05 < p50 < 0.05
    assert low.min() > -0.08


def test_walk_goes_along_the_clip_heading(results):
    res = results["07_01"]
    d = res.heads[-1, 0] - res.heads[0, 0]
    assert d[1] > 3.0 and abs(d[0]) < 0.3  # 07_01 walks 3.6 m along the world +y, facing it
    fwd = res.frames[:, 0, :3, :3] @ np.linalg.inv(res.frames[0, 0, :3, :3])  # heading changes little
    assert np.all(np.einsum("fii->f", fwd) > 1.0 + 2 * np.cos(np.radians(40)))


def test_clip_rest_pose_gives_a_t_pose(clips, body):
    for name in ("07_01", "85_03_neo"):
        m = clips[name]
        rest = m.copy(values=np.zeros((1, m.n_channels)))
        res = rt.retarget(rest, body.rig)
        rig = body.rig
        for bone in ("LeftArm", "LeftForeArm", "RightArm", "RightForeArm"):
            b = rig.index(bone)
            d = res.tails(rig)[0, b] - res.heads[0, b]
            assert abs(np.degrees(np.arcsin(d[2] / np.linalg.norm(d)))) < 1.0  # horizontal
            assert abs(d[0]) / np.linalg.norm(d) > 0.99  # straight out to the side
        # trunk bones take the clip's rest as the rig's rest: identity rotations
        for bone in ("Hips", "Spine", "Spine1", "Neck", "Head", "LeftShoulder"):
            np.testing.assert_allclose(res.skinning[0, rig.index(bone), :3, :3], np.eye(3), atol=1e-12)


def test_name_maps(clips, body):
    rig = body.rig
    cmu = rt.resolve_name_map(clips["07_01"], rig)
    assert len(cmu) == 31 and cmu["LeftHandIndex1"] == "LeftHandFinger1" and cmu["Hips"] == "Hips"
    neo = rt.resolve_name_map(clips["85_03_neo"], rig)
    assert len(neo) == 22 and neo["Neo_Spine"] == "LowerBack" and neo["Neo_Spine2"] == "Spine1"
    assert rt.resolve_name_map(clips["85_03_neo"], rig, "neo") == neo
    res = rt.retarget(clips["85_03_neo"], rig)
    # bones without a Neo_ joint move rigidly with their parents
    for child, parent in (("LHipJoint", "Hips"), ("RHipJoint", "Hips"), ("Neck1", "Neck"), ("LeftFingerBase", "LeftHand")):
        assert res.source[rig.index(child)] is None
        np.testing.assert_allclose(res.skinning[:, rig.index(child)], res.skinning[:, rig.index(parent)], atol=1e-12)


def test_user_map_and_unmapped_bones_inherit(clips, body):
    m, rig = clips["09_11"], body.rig
    res = rt.retarget(m, rig, name_map={"Hips": "Hips"})
    # only the root is driven: the whole rig moves rigidly with it
    np.testing.assert_allclose(res.skinning, np.broadcast_to(res.skinning[:, :1], res.skinning.shape), atol=1e-12)
    full = rt.retarget(m, rig)
    np.testing.assert_allclose(res.skinning[:, 0, :3, :3], full.skinning[:, 0, :3, :3], atol=1e-12)
    with pytest.raises(MotionError, match="not in the clip"):
        rt.retarget(m, rig, name_map={"Hips": "Hips", "Pelvis": "LowerBack"})
    with pytest.raises(MotionError, match="not a rig bone"):
        rt.retarget(m, rig, name_map={"Hips": "Pelvis"})
    with pytest.raises(MotionError, match="rig root"):
        rt.retarget(m, rig, name_map={"LeftUpLeg": "LeftUpLeg"})
    with pytest.raises(MotionError, match="more than one"):
        rt.retarget(m, rig, name_map={"Hips": "Hips", "LowerBack": "Hips"})
    with pytest.raises(MotionError, match="unknown name map"):
        rt.retarget(m, rig, name_map="bip01")
    with pytest.raises(MotionError, match="alignment"):
        rt.retarget(m, rig, alignment={"LeftArm": "sideways"})


def test_alignment_policies(clips, body):
    m, rig = clips["55_01"], body.rig
    pos = bvh.fk(m).positions
    # "direction" on the spine makes it follow the clip's spine too; "world" on an arm does not
    res = rt.retarget(m, rig, alignment={"Spine": "direction", "LeftArm": "world"})
    b = rig.index("Spine")
    err = _angles(res.tails(rig)[:, b] - res.heads[:, b], pos[:, m.joint_index("Spine1")] - pos[:, m.joint_index("Spine")])
    assert err.max() < 0.01
    b = rig.index("LeftArm")
    err = _angles(res.tails(rig)[:, b] - res.heads[:, b], pos[:, m.joint_index("LeftForeArm")] - pos[:, m.joint_index("LeftArm")])
    assert err.mean() > 20.0  # the A-pose arm now hangs 45 degrees off the clip's
    # the hand keeps its rest pose relative to its aligned forearm at the clip's rest
    default = rt.retarget(m, rig)
    h, f = rig.index("LeftHand"), rig.index("LeftForeArm")
    np.testing.assert_allclose(default.alignment[h], default.alignment[f], atol=1e-12)


def test_scale_does_not_change_the_pose(clips, body):
    m = bvh.select_frames(clips["07_01"], 0, None, 10)
    a = rt.retarget(m, body.rig)
    b = rt.retarget(m, body.rig, scale=1.0)
    assert a.scale == bvh.CMU_UNIT and b.scale == 1.0
    np.testing.assert_allclose(a.frames, b.frames, atol=1e-9)


def test_resampled_clip_retargets(clips, body):
    m = bvh.resample(clips["09_11"], 30)
    res = rt.retarget(m, body.rig)
    assert res.frames.shape == (m.n_frames, len(body.rig.names), 4, 4)
    assert res.fps == pytest.approx(30.0) and res.n_frames == m.n_frames == 42
