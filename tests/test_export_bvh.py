"""BVH export of the tracked skeleton: structure, round trip through hullcap.bvh and exactness."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.body import load_body
from hullcap.bvh import fk, read_bvh
from hullcap.errors import HullcapError
from hullcap.export_bvh import (
    BVH_JOINT_NAMES,
    BVH_ROTATION_ORDER,
    ROOT_ROTATION_ORDER,
    export_bvh,
    skeleton_motion,
)
from hullcap.skeleton import Skeleton


@pytest.fixture(scope="module")
def sk() -> Skeleton:
    return Skeleton.from_points(load_body().points())


def _poses(sk: Skeleton, n: int = 40, seed: int = 0) -> np.ndarray:
    """Random in-limit poses with a full turn of the body over the clip (angle continuity)."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(sk.lower), sk.lower, -1.0)
    hi = np.where(np.isfinite(sk.upper), sk.upper, 1.0)
    chi = rng.uniform(lo, hi, size=(n, sk.n_dofs)) * 0.4
    chi[:, :3] = rng.normal(0.0, 0.5, (n, 3))
    chi[:, 3] = np.linspace(-np.pi, 3 * np.pi, n)  # global yaw through ±180° twice
    return sk.clip(chi)


def _bvh_points(sk: Skeleton, res) -> np.ndarray:
    """The 20 named points from a BVH FK result: joints at their segment's proximal point, leaf
    segments' end sites at their end points."""
    F = res.frames.shape[0]
    out = np.full((F, len(sk.point_names), 3), np.nan)
    out[:, sk.segment_joint] = res.positions
    for s in range(len(sk.segment_names)):
        own = [p for p in range(len(sk.point_names))
               if sk.point_segment[p] == s and p != sk.segment_joint[s]]
        if own and not np.any(sk.parents == s):
            out[:, own[0]] = res.end_sites[:, s]
    return out


@pytest.mark.parametrize("unit", [1.0, 0.01])
def test_fk_of_written_file_reproduces_the_points(sk, tmp_path, unit):
    chi = _poses(sk)
    path = tmp_path / "motion.bvh"
    export_bvh(path, sk, chi, fps=30.0, unit=unit)
    m = read_bvh(path)
    res = fk(m, scale=unit)
    P = _bvh_points(sk, res)
    assert np.all(np.isfinite(P))
    assert np.abs(P - sk.points(chi)).max() < 1e-6
    # the unit is recognized from the skeleton's height without being told
    assert fk(m).scale == pytest.approx(unit)


def test_structure(sk, tmp_path):
    chi = _poses(sk, 5)
    m = export_bvh(tmp_path / "m.bvh", sk, chi, fps=25.0)
    assert m.names == [BVH_JOINT_NAMES[n] for n in sk.segment_names]
    assert m.parents[0] == -1 and np.array_equal(m.parents, sk.parents)
    assert m.channels[0] == ("Xposition", "Yposition", "Zposition") + ROOT_ROTATION_ORDER
    assert all(ch == BVH_ROTATION_ORDER for ch in m.channels[1:])
    assert m.n_frames == 5 and m.fps == pytest.approx(25.0)
    leaves = [s for s in range(len(sk.segment_names)) if not np.any(sk.parents == s)]
    assert [s for s, e in enumerate(m.end_sites) if e is not None] == leaves
    assert np.all(m.offsets[0] == 0.0)
    text = (tmp_path / "m.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT Hips\n") and "\nMOTION\nFrames: 5\n" in text
    assert text.count("End Site") == 5


def test_y_up_axes(sk):
    """The file is y up with the subject facing +z at rest (what BVH tools expect): the head is
    above the pelvis along +y, the toes are in front of the ankles along +z, and the subject's
    left is +x (the inverse of hullcap.bvh's z-up conversion)."""
    m = skeleton_motion(sk, np.zeros((1, sk.n_dofs)), fps=30.0)
    seg = {n: i for i, n in enumerate(sk.segment_names)}
    assert m.offsets[seg["upper_torso"], 1] > 0.1  # waist above pelvis
    assert m.end_sites[seg["left_foot"]][2] > 0.05  # toe end ahead of the ankle
    assert m.offsets[seg["left_thigh"], 0] > 0.03  # left hip on +x


def test_channels_are_continuous(sk):
    """Euler angles are chosen frame to frame: a subject turning round twice (with some lean)
    and an elbow bending past 90° give smooth curves, no ±180°/360° jumps."""
    n = 60
    chi = np.zeros((n, sk.n_dofs))
    chi[:, 3] = np.linspace(0, 4 * np.pi, n)  # yaw about the vertical
    chi[:, 5] = 0.3 * np.sin(np.linspace(0, 6, n))  # lean
    chi[:, sk.dof_names.index("left_elbow_rx")] = np.linspace(0, np.deg2rad(150), n)
    chi = sk.clip(chi)
    m = skeleton_motion(sk, chi, fps=30.0)
    steps = np.abs(np.diff(m.values[:, 3:], axis=0))
    assert steps.max() < 15.0  # degrees per frame: 720° over 59 steps is 12.2°
    # and the root's yaw channel carries the turn: 720° in total
    yaw = m.values[:, 3 + ROOT_ROTATION_ORDER.index("Yrotation")]
    assert abs(yaw[-1] - yaw[0]) == pytest.approx(720.0, abs=1.0)


def test_input_errors(sk, tmp_path):
    with pytest.raises(HullcapError, match="shape"):
        skeleton_motion(sk, np.zeros((3, 7)), fps=30)
    with pytest.raises(HullcapError, match="fps"):
        skeleton_motion(sk, np.zeros((3, sk.n_dofs)), fps=0)
    with pytest.raises(HullcapError, match="finite"):
        bad = np.zeros((2, sk.n_dofs))
        bad[1, 5] = np.nan
        skeleton_motion(sk, bad, fps=30)
    with pytest.raises(HullcapError, match="no frames"):
        skeleton_motion(sk, np.zeros((0, sk.n_dofs)), fps=30)
