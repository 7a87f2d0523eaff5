"""``motion.bvh`` as other tools read it: parsed by the PyPI ``bvh`` package, FK written here.

Nothing of hullcap's own BVH code is used to get the positions: the file is parsed by
``bvh.Bvh`` (a third-party tokenizer), and forward kinematics follows the format as Blender and
MotionBuilder read it: per joint ``R`` = the product of its rotation channels in file order
(intrinsic, degrees), a child at ``parent_pos + parent_R @ (offset + position channels)``.
The result is compared with ``joints.npz`` of the same run, in the tracker's output and after
the surface stage (which rewrites both files from its refined poses).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from bvh import Bvh

import hullcap
from hullcap.demo import demo_clip_path
from hullcap.export_bvh import BVH_JOINT_NAMES
from hullcap.pipeline import write_motion_bvh
from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.track.apf import APFConfig
from hullcap.track.options import TrackOptions
from hullcap.track.run import track_take

FPS = 30
N_FRAMES = 5
TOL_M = 0.5e-3  # 0.5 mm; the file's floats are repr-exact, so the real gap is ~1e-15 m

# BVH (y up, the subject facing +z, +x the subject's left) to hullcap's world (z up, facing +y,
# +x the subject's right): (x, y, z) -> (-x, z, y), a proper rotation (det +1).
BVH_TO_WORLD = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def _axis_rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def independent_fk(mocap: Bvh) -> tuple[list[str], np.ndarray, dict[str, np.ndarray]]:
    """Joint names, their positions (F, J, 3) and end-site positions {joint: (F, 3)}, file units
    and axes, from a parsed file (channel values straight from the ``bvh`` package)."""
    names = mocap.get_joints_names()
    joints = mocap.get_joints()
    F = mocap.nframes
    pos = np.zeros((F, len(names), 3))
    rot = np.zeros((F, len(names), 3, 3))
    ends: dict[str, np.ndarray] = {}
    for j, name in enumerate(names):
        p = mocap.joint_parent_index(name)
        offset = np.array(mocap.joint_offset(name))
        chans = mocap.joint_channels(name)
        vals = np.array(mocap.frames_joint_channels(name, chans), dtype=float).reshape(F, len(chans))
        end = list(joints[j].filter("End"))
        end_off = np.array([float(v) for v in end[0]["OFFSET"]]) if end else None
        for f in range(F):
            R = np.eye(3)
            t = offset.copy()
            for c, v in zip(chans, vals[f]):
                if c.endswith("rotation"):
                    R = R @ _axis_rot(c[0], v)  # intrinsic: later channels apply in the rotated frame
                else:
                    t["XYZ".index(c[0])] += v
            if p < 0:
                pos[f, j], rot[f, j] = t, R
            else:
                pos[f, j] = pos[f, p] + rot[f, p] @ t
                rot[f, j] = rot[f, p] @ R
            if end_off is not None:
                ends.setdefault(name, np.zeros((F, 3)))[f] = pos[f, j] + rot[f, j] @ end_off
    return names, pos, ends


def _spec_map() -> tuple[dict[str, str], dict[str, str]]:
    """BVH joint name -> its segment's proximal joint point, and a leaf's BVH name -> its
    segment's end point (the packaged spec, read as plain JSON; names per BVH_JOINT_NAMES)."""
    spec = json.loads((Path(hullcap.__file__).parent / "data" / "skeleton.json").read_text())
    joint = {BVH_JOINT_NAMES[s["name"]]: s["joint"] for s in spec["segments"]}
    end = {BVH_JOINT_NAMES[s["name"]]: s["end"] for s in spec["segments"] if "end" in s}
    return joint, end


def _file_unit(mocap: Bvh) -> float:
    """Metres per file unit, from the rest skeleton's height along y (a person: 1–2.5 m); checks
    that y is up (BVH's convention, what docs/outputs.md says the file is)."""
    names = mocap.get_joints_names()
    rest = np.zeros((len(names), 3))
    pts = []
    for j, (name, jt) in enumerate(zip(names, mocap.get_joints())):
        p = mocap.joint_parent_index(name)
        rest[j] = np.array(mocap.joint_offset(name)) + (rest[p] if p >= 0 else 0.0)
        pts.append(rest[j])
        for e in jt.filter("End"):
            pts.append(rest[j] + np.array([float(v) for v in e["OFFSET"]]))
    extent = np.ptp(np.array(pts), axis=0)
    assert extent[1] > max(extent[0], extent[2]), f"the rest skeleton is not y up: extent {extent}"
    h = float(extent[1])
    for unit in (1.0, 0.01, 0.001):
        if 1.0 <= h * unit <= 2.5:
            return unit
    raise AssertionError(f"rest skeleton {h} file units tall: not a person in m, cm or mm")


def _parse(path: Path):
    text = path.read_text()
    mocap = Bvh(text)
    names, pos, ends = independent_fk(mocap)
    return mocap, text, names, pos, ends


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    root = tmp_path_factory.mktemp("bvh_interop")
    take = synthesize(demo_clip_path(), root / "take", frames=(0, N_FRAMES), fps=FPS, rig="ring8", seed=0).out
    # a rough, fast tracking (one pass, one ICP round): the test is about the file, not accuracy
    track_take(take, root / "run", init_joints="truth", config=APFConfig(n_layers=3, n_particles=30),
               options=TrackOptions(relabel=False, icp_rounds=1), progress=False)
    write_motion_bvh(root / "run", open_take(take).fps)  # as hullcap track and hullcap run's exports do
    return take, root / "run"


def _check_against_joints(run: Path) -> float:
    mocap, text, names, pos, ends = _parse(run / "motion.bvh")
    unit = _file_unit(mocap)
    assert unit == 1.0, "docs/outputs.md says motion.bvh is in metres"
    with np.load(run / "joints.npz", allow_pickle=False) as z:
        jn = [str(n) for n in z["names"]]
        P = z["positions"]
    assert P.shape == (N_FRAMES, 20, 3)
    joint_of, end_of = _spec_map()
    # every one of the 20 named points is a BVH joint or an end site, exactly once
    covered = [joint_of[n] for n in names] + [end_of[n] for n in ends]
    assert sorted(covered) == sorted(jn)
    worst = 0.0
    for j, n in enumerate(names):
        w = pos[:, j] @ BVH_TO_WORLD.T * unit
        worst = max(worst, float(np.abs(w - P[:, jn.index(joint_of[n])]).max()))
    for n, e in ends.items():
        w = e @ BVH_TO_WORLD.T * unit
        worst = max(worst, float(np.abs(w - P[:, jn.index(end_of[n])]).max()))
    assert worst < TOL_M, f"BVH joints differ from joints.npz by {worst * 1000:.4f} mm"
    # the motion actually moves (a file of rest poses would compare well on frame 0 only)
    assert np.abs(P[-1] - P[0]).max() > 0.01
    return worst


def _check_structure(run: Path) -> None:
    """Counts a second reading agrees on: the bvh package's, and the raw text's."""
    mocap, text, names, _, ends = _parse(run / "motion.bvh")
    assert mocap.nframes == N_FRAMES == len(mocap.frames)
    assert mocap.frame_time == pytest.approx(1.0 / FPS, rel=1e-12)
    assert len(names) == 15 and len(ends) == 5
    n_ch = 0
    for n in names:
        ch = mocap.joint_channels(n)
        declared = int(mocap.get_joint(n)["CHANNELS"][0])
        assert declared == len(ch) == len(set(ch))
        rot = [c for c in ch if c.endswith("rotation")]
        assert sorted(c[0] for c in rot) == ["X", "Y", "Z"]
        if mocap.joint_parent_index(n) < 0:
            assert ch[:3] == ["Xposition", "Yposition", "Zposition"] and len(ch) == 6
        else:
            assert len(ch) == 3
        n_ch += len(ch)
    assert all(len(row) == n_ch for row in mocap.frames)
    # the raw text: one ROOT, braces balanced, numbers finite
    assert text.count("ROOT ") == 1 and text.count("{") == text.count("}")
    vals = np.array(mocap.frames, dtype=float)
    assert np.all(np.isfinite(vals))
    # and hullcap's own reader sees the same hierarchy (names, parents, offsets)
    from hullcap.bvh import read_bvh

    m = read_bvh(run / "motion.bvh")
    assert m.names == names
    assert [int(p) for p in m.parents] == [mocap.joint_parent_index(n) for n in names]
    assert np.array_equal(m.offsets, np.array([mocap.joint_offset(n) for n in names]))
    assert np.array_equal(m.values, vals)


def _check_is_sharp(run: Path, tmp: Path) -> str:
    """The comparison is sharp: the same numbers read with the joints' rotation channels listed
    in another order (what a reader that ignored CHANNELS would see) miss by far more than TOL_M."""
    text = (run / "motion.bvh").read_text()
    bad = text.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Xrotation Yrotation Zrotation")
    assert bad != text
    tmp.mkdir()
    (tmp / "motion.bvh").write_text(bad)
    (tmp / "joints.npz").write_bytes((run / "joints.npz").read_bytes())
    with pytest.raises(AssertionError, match="differ from joints.npz") as err:
        _check_against_joints(tmp)
    return str(err.value).splitlines()[0]


def test_motion_bvh_read_by_pypi_bvh_matches_joints_npz(tracked, tmp_path):
    # one test for both stages: with pytest-xdist a second test could land on another worker
    # and track the take again there
    from hullcap.surface.stage import SurfaceOptions, surface_run

    take, run = tracked
    _check_structure(run)
    print(f"tracker: motion.bvh vs joints.npz max {_check_against_joints(run) * 1000:.2e} mm")
    print(f"wrong channel order: {_check_is_sharp(run, tmp_path / 'bad')}")

    # the surface stage rewrites poses.npz, joints.npz and motion.bvh from its refined poses
    before = (run / "motion.bvh").read_text()
    surface_run(run, take, options=SurfaceOptions(iterations=1, ply=False))
    with np.load(run / "poses.npz", allow_pickle=False) as z:
        assert str(z["stage"]) == "surface"
    assert (run / "motion.bvh").read_text() != before
    _check_structure(run)
    print(f"surface stage: motion.bvh vs joints.npz max {_check_against_joints(run) * 1000:.2e} mm")
