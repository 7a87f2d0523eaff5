"""Initial joints checked against the data: a joints file (``--init-joints``) that is malformed,
in another unit or world frame, shifted, with a point misplaced, or with left and right swapped
stops with exit 2 and a message naming the file, the points at fault and what to do, before
anything is written; good files (the synthetic takes' ground truth, many poses) pass silently.

Every case goes through the CLI (``hullcap template``, the cheapest command that reaches the
check; one ``hullcap track``) on one tiny synthetic take, into an output folder that already
holds a template (unchanged after a failure, sha256 before and after).
"""

from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from cli_helpers import VOXEL, assert_error, digest, run_cli

from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapError, TakeError
from hullcap.skeleton_spec import point_names
from hullcap.synth import synthesize
from hullcap.take import read_joints_json
from hullcap.template import Template



def _swap_name(n: str) -> str:
    return n.replace("left_", "\0").replace("right_", "left_").replace("\0", "right_")


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A 3-frame take and, in ``tpl/``, its template from the ground-truth joints file."""
    root = tmp_path_factory.mktemp("init-joints")
    synthesize(demo_clip_path(), root / "take", frames=(0, 3), fps=30, rig="ring8", seed=0, progress=False)
    rc = run_template(root / "take", root / "tpl", root / "take" / "groundtruth" / "init_joints.json")
    assert rc == 0
    return root


def run_template(take, out, joints, capsys=None, *more):
    argv = ["template", take, "--out", out, "--init-joints", joints, "--voxel-size", VOXEL, *more]
    if capsys is None:
        from hullcap.cli import main

        return main([str(a) for a in argv])
    return run_cli(capsys, *argv)


def good_doc(base: Path) -> dict:
    return json.loads((base / "take" / "groundtruth" / "init_joints.json").read_text())


def _points(doc, fn) -> dict:
    d = copy.deepcopy(doc)
    d["points"] = {n: fn(n, np.array(p, dtype=float)) for n, p in d["points"].items()}
    return d


def _scaled(doc, k, units=None):
    d = _points(doc, lambda n, p: list(p * k))
    d.pop("units")
    if units:
        d["units"] = units
    return d


def _off(doc, name, dist):
    """``name`` moved ``dist`` m horizontally away from the points' centre."""
    P = np.array(list(doc["points"].values()))
    c = P.mean(axis=0)

    def move(n, p):
        if n != name:
            return list(p)
        v = p - c
        v[2] = 0.0
        return list(p + dist * v / np.linalg.norm(v))
    return _points(doc, move)


def _set(doc, name, value):
    d = copy.deepcopy(doc)
    d["points"][name] = value
    return d


#: fault -> (the file's document from the good one, words the error must hold)
FAULTS = {
    "mm_without_units": (lambda d: _scaled(d, 1000.0), ["look like millimetres", '"units": "mm"']),
    "cm_without_units": (lambda d: _scaled(d, 100.0), ["look like centimetres", '"units": "cm"']),
    "metres_said_mm": (lambda d: dict(d, units="mm"), ["look like metres", '"units": "m"']),
    "shifted_1m": (lambda d: _points(d, lambda n, p: list(p + [1.0, 0.0, 0.0])),
                   ["do not lie in the hull", "20 of 20 points", "shifted: moved by (-", "at least"]),
    "y_up": (lambda d: _points(d, lambda n, p: [p[0], p[2], p[1]]),
             ["do not lie in the hull", "along y", "y-up", "z-up", "(x, -z, y)"]),
    "wrist_off": (lambda d: _off(d, "left_wrist", 0.5), ["far outside the hull", "left_wrist", "misplaced"]),
    "toe_off": (lambda d: _off(d, "right_toe_end", 0.5), ["far outside the hull", "right_toe_end"]),
    "swapped": (lambda d: dict(d, points={_swap_name(n): p for n, p in d["points"].items()}),
                ["left and right are swapped", "feet point backwards", "swap every left_ and right_"]),
    "legs_swapped": (lambda d: dict(d, points={(_swap_name(n) if n.endswith(("hip", "knee", "ankle", "toe_end"))
                                                else n): p for n, p in d["points"].items()}),
                     ["swapped between the hips and the shoulders", "left_hip", "left_shoulder"]),
    "points_a_list": (lambda d: {"points": [[0, 0, 0]]}, ['"points" must be an object', "got list"]),
    "not_an_object": (lambda d: [d], ["not a joints file", "got list"]),
    "two_coordinates": (lambda d: _set(d, "neck", [0.0, 0.1]), ["point 'neck'", "three numbers"]),
    "a_string": (lambda d: _set(d, "waist", ["0", "0", "1"]), ["point 'waist'", "three numbers"]),
    "a_bool": (lambda d: _set(d, "waist", [0, True, 1]), ["point 'waist'", "three numbers"]),
    "nan": (lambda d: _set(d, "left_knee", [0.0, float("nan"), 0.5]), ["point 'left_knee'", "non-finite"]),
    "infinite": (lambda d: _set(d, "left_knee", [0.0, 1e999, 0.5]), ["point 'left_knee'", "non-finite"]),
    "unknown_name": (lambda d: _set(d, "left_thumb", [0.0, 0.0, 1.0]), ["unknown point names", "left_thumb"]),
    "missing_name": (lambda d: dict(d, points={n: p for n, p in d["points"].items() if n != "head_top"}),
                     ["lacks points", "head_top"]),
    "unknown_units": (lambda d: dict(d, units="furlong"), ['"units" is "furlong"', '"mm"']),
    "units_a_number": (lambda d: dict(d, units=1000), ['"units" is 1000']),
    "bad_frame": (lambda d: dict(d, frame="zero"), ['"frame" must be a frame number', '"zero"']),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_bad_joints_file_stops_the_template(capsys, base, tmp_path, fault):
    make, words = FAULTS[fault]
    f = tmp_path / f"{fault}.json"
    f.write_text(json.dumps(make(good_doc(base))))
    before, before_file = digest(base / "tpl"), digest(f)
    rc, err = run_template(base / "take", base / "tpl", f, capsys)
    assert_error(rc, err, "template", str(f), *words)
    assert digest(base / "tpl") == before and digest(f) == before_file


def test_duplicate_name(capsys, base, tmp_path):
    text = (base / "take" / "groundtruth" / "init_joints.json").read_text()
    f = tmp_path / "dup.json"
    f.write_text(text.replace('"points": {', '"points": {\n  "neck": [0, 0, 1.5],', 1))
    rc, err = run_template(base / "take", tmp_path / "tpl", f, capsys)
    assert_error(rc, err, "template", str(f), "'neck' appears more than once")
    assert not (tmp_path / "tpl").exists()


def test_good_file_does_not_warn(capsys, base, tmp_path):
    rc, err = run_template(base / "take", tmp_path / "tpl", base / "take" / "groundtruth" / "init_joints.json",
                           capsys)
    assert rc == 0 and "warning" not in err and "error" not in err, err
    a, b = Template.load(tmp_path / "tpl"), Template.load(base / "tpl")
    assert np.array_equal(a.points, b.points) and np.array_equal(a.voxel_labels, b.voxel_labels)


@pytest.mark.parametrize("units,k", [("mm", 1000.0), ("cm", 100.0), ("millimetres", 1000.0)])
def test_units_are_honoured(capsys, base, tmp_path, units, k):
    """Points times 1000 with "units": "mm" give the metre file's template, bit for bit."""
    f = tmp_path / "scaled.json"
    f.write_text(json.dumps(_scaled(good_doc(base), k, units)))
    rc, err = run_template(base / "take", tmp_path / "tpl", f, capsys)
    assert rc == 0 and "warning" not in err, err
    a, b = Template.load(tmp_path / "tpl"), Template.load(base / "tpl")
    np.testing.assert_allclose(a.points, b.points, rtol=0, atol=1e-12)
    assert np.array_equal(a.voxel_labels, b.voxel_labels) and np.array_equal(a.sample, b.sample)


def test_track_checks_the_joints_before_tracking(capsys, base, tmp_path):
    f = tmp_path / "swapped.json"
    f.write_text(json.dumps(FAULTS["swapped"][0](good_doc(base))))
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("a previous run's file")
    before = digest(out)
    rc, err = run_cli(capsys, "track", base / "take", "--out", out, "--init-joints", f, "--voxel-size", VOXEL,
                      "--frames", "0:2", "--no-progress")
    assert_error(rc, err, "track", str(f), "left and right are swapped")
    assert digest(out) == before


def test_a_hole_in_one_mask_is_not_blamed_on_the_joints(capsys, base, tmp_path):
    """A point outside the hull but inside all silhouettes but one (the hull lost that part) is
    the template's lopsided-limb warning, not a joints error."""
    import shutil

    import cv2

    from hullcap.take import mask_path, open_take, write_mask

    take = tmp_path / "take"
    shutil.copytree(base / "take", take)
    tk = open_take(take)
    names, gt = tk.groundtruth_joints()
    foot = gt[0, [names.index("left_ankle"), names.index("left_toe_end")]]
    cam = tk.cameras[0]
    m = cv2.imread(str(mask_path(take, cam.name, 0)), cv2.IMREAD_GRAYSCALE) > 0
    uv = cam.project(np.vstack([foot, foot.mean(axis=0)]))
    yy, xx = np.mgrid[:m.shape[0], :m.shape[1]]
    m[(xx - uv[2, 0]) ** 2 + (yy - uv[2, 1]) ** 2 < (0.9 * np.linalg.norm(uv[1] - uv[0]) + 12) ** 2] = False
    write_mask(mask_path(take, cam.name, 0), m)
    # the strict hull (every camera agrees): by default the template, as a run, allows one miss
    # where the masks have holes, which gives the foot back (below)
    rc, err = run_template(take, tmp_path / "tpl", take / "groundtruth" / "init_joints.json", capsys,
                           "--max-misses", "0")
    assert rc == 0, err
    warns = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(warns) == 1 and "left_foot has" in warns[0], err
    rc, err = run_template(take, tmp_path / "tpl1", take / "groundtruth" / "init_joints.json", capsys)
    warns = [ln for ln in err.splitlines() if "warning" in ln]
    assert rc == 0 and len(warns) == 1 and "carving every frame with one miss allowed" in warns[0], err


# ------------------------------------------------------------------ no false positives, many poses
#: (clip, clip frames at 120 Hz, take fps): a walk, a run, a cartwheel (upside down, sideways), a
#: dance and a traffic signaller's arm poses
POSES = [("07_01", (1, 241), 1.5), ("09_11", (1, 161), 3.0), ("49_08", (1, 577), 1.25),
         ("55_01", (1, 1801), 0.3), ("13_26", (1, 3001), 0.15)]


@pytest.fixture(scope="module")
def poses(tmp_path_factory, shared_data) -> list[tuple[Path, int]]:
    """Small takes of CMU clips whose frames are poses a second or more apart: (take, frame)."""
    root = tmp_path_factory.mktemp("poses")
    out = []
    for clip, frames, fps in POSES:
        take = root / clip
        synthesize(shared_data / "motion" / "cmu" / f"{clip}.bvh", take, frames=frames, fps=fps, rig="ring8",
                   progress=False)
        n = len(json.loads((take / "take.json").read_text())["frames"])
        out += [(take, f) for f in range(n)]
    return out


def test_ground_truth_of_many_poses_passes_and_swapped_fails(capsys, poses, tmp_path):
    """The first frame's joints of every pose: no warning from the true ones, the error from the
    left/right-swapped ones."""
    names = point_names()
    assert len(poses) >= 15
    for take, frame in poses:
        gn = [str(n) for n in np.load(take / "groundtruth" / "joints.npz")["names"]]
        P = np.load(take / "groundtruth" / "joints.npz")["positions"][frame]
        pts = {n: [float(x) for x in P[gn.index(n)]] for n in names}
        good, bad = tmp_path / f"{take.name}-{frame}.json", tmp_path / f"{take.name}-{frame}-swapped.json"
        good.write_text(json.dumps({"units": "m", "frame": frame, "points": pts}))
        bad.write_text(json.dumps({"units": "m", "frame": frame,
                                   "points": {_swap_name(n): p for n, p in pts.items()}}))
        rc, err = run_template(take, tmp_path / "tpl", good, capsys, "--frame", frame)
        assert rc == 0 and "warning" not in err, (take.name, frame, err)
        rc, err = run_template(take, tmp_path / "tpl", bad, capsys, "--frame", frame)
        assert_error(rc, err, "template", str(bad), "left and right are swapped")


# ------------------------------------------------------------------------------ the reader, fuzzed
_json = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True) | st.text(max_size=6),
                     lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=12), kids,
                                                                              max_size=4), max_leaves=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=_json, units=st.sampled_from([None, "m", "mm", "x", 3]))
def test_reader_raises_only_take_errors(tmp_path, doc, units):
    """Any JSON value, or a valid file with one point replaced by it: a dict of 20 finite (3,)
    points, or TakeError naming the file."""
    names = point_names()
    f = tmp_path / "j.json"
    for variant in (doc, {"units": units, "points": {**{n: [0.0, 0.0, 1.0] for n in names}, "neck": doc}}):
        f.write_text(json.dumps(variant))
        try:
            pts = read_joints_json(f)
        except TakeError as exc:
            assert str(f) in str(exc)
            continue
        assert sorted(pts) == sorted(names)
        assert all(p.shape == (3,) and np.all(np.isfinite(p)) for p in pts.values())


def test_reader_file_problems(tmp_path):
    with pytest.raises(TakeError, match="joints file is missing"):
        read_joints_json(tmp_path / "none.json")
    with pytest.raises(TakeError, match="cannot read"):
        read_joints_json(tmp_path)
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(TakeError, match="cannot read"):
        read_joints_json(tmp_path / "bin.json")
    (tmp_path / "deep.json").write_text("[" * 100000)
    with pytest.raises(HullcapError, match="not a joints file"):
        read_joints_json(tmp_path / "deep.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        (tmp_path / "big.json").write_text(json.dumps({"points": {n: [10 ** 400, 0, 0] for n in point_names()}}))
        with pytest.raises(TakeError, match="non-finite"):
            read_joints_json(tmp_path / "big.json")


@pytest.mark.parametrize("clip, seed", [("09_11", 0), ("07_01", 1), ("09_11", 2), ("55_01", 0)])
def test_true_joints_pass_over_eroded_and_holed_masks(shared_data, tmp_path, clip, seed):
    """Eroded and holed masks lose the hull's hand and toe tips (an end point on the surface
    misses the silhouettes of several cameras): the true joints are still not a joints error,
    since the ends' bones show where they are."""
    from hullcap.initcheck import check_init_joints
    from hullcap.synth import Noise
    from hullcap.take import open_take
    from hullcap.track.framehulls import frame_hull

    take = tmp_path / "take"
    synthesize(shared_data / "motion" / "cmu" / f"{clip}.bvh", take, frames=(1, 161), fps=30, rig="ring8",
               noise=Noise.parse(["erode=2,blobs=3,holes=2"]), seed=seed, progress=False)
    tk = open_take(take)
    names, gt = tk.groundtruth_joints()
    hull = frame_hull(tk, tk.frames[0], 0.01, None, 1.0)
    views = [(c, tk.mask(tk.frames[0], c.name)) for c in tk.cameras]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_init_joints(gt[0], hull, "truth", names, views=views)
