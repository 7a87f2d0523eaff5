"""The articulated skeleton: spec, rest configuration, product-of-exponentials FK, fitting."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.linalg import expm

from hullcap.errors import HullcapError
from hullcap.skeleton import Skeleton
from hullcap.skeleton.geometry import tait_bryan
from hullcap.skeleton_spec import load_spec

# A simple standing human (metres, x subject's right, y forward, z up): pelvis at 1 m, arms
# hanging slightly forward of the shoulders, straight legs, feet pointing forward.
STANDING = {
    "pelvis": (0.0, 0.0, 1.00), "waist": (0.0, 0.01, 1.12), "neck": (0.0, 0.0, 1.50),
    "head_top": (0.0, 0.01, 1.74),
    "right_shoulder": (0.19, 0.0, 1.45), "right_elbow": (0.23, -0.01, 1.17),
    "right_wrist": (0.25, 0.02, 0.92), "right_hand_end": (0.26, 0.03, 0.74),
    "left_shoulder": (-0.19, 0.0, 1.45), "left_elbow": (-0.23, -0.01, 1.17),
    "left_wrist": (-0.25, 0.02, 0.92), "left_hand_end": (-0.26, 0.03, 0.74),
    "right_hip": (0.09, 0.0, 0.95), "right_knee": (0.09, 0.0, 0.52),
    "right_ankle": (0.09, 0.0, 0.09), "right_toe_end": (0.10, 0.17, 0.02),
    "left_hip": (-0.09, 0.0, 0.95), "left_knee": (-0.09, 0.0, 0.52),
    "left_ankle": (-0.09, 0.0, 0.09), "left_toe_end": (-0.10, 0.17, 0.02),
}


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def rodrigues(w: np.ndarray, th: float) -> np.ndarray:
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def standing_points(yaw_deg: float = 0.0, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(20, 3) spec-ordered points of the standing human, turned about z and moved."""
    names = load_spec()["points"]
    P = np.array([STANDING[n] for n in names])
    return P @ rot_z(yaw_deg).T + np.asarray(offset)


@pytest.fixture(scope="module")
def sk() -> Skeleton:
    # turned and moved so that nothing relies on the body frame being the world frame
    return Skeleton.from_points(standing_points(30.0, (0.4, -0.2, 0.0)))


@pytest.fixture(scope="module")
def body_sk() -> Skeleton:
    from hullcap.body import load_body

    return Skeleton.from_points(load_body().points())


def random_chi(sk: Skeleton, rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    """In-limit poses over the whole range (wide limits cut to ±180°), translation ~ 1 m."""
    shape = (sk.n_dofs,) if n is None else (n, sk.n_dofs)
    c = rng.uniform(np.maximum(sk.lower, -np.pi), np.minimum(sk.upper, np.pi), shape)
    c[..., :3] = rng.normal(0.0, 1.0, c[..., :3].shape)
    return c


# ---------------------------------------------------------------------------- spec and layout
def test_spec_layout(sk):
    assert sk.n_dofs == 42 and len(sk.dof_names) == 42 and len(set(sk.dof_names)) == 42
    assert sk.dof_names[:6] == ["tx", "ty", "tz", "pelvis_rz", "pelvis_ry", "pelvis_rx"]
    assert "left_knee_rx" in sk.dof_names and "right_wrist_rz" in sk.dof_names
    assert len(sk.segment_names) == 15 and len(sk.point_names) == 20
    assert sk.parents[sk.root] == -1 and sk.segment_names[sk.root] == "lower_torso"
    counts = {sk.segment_names[s]: len(sk.segment_dofs(s)) for s in range(15)}
    assert counts["lower_torso"] == 6
    for name in ("upper_torso", "head", "left_upper_arm", "right_forearm", "left_thigh"):
        assert counts[name] == 3, name
    for name in ("left_hand", "right_shank", "left_foot"):
        assert counts[name] == 2, name
    assert np.all(np.isinf(sk.lower[:3])) and np.all(np.isinf(sk.upper[:3]))
    assert np.all(sk.lower[3:] < sk.upper[3:]) and np.all(np.isfinite(sk.lower[3:]))
    # a topological order and unit world axes
    pos = {s: i for i, s in enumerate(sk.order)}
    assert all(pos[sk.parents[s]] < pos[s] for s in range(15) if sk.parents[s] >= 0)
    np.testing.assert_allclose(np.linalg.norm(sk.axes[3:], axis=1), 1.0, atol=1e-12)


def test_body_frame_and_axes_follow_the_rest_points(sk):
    R = rot_z(30.0)
    np.testing.assert_allclose(sk.R_body, R, atol=1e-12)
    np.testing.assert_allclose(sk.axes[sk.dof_names.index("pelvis_rz")], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(sk.axes[sk.dof_names.index("left_knee_rx")], R[:, 0], atol=1e-12)


def test_from_points_accepts_a_mapping_and_rejects_bad_points():
    a = Skeleton.from_points(STANDING)
    np.testing.assert_array_equal(a.rest_points, standing_points())
    bad = standing_points()
    with pytest.raises(HullcapError, match="shape"):
        Skeleton.from_points(bad[:19])
    nan = bad.copy()
    nan[4, 1] = np.nan
    with pytest.raises(HullcapError, match="left_elbow"):
        Skeleton.from_points(nan)
    flat = bad.copy()
    flat[2] = flat[0]  # neck on the pelvis: no up direction
    with pytest.raises(HullcapError, match="pelvis and neck"):
        Skeleton.from_points(flat)
    missing = dict(STANDING)
    del missing["head_top"]
    with pytest.raises(HullcapError, match="head_top"):
        Skeleton.from_points(missing)


def test_bad_spec_files_name_the_file(tmp_path):
    spec = load_spec()
    spec["segments"][4]["parent"] = "nobody"
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(spec))
    with pytest.raises(HullcapError, match="bad.json.*nobody"):
        Skeleton.from_points(standing_points(), spec=p)
    spec = load_spec()
    spec["dofs"]["left_knee"][1]["limits"] = [10, -10]
    p.write_text(json.dumps(spec))
    with pytest.raises(HullcapError, match="left_knee"):
        load_spec(p)
    spec = load_spec()
    spec["dofs"]["right_elbow"][2]["neutral"] = "up"
    p.write_text(json.dumps(spec))
    with pytest.raises(HullcapError, match="bad.json.*right_elbow.*neutral"):
        load_spec(p)
    spec = load_spec()
    spec["dofs"]["left_knee"][1]["neutral"] = "down"  # the knee has no y DOF to hang with
    p.write_text(json.dumps(spec))
    with pytest.raises(HullcapError, match="bad.json.*left_knee.*down"):
        load_spec(p)
    p.write_text("{not json")
    with pytest.raises(HullcapError, match="bad.json"):
        load_spec(p)


def test_segment_points_rest(sk):
    sp = {s.name: s for s in sk.segment_points_rest()}
    assert len(sp) == 15
    names = sk.point_names
    lt = sp["lower_torso"]
    assert names[lt.proximal_index] == "pelvis"
    assert sorted(names[i] for i in lt.distal_index) == ["left_hip", "right_hip", "waist"]
    assert sorted(names[i] for i in sp["upper_torso"].distal_index) == [
        "left_shoulder", "neck", "right_shoulder"]
    assert [names[i] for i in sp["left_forearm"].distal_index] == ["left_wrist"]
    assert [names[i] for i in sp["right_foot"].distal_index] == ["right_toe_end"]
    assert [names[i] for i in sp["head"].distal_index] == ["head_top"]
    np.testing.assert_array_equal(sp["left_shank"].proximal, sk.rest_points[names.index("left_knee")])
    np.testing.assert_array_equal(sp["left_shank"].distal[0], sk.rest_points[names.index("left_ankle")])


# ---------------------------------------------------------------------------- forward kinematics
@pytest.mark.parametrize("which", ["sk", "body_sk"])
def test_zero_pose_is_the_rest_configuration(which, request):
    s = request.getfixturevalue(which)
    for fk in (s.fk, s.fk_reference):
        T, P = fk(np.zeros(42))
        assert T.shape == (15, 4, 4) and P.shape == (20, 3)
        np.testing.assert_array_equal(P, s.rest_points)
        np.testing.assert_array_equal(T, np.broadcast_to(np.eye(4), (15, 4, 4)))


def test_global_translation_and_rotation_are_rigid(sk):
    chi = np.zeros(42)
    chi[:3] = [0.3, -1.2, 0.05]
    np.testing.assert_allclose(sk.points(chi), sk.rest_points + chi[:3], atol=1e-14)
    # global rotation = Rz Ry Rx of the body frame about the pelvis, then the translation
    chi[3:6] = np.deg2rad([200.0, -35.0, 60.0])
    Rb = sk.R_body
    Rl = rodrigues(np.array([0, 0, 1.0]), chi[3]) @ rodrigues(np.array([0, 1.0, 0]), chi[4]) \
        @ rodrigues(np.array([1.0, 0, 0]), chi[5])
    R = Rb @ Rl @ Rb.T
    J = sk.rest_points[sk.point_index["pelvis"]]
    expect = (sk.rest_points - J) @ R.T + J + chi[:3]
    T, P = sk.fk(chi)
    np.testing.assert_allclose(P, expect, atol=1e-12)
    for s in range(15):  # every segment moves with the same rigid transform
        np.testing.assert_allclose(T[s, :3, :3], R, atol=1e-12)


def test_single_dof_moves_only_its_subtree_about_its_axis(sk):
    rest = sk.rest_points
    sp = sk.segment_points_rest()
    for c in range(3, 42):
        s = sk.dof_segment[c]
        th = float(np.clip(0.7, sk.lower[c] + 0.05, sk.upper[c] - 0.05))
        if abs(th) < 0.1:
            th = float(sk.lower[c] + 0.6 * (sk.upper[c] - sk.lower[c]))
        chi = np.zeros(42)
        chi[c] = th
        P = sk.points(chi)
        moved = sk.ancestors[sk.point_segment][:, s].copy()
        if s != sk.root:
            moved[sk.segment_joint[s]] = False  # a joint's own rotation fixes it
        np.testing.assert_allclose(P[~moved], rest[~moved], atol=1e-14, rtol=0, err_msg=sk.dof_names[c])
        J = sk.joint_centres[s]
        R = rodrigues(sk.axes[c], th)
        np.testing.assert_allclose(P[moved], (rest[moved] - J) @ R.T + J, atol=1e-12,
                                   err_msg=sk.dof_names[c])
        # points off the axis really move (those on it, like the neck under pelvis_rz, can't)
        off = np.linalg.norm(np.cross(rest[moved] - J, sk.axes[c]), axis=1) > 0.01
        assert np.all(np.linalg.norm(P[moved][off] - rest[moved][off], axis=1) > 1e-3)
        for seg in sp:  # bone lengths
            L0 = np.linalg.norm(seg.distal - seg.proximal, axis=1)
            L1 = np.linalg.norm(P[seg.distal_index] - P[seg.proximal_index], axis=1)
            np.testing.assert_allclose(L1, L0, atol=1e-12)


def test_knee_flexion_of_90_degrees_puts_the_ankle_behind_the_knee(sk):
    """Straight leg; knee flexion (negative rx about the subject's right) by 90°: the shank
    points straight backward in the body frame, the foot (rigid on it) points down."""
    names = sk.point_index
    knee, ankle, toe = (sk.rest_points[names[n]] for n in ("left_knee", "left_ankle", "left_toe_end"))
    chi = np.zeros(42)
    chi[sk.dof_names.index("left_knee_rx")] = -np.pi / 2
    P = sk.points(chi)
    back, down = -sk.R_body[:, 1], -sk.R_body[:, 2]
    L = np.linalg.norm(ankle - knee)
    np.testing.assert_allclose(P[names["left_ankle"]], knee + L * back, atol=1e-12)
    # the toe: forward (0.17) and down (0.07) of the ankle turn into down and backward
    d = sk.R_body.T @ (toe - ankle)
    np.testing.assert_allclose(P[names["left_toe_end"]],
                               knee + L * back + d[1] * down + (-d[2]) * back + d[0] * sk.R_body[:, 0],
                               atol=1e-12)
    # everything else stays
    other = [i for i, n in enumerate(sk.point_names) if n not in ("left_ankle", "left_toe_end")]
    np.testing.assert_array_equal(P[other], sk.rest_points[other])


def test_limits_are_anatomical_whatever_the_rest_pose(sk):
    """A rest pose that already bends knees, elbows and hips (a first frame in a crouch or a
    lunge, a run's arms): the DOFs with a "neutral" in the spec keep anatomical limits (0: a
    straight knee or elbow, a hanging thigh), so the limbs can be straightened from there (the
    limits shift by the rest angle), and a fit of the straight pose's points from the bent rest
    is exact. The other DOFs keep the spec's limits, relative to the rest."""
    chi = np.zeros(42)
    bends = {"right_knee_rx": -66.0, "left_knee_rx": -30.0, "right_elbow_rx": 110.0, "left_elbow_rx": 45.0,
             "right_hip_rx": 113.0, "left_hip_rx": -20.0, "left_hip_ry": 25.0}
    for name, v in bends.items():
        chi[sk.dof_names.index(name)] = np.deg2rad(v)
    bent = Skeleton.from_points(sk.points(chi))
    spec = load_spec()["dofs"]
    lim = {f"{j}_r{'xyz'[int(np.argmax(np.abs(d['axis'])))]}": (np.deg2rad(d["limits"]), d.get("neutral"))
           for j, ds in spec.items() for d in ds}
    for c in range(6, 42):
        (lo, hi), neutral = lim[sk.dof_names[c]]
        for k in (sk, bent):
            np.testing.assert_allclose([k.lower[c], k.upper[c]], [lo - k.rest_angle[c], hi - k.rest_angle[c]],
                                       atol=1e-12)
            if neutral is None:
                assert k.rest_angle[c] == 0.0
    # the standing human's legs are straight and hang: the rest angles are the ones added
    for name, v in bends.items():
        c = sk.dof_names.index(name)
        if "elbow" not in name:
            assert abs(sk.rest_angle[c]) < 1e-9
            # the hips' angles exactly (the thigh flexed by 113° not read as 67° and abducted by
            # 180°); about the body's axes the left knee's 30° is seen 0.9° larger through the
            # hip's abduction, which tilts the leg's plane
            np.testing.assert_allclose(np.rad2deg(bent.rest_angle[c]), v, atol=1.0 if name == "left_knee_rx" else 1e-9)
        else:  # its elbows bend 9.5° sideways (the whole angle, signed as flexion), the added
            # flexion forward: together more than the one, less than the sum
            assert 0.0 < sk.rest_angle[c] < np.deg2rad(10.0)
            assert np.deg2rad(v) < bent.rest_angle[c] < np.deg2rad(v) + sk.rest_angle[c]
    # straightening every bent limb is inside the bent skeleton's limits, and found by a fit
    assert bent.within_limits(-chi)
    fit = bent.fit_points(sk.rest_points, np.arange(len(sk.point_names)))
    np.testing.assert_allclose(bent.points(fit), sk.rest_points, atol=1e-4)
    # with limits relative to the rest alone the straight knee was out of reach
    assert lim["right_knee_rx"][0][1] < np.deg2rad(66.0)


@pytest.mark.parametrize("which", ["sk", "body_sk"])
def test_limit_signs_are_anatomical(which, request):
    """Within the limits, the large side of each flexion range bends the way a body bends."""
    s = request.getfixturevalue(which)
    fwd, up = s.R_body[:, 1], s.R_body[:, 2]
    cases = [  # dof, moved point, relative to, expected direction, use the upper (True) limit
        ("left_knee_rx", "left_ankle", "left_knee", -fwd, False),
        ("right_hip_rx", "right_knee", "right_hip", fwd, True),
        ("left_elbow_rx", "left_wrist", "left_elbow", up, True),
        ("waist_rx", "neck", "waist", fwd, False),
        ("neck_rx", "head_top", "neck", fwd, False),
        ("right_ankle_rx", "right_toe_end", "right_ankle", up, True),
    ]
    for dof, moved, ref, direction, use_upper in cases:
        c = s.dof_names.index(dof)
        assert (s.upper[c] > -s.lower[c]) == use_upper, dof
        chi = np.zeros(42)
        chi[c] = 0.5 * (s.upper[c] if use_upper else s.lower[c])
        P = s.points(chi)
        i, j = s.point_index[moved], s.point_index[ref]
        assert (P[i] - P[j]) @ direction > (s.rest_points[i] - s.rest_points[j]) @ direction + 0.02, dof


def naive_fk(sk: Skeleton, chi: np.ndarray) -> np.ndarray:
    """Eqs. 2-3 literally, one pose: 4x4 twist exponentials (scipy expm), chained from the root."""
    T = [None] * 15
    for s in sk.order:
        M = np.eye(4)
        for c in range(3, 42):
            if sk.dof_segment[c] != s:
                continue
            w, q = sk.axes[c], sk.joint_centres[s]
            xi = np.zeros((4, 4))
            xi[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
            xi[:3, 3] = -np.cross(w, q)
            M = M @ expm(xi * chi[c])
        if sk.parents[s] < 0:
            G = np.eye(4)
            G[:3, 3] = chi[:3]
            T[s] = G @ M
        else:
            T[s] = T[sk.parents[s]] @ M
    T = np.array(T)
    R, t = T[sk.point_segment, :3, :3], T[sk.point_segment, :3, 3]
    return T, np.einsum("pij,pj->pi", R, sk.rest_points) + t


def test_fk_matches_a_naive_per_pose_reference(sk):
    rng = np.random.default_rng(3)
    chi = random_chi(sk, rng, 4)
    T, P = sk.fk(chi)
    for n in range(4):
        Tn, Pn = naive_fk(sk, chi[n])
        np.testing.assert_allclose(T[n], Tn, atol=1e-12)
        np.testing.assert_allclose(P[n], Pn, atol=1e-12)


def test_numba_fk_matches_numpy_and_batches(sk):
    rng = np.random.default_rng(4)
    chi = random_chi(sk, rng, 300)
    T, P = sk.fk(chi)
    Tn, Pn = sk.fk_reference(chi)
    assert T.shape == (300, 15, 4, 4) and P.shape == (300, 20, 3)
    np.testing.assert_allclose(T, Tn, atol=1e-12)
    np.testing.assert_allclose(P, Pn, atol=1e-12)
    for n in (0, 57, 299):
        Ts, Ps = sk.fk(chi[n])
        np.testing.assert_array_equal(Ts, T[n])
        np.testing.assert_array_equal(Ps, P[n])
    # transforms are rigid and points are the transforms applied to the rest points
    R = T[:, :, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    ps = sk.point_segment
    np.testing.assert_allclose(
        P, np.einsum("npij,pj->npi", R[:, ps], sk.rest_points) + T[:, ps][:, :, :3, 3], atol=1e-12)


def test_jacobian_matches_finite_differences(sk):
    rng = np.random.default_rng(5)
    chi = random_chi(sk, rng)
    P, J = sk.jacobian(chi)
    np.testing.assert_allclose(P, sk.points(chi), atol=1e-14)
    h = 1e-6
    E = np.eye(42) * h
    fd = (sk.points(chi + E) - sk.points(chi - E)) / (2 * h)  # (42, 20, 3)
    np.testing.assert_allclose(J, fd.transpose(1, 2, 0), atol=1e-8)


def test_clip_and_within_limits(sk):
    chi = np.zeros((2, 42))
    chi[0, sk.dof_names.index("left_knee_rx")] = 3.0  # knee bent the wrong way
    chi[1, 0] = 100.0  # translation is unbounded
    assert list(sk.within_limits(chi)) == [False, True]
    c = sk.clip(chi)
    assert sk.within_limits(c).all()
    assert c[0, sk.dof_names.index("left_knee_rx")] == sk.upper[sk.dof_names.index("left_knee_rx")]
    assert c[1, 0] == 100.0


def test_clip_kernel_matches_numpy(sk):
    """The compiled clip: the numpy reference's bits, for poses far outside the limits (full
    turns wrapped, several turns away, on the limits exactly), batched or not, and NaN kept."""
    rng = np.random.default_rng(3)
    X = rng.uniform(-4 * np.pi, 4 * np.pi, (500, 42))
    X[:50] = np.where(rng.random((50, 42)) < 0.5, sk.lower, sk.upper)
    X[50, 7] = np.nan
    got, ref = sk.clip(X), sk.clip_reference(X)
    assert np.array_equal(got, ref, equal_nan=True)
    assert np.array_equal(sk.clip(X[3]), ref[3]) and sk.clip(X[3]).shape == (42,)
    assert np.array_equal(sk.clip(X[:12].reshape(3, 4, 42)), ref[:12].reshape(3, 4, 42))
    with pytest.raises(ValueError):
        sk.clip(np.zeros(41))


def test_full_turn_dofs_wrap_instead_of_clipping(sk):
    c = sk.dof_names.index("right_shoulder_ry")
    assert sk.periodic[c] and sk.periodic[3] and not sk.periodic[sk.dof_names.index("left_knee_rx")]
    chi = np.zeros(42)
    chi[c] = np.deg2rad(190.0)
    w = sk.clip(chi)
    assert w[c] == pytest.approx(np.deg2rad(-170.0))
    np.testing.assert_allclose(sk.points(w), sk.points(chi), atol=1e-12)
    # a fit from just across the ±180° seam goes through it, not around the circle
    truth = np.zeros(42)
    truth[c] = np.deg2rad(-170.0)
    start = np.zeros(42)
    start[c] = np.deg2rad(175.0)
    got = sk.fit_points(sk.points(truth), chi0=start, robust=False)
    assert np.linalg.norm(sk.points(got) - sk.points(truth), axis=1).max() < 5e-4
    assert abs(got[c] - truth[c]) < np.deg2rad(5.0)  # the redundant arm DOFs share a little


def test_tait_bryan_decomposition_all_orders():
    rng = np.random.default_rng(6)
    E = np.eye(3)
    for seq in [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]:
        for _ in range(20):
            ang = rng.uniform(-np.pi, np.pi, 3)
            ang[1] = rng.uniform(-np.pi / 2, np.pi / 2)
            R = rodrigues(E[seq[0]], ang[0]) @ rodrigues(E[seq[1]], ang[1]) @ rodrigues(E[seq[2]], ang[2])
            got = tait_bryan(R, seq)
            R2 = rodrigues(E[seq[0]], got[0]) @ rodrigues(E[seq[1]], got[1]) @ rodrigues(E[seq[2]], got[2])
            np.testing.assert_allclose(R2, R, atol=1e-10)


# ---------------------------------------------------------------------------- fitting
@pytest.mark.parametrize("which", ["sk", "body_sk"])
def test_fit_points_recovers_random_poses_from_rest(which, request):
    s = request.getfixturevalue(which)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(12):
        truth = random_chi(s, rng)
        target = s.points(truth)
        chi, info = s.fit_points(target, return_info=True)
        assert s.within_limits(chi)
        err = np.linalg.norm(s.points(chi) - target, axis=1).max()
        worst = max(worst, err)
        assert info["max"] == pytest.approx(err, abs=1e-12)
    assert worst < 5e-4  # measured: ~1e-9 m


def test_fit_points_from_perturbed_starts(sk):
    rng = np.random.default_rng(8)
    for _ in range(10):
        truth = random_chi(sk, rng)
        target = sk.points(truth)
        near = sk.clip(truth + rng.normal(0, 0.1, 42))
        far = sk.clip(truth + rng.normal(0, 0.6, 42))
        quick = sk.fit_points(target, chi0=near, robust=False)
        robust = sk.fit_points(target, chi0=far)
        for chi in (quick, robust):
            assert sk.within_limits(chi)
            assert np.linalg.norm(sk.points(chi) - target, axis=1).max() < 5e-4


def test_fit_points_subsets_weights_and_limits(sk):
    rng = np.random.default_rng(9)
    truth = random_chi(sk, rng)
    target = sk.points(truth)
    # joints only (no end points), duplicated once, with a wild point weighted zero
    idx = np.arange(15)
    X = target[idx].copy()
    idx = np.concatenate([idx, [4, 7]])
    X = np.concatenate([X, [target[4], target[7] + [5.0, 0, 0]]])
    w = np.ones(len(idx))
    w[-1] = 0.0
    chi = sk.fit_points(X, idx, weights=w)
    assert np.linalg.norm(sk.points(chi)[:15] - target[:15], axis=1).max() < 5e-4
    # a knee that would have to bend the wrong way: the fit stays within the limits
    bad = np.zeros(42)
    bad[sk.dof_names.index("right_knee_rx")] = +np.deg2rad(60)
    chi = sk.fit_points(sk.points(bad))
    assert sk.within_limits(chi)
    assert chi[sk.dof_names.index("right_knee_rx")] <= sk.upper[sk.dof_names.index("right_knee_rx")]
    with pytest.raises(ValueError):
        sk.fit_points(X, idx[:-1])
    with pytest.raises(HullcapError):
        sk.fit_points(np.full((20, 3), np.nan))


def test_markers_fix_the_twists_that_joints_leave_free(body_sk):
    """Fitted to the joints a pose's segment transforms place, the twist of a segment about its
    bone is left free (no joint moves with it); with each segment's marker as well the fit
    gives back every transform."""
    from hullcap.track.icp import joint_targets

    s = body_sk
    S = len(s.segment_names)
    assert s.n_points_with_markers == len(s.point_names) + S
    # each marker is off its own bone by MARKER_OFFSET
    for k, sp in enumerate(s.segment_points_rest()):
        b = sp.distal.mean(axis=0) if len(sp.distal) else sp.proximal + s.R_body[:, 2]
        u = (b - sp.proximal) / np.linalg.norm(b - sp.proximal)
        v = s.marker_rest[k] - sp.proximal
        assert np.linalg.norm(v - (v @ u) * u) == pytest.approx(s.MARKER_OFFSET, abs=1e-9)
    rng = np.random.default_rng(12)
    worst_with, worst_without = 0.0, 0.0
    for _ in range(6):
        truth = s.clip(rng.normal(0.0, 0.35, s.n_dofs))
        T = s.fk(truth)[0]
        start = s.clip(truth + rng.normal(0.0, 0.3, s.n_dofs))
        X, idx = joint_targets(s, T, markers=True)
        assert np.sum(idx >= len(s.point_names)) == S
        chi = s.fit_points(X, idx, chi0=start, robust=False, max_iter=200)
        worst_with = max(worst_with, np.abs(s.fk(chi)[0] - T)[:, :3, :].max())
        X0, idx0 = joint_targets(s, T)
        chi0 = s.fit_points(X0, idx0, chi0=start, robust=False, max_iter=200)
        assert np.linalg.norm(s.points(chi0) - s.points(truth), axis=1).max() < 1e-3  # joints: fine
        worst_without = max(worst_without, np.abs(s.markers(s.fk(chi0)[0]) - s.markers(T)).max())
    assert worst_with < 1e-6  # every rotation and translation back
    assert worst_without > 0.01  # measured 3.5-8 cm per pose: twists left where the start had them
    # markers only in the quick path, named in the error
    with pytest.raises(ValueError, match="markers"):
        s.fit_points(X, idx, chi0=start)


def test_fit_points_inconsistent_targets_lm_matches_scipy(sk):
    """Noisy targets (as the tracker's articulated combination gives): the numba LM reaches
    the same least-squares optimum as scipy's trf, and stays near the truth."""
    rng = np.random.default_rng(10)
    truth = random_chi(sk, rng)
    target = sk.points(truth) + rng.normal(0, 0.01, (20, 3))
    chi, info = sk.fit_points(target, return_info=True)
    ref, info_ref = sk.fit_points(target, chi0=chi + rng.normal(0, 0.02, 42), robust=False,
                                  solver="scipy", return_info=True)
    assert info["rms"] == pytest.approx(info_ref["rms"], rel=1e-6)
    assert 0.005 < info["rms"] < 0.02
    assert np.linalg.norm(sk.points(chi) - sk.points(truth), axis=1).mean() < 0.02


def test_fit_points_without_torso_points(body_sk):
    """No pelvis, waist or hips: the global pose comes from the other points. Best effort (the
    torso's pose is then shared between the root, waist and hips): measured 94 of 100 moderate
    poses within 0.5 mm, the rest within 1 cm."""
    s = body_sk
    rng = np.random.default_rng(12)
    keep = [i for i, n in enumerate(s.point_names) if n not in ("pelvis", "waist", "left_hip", "right_hip")]
    errs = []
    for _ in range(8):
        truth = s.clip(rng.uniform(-0.6, 0.6, 42))
        truth[:3] = rng.normal(0, 1, 3)
        truth[3] = rng.uniform(-np.pi, np.pi)
        target = s.points(truth)
        chi = s.fit_points(target[keep], keep)
        errs.append(np.linalg.norm(s.points(chi)[keep] - target[keep], axis=1).max())
    assert np.median(errs) < 5e-4 and max(errs) < 0.02


def test_untwist_moves_the_elbows_twist_into_the_shoulders(body_sk):
    """The rotation of a forearm about the upper arm's bone, carried by the elbow, goes to the
    shoulder: every named point and every segment transform but the upper arms' stay where they
    were, the elbow's twist about that bone is then zero, and a second call changes nothing."""
    from scipy.spatial.transform import Rotation

    from hullcap.rigid import wrap_angle
    from hullcap.skeleton import HINGE_SEGMENTS

    s = body_sk
    rng = np.random.default_rng(5)
    chi = s.clip(rng.normal(0.0, 0.4, (40, s.n_dofs)))
    out = s.untwist(chi)
    assert out.shape == chi.shape and s.within_limits(out).all()
    T0, P0 = s.fk(chi)
    T1, P1 = s.fk(out)
    assert np.abs(P1 - P0).max() < 1e-9
    upper = [s.segment_index[n] for n in ("left_upper_arm", "right_upper_arm")]
    others = [k for k in range(len(s.segment_names)) if k not in upper]
    assert np.abs(T1[:, others] - T0[:, others]).max() < 1e-9
    moved = 0
    for name in HINGE_SEGMENTS:
        k = s.segment_index[name]
        b = s.joint_centres[k] - s.joint_centres[s.parents[k]]
        b /= np.linalg.norm(b)
        R0, R1 = s.joint_rotations(chi, k), s.joint_rotations(out, k)

        def twist(R):  # the angle about b of R's quaternion (w, v): 2 atan2(v · b, w)
            q = np.array([Rotation.from_matrix(r).as_quat() for r in R])  # (x, y, z, w)
            return 2 * np.arctan2(q[:, :3] @ b, q[:, 3])

        changed = np.any(out[:, s.segment_dofs(k)] != chi[:, s.segment_dofs(k)], axis=1)
        assert changed.sum() > 10 and np.abs(wrap_angle(twist(R1)[changed])).max() < 1e-9
        moved += int((np.abs(wrap_angle(twist(R0))) > np.deg2rad(5)).sum())
    assert moved > 20  # the random poses did twist their elbows
    # most poses are untwisted (the rest would leave a limit: kept as they were)
    assert np.any(out != chi, axis=1).mean() > 0.5
    assert np.allclose(s.untwist(out), out, atol=1e-9)
    # one pose in, one pose out
    assert s.untwist(chi[0]).shape == (s.n_dofs,) and np.allclose(s.untwist(chi[0]), out[0])
