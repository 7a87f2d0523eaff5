"""A run's ``motion.bvh`` rendered back by ``hullcap synth`` lands on the run's joints (issue 26).

The floor: a synthetic take tracked from its true first frame, its ``motion.bvh`` re-synthesized
at the run's frame rate from frame 0, gives ground-truth joints within 5 mm (mean over the 20
points and the frames, absolute world positions) of the run's ``joints.npz``. Behind it,
:func:`hullcap.retarget.retarget`'s "points" alignment, exact for a skeleton with the rig's own
rest shape, and used only for hullcap's own BVH hierarchy (CMU and Neo_ clips keep the default
policy, so every other synthetic take is unchanged).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hullcap.body import load_body
from hullcap.bvh import read_bvh
from hullcap.demo import demo_clip_path
from hullcap.errors import MotionError
from hullcap.export_bvh import export_bvh, is_skeleton_bvh, skeleton_end_points
from hullcap.retarget import retarget
from hullcap.skeleton import Skeleton
from hullcap.synth import pose_clip, synthesize

#: issue 26's floor (mm): mean absolute point error of the re-synthesized run
ROUND_TRIP_MM = 5.0


@pytest.fixture(scope="module")
def tracked(demo_run) -> Path:
    """A 4-frame synthetic take of the demo clip tracked from its true first frame (conftest)."""
    return demo_run


def test_tracked_run_round_trip_within_5mm(tracked, tmp_path):
    m = read_bvh(tracked / "motion.bvh")
    assert is_skeleton_bvh(m)
    out = synthesize(tracked / "motion.bvh", tmp_path / "again", frames=(0, None), fps=1.0 / m.frame_time,
                     rig="ring8").out
    with np.load(tracked / "joints.npz", allow_pickle=False) as z:
        names, P = [str(n) for n in z["names"]], z["positions"]
    with np.load(out / "groundtruth" / "joints.npz", allow_pickle=False) as z:
        assert [str(n) for n in z["names"]] == names
        Q = z["positions"]
    assert Q.shape == P.shape
    err = np.linalg.norm(Q - P, axis=-1)  # (F, 20) metres
    assert err.mean() < ROUND_TRIP_MM / 1000, f"absolute mean {err.mean() * 1000:.2f} mm"
    rel = np.linalg.norm((Q - Q[:, :1]) - (P - P[:, :1]), axis=-1)
    assert rel.mean() < ROUND_TRIP_MM / 1000, f"pelvis-relative mean {rel.mean() * 1000:.2f} mm"
    joints = [names.index(n) for n in ("pelvis", "waist", "neck", "left_shoulder", "left_elbow", "left_wrist",
                                       "right_shoulder", "right_elbow", "right_wrist", "left_hip", "left_knee",
                                       "left_ankle", "right_hip", "right_knee", "right_ankle")]
    assert err[:, joints].mean() < 0.0015, f"15 joints: absolute mean {err[:, joints].mean() * 1000:.2f} mm"
    # the worst point (the head top: the rig's neck cannot stretch to the first frame's) stays near
    assert err.max() < 0.006, f"max {err.max() * 1000:.1f} mm at {names[int(np.argmax(err.max(0)))]}"


def test_points_alignment_is_exact_for_the_rigs_own_shape(tmp_path):
    """A skeleton built on the body at rest: its BVH drives the body onto its 20 points exactly."""
    body = load_body()
    sk = Skeleton.from_points(body.points())
    rng = np.random.default_rng(3)
    chi = np.zeros((6, sk.n_dofs))
    chi[:, 6:] = rng.normal(0.0, 0.3, (6, sk.n_dofs - 6))
    chi[:, 0:3] = rng.normal(0.0, 0.5, (6, 3))
    chi[:, 3] = np.linspace(0.0, 2.5, 6)
    chi = sk.clip(chi)
    export_bvh(tmp_path / "motion.bvh", sk, chi, 30.0)
    _, _, Q, _ = pose_clip(tmp_path / "motion.bvh", frames=(0, None), fps=30.0)
    assert np.abs(Q - sk.points(chi)).max() < 1e-9


def test_cmu_and_neo_clips_keep_the_default_alignment(shared_data):
    clips = sorted((shared_data / "motion" / "cmu").rglob("*.bvh")) + [demo_clip_path()]
    assert len(clips) > 3
    for path in clips:
        assert not is_skeleton_bvh(read_bvh(path)), path.name


def test_points_options_are_checked(tmp_path):
    body = load_body()
    sk = Skeleton.from_points(body.points())
    m = export_bvh(tmp_path / "motion.bvh", sk, np.zeros((2, sk.n_dofs)), 30.0)
    with pytest.raises(MotionError, match="alignment 'bones'"):
        retarget(m, body.rig, alignment="bones")
    with pytest.raises(MotionError, match="placement 'origin'"):
        retarget(m, body.rig, alignment="points", placement="origin")
    with pytest.raises(MotionError, match="'LeftToe', not a rig bone"):
        retarget(m, body.rig, alignment="points", end_points={"LeftFoot": ("LeftToe", np.zeros(3))})
    # without the body's end points the End Sites stand for the rig's chain ends: the toes and
    # fingertips then miss, the joints do not
    ends = skeleton_end_points(body)
    assert set(ends) == {"Neck", "LeftHand", "RightHand", "LeftFoot", "RightFoot"}
    want = sk.points(np.zeros((2, sk.n_dofs)))
    exact = body.points(retarget(m, body.rig, alignment="points", end_points=ends, placement="clip").skinning)
    assert np.abs(exact - want).max() < 1e-9
    chain = body.points(retarget(m, body.rig, alignment="points", placement="clip").skinning)
    miss = np.linalg.norm(chain - want, axis=-1).max(axis=0)
    assert miss[list(sk.segment_joint)].max() < 1e-9
    assert miss[sk.point_names.index("left_toe_end")] > 0.005
