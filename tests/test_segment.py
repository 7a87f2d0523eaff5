"""15-part template segmentation measured against the MakeHuman rig's own part labels.

Two kinds of template: the body itself (closed skin, rig-weight labels, named points) voxelized
at 1 cm, and the visual hulls of the first frames of four synthetic takes (ring8, 1 cm: a walk,
a dance with crossed legs, a cartwheel's start, a breakdance move on the Neo skeleton). Each is
turned into a template by marching cubes, segmented with the true points, and every template
vertex is compared with the label of the nearest true body vertex, weighted by vertex area.
benchmarks/bench_segmentation.py measures the same over 87 takes.
"""

from __future__ import annotations

import numpy as np
import pytest
from pykdtree.kdtree import KDTree
from scipy.sparse.csgraph import connected_components

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.mesh import (
    edge_graph,
    is_closed_manifold,
    mesh_from_occupancy,
    segment_by_bones,
    segment_by_planes,
    segment_geometry,
    segment_template,
    vertex_areas,
    voxelize_mesh,
)
from hullcap.skeleton_spec import load_spec

VS = 0.01
SHORT = ["LT", "UT", "HD", "LUA", "LFA", "LH", "RUA", "RFA", "RH",
         "LTH", "LSH", "LF", "RTH", "RSH", "RF"]


def _rot(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _about(r, c):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = c - r @ c
    return m


def pose_body(body, spec, arm_raise_deg=0.0, elbow_deg=0.0, leg_spread_deg=0.0):
    """Body vertices (V, 3) and points (20, 3) with the arms raised sideways about the shoulders,
    the elbows bent and the legs spread about the hips: rigid per segment, blended with the
    rig's segment weights (linear blend skinning)."""
    names = body.segment_names
    pts = dict(zip(body.point_names, body.points()))
    T = np.tile(np.eye(4), (len(names), 1, 1))
    for side, sign in (("left", -1.0), ("right", 1.0)):
        rs = _about(_rot([0, 1, 0], -sign * np.radians(arm_raise_deg)), pts[f"{side}_shoulder"])
        elbow = (rs @ np.append(pts[f"{side}_elbow"], 1.0))[:3]
        re = _about(_rot([1, 0, 0], np.radians(elbow_deg)), elbow)
        T[names.index(f"{side}_upper_arm")] = rs
        T[names.index(f"{side}_forearm")] = re @ rs
        T[names.index(f"{side}_hand")] = re @ rs
        rh = _about(_rot([0, 1, 0], -sign * np.radians(leg_spread_deg)), pts[f"{side}_hip"])
        for seg in ("thigh", "shank", "foot"):
            T[names.index(f"{side}_{seg}")] = rh
    w = body.segment_weights()
    vh = np.c_[body.vertices, np.ones(len(body.vertices))]
    verts = np.einsum("vs,sij,vj->vi", w, T, vh)[:, :3]
    # a joint moves with its parent segment, an end with its own segment
    owner = {}
    for i, s in enumerate(spec["segments"]):
        owner[s["joint"]] = names.index(s["parent"]) if s["parent"] else i
        if "end" in s:
            owner[s["end"]] = i
    points = np.array([(T[owner[n]] @ np.append(pts[n], 1.0))[:3] for n in body.point_names])
    return verts, points


class Case:
    """A template built from a (posed) body, with ground-truth labels per template vertex."""

    def __init__(self, body, spec, **pose):
        bv, self.points = pose_body(body, spec, **pose)
        occ, origin = voxelize_mesh(bv, body.faces, VS)
        self.v, self.f = mesh_from_occupancy(occ, origin, VS, target_vertices=15000)
        _, nn = KDTree(bv).query(self.v, k=1)
        self.gt = body.labels[nn.astype(np.int64)]
        self.area = vertex_areas(self.v, self.f)
        self.spec = spec

    def confusion(self, lab):
        """(15, 15) fraction of the template's area with ground truth i and label j."""
        c = np.zeros((15, 15))
        np.add.at(c, (self.gt, lab), self.area)
        return c / c.sum()

    def accuracy(self, lab):
        return float(np.trace(self.confusion(lab)))


def _print_confusion(tag, c):
    print(f"\n{tag}: area accuracy {np.trace(c):.4f}")
    print("gt\\pred " + " ".join(f"{s:>5}" for s in SHORT))
    for i in range(15):
        print(f"{SHORT[i]:>7} " + " ".join(f"{100 * x:5.2f}" if x > 0 else "    ." for x in c[i]))


@pytest.fixture(scope="module")
def body():
    return load_body()


@pytest.fixture(scope="module")
def spec():
    return load_spec()


@pytest.fixture(scope="module")
def rest(body, spec):
    return Case(body, spec)


@pytest.fixture(scope="module")
def rest_labels(rest):
    return segment_template(rest.v, rest.f, rest.points, rest.spec, return_info=True)


@pytest.fixture(scope="module")
def rest_bones(rest):
    return segment_by_bones(rest.v, rest.f, rest.points, rest.spec, return_info=True)


def _adjacent(spec):
    """(15, 15) bool: a segment, its parent and its children."""
    names = [s["name"] for s in spec["segments"]]
    adjacent = np.eye(15, dtype=bool)
    for i, s in enumerate(spec["segments"]):
        if s["parent"]:
            p = names.index(s["parent"])
            adjacent[i, p] = adjacent[p, i] = True
    return adjacent


def test_template_is_a_closed_body(rest, body):
    assert is_closed_manifold(rest.f, rest.v)
    assert 13500 <= len(rest.v) <= 16500
    height = rest.v[:, 2].max() - rest.v[:, 2].min()
    assert abs(height - body.height) < 0.015


def test_geodesic_segmentation_matches_rig_labels(rest, rest_labels):
    lab, info = rest_labels
    assert lab.shape == (len(rest.v),) and lab.min() >= 0 and lab.max() < 15
    assert info["fallback"] == []
    c = rest.confusion(lab)
    _print_confusion("geodesic (rest pose)", c)
    assert np.trace(c) >= 0.93  # measured 0.946
    recall = np.diag(c) / c.sum(axis=1)
    assert recall.min() >= 0.82, dict(zip(SHORT, recall.round(3)))  # weakest: lower torso 0.86
    # every segment shares its area with its chain neighbours only (no far-away leaks)
    assert c[~_adjacent(rest.spec)].sum() < 0.002


def test_bones_segmentation_matches_rig_labels(rest, rest_bones):
    lab, info = rest_bones
    assert lab.dtype == np.int64 and lab.shape == (len(rest.v),)
    assert info["filled"] == []
    r = info["radius"]
    # hull-free body: radii (25th percentile of the mid-bone distances) of a 1.67 m body
    assert 0.03 < r["left_upper_arm"] < 0.06 and 0.05 < r["left_thigh"] < 0.09
    assert 0.08 < r["upper_torso"] < 0.15 and 0.012 < r["right_hand"] < 0.03  # flat: 2 cm
    c = rest.confusion(lab)
    _print_confusion("bones (rest pose)", c)
    assert np.trace(c) >= 0.945  # measured 0.952
    recall = np.diag(c) / c.sum(axis=1)
    assert recall.min() >= 0.87, dict(zip(SHORT, recall.round(3)))  # weakest: head 0.90
    assert c[~_adjacent(rest.spec)].sum() < 0.002


@pytest.mark.parametrize("method", ["geodesic", "bones"])
def test_segments_connected_and_non_empty(rest, rest_labels, rest_bones, method):
    lab = (rest_labels if method == "geodesic" else rest_bones)[0]
    g = edge_graph(rest.v, rest.f)
    for s in range(15):
        idx = np.flatnonzero(lab == s)
        assert len(idx) > 30
        n, _ = connected_components(g[idx][:, idx], directed=False)
        assert n == 1, f"{method}: segment {SHORT[s]} in {n} pieces"


def test_methods_compared_on_the_body(rest, rest_labels, rest_bones):
    geo = rest.accuracy(rest_labels[0])
    bones = rest.accuracy(rest_bones[0])
    planes = rest.accuracy(segment_by_planes(rest.v, rest.f, rest.points, rest.spec))
    literal = rest.accuracy(segment_template(rest.v, rest.f, rest.points, rest.spec,
                                             plane_blend=0.0, grow=1.0))
    plain = rest.accuracy(segment_by_bones(rest.v, rest.f, rest.points, rest.spec, adjust=None))
    print(f"\nrest pose area accuracy: bones {bones:.4f} (unadjusted planes {plain:.4f}), "
          f"geodesic {geo:.4f}, planes {planes:.4f}, paper-literal {literal:.4f}")
    assert planes >= 0.93  # measured 0.946
    assert bones > max(geo, planes) + 0.003  # measured +0.005
    assert geo > literal + 0.03  # measured 0.895
    assert plain >= 0.93  # measured 0.948: the boundary adjustments are worth more on hulls


def test_second_pose_arms_raised_elbows_bent(body, spec):
    case = Case(body, spec, arm_raise_deg=50.0, elbow_deg=50.0, leg_spread_deg=12.0)
    assert is_closed_manifold(case.f, case.v)
    lab = segment_template(case.v, case.f, case.points, spec)
    c = case.confusion(lab)
    _print_confusion("geodesic (arms raised 50°, elbows 50°, legs 12°)", c)
    bones = case.confusion(segment_by_bones(case.v, case.f, case.points, spec))
    _print_confusion("bones (same pose)", bones)
    planes = case.accuracy(segment_by_planes(case.v, case.f, case.points, spec))
    print(f"planes baseline {planes:.4f}")
    assert np.trace(c) >= 0.93  # measured 0.949
    assert np.trace(bones) >= 0.945  # measured 0.955
    assert np.trace(bones) > max(planes, np.trace(c))  # planes 0.949
    assert (np.diag(c) / c.sum(axis=1)).min() >= 0.82
    assert (np.diag(bones) / bones.sum(axis=1)).min() >= 0.88  # measured 0.93


def test_robust_to_joint_noise(rest):
    rng = np.random.default_rng(7)
    accs = {"geodesic": [], "bones": []}
    for _ in range(2):
        pts = rest.points + rng.normal(0.0, 0.01, rest.points.shape)
        for name, fn in (("geodesic", segment_template), ("bones", segment_by_bones)):
            lab = fn(rest.v, rest.f, pts, rest.spec)
            assert np.all(np.bincount(lab, minlength=15) > 0)
            accs[name].append(rest.accuracy(lab))
    assert min(accs["geodesic"]) >= 0.91  # measured 0.93-0.95 with 1 cm noise
    assert min(accs["bones"]) >= 0.925  # measured 0.94-0.955


@pytest.mark.parametrize("fn", [segment_template, segment_by_bones])
def test_every_segment_non_empty_with_a_bad_point(rest, fn):
    # a hand end far outside the surface: the start vertex is still found, nothing vanishes
    pts = rest.points.copy()
    names = rest.spec["points"]
    pts[names.index("left_hand_end")] += np.array([-0.3, 0.0, 0.0])
    pts[names.index("right_toe_end")] = pts[names.index("right_ankle")] + [0.0, 0.01, 0.0]
    lab = fn(rest.v, rest.f, pts, rest.spec)
    assert np.all(np.bincount(lab, minlength=15) > 0)


def test_an_empty_segment_is_filled_where_it_costs_least(rest):
    # the head's points moved 1 m away: no vertex prefers the head, the fill gives it a patch
    pts = rest.points.copy()
    names = rest.spec["points"]
    for n in ("neck", "head_top"):
        pts[names.index(n)] += np.array([0.0, 1.0, 0.0])
    lab, info = segment_by_bones(rest.v, rest.f, pts, rest.spec, return_info=True)
    assert info["filled"] == ["head"]
    counts = np.bincount(lab, minlength=15)
    assert counts.min() > 0 and counts[2] < 0.01 * len(lab)


def test_input_errors(rest):
    for fn in (segment_template, segment_by_bones):
        with pytest.raises(HullcapError, match="20, 3"):
            fn(rest.v, rest.f, rest.points[:10], rest.spec)
        with pytest.raises(HullcapError, match="faces"):
            fn(rest.v, rest.f + len(rest.v), rest.points, rest.spec)
    bad = rest.points.copy()
    bad[3] = np.nan
    with pytest.raises(HullcapError, match="non-finite"):
        segment_by_planes(rest.v, rest.f, bad, rest.spec)
    with pytest.raises(HullcapError, match="non-finite"):
        segment_by_bones(rest.v, rest.f, bad, rest.spec)


# ---------------------------------------------------------------------- geometry


def test_side_axis_comes_from_the_limb_roots(rest, spec):
    names = spec["points"]
    pts = rest.points.copy()
    # a long stride: the left leg 40 cm forward below the hip, the right 40 cm back
    for n, dy in (("left_knee", 0.2), ("left_ankle", 0.4), ("left_toe_end", 0.4),
                  ("right_knee", -0.2), ("right_ankle", -0.4), ("right_toe_end", -0.4)):
        pts[names.index(n)] += [0.0, dy, 0.0]
    geo = segment_geometry(pts, spec)
    hips = pts[names.index("right_hip")] - pts[names.index("left_hip")]
    shoulders = pts[names.index("right_shoulder")] - pts[names.index("left_shoulder")]
    want = (hips + shoulders) / np.linalg.norm(hips + shoulders)
    assert np.degrees(np.arccos(np.clip(geo.side_axis @ want, -1, 1))) < 0.01
    assert abs(geo.side_axis[1]) < 0.05  # the stride does not turn it forward


def test_hinge_axis_and_adjusted_planes(rest, spec):
    geo = segment_geometry(rest.points, spec)
    names = geo.names
    knee = names.index("left_shank")
    ankle = names.index("left_foot")
    # the ankle's hinge: normal of the shank-foot plane, on the side axis' side
    h = geo.hinge_axis(ankle)
    assert abs(np.linalg.norm(h) - 1) < 1e-12 and h @ geo.side_axis > 0.8
    assert abs(h @ geo.axis[ankle]) < 1e-9 and abs(h @ geo.axis[geo.parent[ankle]]) < 1e-9
    # a straight knee (bones within 12 degrees): the side axis
    if np.linalg.norm(np.cross(geo.axis[geo.parent[knee]], geo.axis[knee])) < 0.2:
        np.testing.assert_allclose(geo.hinge_axis(knee), geo.side_axis)
    pts0, n0 = geo.cutting_planes()
    np.testing.assert_allclose(pts0, geo.proximal)
    np.testing.assert_allclose(n0, geo.normal)
    pts1, n1 = geo.cutting_planes({"foot": (-0.10, -25.0)})
    for i in range(15):
        if names[i].endswith("foot"):
            turn = np.degrees(np.arccos(np.clip(n1[i] @ n0[i], -1, 1)))
            assert abs(turn - 25.0) < 1e-6
            assert abs(np.linalg.norm(n1[i]) - 1) < 1e-12
            assert abs(n1[i] @ geo.hinge_axis(i)) < 1e-9  # turned about the hinge
            np.testing.assert_allclose(pts1[i], geo.proximal[i] - 0.1 * geo.bone_length[i] * n1[i])
        else:
            np.testing.assert_allclose(n1[i], n0[i])
            np.testing.assert_allclose(pts1[i], pts0[i])


# ---------------------------------------------------------------------- visual-hull templates

#: (clip, shape, first clip frame, bones / planes / geodesic area accuracy measured)
HULL_TAKES = {
    "walk": ("08_02.bvh", {}, 1),                        # 0.940 / 0.873 / 0.473
    "dance": ("55_01.bvh", {}, 1),                       # 0.958 / 0.934 / 0.908: legs crossed
    "cartwheel": ("49_08.bvh", {"height": 0.3}, 1),      # 0.922 / 0.898 / 0.855
    "breakdance": ("other-skeleton/85_14_neo.bvh", {}, 30),  # 0.923 / 0.831 / 0.612
}


class HullCase:
    """The 15k-vertex template of frame 0's visual hull of a one-frame synthetic take."""

    def __init__(self, tmp, shared_data, key):
        from hullcap.carve import carve_frame
        from hullcap.synth import synthesize
        from hullcap.take import open_take

        clip, shape, start = HULL_TAKES[key]
        step = 1 if "neo" in clip else 4  # Neo clips are 30 fps, CMU 120 fps: one frame at 30
        synthesize(shared_data / "motion" / "cmu" / clip, tmp, frames=(start, start + step),
                   fps=30, rig="ring8", shape=shape)
        take = open_take(tmp)
        hull = carve_frame(take, 0)
        self.v, self.f = mesh_from_occupancy(hull.dense(), hull.grid.origin, hull.grid.voxel_size)
        names, pos = take.groundtruth_joints()
        self.points = np.array([pos[0][names.index(n)] for n in load_spec()["points"]])
        with np.load(take.groundtruth_dir / "meshes.npz") as z:
            gv, gl = z["vertices"][0].astype(np.float64), z["labels"].astype(np.int64)
        _, nn = KDTree(gv).query(self.v, k=1)
        self.gt = gl[nn.astype(np.int64)]
        self.area = vertex_areas(self.v, self.f)

    def confusion(self, lab):
        c = np.zeros((15, 15))
        np.add.at(c, (self.gt, lab), self.area)
        return c / c.sum()

    def accuracy(self, lab):
        return float(np.trace(self.confusion(lab)))


@pytest.fixture(scope="module", params=list(HULL_TAKES))
def hull_case(request, tmp_path_factory, shared_data):
    return request.param, HullCase(tmp_path_factory.mktemp(request.param), shared_data,
                                   request.param)


def test_hull_templates_meet_the_floor(hull_case):
    key, case = hull_case
    lab = segment_by_bones(case.v, case.f, case.points)
    c = case.confusion(lab)
    _print_confusion(f"bones ({key} hull)", c)
    planes = case.accuracy(segment_by_planes(case.v, case.f, case.points))
    geo = case.accuracy(segment_template(case.v, case.f, case.points))
    print(f"{key}: bones {np.trace(c):.4f}, planes {planes:.4f}, geodesic {geo:.4f}")
    assert np.trace(c) >= 0.90  # the project's floor; measured 0.92-0.96
    recall = np.diag(c) / c.sum(axis=1)
    assert recall.min() >= 0.70, dict(zip(SHORT, recall.round(3)))  # weakest: a hand, 0.75
    assert np.trace(c) > planes + 0.015  # measured +0.024 to +0.09
    assert np.trace(c) > geo + 0.03  # measured +0.05 to +0.47
    assert np.all(np.bincount(lab, minlength=15) > 0)
