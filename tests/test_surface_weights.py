"""Skin weights by restricted bone heat (paper eq. 9) against the MakeHuman body's own rig weights."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.skeleton import Skeleton
from hullcap.skinning import lbs
from hullcap.rigid import kabsch
from hullcap.surface import skeleton_bones, skin_weights, weight_difference
from hullcap.surface.weights import bone_distances


@pytest.fixture(scope="module")
def body():
    b = load_body()
    sk = Skeleton.from_points(b.point_rest)
    return b, skeleton_bones(sk)


@pytest.fixture(scope="module")
def heat(body):
    b, bones = body
    return skin_weights(b.vertices, b.faces, b.labels, bones)


def test_weights_are_a_partition_of_unity_led_by_the_label(body, heat):
    b, _ = body
    W = heat
    assert W.shape == (len(b.vertices), 15)
    assert np.all(W >= 0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    # the own segment dominates almost everywhere (heat leaks only near the joints)
    assert np.mean(W.argmax(axis=1) == b.labels) > 0.985
    # heat leaks over about a limb radius (H = 1/d²): most vertices keep > 95 % of their own
    # segment (median measured 0.963)
    own = W[np.arange(len(W)), b.labels]
    assert np.median(own) > 0.95


def test_weights_close_to_the_rig_weights(body, heat):
    """Mean per-vertex L1 difference to the MakeHuman rig weights (summed per segment)."""
    b, bones = body
    gt = b.segment_weights()
    d = weight_difference(heat, gt)
    # measured 0.117 (tv 0.059), argmax agreement 0.990
    assert d["l1_mean"] < 0.14
    assert d["argmax_agree"] > 0.985
    # the segmentation restriction is what makes them close: plain nearest-bone heat is worse
    plain = weight_difference(skin_weights(b.vertices, b.faces, b.labels, bones, restrict=False), gt)
    assert plain["l1_mean"] > d["l1_mean"] + 0.015  # measured 0.141


def test_lbs_with_heat_weights_reproduces_the_posed_body(shared_data, body, heat):
    """Posed by the rig's own per-segment motion, heat-weighted LBS lands within a few mm."""
    from hullcap.synth import pose_clip

    b, bones = body
    _, verts, _, _ = pose_clip(shared_data / "motion/cmu/07_01.bvh", frames=(1, 61), fps=30.0)
    rest = verts[0]
    gt_w = b.segment_weights()
    sharp = skin_weights(b.vertices, b.faces, b.labels, bones, c=4.0)
    errs = {}
    for name, W in (("heat", heat), ("sharp", sharp), ("rig", gt_w)):
        e = []
        for t in (7, 14):
            T = np.stack([kabsch(rest[b.labels == s], verts[t][b.labels == s], gt_w[b.labels == s, s])
                          for s in range(15)])
            e.append(np.linalg.norm(lbs(rest, W, T) - verts[t], axis=1).mean())
        errs[name] = max(e)
    # mean vertex error, measured: heat (c = 1) 3.7 mm, c = 4 2.2 mm, the rig's weights 1.9 mm
    # (MakeHuman's weights are sharper than bone heat at c = 1)
    assert errs["heat"] < 4.5e-3
    assert errs["sharp"] < 3.0e-3
    assert errs["rig"] < errs["sharp"] < errs["heat"]


def test_weights_do_not_depend_on_units(body):
    """Mass-normalized Laplacian and H = 1/d²: scaling the mesh (m -> mm) changes nothing."""
    b, bones = body
    sel = slice(None)
    W_m = skin_weights(b.vertices[sel], b.faces, b.labels, bones)
    bones_mm = [(1000 * p, 1000 * d) for p, d in bones]
    W_mm = skin_weights(1000 * b.vertices, b.faces, b.labels, bones_mm)
    np.testing.assert_allclose(W_mm, W_m, atol=1e-7)


def test_bone_distances_multi_segment_bones():
    v = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.5, -1.0, 0.0]])
    bones = [(np.zeros(3), np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])), (np.array([5.0, 0, 0]), np.array([5.0, 0, 0]))]
    d = bone_distances(v, bones)
    np.testing.assert_allclose(d[:, 0], [0.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(d[:, 1], np.linalg.norm(v - [5.0, 0, 0], axis=1))


def test_bad_inputs_raise(body):
    b, bones = body
    with pytest.raises(HullcapError, match="labels"):
        skin_weights(b.vertices, b.faces, b.labels[:-1], bones)
    with pytest.raises(HullcapError, match="labels must lie"):
        skin_weights(b.vertices, b.faces, np.full(len(b.vertices), 15), bones)
    with pytest.raises(HullcapError, match="faces"):
        skin_weights(b.vertices, np.zeros((0, 3), int), b.labels, bones)
    with pytest.raises(HullcapError, match="shapes"):
        weight_difference(np.zeros((3, 2)), np.zeros((3, 3)))
