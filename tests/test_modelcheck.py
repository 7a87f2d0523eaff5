"""The skeleton checked against the silhouettes (:mod:`hullcap.track.modelcheck`): a wrong
initial skeleton (scaled 1.3x about the pelvis, left and right swapped, one joint 0.3 m off) is
flagged at frame 0 in every case of a table over takes, motions, rigs and seeds, the confidence
falls with it, and the correct skeletons (the truth of every take, the demo's automatic one) are
not flagged.

Each take is one frame of a CMU clip (``hullcap synth``); the flag is what ``hullcap track``
raises or warns at the template frame (:func:`frame0_verdict`), on the skeleton alone (the file
check :mod:`hullcap.initcheck` catches most of these before, and an automatic fit or a given
template never meets it).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from hullcap.carve import carve_frame
from hullcap.skeleton_spec import point_names, segment_names
from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.track.confidence import confidence
from hullcap.track.modelcheck import (
    check_model,
    frame0_verdict,
    frame_terms,
    swap_names,
)

#: name: (clip, rig, seed, clip frames at 120 fps)
TAKES = {"walk8": ("07_01", "ring8", 0, (1, 9)), "run4": ("09_11", "ring4", 1, (1, 5)),
         "dance8": ("55_01", "ring8", 2, (41, 45)), "jump4": ("13_26", "ring4", 0, (1, 5)),
         "walkc4": ("08_02", "corners4", 1, (1, 5))}

#: (take, doctoring, argument): 3 scaled, 2 swapped, 5 single joints moved 0.3 m in a random
#: direction (the seed)
CASES = [("walk8", "scale", 1.3), ("run4", "scale", 1.3), ("walkc4", "scale", 1.3),
         ("dance8", "swap", None), ("jump4", "swap", None),
         ("walkc4", "move", ("left_knee", 0)), ("walk8", "move", ("right_wrist", 1)),
         ("run4", "move", ("left_elbow", 2)), ("dance8", "move", ("right_ankle", 3)),
         ("jump4", "move", ("neck", 4))]


def doctored(P: np.ndarray, kind: str, arg) -> np.ndarray:
    """Truth points ``P`` (20, 3) made wrong as the case says."""
    names = point_names()
    if kind == "scale":
        return P[0] + arg * (P - P[0])  # about the pelvis (point 0)
    if kind == "swap":
        return P[[names.index(n) for n in swap_names(names)]]
    name, seed = arg
    v = np.random.default_rng(seed).normal(size=3)
    Q = P.copy()
    Q[names.index(name)] += 0.3 * v / np.linalg.norm(v)
    return Q


@pytest.fixture(scope="module")
def takes(tmp_path_factory, shared_data) -> dict:
    """name -> (take, masks, hull, truth points (20, 3)) of frame 0."""
    root = tmp_path_factory.mktemp("modelcheck")
    out = {}
    for name, (clip, rig, seed, frames) in TAKES.items():
        synthesize(shared_data / "motion" / "cmu" / f"{clip}.bvh", root / name, frames=frames, fps=30, rig=rig,
                   seed=seed, progress=False)
        tk = open_take(root / name)
        gn, gp = tk.groundtruth_joints()
        P = gp[0][[gn.index(n) for n in point_names()]]
        out[name] = (tk, tk.masks(tk.frames[0]), carve_frame(tk, tk.frames[0], voxel_size=0.01, tolerance_px=1.0), P)
    return out


def _verdict(takes, name: str, P: np.ndarray, source: str = "the case"):
    tk, masks, hull, _ = takes[name]
    r = check_model(P, tk.cameras, masks, hull=hull)
    return r, *frame0_verdict(r, tk.cameras, source)


def test_wrong_init_is_flagged_at_frame_0_in_10_of_10(takes):
    flagged, low = [], []
    for name, kind, arg in CASES:
        r, errors, warns = _verdict(takes, name, doctored(takes[name][3], kind, arg))
        flagged.append(bool(errors or warns))
        low.append(float(confidence(np.zeros((1, 15)), [0.0], frame_terms(r)[None])[0]))
        text = " ".join(errors + warns)
        if kind == "scale":
            assert errors and "x the hull's extent" in text and "--subject-height" in text, text
        if kind == "swap":
            assert errors and "left and right look swapped" in text, text
    assert sum(flagged) == len(CASES) == 10, list(zip(CASES, flagged))
    # a wrong skeleton is not a confident one: at most 0.7 (a correct one reads 1, below)
    assert max(low) <= 0.7, list(zip(CASES, low))


def test_correct_skeletons_are_not_flagged(takes):
    for name in TAKES:
        r, errors, warns = _verdict(takes, name, takes[name][3])
        assert not errors and not warns, (name, errors, warns)
        assert confidence(np.zeros((1, 15)), [0.0], frame_terms(r)[None])[0] == 1.0
        assert r["extent_ratio"] < 1.02 and r["handedness"] > 1.5 > -1.5 > r["handedness_swapped"]


def test_automatic_skeleton_of_the_demo_is_not_flagged(tmp_path):
    from hullcap.autofit import fit_skeleton_to_hull
    from hullcap.demo import demo_clip_path

    synthesize(demo_clip_path(), tmp_path / "demo", frames=(0, 1), fps=30, rig="ring8", seed=0, progress=False)
    tk = open_take(tmp_path / "demo")
    hull = carve_frame(tk, 0, voxel_size=0.01, tolerance_px=1.0)
    P = fit_skeleton_to_hull(hull, rng=np.random.default_rng(0))
    r = check_model(P, tk.cameras, tk.masks(0), hull=hull)
    errors, warns = frame0_verdict(r, tk.cameras, "auto")
    assert not errors and not warns, errors + warns


def test_per_camera_and_limb_terms_name_the_misplaced_limb(takes):
    """A wrist moved 0.3 m: the right hand and forearm are out, the left limbs are not; a camera
    without a mask gives NaN there."""
    tk, masks, _, P = takes["walk8"]
    Q = doctored(P, "move", ("right_wrist", 1))
    r = check_model(Q, tk.cameras, [None] + list(masks[1:]))
    segs = segment_names()
    worst = {segs[s] for s in np.flatnonzero(r["limb_out"] > 0.25)}
    assert worst and worst <= {"right_forearm", "right_hand"}, worst
    assert np.isnan(r["outside"][0]).all() and np.isfinite(r["outside"][1:]).all()
    assert r["outside"][1:, segs.index("left_hand")].max() == 0.0


def test_track_warns_at_frame_0_and_the_confidence_falls(takes, tmp_path):
    """``track_take`` with a joints file whose neck is 0.3 m off (the file check only warns):
    the model check warns at frame 0 naming the head, and the frame's confidence is low;
    tracking.npz holds the model terms."""
    from hullcap.errors import HullcapWarning
    from hullcap.track.run import track_take

    tk, _, _, P = takes["jump4"]
    Q = doctored(P, "move", ("neck", 4))
    f = tmp_path / "joints.json"
    f.write_text(json.dumps({"units": "m", "points": {n: list(map(float, p)) for n, p in zip(point_names(), Q)}}))
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = track_take(tk.root, tmp_path / "run", frames="0:1", init_joints=f, progress=False)
    said = [str(x.message) for x in w if issubclass(x.category, HullcapWarning) and "silhouettes (" in str(x.message)]
    assert any("the head lies outside the silhouettes" in m for m in said), said
    assert res.confidence[0] <= 0.7
    z = np.load(Path(res.out) / "tracking.npz")
    assert z["model_limb_out"].shape == (1, 15) and z["model_limb_out"].max() > 0.25


def test_report_draws_the_skeleton_over_every_camera(takes, tmp_path):
    """The report's skeleton section holds a picture per shown frame (frame 0 first); the tracked
    joints project onto each camera's silhouette, and the tiles show them at those pixels; a
    skeleton 1.3x too large shows bone points out in every camera."""
    from hullcap.report import write_report
    from hullcap.report.sections.skeleton import JOINT_RGB, skeleton_pictures
    from hullcap.track.run import track_take

    tk, masks, _, P = takes["walk8"]
    res = track_take(tk.root, tmp_path / "run", frames="0:2", init_joints="truth", progress=False)
    html = write_report(res.out).read_text()
    sec = html[html.index('<section id="skeleton">'):]
    sec = sec[:sec.index("</section>")]
    assert "<h3>Frame 0" in sec and sec.count("<img") == 2, sec[:500]
    for name, tile, t_uv, frac in skeleton_pictures(tk, 0, res.joints[0], masks, 260):
        c = [cam.name for cam in tk.cameras].index(name)
        uv = np.rint(tk.cameras[c].project(res.joints[0])).astype(int)
        win = [masks[c][v - 2:v + 3, u - 2:u + 3].any() for u, v in uv]
        assert np.mean(win) >= 0.95, (name, np.mean(win))
        px = np.rint(t_uv).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < tile.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < tile.shape[0])
        drawn = [np.array_equal(tile[v, u], JOINT_RGB) for u, v in px[inside]]
        assert inside.all() and np.mean(drawn) >= 0.8, (name, np.mean(drawn))
        assert frac is not None and frac <= 0.02
    big = skeleton_pictures(tk, 0, doctored(P, "scale", 1.3), masks, 120)
    assert min(t[3] for t in big) > 0.05


def _joints_file(path: Path, P: np.ndarray) -> Path:
    path.write_text(json.dumps({"units": "m", "points": {n: [float(x) for x in p] for n, p in zip(point_names(), P)}}))
    return path


def test_cli_a_scaled_joints_file_says_how_much_larger(takes, tmp_path, capsys):
    """``hullcap template --init-joints`` with the truth scaled 1.3x: exit 2, the scale named."""
    from cli_helpers import assert_error, run_cli

    tk, _, _, P = takes["dance8"]
    f = _joints_file(tmp_path / "big.json", doctored(P, "scale", 1.3))
    rc, err = run_cli(capsys, "template", tk.root, "--out", tmp_path / "tpl", "--init-joints", f)
    assert_error(rc, err, "template", str(f), "x the hull's extent", "scaled", "--subject-height")
    assert not (tmp_path / "tpl" / "template.npz").exists()


def test_cli_track_stops_on_a_swapped_template(takes, tmp_path, capsys, monkeypatch):
    """A template built from swapped joints elsewhere (the file check bypassed), then ``hullcap
    track --template``: exit 2 at frame 0, saying left and right look swapped."""
    from cli_helpers import assert_error, run_cli

    import hullcap.initcheck
    from hullcap.template import make_template

    tk, _, _, P = takes["jump4"]
    with monkeypatch.context() as m:
        m.setattr(hullcap.initcheck, "check_init_joints", lambda *a, **k: None)
        make_template(tk.root, tmp_path / "tpl", joints=doctored(P, "swap", None), voxel_size=0.01)
    rc, err = run_cli(capsys, "track", tk.root, "--template", tmp_path / "tpl", "--out", tmp_path / "run",
                      "--frames", "0:1", "--no-progress")
    assert_error(rc, err, "track", "frame 0", "left and right look swapped", "swapped")


def test_an_automatic_skeleton_is_warned_not_stopped(takes):
    """The same sure finding stops given joints (TakeError) but only warns for ``auto``."""
    from hullcap.errors import HullcapWarning, TakeError
    from hullcap.track.modelcheck import raise_or_warn

    tk, masks, hull, P = takes["dance8"]
    r = check_model(doctored(P, "swap", None), tk.cameras, masks, hull=hull)
    with pytest.raises(TakeError, match="left and right look swapped"):
        raise_or_warn(r, tk.cameras, "given", "frame 0")
    with pytest.warns(HullcapWarning, match="left and right look swapped.*--init-joints FILE"):
        raise_or_warn(r, tk.cameras, "auto", "frame 0")
