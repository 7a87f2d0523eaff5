"""The packaged MakeHuman body (mesh, rig, weights, labels, shapes, named points) and LBS."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap import skinning
from hullcap.body import Body, Rig, blender_bone_matrix, load_body, macro_target_weights
from hullcap.errors import HullcapError
from hullcap.skeleton_spec import load_spec
from hullcap.rigid import rigid_inverse
from hullcap.skinning import lbs, skinning_matrices

SHAPES = [
    {},
    {"height": 0.0},
    {"height": 1.0},
    {"weight": 1.0, "muscle": 0.0},
    {"gender": 1.0, "weight": 0.0, "muscle": 1.0},
    {"gender": 0.0, "weight": 0.8, "muscle": 0.3, "height": 0.3},
]


@pytest.fixture(scope="module")
def body() -> Body:
    return load_body()


def winding_numbers(verts: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalized winding number (Van Oosterom–Strackee solid angles) of each point: ~1 inside."""
    a, b, c = (verts[faces[:, k]][None] - points[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    dot = lambda x, y: np.einsum("pfi,pfi->pf", x, y)  # noqa: E731
    den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb
    return np.arctan2(det, den).sum(1) / (2 * np.pi)


CREASES = {f"{side}_{joint}": f"{cap}{bone}" for side, cap in (("left", "Left"), ("right", "Right"))
           for joint, bone in (("knee", "Leg"), ("elbow", "ForeArm"), ("ankle", "Foot"), ("wrist", "Hand"), ("shoulder", "Arm"))}


def crease_offsets(b: Body) -> dict[str, np.ndarray]:
    """Joint minus the centroid of its skin crease (weights down * (1 - down), down = the
    weight of the joint's child subtree), for the limb joints of ``CREASES``."""
    out = {}
    for point, bone in CREASES.items():
        sub = {b.rig.index(bone)}
        for j, p in enumerate(b.rig.parents):
            if p in sub:
                sub.add(j)
        down = b.weights[:, sorted(sub)].sum(1)
        w = down * (1 - down)
        m = w >= 0.05
        out[point] = b.point(point) - (w[m, None] * b.vertices[m]).sum(0) / w[m].sum()
    return out


def signed_volume(verts: np.ndarray, faces: np.ndarray) -> float:
    v = verts[faces]
    return float(np.einsum("fi,fi->f", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)


def rot(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def rigid(r: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = t
    return m


# ---------------------------------------------------------------- mesh


def test_mesh_is_a_closed_outward_surface(body):
    assert body.vertices.shape == (13380, 3) and body.vertices.dtype == np.float64
    assert body.faces.dtype == np.int32 and body.faces.shape == (26756, 3)
    edges = np.sort(body.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all(), f"{(counts == 1).sum()} boundary edges, {(counts > 2).sum()} non-manifold"
    # consistent winding: every directed edge appears once
    directed = body.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    assert len(np.unique(directed, axis=0)) == len(directed)
    assert len(np.unique(body.faces)) == len(body.vertices)
    euler = len(body.vertices) - len(counts) + len(body.faces)
    assert euler == 2  # a topological sphere: the MakeHuman skin has no eye/mouth holes
    vol = signed_volume(body.vertices, body.faces)
    assert 0.050 < vol < 0.060  # m^3, positive: outward normals; ~55 kg at water density


def test_default_size_frame_and_facing(body):
    assert 1.60 < body.height < 1.75
    assert body.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    pelvis = body.point("pelvis")
    assert np.allclose(pelvis[:2], 0.0, atol=1e-12) and 0.8 < pelvis[2] < 1.0
    head = body.vertices[body.labels == body.segment_names.index("head")]
    nose = head[head[:, 1].argmax()]
    assert nose[1] > pelvis[1] + 0.08 and nose[2] > 1.4  # the face looks along +y
    for side, sign in (("left", -1), ("right", 1)):  # x is the subject's right
        assert sign * body.point(f"{side}_wrist")[0] > 0.3
        assert sign * body.point(f"{side}_hip")[0] > 0.05
        seg = body.vertices[body.labels == body.segment_names.index(f"{side}_hand")]
        assert sign * seg[:, 0].min() > 0.3
        assert body.point(f"{side}_toe_end")[1] > body.point(f"{side}_ankle")[1] + 0.12
    # mirror symmetry of the base mesh about x = 0
    from pykdtree.kdtree import KDTree

    d, _ = KDTree(body.vertices).query(body.vertices * [-1, 1, 1])
    assert d.max() < 1e-6


def test_weights_and_labels(body):
    w = body.weights
    assert w.shape == (13380, 31) and w.dtype == np.float64
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    assert (w.max(1) > 0).all()
    assert set(body.segment_names) == {s["name"] for s in load_spec()["segments"]}
    counts = dict(zip(body.segment_names, np.bincount(body.labels, minlength=15)))
    assert all(c >= 200 for c in counts.values()), counts
    assert max(counts, key=counts.get) == "head"  # the face is densely modelled
    for part in ("upper_arm", "forearm", "hand", "thigh", "shank", "foot"):
        left, right = counts[f"left_{part}"], counts[f"right_{part}"]
        assert abs(left - right) <= 0.02 * left, part
    # labels are spatially sensible: hands below shoulders, feet at the floor
    z = {n: body.vertices[body.labels == i, 2].mean() for i, n in enumerate(body.segment_names)}
    assert z["head"] > z["upper_torso"] > z["lower_torso"] > z["left_thigh"] > z["left_shank"] > z["left_foot"]
    assert z["left_foot"] < 0.1 and z["head"] > 1.45
    # off the midline no vertex is pulled by bones of both sides (stray weights are cleaned)
    left = [j for j, n in enumerate(body.rig.names) if n.startswith(("Left", "LHip", "LThumb"))]
    right = [j for j, n in enumerate(body.rig.names) if n.startswith(("Right", "RHip", "RThumb"))]
    assert len(left) == len(right) == 12
    both = (w[:, left].sum(1) > 0) & (w[:, right].sum(1) > 0)
    assert np.abs(body.vertices[both, 0]).max() < 0.01
    # labels mirror between sides (MakeHuman's weights are slightly asymmetric: 12 vertices)
    from pykdtree.kdtree import KDTree

    _, mirror = KDTree(body.vertices).query(body.vertices * [-1, 1, 1])
    swap = [body.segment_names.index(n.replace("left", "@").replace("right", "left").replace("@", "right"))
            for n in body.segment_names]
    assert (np.asarray(swap)[body.labels[mirror]] != body.labels).sum() <= 20
    sw = body.segment_weights()
    np.testing.assert_allclose(sw.sum(1), 1.0, atol=1e-12)
    assert (sw.argmax(1) == body.labels).all()


# ---------------------------------------------------------------- rig and points


def test_rig_structure_and_rest_frames(body):
    rig = body.rig
    assert len(rig.names) == 31 and rig.names[0] == "Hips" and rig.parents[0] == -1
    assert all(0 <= p < j for j, p in enumerate(rig.parents[1:], start=1))
    assert rig.names[rig.parents[rig.index("LeftForeArm")]] == "LeftArm"
    with pytest.raises(HullcapError, match="Pinky"):
        rig.index("Pinky")
    frames = rig.rest_frames()
    r = frames[:, :3, :3]
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(frames[:, :3, 3], rig.heads)
    np.testing.assert_array_equal(frames[:, 3], np.broadcast_to([0, 0, 0, 1.0], (31, 4)))
    d = rig.tails - rig.heads
    np.testing.assert_allclose(r[:, :, 1], d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-12)
    # bones of one side mirror the other's (rolls are mirrored in the rig)
    lj, rj = rig.index("LeftForeArm"), rig.index("RightForeArm")
    m = np.diag([-1.0, 1, 1])
    np.testing.assert_allclose(rig.heads[rj], rig.heads[lj] * [-1, 1, 1], atol=1e-9)
    np.testing.assert_allclose(np.abs(m @ r[lj] @ m), np.abs(r[rj]), atol=1e-9)


def test_blender_roll_convention():
    # Blender: an upward bone with roll 0 has x = +x and z = -y (Blender axes); columns x, y, z
    np.testing.assert_allclose(blender_bone_matrix(np.array([0, 0, 2.0]), 0.0), [[1, 0, 0], [0, 0, -1], [0, 1, 0]], atol=1e-15)
    # roll turns x and z about y (the bone) by the right-hand rule
    m = blender_bone_matrix(np.array([0, 1.0, 0]), np.pi / 2)
    np.testing.assert_allclose(m, rot([0, 1, 0], np.pi / 2), atol=1e-15)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(500, 3))
    d[:20] = [0, -1, 0] + 1e-3 * rng.normal(size=(20, 3))  # Blender's special branch near -y
    d[20] = [0, -1, 0]
    m = blender_bone_matrix(d, rng.uniform(-np.pi, np.pi, 500))
    np.testing.assert_allclose(m @ np.swapaxes(m, 1, 2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # continuity across the special branch: close directions give close frames
    e = np.array([1e-4, -1.0, 0.0])
    a, b = blender_bone_matrix(np.stack([e, e + [0, 0, 1e-4]]), np.zeros(2))
    assert np.abs(a - b).max() < 2.0


def test_rig_points_land_where_they_should(body):
    spec = load_spec()
    assert body.point_names == spec["points"] and body.point_rest.shape == (20, 3)
    from pykdtree.kdtree import KDTree

    tree = KDTree(body.vertices)
    # head_top: within 1 cm of the crown's height (it is the centroid of MakeHuman's head-top cube)
    assert body.vertices[:, 2].max() - 0.012 < body.point("head_top")[2] <= body.vertices[:, 2].max()
    for side in ("left", "right"):
        wrist, end = body.point(f"{side}_wrist"), body.point(f"{side}_hand_end")
        hand = body.vertices[body.labels == body.segment_names.index(f"{side}_hand")]
        reach = np.linalg.norm(hand - wrist, axis=1).max()
        # the middle fingertip: as far from the wrist as the farthest hand vertex, on the skin
        assert abs(np.linalg.norm(end - wrist) - reach) < 0.005 and 0.15 < reach < 0.22
        foot = body.vertices[body.labels == body.segment_names.index(f"{side}_foot")]
        toe = body.point(f"{side}_toe_end")
        assert abs(toe[1] - foot[:, 1].max()) < 0.005 and toe[2] < 0.04
        d, _ = tree.query(np.stack([end, toe]))
        assert d.max() < 0.006
    # the 15 joints lie inside the skin
    w = winding_numbers(body.vertices, body.faces, body.point_rest[:15])
    assert (w > 0.99).all(), dict(zip(body.point_names, w.round(3)))


def test_points_follow_their_bones(body):
    rng = np.random.default_rng(7)
    g = rigid(rot(rng.normal(size=3), 1.1), [0.3, -0.2, 0.05])
    t = np.broadcast_to(g, (31, 4, 4))
    np.testing.assert_allclose(body.points(t), body.point_rest @ g[:3, :3].T + g[:3, 3], atol=1e-12)
    many = np.stack([np.broadcast_to(np.eye(4), (31, 4, 4)), t])
    p = body.points(many)
    assert p.shape == (2, 20, 3)
    np.testing.assert_allclose(p[0], body.point_rest, atol=1e-15)
    with pytest.raises(HullcapError):
        body.points(np.zeros((30, 4, 4)))


# ---------------------------------------------------------------- shapes


def test_macro_weights_follow_makehuman():
    w = macro_target_weights()
    assert w == {"universal-female-young-averagemuscle-averageweight": 0.5, "universal-male-young-averagemuscle-averageweight": 0.5}
    w = macro_target_weights(gender=0.3, muscle=0.8, weight=0.1, height=0.9)
    uni = {k: v for k, v in w.items() if k.startswith("universal")}
    assert sum(uni.values()) == pytest.approx(1.0)
    assert w["universal-male-young-maxmuscle-minweight"] == pytest.approx(0.3 * 0.6 * 0.8)
    assert w["universal-female-young-averagemuscle-averageweight"] == pytest.approx(0.7 * 0.4 * 0.2)
    assert w["female-young-maxmuscle-minweight-maxheight"] == pytest.approx(0.7 * 0.6 * 0.8 * 0.8)
    assert not any("minheight" in k for k in w)
    with pytest.raises(HullcapError, match="height"):
        load_body(height=1.2)


def test_sliders_reshape_and_joints_follow(body):
    taller = load_body(height=0.6)
    assert 0.10 < taller.height - body.height < 0.20  # MakeHuman's height target is steep
    assert 1.25 < load_body(height=0.0).height < 1.35 and 2.3 < load_body(height=1.0).height < 2.45
    thin, heavy = load_body(weight=0.0), load_body(weight=1.0)
    v0, v1 = signed_volume(thin.vertices, thin.faces), signed_volume(heavy.vertices, heavy.faces)
    assert v1 > 1.2 * v0
    # joints follow the skin: each limb joint keeps its offset from the skin crease where LBS
    # bends it (the knees' cube offsets are repaired at build time, the others are MakeHuman's)
    base = crease_offsets(body)
    for shape in SHAPES:
        b = load_body(**shape)
        assert b.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(b.point("pelvis")[:2], 0.0, atol=1e-12)
        moved = {k: float(np.linalg.norm(v - base[k])) for k, v in crease_offsets(b).items()}
        assert max(moved.values()) < 0.015, (shape, moved)
        w = winding_numbers(b.vertices, b.faces, b.point_rest[:15])
        assert (w > 0.99).all(), (shape, dict(zip(b.point_names, w.round(3))))
        np.testing.assert_allclose(b.weights.sum(1), 1.0, atol=1e-12)


def test_shapes_do_not_share_mutable_state():
    a = load_body()
    a.vertices += 1.0
    a.rig.heads += 1.0
    b = load_body()
    assert b.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    assert b.point("pelvis")[0] == pytest.approx(0.0, abs=1e-12)


def test_packaged_asset_matches_the_build_tool(shared_data, tmp_path):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / "build_body_asset.py"
    spec = importlib.util.spec_from_file_location("build_body_asset", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    built = mod.build(shared_data / "body" / "makehuman")
    packaged = np.load(Path(__file__).resolve().parents[1] / "src" / "hullcap" / "data" / "makehuman_body.npz")
    assert set(built) == set(packaged.files)
    for k, v in built.items():
        np.testing.assert_array_equal(packaged[k], v, err_msg=k)


# ---------------------------------------------------------------- skinning


def lbs_loop(vertices, weights, transforms):
    """Reference: one vertex, one bone at a time."""
    out = np.zeros((len(transforms), len(vertices), 3))
    for f, tf in enumerate(transforms):
        for i, v in enumerate(vertices):
            acc = np.zeros(3)
            for j in np.nonzero(weights[i])[0]:
                acc += weights[i, j] * (tf[j, :3, :3] @ v + tf[j, :3, 3])
            out[f, i] = acc
    return out


def random_transforms(rng, n_frames, n_bones):
    t = np.zeros((n_frames, n_bones, 4, 4))
    for f in range(n_frames):
        for j in range(n_bones):
            t[f, j] = rigid(rot(rng.normal(size=3), rng.uniform(0, np.pi)), rng.normal(size=3))
    return t


def test_lbs_matches_loop_reference(monkeypatch):
    rng = np.random.default_rng(11)
    v = rng.normal(size=(60, 3))
    w = rng.uniform(size=(60, 6)) * (rng.uniform(size=(60, 6)) < 0.5)
    w[:, 0] += 1e-3
    w /= w.sum(1, keepdims=True)
    t = random_transforms(rng, 5, 6)
    ref = lbs_loop(v, w, t)
    np.testing.assert_allclose(lbs(v, w, t), ref, atol=1e-12)
    np.testing.assert_allclose(lbs(v, w, t[2]), ref[2], atol=1e-12)
    from scipy import sparse

    np.testing.assert_allclose(lbs(v, sparse.csr_matrix(w), t), ref, atol=1e-12)
    monkeypatch.setattr(skinning, "_CHUNK_BYTES", 60 * 12 * 8 * 2)  # chunks of 2 frames
    np.testing.assert_allclose(lbs(v, w, t), ref, atol=1e-12)
    with pytest.raises(HullcapError):
        lbs(v, w[:, :5], t)


def test_lbs_identity_and_rigid_motion(body):
    eye = np.broadcast_to(np.eye(4), (31, 4, 4))
    np.testing.assert_allclose(lbs(body.vertices, body.weights, eye), body.vertices, atol=1e-13, rtol=0)
    rng = np.random.default_rng(5)
    gs = np.stack([rigid(rot(rng.normal(size=3), a), rng.normal(size=3)) for a in (0.3, 2.0, 3.1)])
    t = np.broadcast_to(gs[:, None], (3, 31, 4, 4))
    out = lbs(body.vertices, body.weights, t)
    expect = np.einsum("fij,vj->fvi", gs[:, :3, :3], body.vertices) + gs[:, None, :3, 3]
    np.testing.assert_allclose(out, expect, atol=1e-12)
    # rigid: pairwise distances preserved
    i = rng.integers(0, len(body.vertices), (200, 2))
    d0 = np.linalg.norm(body.vertices[i[:, 0]] - body.vertices[i[:, 1]], axis=1)
    d1 = np.linalg.norm(out[1, i[:, 0]] - out[1, i[:, 1]], axis=1)
    np.testing.assert_allclose(d1, d0, atol=1e-12)


def test_bending_the_left_elbow(body):
    """Rotating the left forearm subtree about the elbow moves the hand, not the rest."""
    rig = body.rig
    sub = [rig.index(n) for n in ("LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandFinger1", "LThumb")]
    elbow = body.point("left_elbow")
    r = rot([1.0, 0, 0], -1.0)
    g = rigid(r, elbow - r @ elbow)
    rest = rig.rest_frames()
    posed = rest.copy()
    posed[sub] = g @ rest[sub]
    t = skinning_matrices(rest, posed)
    np.testing.assert_allclose(t[sub], np.broadcast_to(g, (5, 4, 4)), atol=1e-12)
    others = np.setdiff1d(np.arange(31), sub)
    np.testing.assert_allclose(t[others], np.broadcast_to(np.eye(4), (26, 4, 4)), atol=1e-12)
    p = body.points(t)
    names = body.point_names
    moved = {names.index(n) for n in ("left_wrist", "left_hand_end")}
    for k in range(20):
        if k in moved:
            np.testing.assert_allclose(p[k], g[:3, :3] @ body.point_rest[k] + g[:3, 3], atol=1e-12)
        else:
            np.testing.assert_allclose(p[k], body.point_rest[k], atol=1e-12)
    v = lbs(body.vertices, body.weights, t)
    hand = body.labels == body.segment_names.index("left_hand")
    np.testing.assert_allclose(v[hand], body.vertices[hand] @ r.T + g[:3, 3], atol=2e-3)
    right = body.labels == body.segment_names.index("right_hand")
    np.testing.assert_allclose(v[right], body.vertices[right], atol=1e-12)


def test_skinning_matrices():
    rng = np.random.default_rng(2)
    rest = random_transforms(rng, 1, 4)[0]
    np.testing.assert_allclose(rigid_inverse(rest) @ rest, np.broadcast_to(np.eye(4), (4, 4, 4)), atol=1e-12)
    g = random_transforms(rng, 3, 4)
    np.testing.assert_allclose(skinning_matrices(rest, g @ rest), g, atol=1e-12)
    np.testing.assert_allclose(skinning_matrices(rest, rest), np.broadcast_to(np.eye(4), (4, 4, 4)), atol=1e-12)
    scaled = rest.copy()
    scaled[:, :3, :3] *= 2.0
    np.testing.assert_allclose(skinning_matrices(scaled, scaled), np.broadcast_to(np.eye(4), (4, 4, 4)), atol=1e-12)
    with pytest.raises(HullcapError):
        skinning_matrices(rest, g[:, :3])


def test_rig_validation():
    with pytest.raises(HullcapError):
        Rig(["a", "b"], np.array([1, -1]), np.zeros((2, 3)), np.ones((2, 3)))
    rig = Rig(["a"], np.array([-1]), np.zeros((1, 3)), np.array([[0, 0, 1.0]]))
    np.testing.assert_allclose(rig.rolls, [0.0])
    np.testing.assert_allclose(rig.lengths, [1.0])
