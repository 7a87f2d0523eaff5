"""The segmented template of a synthetic take (ring8, 1 cm, exact masks), measured against its
ground truth: the true body of frame 0 (groundtruth/meshes.npz) and its rig labels."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from pykdtree.kdtree import KDTree

from hullcap.cli import template as template_cli
from hullcap.errors import HullcapError
from hullcap.labelling import label_accuracy, label_voxels
from hullcap.mesh.surface import (
    is_closed_manifold,
    load_mesh,
    save_mesh,
    vertex_areas,
    voxelize_mesh,
)
from hullcap.skeleton_spec import point_names, segment_names
from hullcap.take import open_take, write_joints_json
from hullcap.template import (
    Template,
    build_template,
    limb_voxels_by_bones,
    segment_mesh,
)

S = segment_names()


@pytest.fixture(scope="module")
def take(tmp_path_factory, shared_data):
    """CMU 13_26 (directing traffic), 2 frames at 30 fps."""
    from hullcap.synth import synthesize

    out = tmp_path_factory.mktemp("tpl") / "take"
    synthesize(shared_data / "motion" / "cmu" / "13_26.bvh", out, frames=(1, 9))
    return open_take(out)


@pytest.fixture(scope="module")
def truth(take):
    with np.load(take.groundtruth_dir / "meshes.npz") as z:
        return z["vertices"][0].astype(np.float64), z["faces"].astype(np.int64), z["labels"].astype(np.int64)


@pytest.fixture(scope="module")
def tpl_gt(take):
    return build_template(take, joints="groundtruth")


@pytest.fixture(scope="module")
def tpl_auto(take):
    return build_template(take, joints="auto")


def _area_agreement(tpl, truth):
    gv, _, gl = truth
    _, i = KDTree(gv).query(tpl.vertices, k=1)
    a = vertex_areas(tpl.vertices, tpl.faces)
    return float(np.sum(a * (gl[i.astype(np.int64)] == tpl.vertex_labels)) / a.sum())


def _voxel_truth(tpl, truth):
    gv, gf, gl = truth
    vs = tpl.voxel_size
    lo = tpl.voxel_ijk.min(0) - 3
    occ, _ = voxelize_mesh(gv, gf, vs, origin=tpl.grid_origin + lo * vs, shape=tpl.voxel_ijk.max(0) + 4 - lo)
    inside = occ[tuple((tpl.voxel_ijk - lo).T)]
    return inside, label_voxels(tpl.voxel_centers[inside], gv, gl)


def test_template_mesh_is_a_closed_manifold_of_the_requested_size(tpl_gt):
    assert is_closed_manifold(tpl_gt.faces, tpl_gt.vertices)
    assert 13000 < len(tpl_gt.vertices) <= 15500
    assert tpl_gt.info["mesh"] == "hull"


@pytest.mark.parametrize("which, bound", [("tpl_gt", 0.92), ("tpl_auto", 0.89)])
def test_segmentation_agrees_with_the_rig(request, truth, which, bound):
    """Area of the template whose label is the nearest true vertex's: measured 0.949 with the
    ground-truth joints, 0.939 with the automatic ones (bones method; the paper's geodesic one
    0.934 and 0.910)."""
    tpl = request.getfixturevalue(which)
    assert _area_agreement(tpl, truth) > bound
    assert tpl.info["segmentation"]["method"] == "bones"


def test_voxel_labels_before_and_after_the_repair(tpl_gt, truth):
    """Hull voxels inside the true body against their true labels: nearest template vertex
    0.939, then limbs by their bones 0.933, after the extremity repair no lower (on frame 0 the template is right where the hull
    is; the repair matters on tracked frames, tests/test_labelling.py)."""
    inside, gt = _voxel_truth(tpl_gt, truth)
    # the hull holds the body plus some phantom volume and, at the run's 1 px tolerance, a rim
    # (measured 0.783 of its voxels inside the body; above 0.8 at 0 px)
    assert inside.mean() > 0.75
    nearest = label_voxels(tpl_gt.voxel_centers, tpl_gt.vertices, tpl_gt.vertex_labels)
    before, _ = limb_voxels_by_bones(tpl_gt.voxel_centers, nearest, tpl_gt.points,
                                     tpl_gt.info["segmentation"]["radius"])
    a_near = label_accuracy(nearest[inside], gt)["overall"]
    a0 = label_accuracy(before[inside], gt)["overall"]
    a1 = label_accuracy(tpl_gt.voxel_labels[inside], gt)["overall"]
    # arms free of the body here: the limbs' bone rule costs 0.6 % overall (0.939 -> 0.933; the
    # upper arms and thighs hand some of their root to the trunk) for precision that matters
    # where they touch it (test_limb_voxels_follow_their_bones)
    assert a_near > 0.93 and a0 > 0.925 and a0 > a_near - 0.01
    assert a1 >= a0 - 0.002
    assert tpl_gt.info["repair_changed"] > 0


def test_sample_is_two_percent_and_covers_every_segment(tpl_gt):
    n, m = len(tpl_gt.voxel_ijk), len(tpl_gt.sample)
    assert 0.018 < m / n < 0.024
    assert np.all(np.diff(tpl_gt.sample) > 0)
    counts = np.bincount(tpl_gt.sample_labels, minlength=len(S))
    assert counts.min() >= 8
    np.testing.assert_array_equal(counts, tpl_gt.info["sample_per_segment"])
    assert np.all(np.bincount(tpl_gt.voxel_labels, minlength=len(S)) > 0)


def test_points_come_from_where_they_were_asked(take, tpl_gt, tpl_auto):
    gt = take.init_joints()
    np.testing.assert_allclose(tpl_gt.points, [gt[n] for n in point_names()])
    assert tpl_gt.info["joints"] == "groundtruth" and tpl_auto.info["joints"] == "auto"
    e = np.linalg.norm(tpl_auto.points - tpl_gt.points, axis=1)
    assert e.mean() < 0.04  # measured 2.5 cm (tests/test_autofit.py holds the bounds)


def test_save_and_load_round_trip(tpl_gt, tmp_path):
    d = tpl_gt.save(tmp_path / "t")
    assert sorted(p.name for p in d.iterdir()) == ["template.npz", "template.ply"]  # no temp files
    back = Template.load(d)
    for name in ("vertices", "faces", "vertex_labels", "points", "voxel_ijk", "voxel_labels", "sample", "grid_origin"):
        np.testing.assert_array_equal(getattr(back, name), getattr(tpl_gt, name), err_msg=name)
    assert back.voxel_size == tpl_gt.voxel_size and back.frame == tpl_gt.frame
    assert back.segment_names == S and back.point_names == point_names()
    assert back.info["n_sample"] == tpl_gt.info["n_sample"]
    v, _ = load_mesh(d / "template.ply")
    np.testing.assert_array_equal(v, tpl_gt.vertices)
    sk = back.skeleton()
    np.testing.assert_allclose(sk.rest_points, back.points)
    with pytest.raises(HullcapError, match="missing"):
        Template.load(tmp_path / "nothing")
    (tmp_path / "bad").mkdir()
    np.savez(tmp_path / "bad" / "template.npz", x=np.zeros(3))
    with pytest.raises(HullcapError, match="not a hullcap template"):
        Template.load(tmp_path / "bad")


def test_joints_file_and_its_errors(take, tpl_gt, tmp_path):
    names = point_names()
    f = tmp_path / "joints.json"
    write_joints_json(f, names, tpl_gt.points, frame=take.frames[0])
    tpl = build_template(take, joints=f, segmentation="planes")
    np.testing.assert_allclose(tpl.points, tpl_gt.points)
    assert tpl.info["segmentation"]["method"] == "planes"
    short = tmp_path / "short.json"
    write_joints_json(short, names[:-1], tpl_gt.points[:-1], frame=take.frames[0])
    with pytest.raises(HullcapError, match=r"short\.json.*right_toe_end"):
        build_template(take, joints=short)
    other = tmp_path / "other.json"
    write_joints_json(other, names, tpl_gt.points, frame=take.frames[1])
    with pytest.raises(HullcapError, match="frame"):
        build_template(take, joints=other)
    with pytest.raises(HullcapError, match="frame 99"):
        build_template(take, frame=99, joints="groundtruth")


def test_user_mesh(take, tpl_gt, tmp_path):
    """A user's OBJ (here the hull template, shifted 1 mm) is used as the template mesh."""
    path = tmp_path / "mine.obj"
    save_mesh(path, tpl_gt.vertices + 0.001, tpl_gt.faces)
    tpl = build_template(take, joints="groundtruth", mesh=path)
    assert tpl.info["mesh"] == str(path)
    assert len(tpl.vertices) == len(tpl_gt.vertices)
    assert np.mean(tpl.vertex_labels == tpl_gt.vertex_labels) > 0.99
    with pytest.raises(HullcapError, match="not found"):
        build_template(take, joints="groundtruth", mesh=tmp_path / "none.ply")


def test_segment_mesh_methods(tpl_gt):
    v, f, p = tpl_gt.vertices, tpl_gt.faces, tpl_gt.points
    lab, rep = segment_mesh(v, f, p, method="auto")
    assert rep["method"] == "bones" and len(rep["radius"]) == len(S)
    np.testing.assert_array_equal(lab, tpl_gt.vertex_labels)
    for m in ("geodesic", "planes"):
        lab_m, rep_m = segment_mesh(v, f, p, method=m)
        assert rep_m["method"] == m and lab_m.shape == lab.shape
    with pytest.raises(HullcapError, match="segmentation method"):
        segment_mesh(v, f, p, method="magic")


def test_cli(take, tmp_path, capsys):
    p = argparse.ArgumentParser()
    template_cli.configure(p)
    out = tmp_path / "cli"
    init = take.groundtruth_dir / "init_joints.json"
    args = p.parse_args([str(take.root), "--out", str(out), "--init-joints", str(init)])
    assert template_cli.main(args) == 0
    assert "wrote" in capsys.readouterr().out
    tpl = Template.load(out)
    assert tpl.info["joints"] == str(init)
    assert json.loads(json.dumps(tpl.info))["frame"] == take.frames[0]
    with pytest.raises(SystemExit):
        p.parse_args([str(take.root), "--out", str(out), "--init-joints", str(init), "--auto-init"])


def test_limb_voxels_follow_their_bones(shared_data, tmp_path):
    """Where the arms rest against the body (CMU 09_11's first frame) the hull fuses them, and
    the nearest template vertex hands chest and hip voxels to the forearms; limbs keep only
    the voxels their bones claim (``limb_voxels_by_bones``). Precision of the limb labels
    against the true body's (voxels inside it), per limb segment: measured 0.65-0.99 (mean 0.89)
    from the nearest vertex, 0.78-0.99 (mean 0.94) after; the left forearm 0.65 -> 0.85."""
    from hullcap.synth import synthesize

    out = synthesize(shared_data / "motion" / "cmu" / "09_11.bvh", tmp_path / "run", frames=(1, 3)).out
    tk = open_take(out)
    with np.load(tk.groundtruth_dir / "meshes.npz") as z:
        truth = z["vertices"][0].astype(np.float64), z["faces"].astype(np.int64), z["labels"].astype(np.int64)
    tpl = build_template(tk, joints="groundtruth", repair=False)
    inside, gt = _voxel_truth(tpl, truth)
    before = label_voxels(tpl.voxel_centers, tpl.vertices, tpl.vertex_labels)[inside]
    after = tpl.voxel_labels[inside]
    assert tpl.info["limb_voxels_moved"] > 0
    limbs = [s for s, n in enumerate(S) if n not in ("lower_torso", "upper_torso", "head")]

    def precision(lab):
        return np.array([np.mean(gt[lab == s] == s) for s in limbs])

    p0, p1 = precision(before), precision(after)
    print("limb precision before", p0.round(3), "after", p1.round(3))
    assert p1.min() > 0.75 and p1.mean() > p0.mean() + 0.03, (p0.round(3), p1.round(3))
    # the trunk keeps what the nearest vertex gave it: only limb voxels move
    trunk = ~np.isin(before, limbs)
    np.testing.assert_array_equal(after[trunk], before[trunk])
