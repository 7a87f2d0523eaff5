"""15-part template segmentation measured against the MakeHuman rig's own part labels.

The body (closed skin, rig-weight labels, named points) is voxelized at 1 cm like a visual hull
would be, turned into a template by marching cubes, segmented with the body's points, and every
template vertex is compared with the label of the nearest body vertex, weighted by vertex area.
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
    segment_by_planes,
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
    assert np.trace(c) >= 0.93  # measured 0.945
    recall = np.diag(c) / c.sum(axis=1)
    assert recall.min() >= 0.82, dict(zip(SHORT, recall.round(3)))  # weakest: lower torso 0.86
    # every segment shares its area with its chain neighbours only (no far-away leaks)
    spec_segs = rest.spec["segments"]
    names = [s["name"] for s in spec_segs]
    adjacent = np.eye(15, dtype=bool)
    for i, s in enumerate(spec_segs):
        if s["parent"]:
            p = names.index(s["parent"])
            adjacent[i, p] = adjacent[p, i] = True
    assert c[~adjacent].sum() < 0.002


def test_segments_connected_and_non_empty(rest, rest_labels):
    lab, _ = rest_labels
    g = edge_graph(rest.v, rest.f)
    for s in range(15):
        idx = np.flatnonzero(lab == s)
        assert len(idx) > 30
        n, _ = connected_components(g[idx][:, idx], directed=False)
        assert n == 1, f"segment {SHORT[s]} in {n} pieces"


def test_geodesic_beats_planes_and_the_literal_rule(rest, rest_labels):
    lab, _ = rest_labels
    geo = rest.accuracy(lab)
    planes = rest.accuracy(segment_by_planes(rest.v, rest.f, rest.points, rest.spec))
    literal = rest.accuracy(segment_template(rest.v, rest.f, rest.points, rest.spec,
                                             plane_blend=0.0, grow=1.0))
    print(f"\nrest pose area accuracy: geodesic {geo:.4f}, planes {planes:.4f}, "
          f"paper-literal {literal:.4f}")
    assert planes >= 0.91  # measured 0.935
    assert geo > planes + 0.004  # measured +0.010
    assert geo > literal + 0.03  # measured 0.894


def test_second_pose_arms_raised_elbows_bent(body, spec):
    case = Case(body, spec, arm_raise_deg=50.0, elbow_deg=50.0, leg_spread_deg=12.0)
    assert is_closed_manifold(case.f, case.v)
    lab, info = segment_template(case.v, case.f, case.points, spec, return_info=True)
    c = case.confusion(lab)
    _print_confusion("geodesic (arms raised 50°, elbows 50°, legs 12°)", c)
    planes = case.accuracy(segment_by_planes(case.v, case.f, case.points, spec))
    print(f"planes baseline {planes:.4f}")
    assert np.trace(c) >= 0.93  # measured 0.950
    assert np.trace(c) > planes  # measured 0.937
    assert (np.diag(c) / c.sum(axis=1)).min() >= 0.82


def test_robust_to_joint_noise(rest):
    rng = np.random.default_rng(7)
    accs = []
    for _ in range(2):
        pts = rest.points + rng.normal(0.0, 0.01, rest.points.shape)
        lab = segment_template(rest.v, rest.f, pts, rest.spec)
        assert np.all(np.bincount(lab, minlength=15) > 0)
        accs.append(rest.accuracy(lab))
    assert min(accs) >= 0.91  # measured 0.93-0.95 with 1 cm noise


def test_every_segment_non_empty_with_a_bad_point(rest):
    # a hand end far outside the surface: the start vertex is still found, nothing vanishes
    pts = rest.points.copy()
    names = rest.spec["points"]
    pts[names.index("left_hand_end")] += np.array([-0.3, 0.0, 0.0])
    pts[names.index("right_toe_end")] = pts[names.index("right_ankle")] + [0.0, 0.01, 0.0]
    lab = segment_template(rest.v, rest.f, pts, rest.spec)
    assert np.all(np.bincount(lab, minlength=15) > 0)


def test_input_errors(rest):
    with pytest.raises(HullcapError, match="20, 3"):
        segment_template(rest.v, rest.f, rest.points[:10], rest.spec)
    bad = rest.points.copy()
    bad[3] = np.nan
    with pytest.raises(HullcapError, match="non-finite"):
        segment_by_planes(rest.v, rest.f, bad, rest.spec)
    with pytest.raises(HullcapError, match="faces"):
        segment_template(rest.v, rest.f + len(rest.v), rest.points, rest.spec)
