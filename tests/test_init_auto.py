"""The automatic initialisation shared by ``hullcap template`` and ``hullcap run``/``track``: one
carving rule, the subject's height, and the plausibility check of the skeleton it builds."""

from __future__ import annotations

import numpy as np
import pytest
from cli_helpers import assert_error, run_cli

from hullcap.autofit import (
    ImplausibleSkeletonError,
    check_auto_skeleton,
    fit_skeleton_to_hull,
    plausibility,
)
from hullcap.carve import Hull, carve_frame
from hullcap.skeleton_spec import point_names
from hullcap.take import open_take
from hullcap.template import Template
from hullcap.volume import VoxelGrid

NAMES = point_names()


@pytest.fixture(scope="module")
def walk(tmp_path_factory, shared_data):
    """CMU 07_01 (walk), its first frame, ring8, exact masks."""
    from hullcap.synth import synthesize

    out = tmp_path_factory.mktemp("init_walk") / "take"
    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", out, frames=(1, 3))
    return open_take(out)


@pytest.fixture(scope="module")
def walk4(tmp_path_factory, shared_data):
    """CMU 07_01 (walk), 4 frames, ring8, exact masks."""
    from hullcap.synth import synthesize

    out = tmp_path_factory.mktemp("init_walk4") / "take"
    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", out, frames=(1, 17))
    return open_take(out)


def _truth(take):
    gt = take.init_joints()
    return np.array([gt[n] for n in NAMES])


def _mpjpe_mm(pts, gt):
    return 1000.0 * float(np.mean(np.linalg.norm(pts - gt, axis=1)))


def test_template_and_track_build_the_same_automatic_skeleton(walk, walk4, tmp_path, capsys):
    """``hullcap template`` and the run's template (``hullcap track``/``run`` build it alike)
    carve the template frame by one rule and fit the same skeleton, bit for bit."""
    rc, err = run_cli(capsys, "template", walk.root, "--out", tmp_path / "tpl")
    assert rc == 0, err
    rc, err = run_cli(capsys, "track", walk.root, "--out", tmp_path / "run", "--frames", "0:1", "--no-backward",
                      "--no-progress")
    assert rc == 0, err
    a, b = Template.load(tmp_path / "tpl"), Template.load(tmp_path / "run" / "template")
    assert np.array_equal(a.points, b.points)
    assert np.array_equal(a.voxel_ijk, b.voxel_ijk) and a.info["tolerance_px"] == b.info["tolerance_px"] == 1.0
    # and that skeleton is the right one: measured 13.9 mm mean over the 20 points (07_01 frame 0;
    # 36.9 mm before the fit's lower-bias polish)
    assert _mpjpe_mm(a.points, _truth(walk)) < 20.0
    # a template of frame 0 does not start a run at frame 1
    rc, err = run_cli(capsys, "track", walk4.root, "--out", tmp_path / "run1", "--frames", "1:2", "--template",
                      tmp_path / "tpl", "--no-progress")
    assert_error(rc, err, "track", "built at frame 0, but tracking starts at frame 1", "and --init-frame 0")


# The bones of the spec's tree (parent point, child point), ends included.
BONES = [("pelvis", "waist"), ("waist", "neck"), ("neck", "head_top")] + [
    (a.format(s), b.format(s)) for s in ("left", "right") for a, b in (
        ("waist", "{}_shoulder"), ("{}_shoulder", "{}_elbow"), ("{}_elbow", "{}_wrist"), ("{}_wrist", "{}_hand_end"),
        ("pelvis", "{}_hip"), ("{}_hip", "{}_knee"), ("{}_knee", "{}_ankle"), ("{}_ankle", "{}_toe_end"))]
ENDS = ["head_top", "left_hand_end", "right_hand_end", "left_toe_end", "right_toe_end"]


def _bone_lengths(pts):
    return np.array([np.linalg.norm(pts[NAMES.index(b)] - pts[NAMES.index(a)]) for a, b in BONES])


def test_the_automatic_skeleton_is_near_the_truth_at_frame_0(walk):
    """The run's automatic skeleton (the template's, as ``hullcap run`` builds it) against the
    synthetic truth of 07_01's frame 0. Measured (seed 0): joints 13.9 mm mean, 11.2 mm over the
    15 inner joints, 22.1 mm over the 5 ends, 42 mm worst; bones 4.8 mm mean, the worst 8.2 %
    off. Before the lower-bias polish: 36.9 / 28.3 / 62.7 / 115 mm (the bones about as now:
    4.5 mm, 8.7 %), which the joint bounds fail; the bone bounds hold the sizes."""
    from hullcap.template import build_template

    tpl = build_template(walk, max_misses=None)
    gt = _truth(walk)
    e = 1000.0 * np.linalg.norm(tpl.points - gt, axis=1)
    ends = np.isin(NAMES, ENDS)
    per = dict(zip(NAMES, np.round(e, 1)))
    assert e.mean() < 20.0 and e[~ends].mean() < 16.0, per
    assert e[ends].mean() < 32.0 and e.max() < 60.0, per
    bl, bt = _bone_lengths(tpl.points), _bone_lengths(gt)
    off = dict(zip([f"{a}-{b}" for a, b in BONES], np.round(100.0 * (bl / bt - 1.0), 1)))
    assert 1000.0 * np.mean(np.abs(bl - bt)) < 8.0 and np.max(np.abs(bl / bt - 1.0)) < 0.12, off


def test_a_bent_subject_gets_the_bones_of_its_stature(tmp_path_factory, shared_data):
    """55_01's first frame (arms raised, knees bent) reads 1.52 m from its hull; the fit's scale
    (1.07) says the dancer is taller, and the second fit at that stature gives the default
    body's proportions back. Measured (seed 0): bones 4.7 mm mean error (10.2 mm without the
    second fit, the legs 5 % short; main 9.0 mm), joints 15.3 mm mean (20.7 without; main 31.5)."""
    from hullcap.synth import synthesize
    from hullcap.template import build_template

    out = tmp_path_factory.mktemp("init_dance") / "take"
    synthesize(shared_data / "motion" / "cmu" / "55_01.bvh", out, frames=(1, 3))
    take = open_take(out)
    tpl, gt = build_template(take, max_misses=None), _truth(take)
    bl, bt = _bone_lengths(tpl.points), _bone_lengths(gt)
    off = dict(zip([f"{a}-{b}" for a, b in BONES], np.round(100.0 * (bl / bt - 1.0), 1)))
    assert 1000.0 * np.mean(np.abs(bl - bt)) < 7.0, off
    assert _mpjpe_mm(tpl.points, gt) < 19.0


def test_a_given_height_bounds_the_scale(walk):
    """With the subject's height the body keeps its size (scale 1 +- 0.05) and the fit stays close
    to the one from the hull's height (measured 43.2 mm against 36.9 mm on this frame)."""
    from hullcap.body import load_body

    hull = carve_frame(walk, walk.frames[0], voxel_size=0.01, tolerance_px=1.0)
    H = load_body().height
    pts, info = fit_skeleton_to_hull(hull, height=H, rng=np.random.default_rng(0), return_info=True)
    assert 0.95 <= info["scale"] <= 1.05 and info["height"] == H
    assert _mpjpe_mm(pts, _truth(walk)) < 50.0
    # too short a height cannot be stretched to the hull: the fit stays at 1.05 x 1.3 m
    _, short = fit_skeleton_to_hull(hull, height=1.3, rng=np.random.default_rng(0), return_info=True)
    assert short["scale"] <= 1.05 + 1e-12


def test_plausibility_of_the_true_skeleton_and_a_scaled_one(walk):
    """The true skeleton's bones are within the tolerance of the reference adult of its height;
    the same skeleton 1.3x larger is flagged with what to do."""
    from hullcap.body import load_body

    gt, H = _truth(walk), load_body().height
    rep = check_auto_skeleton(gt, height=H, given=True, where="walk")
    assert max(abs(r - 1.0) for r in rep["ratios"].values()) < 0.10 and abs(rep["stature"] - H) < 0.05 * H
    big = gt[0] + 1.3 * (gt - gt[0])
    with pytest.raises(ImplausibleSkeletonError, match=r"thigh .*1\.30x.*--subject-height.*--init-joints.*--init-frame"):
        check_auto_skeleton(big, height=H, given=True, where="walk")
    assert plausibility(big, H)["stature"] == pytest.approx(1.3 * rep["stature"], rel=0.02)


def _scaled(hull: Hull, k: float) -> Hull:
    """The hull ``k`` times larger about the world origin (its voxels kept, their size scaled)."""
    g = hull.grid
    return Hull(VoxelGrid(g.origin * k, g.voxel_size * k, g.shape), hull.ijk)


def test_a_giant_hull_or_a_chair_is_not_taken_for_a_person(walk):
    """A hull 1.5x too large (2.4 m, e.g. a unit slip) stops the automatic fit instead of giving
    a giant's skeleton; so does a person fused with a block of furniture (the volume check)."""
    hull = carve_frame(walk, walk.frames[0], voxel_size=0.01, tolerance_px=1.0)
    with pytest.raises(ImplausibleSkeletonError, match="not a standing adult's"):
        _check_hull(_scaled(hull, 1.5))
    # a 1.2 x 1.0 x 1.0 m block beside the subject, fused with it
    ijk = hull.ijk
    lo, hi = ijk.min(0), ijk.max(0)
    block = np.argwhere(np.ones((120, 100, 100), bool)) + [hi[0] - 5, lo[1], lo[2]]
    grid = VoxelGrid(hull.grid.origin, hull.grid.voxel_size, np.maximum(hull.grid.shape, block.max(0) + 1))
    with pytest.raises(ImplausibleSkeletonError, match=r"times the fitted body's volume"):
        _check_hull(Hull(grid, np.unique(np.vstack([ijk, block]), axis=0)))


def _check_hull(hull: Hull) -> None:
    pts, info = fit_skeleton_to_hull(hull, rng=np.random.default_rng(0), return_info=True)
    check_auto_skeleton(pts, height=info["height"], given=False, where="test", volume_ratio=info["volume_ratio"])


def test_subject_height_is_validated(walk, tmp_path, capsys):
    rc, err = run_cli(capsys, "template", walk.root, "--out", tmp_path / "t", "--subject-height", "175")
    assert rc == 2 and "did you mean 1.75 for 175 cm" in err and "0.8 <= subject_height <= 2.5" in err
    bad = tmp_path / "c.toml"
    bad.write_text("[template]\nsubject_height = 3.5\n")
    rc, err = run_cli(capsys, "track", walk.root, "--out", tmp_path / "r", "--config", bad)
    assert_error(rc, err, "track", "[template] subject_height = 3.5", "metres")


def test_the_seated_utrecht_subject_gets_a_clear_message(shared_data, tmp_path, capsys):
    """The real seated subject (4 cameras, on a chair): its hull is no standing adult's, and the
    template stops with what to pass instead, with or without the subject's height."""
    take = tmp_path / "utrecht"
    rc, err = run_cli(capsys, "import", shared_data / "real" / "utrecht-4cam", "--out", take, "--frames", "0:1",
                      "--no-images")
    assert rc == 0, err
    rc, err = run_cli(capsys, "template", take, "--out", tmp_path / "t")
    assert_error(rc, err, "template", "frame 0", "not plausible", "thigh", "--subject-height", "--init-joints")
    rc, err = run_cli(capsys, "template", take, "--out", tmp_path / "t2", "--subject-height", "1.75")
    assert_error(rc, err, "template", "times the fitted body's volume", "--init-joints")


def test_init_frame_tracks_forwards_then_backwards(walk4, tmp_path, capsys):
    """``--init-frame`` builds the template at a later frame and tracks the frames before it
    backwards in time: the outputs are in time order and as close to the truth as tracking from
    the first frame (hullcap eval's MPJPE: 7.0 mm from frame 2, 8.5 mm from frame 0)."""
    rc, err = run_cli(capsys, "track", walk4.root, "--out", tmp_path / "mid", "--init-joints", "truth",
                      "--init-frame", "2", "--no-backward", "--no-progress")
    assert rc == 0, err
    z, poses = np.load(tmp_path / "mid" / "joints.npz"), np.load(tmp_path / "mid" / "poses.npz")
    assert list(poses["frames"]) == walk4.frames
    assert Template.load(tmp_path / "mid" / "template").frame == 2
    names, gt = walk4.groundtruth_joints()
    sel = [names.index(n) for n in NAMES]
    err_mm = 1000.0 * float(np.mean(np.linalg.norm(z["positions"] - gt[:, sel], axis=2)))
    assert err_mm < 12.0
    rc, err = run_cli(capsys, "track", walk4.root, "--out", tmp_path / "bad", "--init-frame", "9", "--no-progress")
    assert_error(rc, err, "track", "init_frame 9 is not one of the tracked frames")


def test_a_long_stride_keeps_its_legs_apart(tmp_path, shared_data):
    """The tallest body (``--shape height=1``) in mid-stride: its legs leave the root front and
    back, and read by their side alone they came out swapped (348 mm mean error); trying them the
    other way round and keeping the better fit gives 37.6 mm (given the height, the bones are
    also an adult's of it, so the check alone could not have caught the swap)."""
    from hullcap.synth import synthesize

    synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", tmp_path / "tall", frames=(1, 5), shape={"height": 1.0})
    tk = open_take(tmp_path / "tall")
    hull = carve_frame(tk, tk.frames[0], voxel_size=0.01, tolerance_px=1.0)
    pts = fit_skeleton_to_hull(hull, rng=np.random.default_rng(0))
    assert _mpjpe_mm(pts, _truth(tk)) < 50.0
