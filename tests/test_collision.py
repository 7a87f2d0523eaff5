"""Self-intersection detection (paper section 4.2, eq. 4): per-segment cylinders of the MakeHuman
body's voxelized template, posed by the skeleton; the numba kernel against its numpy twin, normal
poses accepted, interpenetrating ones rejected."""

from __future__ import annotations

import numpy as np
import pytest
from pykdtree.kdtree import KDTree

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.mesh.surface import voxelize_mesh
from hullcap.sampling import octree_sample
from hullcap.skeleton import Skeleton
from hullcap.track.collision import SelfIntersection, scores_reference

VOXEL = 0.012
THRESHOLD = 0.2  # the tracker's default (APFConfig.collision_threshold)

# Poses as {dof name: degrees (metres for tx, ty, tz)}; every one inside the limits.
NORMAL = {
    "rest": {},
    "walk": dict(left_hip_rx=25, right_hip_rx=-20, right_knee_rx=-40, left_shoulder_rx=-20,
                 right_shoulder_rx=25, left_elbow_rx=30, right_elbow_rx=40),
    "walk_turning": dict(left_hip_rx=-20, right_hip_rx=30, left_knee_rx=-60, left_shoulder_rx=30,
                         right_shoulder_rx=-25, left_elbow_rx=50, right_elbow_rx=20, pelvis_rz=30,
                         waist_rz=-10),
    "sit": dict(left_hip_rx=90, right_hip_rx=90, left_knee_rx=-90, right_knee_rx=-90),
    "squat": dict(left_hip_rx=100, right_hip_rx=100, left_knee_rx=-130, right_knee_rx=-130,
                  waist_rx=-30, left_ankle_rx=30, right_ankle_rx=30),
    "arms_side": dict(left_shoulder_ry=45, right_shoulder_ry=-45),
    "arms_hanging": dict(left_shoulder_ry=-40, right_shoulder_ry=40),
    "arms_forward": dict(left_shoulder_rx=80, right_shoulder_rx=80, left_shoulder_rz=-15,
                         right_shoulder_rz=15),
    "kick": dict(left_hip_rx=80, left_knee_rx=-10, right_shoulder_rx=40, left_shoulder_rx=-30),
    "bend": dict(waist_rx=-60, neck_rx=-30, left_shoulder_rx=60, right_shoulder_rx=60),
}
COLLIDING = {
    "arm_through_torso": dict(left_shoulder_ry=-75),
    "forearm_into_pelvis": dict(left_shoulder_ry=-60, left_elbow_rx=30),
    "arm_behind_through_back": dict(left_shoulder_rx=-30, left_shoulder_ry=-70),
    "arms_crossed_through": dict(left_shoulder_rx=80, right_shoulder_rx=80, left_shoulder_rz=-70,
                                 right_shoulder_rz=70),
    "forearms_crossed_through": dict(left_shoulder_rx=30, right_shoulder_rx=30, left_elbow_rx=60,
                                     right_elbow_rx=60, left_shoulder_rz=-90, right_shoulder_rz=90),
    "legs_crossed_through": dict(left_hip_ry=-30, right_hip_ry=30),
}


def pose(sk: Skeleton, spec: dict) -> np.ndarray:
    chi = np.zeros(sk.n_dofs)
    for name, v in spec.items():
        chi[sk.dof_names.index(name)] = v if name in ("tx", "ty", "tz") else np.deg2rad(v)
    return chi


@pytest.fixture(scope="module")
def scene():
    body = load_body()
    sk = Skeleton.from_points(body.points())
    occ, origin = voxelize_mesh(body.vertices, body.faces, VOXEL)
    ijk = np.argwhere(occ)
    centres = origin + (ijk + 0.5) * VOXEL
    labels = body.labels[KDTree(body.vertices).query(centres)[1]].astype(np.int64)
    pick = octree_sample(ijk, labels, np.random.default_rng(5), rate=0.25, n_segments=15)
    return sk, SelfIntersection(sk, centres[pick], labels[pick])


def test_cylinders_are_inside_their_segments(scene):
    sk, model = scene
    assert np.all(model.radius > 0.01) and np.all(model.radius < 0.12)
    assert np.all(model.t_hi > model.t_lo + 0.05)
    np.testing.assert_allclose(np.linalg.norm(model.axis, axis=1), 1.0)
    # limbs point along their bone: the shank's axis is the knee → ankle direction
    s = sk.segment_index["left_shank"]
    bone = sk.rest_points[sk.point_index["left_ankle"]] - sk.rest_points[sk.point_index["left_knee"]]
    assert model.axis[s] @ bone / np.linalg.norm(bone) > 0.999
    # parent/child pairs are never counted, everything else is
    for s in range(15):
        p = sk.parents[s]
        if p >= 0:
            assert model.excluded[s, p] and model.excluded[p, s]
    assert model.excluded.sum() == 15 + 2 * 14
    # at rest no segment's core holds a foreign point
    w, worst = model.scores(sk.fk(np.zeros(sk.n_dofs))[0])
    assert w[0] == 0.0 and worst[0] == -1


def test_kernel_matches_numpy(scene):
    sk, model = scene
    rng = np.random.default_rng(3)
    specs = list(NORMAL.values()) + list(COLLIDING.values())
    chi = np.array([pose(sk, s) for s in specs])
    # plus random in-limit poses (many self-intersect) and a global motion
    lo, hi = np.maximum(sk.lower, -np.pi), np.minimum(sk.upper, np.pi)
    rand = rng.uniform(lo, hi, (24, sk.n_dofs)) * 0.6
    rand[:, :3] = rng.normal(0, 1, (24, 3))
    chi = np.concatenate([chi, sk.clip(rand)])
    T = sk.fk(chi)[0]
    w, worst = model.scores(T)
    w_ref, worst_ref = scores_reference(model, T)
    np.testing.assert_allclose(w, w_ref, rtol=0, atol=1e-12)
    hit = w_ref > 0
    np.testing.assert_array_equal(worst[hit], worst_ref[hit])
    assert np.all(worst[~hit] == -1)
    assert hit.sum() >= 10 and (~hit).sum() >= 10  # both kinds are exercised
    # the culling chunks change the work, never the scores
    for size in (0.03, 0.05, 0.25):
        other = SelfIntersection(sk, model.points, model.labels, chunk_size=size)
        w2, worst2 = other.scores(T)
        np.testing.assert_array_equal(w2, w)
        np.testing.assert_array_equal(worst2, worst)


def test_normal_poses_accepted(scene):
    sk, model = scene
    chi = np.array([pose(sk, s) for s in NORMAL.values()])
    chi[:, :3] = [0.4, -0.3, 0.05]  # a global offset changes nothing
    assert np.all(sk.within_limits(chi))
    w, _ = model.scores(sk.fk(chi)[0])
    assert np.all(w < 0.05), dict(zip(NORMAL, np.round(w, 3)))


def test_interpenetrating_poses_rejected(scene):
    sk, model = scene
    chi = np.array([pose(sk, s) for s in COLLIDING.values()])
    assert np.all(sk.within_limits(chi))
    w, worst = model.scores(sk.fk(chi)[0])
    # every one is rejected; the crossed forearms are the closest call (0.29 with every voxel of
    # the body counted instead of a 25 % sample), the others score 2-8x the threshold
    assert np.all(w > THRESHOLD), dict(zip(COLLIDING, np.round(w, 3)))
    assert np.median(w) > 2 * THRESHOLD
    names = [sk.segment_names[i] for i in worst]
    # the arm through the torso is found by a limb cylinder that fills with torso points
    assert names[0] in ("left_upper_arm", "left_forearm", "left_hand")
    assert "thigh" in names[-1] or "shank" in names[-1]


def test_arm_swung_into_the_body(scene):
    sk, model = scene
    # the left arm swung in from its 40° rest abduction: hanging (−30°, −45°) is fine, past
    # vertical (−60° … −90°) the forearm and hand go into the pelvis and thigh
    angles = [-30, -45, -60, -75, -90]
    chi = np.array([pose(sk, dict(left_shoulder_ry=a)) for a in angles])
    w, _ = model.scores(sk.fk(chi)[0])
    np.testing.assert_array_equal(w[:2], 0.0)
    assert np.all(w[2:] > 1.5 * THRESHOLD), w


def test_input_errors(scene):
    sk, model = scene
    with pytest.raises(HullcapError, match="shape"):
        model.scores(np.zeros((2, 14, 4, 4)))
    with pytest.raises(HullcapError, match="labels"):
        SelfIntersection(sk, np.zeros((5, 3)), np.array([0, 1, 2, 3, 99]))
    with pytest.raises(HullcapError, match="points"):
        SelfIntersection(sk, np.zeros((0, 3)), np.zeros(0, int))
