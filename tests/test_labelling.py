"""Voxel labelling and the extremity repair (paper section 2.2), measured against ground truth.

Ground truth for hull voxels: the voxels inside the ground-truth mesh, each labelled by the
nearest ground-truth vertex's label (the rig's skin-weight parts).
"""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.labelling import label_accuracy, label_order, label_runs, label_voxels, repair_extremities
from hullcap.mesh.surface import voxelize_mesh
from hullcap.skeleton_spec import segment_names

S = segment_names()
CHAIN_SEGMENTS = [S.index(n) for n in S if n.endswith(("hand", "foot", "forearm", "shank")) or n == "head"]


def _voxels_inside(vertices, faces, voxel_size=0.01):
    occ, origin = voxelize_mesh(vertices, faces, voxel_size)
    return origin + (np.argwhere(occ) + 0.5) * voxel_size


def test_label_voxels_is_the_nearest_vertex():
    rng = np.random.default_rng(1)
    v = rng.uniform(-1, 1, (500, 3))
    lab = rng.integers(0, 15, 500)
    c = rng.uniform(-1.2, 1.2, (2000, 3))
    out, d = label_voxels(c, v, lab, return_distance=True)
    dist = np.linalg.norm(c[:, None] - v[None], axis=2)
    ref = lab[np.argmin(dist, axis=1)]
    assert out.dtype == np.int64 and out.shape == (2000,)
    np.testing.assert_array_equal(out, ref)
    np.testing.assert_allclose(d, dist.min(axis=1), atol=1e-6)
    assert label_voxels(np.zeros((0, 3)), v, lab).shape == (0,)
    with pytest.raises(HullcapError, match="vertex labels"):
        label_voxels(c, v, lab[:10])
    with pytest.raises(HullcapError, match="no vertices"):
        label_voxels(c, np.zeros((0, 3)), np.zeros(0, int))


@pytest.fixture(scope="module")
def body_voxels():
    body = load_body()
    c = _voxels_inside(body.vertices, body.faces)
    return body, c, label_voxels(c, body.vertices, body.labels)


def test_repair_undoes_a_hand_spilling_into_the_forearm(body_voxels):
    """Fig. 1(b) of the paper: the hand label runs 10 cm up the forearm (and the foot's up the
    shank, the head's into the chest): the repair puts the boundaries back at the joints."""
    body, c, truth = body_voxels
    P = dict(zip(body.point_names, body.points()))
    bad = truth.copy()
    for side in ("left", "right"):
        for leaf, parent, joint, prox in (("hand", "forearm", "wrist", "elbow"), ("foot", "shank", "ankle", "knee")):
            j, p = P[f"{side}_{joint}"], P[f"{side}_{prox}"]
            axis = (j - p) / np.linalg.norm(j - p)
            h = (c - j) @ axis
            spill = (truth == S.index(f"{side}_{parent}")) & (h > -0.10)
            bad[spill] = S.index(f"{side}_{leaf}")
    chest = (truth == S.index("upper_torso")) & (c[:, 2] > P["neck"][2] - 0.04) & \
        (np.linalg.norm(c[:, :2] - P["neck"][:2], axis=1) < 0.08)
    bad[chest] = S.index("head")
    before = label_accuracy(bad, truth)
    fixed, info = repair_extremities(c, bad, body.points(), return_info=True)
    after = label_accuracy(fixed, truth)
    # measured: overall 0.977 -> 0.985; hands, forearms, feet, shanks, head 0.907 -> 0.962 (the
    # forearms and shanks 0.71 / 0.87 -> 0.94 / 1.00); what stays is the planes' disagreement
    # with the rig's skin-weight boundaries (head 0.94, feet 0.93)
    assert before["overall"] < 0.98
    assert after["overall"] > 0.982
    assert np.nanmean(after["per_segment"][CHAIN_SEGMENTS]) > np.nanmean(before["per_segment"][CHAIN_SEGMENTS]) + 0.04
    assert info["changed"] > 0
    # voxels of segments outside every chain (torso below the neck, thighs, upper arms) are
    # never given a chain label they did not have
    outside = ~np.isin(bad, CHAIN_SEGMENTS + [S.index(n) for n in ("left_upper_arm", "right_upper_arm",
                                                                    "left_thigh", "right_thigh", "upper_torso")])
    np.testing.assert_array_equal(fixed[outside], bad[outside])


def test_repair_by_volume_locates_the_wrist(body_voxels):
    """With the expected voxel counts, a wrist point placed 5 cm too far down the arm is moved
    back: the hand gets its volume, not the plane's."""
    body, c, truth = body_voxels
    pts = body.points().copy()
    names = body.point_names
    counts = np.bincount(truth, minlength=len(S))
    for side in ("left", "right"):
        w, e = names.index(f"{side}_wrist"), names.index(f"{side}_elbow")
        pts[w] += 0.05 * (pts[w] - pts[e]) / np.linalg.norm(pts[w] - pts[e])
    plain = label_accuracy(repair_extremities(c, truth, pts), truth)
    vol, info = repair_extremities(c, truth, pts, expected_counts=counts, return_info=True)
    by_vol = label_accuracy(vol, truth)
    hands = [S.index("left_hand"), S.index("right_hand")]
    # measured: hands 0.62 (plane at the wrong wrist) -> 0.97 (joint located by volume, moved 3.9 cm)
    assert np.mean(by_vol["per_segment"][hands]) > np.mean(plain["per_segment"][hands]) + 0.25
    assert info["shift"]["left_hand"] < -0.02 and info["shift"]["right_hand"] < -0.02


def test_repair_rejects_bad_input(body_voxels):
    body, c, truth = body_voxels
    with pytest.raises(HullcapError, match="labels for"):
        repair_extremities(c, truth[:5], body.points())
    with pytest.raises(HullcapError, match="levels"):
        repair_extremities(c, truth, body.points(), levels=3)
    with pytest.raises(HullcapError, match="expected_counts"):
        repair_extremities(c, truth, body.points(), expected_counts=np.ones(3))


@pytest.fixture(scope="module")
def walk(tmp_path_factory, shared_data):
    """A synthetic walk (8 frames at 30 fps, ring8, 1 cm), the hull of its last frame and the
    ground-truth labels of the hull voxels inside the true body."""
    from hullcap.carve import carve
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    out = tmp_path_factory.mktemp("walk") / "take"
    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", out, frames=(1, 33))
    take = open_take(out)
    _, joints = take.groundtruth_joints()
    with np.load(out / "groundtruth" / "meshes.npz") as z:
        verts, faces, labels = z["vertices"].astype(np.float64), z["faces"], z["labels"].astype(np.int64)
    t = take.frames[-1]
    hull = carve(take.cameras, take.masks(t))
    lo = hull.ijk.min(0) - 3
    occ, _ = voxelize_mesh(verts[t], faces, hull.grid.voxel_size,
                           origin=hull.grid.origin + lo * hull.grid.voxel_size, shape=hull.ijk.max(0) + 4 - lo)
    inside = occ[tuple((hull.ijk - lo).T)]
    truth = label_voxels(hull.centers[inside], verts[t], labels)
    return {"t": t, "hull": hull, "inside": inside, "truth": truth, "verts": verts, "labels": labels,
            "joints": joints}


def _acc(walk, lab):
    a = label_accuracy(lab[walk["inside"]], walk["truth"])
    return a["overall"], float(np.nanmean(a["per_segment"][CHAIN_SEGMENTS]))


@pytest.mark.parametrize("case", ["lagged_surface", "noisy_surface"])
def test_repair_on_a_tracked_frame(walk, case):
    """Labels of frame t from a surface that is off: the true body two frames earlier (motion
    error), or the true body with 3 cm vertex noise (a noisy deformed surface); the skeleton of
    frame t. Measured (overall / hands, forearms, feet, shanks, head):
    lagged 0.852 / 0.619 -> 0.876 / 0.706; noisy 0.819 / 0.890 -> 0.837 / 0.947."""
    t = walk["t"]
    c = walk["hull"].centers
    if case == "lagged_surface":
        surf = walk["verts"][t - 2]
    else:
        surf = walk["verts"][t] + np.random.default_rng(0).normal(0.0, 0.03, walk["verts"][t].shape)
    before = label_voxels(c, surf, walk["labels"])
    after = repair_extremities(c, before, walk["joints"][t])
    (o0, e0), (o1, e1) = _acc(walk, before), _acc(walk, after)
    assert o1 > o0 + 0.012
    assert e1 > e0 + 0.04


def test_repair_costs_little_on_exact_labels(walk):
    """On exact labels the planes disagree a little with the rig's skin-weight boundaries:
    measured 1.000 -> 0.986 overall."""
    t = walk["t"]
    c = walk["hull"].centers
    exact = label_voxels(c, walk["verts"][t], walk["labels"])
    o, _ = _acc(walk, repair_extremities(c, exact, walk["joints"][t]))
    assert o > 0.975


def test_label_order_is_numpys_stable_order():
    rng = np.random.default_rng(4)
    for labels in (rng.integers(0, 15, 5000), rng.integers(0, 15, 5000).astype(np.uint8),
                   rng.integers(0, 70000, 3000), np.zeros(0, np.int64), np.array([3, 1, 3, 0, 1])):
        got = label_order(labels)
        assert got.dtype == np.int64
        assert np.array_equal(got, np.argsort(labels, kind="stable"))


def test_label_runs_give_each_labels_indices():
    """Each label's run of the stable order holds exactly its indices, in input order; labels
    past the count fall outside every run, absent labels get empty runs."""
    rng = np.random.default_rng(2)
    lab = rng.integers(0, 7, 5000)
    lab[::97] = 9
    order, start = label_runs(lab, 8)
    assert start.shape == (9,) and start[0] == 0
    for s in range(8):
        np.testing.assert_array_equal(order[start[s]:start[s + 1]], np.flatnonzero(lab == s))
    assert start[-1] == np.count_nonzero(lab < 8)
