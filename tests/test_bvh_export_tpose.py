"""motion.bvh's rest is a T-pose with CMU / MotionBuilder joint names (issue 26).

The file's rest (all channels zero) has the spine straight up, the arms horizontal out to the
sides and the legs straight down; its joints are named as :data:`hullcap.export_bvh.BVH_JOINT_NAMES`
says, names the retargeter's CMU map knows; its FK (ours and the independent ``bvh`` package's)
gives the tracked points at every frame; and ``hullcap synth --motion`` reads it back onto the
body rig, whose joints then follow the tracked ones.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from bvh import Bvh
from test_bvh_interop import BVH_TO_WORLD, independent_fk

from hullcap.body import load_body
from hullcap.bvh import fk, read_bvh, rest_fk
from hullcap.cli import main
from hullcap.demo import demo_clip_path
from hullcap.export_bvh import BVH_JOINT_NAMES, export_bvh
from hullcap.retarget import CMU_NAME_MAP, resolve_name_map
from hullcap.skeleton import Skeleton
from hullcap.synth import pose_clip

FPS = 30.0
#: degrees a T-pose bone may lean off its axis
TILT_DEG = 1e-6
#: metres the file's FK may differ from the tracked points
FK_TOL = 1e-5
#: issue 26's floor: mean absolute point error (mm) of the body re-synthesized from motion.bvh
ROUND_TRIP_MM = 5.0


@pytest.fixture(scope="module")
def stride() -> Skeleton:
    """A skeleton built mid-stride (the demo clip's first frame on the body: knee and elbows bent)."""
    _, _, P, _ = pose_clip(demo_clip_path(), frames=(0, 1), fps=None)
    return Skeleton.from_points(P[0])


def _poses(sk: Skeleton, n: int = 12, seed: int = 0) -> np.ndarray:
    """(n, 42) in-limit poses: frame 0 the rest (the tracked first frame), then random joints, a turn and a walk."""
    rng = np.random.default_rng(seed)
    chi = np.zeros((n, sk.n_dofs))
    chi[:, 6:] = rng.normal(0.0, 0.3, (n, sk.n_dofs - 6))
    chi[:, 0] = np.linspace(0.0, 0.6, n)
    chi[:, 3] = np.linspace(0.0, 2.0, n)
    chi = sk.clip(chi)
    chi[0] = 0.0
    return chi


def _angle_deg(v: np.ndarray, axis) -> float:
    v = np.asarray(v, float)
    return float(np.degrees(np.arccos(np.clip(np.dot(v, axis) / np.linalg.norm(v), -1.0, 1.0))))


@pytest.mark.parametrize("which", ["stride", "rest body"])
def test_rest_is_a_t_pose(stride, tmp_path, which):
    sk = stride if which == "stride" else Skeleton.from_points(load_body().points())
    path = tmp_path / "motion.bvh"
    export_bvh(path, sk, _poses(sk, 3), FPS)
    m = read_bvh(path)
    r = rest_fk(m, scale=1.0)  # world, z up, subject's right +x, facing +y
    pos = {n: r.positions[0, i] for i, n in enumerate(m.names)}
    end = {n: r.end_sites[0, i] for i, n in enumerate(m.names)}
    up, down, fwd = (0, 0, 1), (0, 0, -1), (0, 1, 0)
    assert _angle_deg(pos["Spine"] - pos["Hips"], up) < TILT_DEG
    assert _angle_deg(pos["Neck"] - pos["Spine"], up) < 10.0  # the chest keeps its shape, upright
    assert _angle_deg(end["Neck"] - pos["Neck"], up) < TILT_DEG
    for side, out in (("Left", (-1, 0, 0)), ("Right", (1, 0, 0))):
        arm = [pos[f"{side}Arm"], pos[f"{side}ForeArm"], pos[f"{side}Hand"], end[f"{side}Hand"]]
        for a, b in itertools.pairwise(arm):
            assert _angle_deg(b - a, out) < TILT_DEG
        leg = [pos[f"{side}UpLeg"], pos[f"{side}Leg"], pos[f"{side}Foot"]]
        for a, b in itertools.pairwise(leg):
            assert _angle_deg(b - a, down) < TILT_DEG
        assert _angle_deg(end[f"{side}Foot"] - pos[f"{side}Foot"], fwd) < TILT_DEG
    # shoulders and hips square: their left-right lines in the x-z plane, nearly along x
    for a, b in (("LeftArm", "RightArm"), ("LeftUpLeg", "RightUpLeg")):
        d = pos[b] - pos[a]
        assert abs(d[1]) < 1e-9 and _angle_deg(d, (1, 0, 0)) < 5.0
    # the rest keeps the skeleton's bone lengths
    J = sk.rest_points[sk.segment_joint]
    for s, p in enumerate(sk.parents):
        if p >= 0:
            assert np.linalg.norm(m.offsets[s]) == pytest.approx(np.linalg.norm(J[s] - J[p]), abs=1e-9)


def test_names_are_the_documented_cmu_names(stride, tmp_path):
    path = tmp_path / "motion.bvh"
    export_bvh(path, stride, _poses(stride, 2), FPS)
    m = read_bvh(path)
    assert m.names == [BVH_JOINT_NAMES[n] for n in stride.segment_names]
    assert len(set(m.names)) == 15 and set(m.names) <= set(CMU_NAME_MAP)
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT Hips\n")
    # every joint drives the rig bone of the same name; the rig root is among them
    nmap = resolve_name_map(m, load_body().rig)
    assert nmap == {n: n for n in m.names}


@pytest.mark.parametrize("unit", [1.0, 0.01])
def test_fk_equals_tracked_points_every_frame(stride, tmp_path, unit):
    sk = stride
    chi = _poses(sk)
    path = tmp_path / "motion.bvh"
    export_bvh(path, sk, chi, FPS, unit=unit)
    P = sk.points(chi)  # (F, 20, 3) the tracked points
    seg_of_joint = {BVH_JOINT_NAMES[s]: sk.point_names[sk.segment_joint[i]] for i, s in enumerate(sk.segment_names)}
    # ours
    m = read_bvh(path)
    res = fk(m, scale=unit)
    for j, n in enumerate(m.names):
        assert np.abs(res.positions[:, j] - P[:, sk.point_names.index(seg_of_joint[n])]).max() < FK_TOL
    # the independent bvh package's reading, frame 0 (the tracked first frame) included
    mocap = Bvh(path.read_text())
    names, pos, ends = independent_fk(mocap)
    for j, n in enumerate(names):
        w = pos[:, j] @ BVH_TO_WORLD.T * unit
        assert np.abs(w - P[:, sk.point_names.index(seg_of_joint[n])]).max() < FK_TOL
    for n, e in ends.items():
        s = [BVH_JOINT_NAMES[x] for x in sk.segment_names].index(n)
        own = [p for p in range(len(sk.point_names)) if sk.point_segment[p] == s and p != sk.segment_joint[s]]
        assert np.abs(e @ BVH_TO_WORLD.T * unit - P[:, own[0]]).max() < FK_TOL
    assert len(ends) == 5


def test_synth_reads_hullcap_bvh_back(stride, tmp_path):
    """``hullcap synth --motion RUN/motion.bvh`` renders the tracked motion: the body's points follow
    the tracked ones in absolute world positions (retarget's "points" alignment and "clip"
    placement), within the 5 mm floor of issue 26; what is left is the tracked skeleton's rest
    shape (the body at the demo clip's first frame) that the rig's links cannot take: the
    clavicles' and the neck's."""
    sk = stride
    chi = _poses(sk, 4)
    run = tmp_path / "run"
    run.mkdir()
    export_bvh(run / "motion.bvh", sk, chi, FPS)
    out = tmp_path / "T"
    # no --frames/--fps: a motion.bvh hullcap wrote is read from its frame 0 at its own rate
    rc = main(["synth", "--motion", str(run / "motion.bvh"),
               "--rig", "ring8", "--out", str(out)])
    assert rc in (0, None)
    with np.load(out / "groundtruth" / "joints.npz", allow_pickle=False) as z:
        names = [str(n) for n in z["names"]]
        Q = z["positions"]
    P = sk.points(chi)
    assert names == list(sk.point_names) and Q.shape == P.shape
    err = np.linalg.norm(Q - P, axis=-1)  # (F, 20) metres, absolute
    assert err.mean() < ROUND_TRIP_MM / 1000, f"absolute point error {err.mean() * 1000:.2f} mm"
    joints = list(sk.segment_joint)  # the 15 joints: only the shoulders' rest shape differs
    assert err[:, joints].mean() < 0.0015, f"absolute joint error {err[:, joints].mean() * 1000:.2f} mm"
    assert err.max() < 0.006, f"worst point {err.max() * 1000:.2f} mm"  # the head top, its neck bent
    assert err[:, sk.segment_joint[0]].max() < 1e-9  # the root where the file puts it
    # limb bones point where the tracked ones point
    parents = np.asarray(sk.parents)
    for s in range(len(sk.segment_names)):
        if parents[s] < 0 or not sk.segment_names[s].split("_")[-1] in ("forearm", "shank", "hand", "foot"):
            continue
        a = P[:, sk.segment_joint[s]] - P[:, sk.segment_joint[parents[s]]]
        b = Q[:, sk.segment_joint[s]] - Q[:, sk.segment_joint[parents[s]]]
        cos = np.sum(a * b, -1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0, sk.segment_names[s]


def test_synth_defaults_tell_hullcap_bvh_from_cmu(stride, tmp_path, shared_data):
    """The CLI's clip defaults: a CMU clip skips its T-pose frame and is resampled to 30 fps; a
    hullcap motion.bvh starts at frame 0 at its own rate."""
    from hullcap.synth import TAKE_FPS, clip_defaults

    export_bvh(tmp_path / "motion.bvh", stride, _poses(stride, 3), 25.0)
    assert clip_defaults(tmp_path / "motion.bvh", None, None) == ("0:", 25.0)
    cmu = shared_data / "motion" / "cmu" / "07_01.bvh"
    assert clip_defaults(cmu, None, None) == ("1:", TAKE_FPS) and TAKE_FPS == 30.0
    assert clip_defaults(cmu, "5:9", 60.0) == ("5:9", 60.0)
