"""Articulated tracking end to end (hullcap.track.run) on a short synthetic walk, and its
pieces: grid labelling, ICP refinement, resume, reproducibility, outputs, ``hullcap track``.

The take: CMU 07_01 (walk) on the ring8 rig, 1 cm voxels, clean masks, 8 frames at 30 fps; the
template from its first frame with the ground-truth joints (built once, reused by every run).
Reduced search budget (M = 5 layers, N = 40 particles) to keep the file fast.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hullcap.bvh import fk, read_bvh
from hullcap.cli import main
from hullcap.errors import HullcapError
from hullcap.metrics import evaluate_run
from hullcap.pipeline import surface_refiner, write_motion_bvh
from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.template import build_template
from hullcap.rigid import kabsch
from hullcap.spatial.lookup import grid_nearest, grid_nearest_reference
from hullcap.track.apf import APFConfig
from hullcap.track.backward import low_confidence_stretches, track_backward
from hullcap.track.confidence import confidence
from hullcap.track.icp import (
    SegmentICP,
    joint_targets,
    refine_pose,
    segment_twist_jacobian,
)
from hullcap.track.labels import label_reference
from hullcap.track.options import TrackOptions
from hullcap.track.run import track_take
from hullcap.track.tracker import STAGES, Tracker

N_FRAMES = 8
CFG = APFConfig(n_layers=5, n_particles=40)
OPTS = TrackOptions(relabel_layers=2)


@pytest.fixture(scope="module")
def scene(tmp_path_factory, shared_data):
    root = tmp_path_factory.mktemp("track")
    take = synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", root / "take",
                      frames=(1, 1 + 4 * N_FRAMES), fps=30.0, rig="ring8").out
    tk = open_take(take)
    tpl = build_template(tk, joints="groundtruth", carve_options={"tolerance_px": 1.0})
    return root, tk, tpl


@pytest.fixture(scope="module")
def run_a(scene):
    root, tk, tpl = scene
    res = track_take(tk, root / "a", method="apf-lm", config=CFG, options=OPTS, seed=3, template=tpl,
                     progress=False)
    write_motion_bvh(root / "a", tk.fps)  # as hullcap track and hullcap run's exports do
    return res, evaluate_run(root / "a", tk.root)


def test_tracking_accuracy_and_outputs(scene, run_a):
    root, tk, tpl = scene
    res, m = run_a
    assert res.frames == tk.frames and res.computed == N_FRAMES
    # measured (seed 3): 14.9 mm mean, worst joint 54 mm, segment distance 0.52 cm
    assert m["mpjpe_mm"] < 25.0
    assert m["max_joint_error_mm"] < 70.0
    assert m["segment_distance_cm"] < 1.2
    out = root / "a"
    with np.load(out / "joints.npz") as z:
        names, P = list(z["names"]), z["positions"]
    assert P.shape == (N_FRAMES, 20, 3) and names == list(tpl.point_names)
    with np.load(out / "poses.npz") as z:
        assert z["chi"].shape == (N_FRAMES, 42) and list(z["frames"]) == tk.frames
        assert len(z["dof_names"]) == 42
    with np.load(out / "tracking.npz") as z:
        assert z["segment_distance"].shape == (N_FRAMES, 15) and z["D"].shape == (N_FRAMES,)
        assert np.allclose(z["segment_distance"].mean(axis=1), z["D"])
        # a clean take tracked well: confident everywhere (the loss detector is tested in
        # test_confidence.py), the template frame agrees with its own hull exactly
        assert z["confidence"].shape == (N_FRAMES,) and z["outside"].shape == (N_FRAMES, 15)
        assert z["confidence"][0] > 0.95 and z["confidence"].min() > 0.7 and not z["lost"].any()
    assert m["lost_frames"] == [] and len(m["per_frame_confidence"]) == N_FRAMES
    # the template frame is the rest pose
    assert np.abs(res.chi[0]).max() == 0.0 and np.allclose(P[0], tpl.points)
    run = json.loads((out / "run.json").read_text())
    assert set(run["seconds_per_frame"]) == set(STAGES) and run["fps"] > 0
    assert run["seed"] == 3 and run["params"]["apf"]["n_particles"] == 40
    assert "numpy" in run["versions"] and run["frames"]["count"] == N_FRAMES


def test_bvh_reproduces_the_joints(scene, run_a):
    root, _, _ = scene
    res, _ = run_a
    m = read_bvh(root / "a" / "motion.bvh")
    r = fk(m)
    sk = scene[2].skeleton()
    assert np.abs(r.positions - res.joints[:, sk.segment_joint]).max() < 1e-6
    leaf = [s for s in range(15) if not np.any(sk.parents == s)]
    ends = [next(p for p in range(20) if sk.point_segment[p] == s and p != sk.segment_joint[s]) for s in leaf]
    assert np.abs(r.end_sites[:, leaf] - res.joints[:, ends]).max() < 1e-6


def test_resume_and_reproducibility(scene, run_a):
    """Half the take, then the whole take into the same folder: only the second half is computed
    and every number equals an uninterrupted run's with the same seed; a re-run of a finished
    folder computes nothing and changes nothing."""
    root, tk, tpl = scene
    res_a, _ = run_a
    half = f"{tk.frames[0]}:{tk.frames[N_FRAMES // 2]}"
    r1 = track_take(tk, root / "b", frames=half, config=CFG, options=OPTS, seed=3, template=tpl, progress=False)
    assert r1.computed == N_FRAMES // 2
    r2 = track_take(tk, root / "b", config=CFG, options=OPTS, seed=3, template=tpl, progress=False)
    assert r2.computed == N_FRAMES - N_FRAMES // 2
    assert np.array_equal(r2.chi, res_a.chi) and np.array_equal(r2.D, res_a.D)
    assert np.array_equal(r2.Dst, res_a.Dst)
    with np.load(root / "a" / "joints.npz") as za, np.load(root / "b" / "joints.npz") as zb:
        assert np.array_equal(za["positions"], zb["positions"])
    r3 = track_take(tk, root / "b", config=CFG, options=OPTS, seed=3, template=tpl, progress=False)
    assert r3.computed == 0 and np.array_equal(r3.chi, res_a.chi)
    assert json.loads((root / "b" / "run.json").read_text())["frames_computed_this_run"] == 0
    # other parameters in the same folder: refused, with the parameter named
    with pytest.raises(HullcapError, match="seed"):
        track_take(tk, root / "b", config=CFG, options=OPTS, seed=4, template=tpl, progress=False)


def test_plain_apf_run_and_local_memorization(scene, run_a):
    """Plain APF tracks the take too; and frame by frame, from the previous frame's true pose and
    the same labelled target, the search with local memorization ends at a lower D than plain
    APF at the same budget (M × N poses), seed for seed on nearly every frame."""
    from hullcap.carve import carve_frame
    from hullcap.track.apf import annealed_search

    root, tk, tpl = scene
    res = track_take(tk, root / "apf", frames=f"{tk.frames[0]}:{tk.frames[5]}", method="apf", config=CFG,
                     options=OPTS, seed=3, template=tpl, progress=False)
    m = evaluate_run(root / "apf", tk.root)
    assert res.run["params"]["method"] == "apf" and m["frames"] == 5 and m["mpjpe_mm"] < 30.0
    tr = Tracker(tpl, CFG, OPTS)
    _names, gt = tk.groundtruth_joints()
    chi_t = [tr.sk.fit_points(gt[0])]
    for f in range(1, N_FRAMES):
        chi_t.append(tr.sk.fit_points(gt[f], chi0=chi_t[-1], robust=False))
    wins, gaps = 0, []
    for f in range(1, N_FRAMES):
        hull = carve_frame(tk, tk.frames[f])
        tr.set_target(hull, tr.label(hull.centers, chi_t[f]), np.random.default_rng(f))
        D = {}
        for method in ("apf", "apf-lm"):
            cfg = APFConfig(n_layers=CFG.n_layers, n_particles=CFG.n_particles, method=method)
            D[method] = [annealed_search(chi_t[f - 1], tr.sk, tr.likelihood, cfg, np.random.default_rng(k),
                                         collision=tr.collision).D for k in range(2)]
        wins += sum(a < b for a, b in zip(D["apf-lm"], D["apf"]))
        gaps.append(np.mean(D["apf"]) - np.mean(D["apf-lm"]))
    # measured: 14 of 14, D lower by 4.6-14 mm (mean 8.7 mm)
    assert np.mean(gaps) > 0.002
    assert wins >= 10  # of 2 × 7 searches


def test_eval_json(scene, run_a, capsys):
    root, tk, _ = scene
    assert main(["eval", str(root / "a"), "--truth", str(tk.root), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for key in ("frames", "mpjpe_mm", "max_joint_error_mm", "per_joint_mm", "per_frame_mpjpe_mm",
                "segment_distance_cm", "per_segment_distance_cm", "ends_mm"):
        assert key in doc
    assert doc["frames"] == N_FRAMES and len(doc["per_frame_mpjpe_mm"]) == N_FRAMES


def test_grid_labeller_is_nearest_posed_voxel(scene):
    """The grid labeller gives each hull voxel the label of the nearest template voxel moved by
    its segment (the k-d tree answer), and its numpy twin the same."""
    from scipy.spatial import cKDTree

    _, tk, tpl = scene
    tr = Tracker(tpl, CFG, OPTS)
    _names, gt = tk.groundtruth_joints()
    chi = tr.sk.fit_points(gt[5])
    T = tr.sk.fk(chi)[0]
    from hullcap.carve import carve_frame

    c = carve_frame(tk, tk.frames[5]).centers
    lab, d = tr.labeller.label(c, T)
    posed = np.einsum("nij,nj->ni", T[tr.labels, :3, :3], tr.centres) + T[tr.labels, :3, 3]
    dk, ik = cKDTree(posed).query(c)
    near = dk < 0.025  # inside the grids' margin the lookups are (nearly always) exact
    assert (lab[near] == tr.labels[ik][near]).mean() > 0.999
    err = np.abs(d[near] - dk[near])
    assert (err < 1e-9).mean() > 0.995 and err.max() < 0.01
    lab2, d2 = label_reference(tr.labeller, c[::7], T)
    assert np.array_equal(lab2, lab[::7]) and np.allclose(d2, d[::7], atol=1e-9)


def test_icp_pieces(scene):
    _, tk, tpl = scene
    tr = Tracker(tpl, CFG, OPTS)
    sk = tr.sk
    rng = np.random.default_rng(0)
    # Kabsch recovers a rigid motion
    A = rng.normal(size=(50, 3))
    ang = 0.4
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    T = kabsch(A, A @ R.T + [0.1, -0.2, 0.3])
    assert np.allclose(T[:3, :3], R) and np.allclose(T[:3, 3], [0.1, -0.2, 0.3])
    # the twist Jacobian predicts small pose changes
    chi = sk.clip(rng.normal(0, 0.2, sk.n_dofs))
    T0, B = segment_twist_jacobian(sk, chi)
    d = rng.normal(0, 1e-4, sk.n_dofs)
    T1 = sk.fk(chi + d)[0]
    tw = np.einsum("sij,j->si", B, d)
    p = sk.rest_points[sk.segment_joint] @ np.eye(3)  # any points: the joints
    for s in range(15):
        x = T0[s, :3, :3] @ p[s] + T0[s, :3, 3]
        pred = x + np.cross(tw[s, :3], x) + tw[s, 3:]
        assert np.linalg.norm(pred - (T1[s, :3, :3] @ p[s] + T1[s, :3, 3])) < 1e-7
    # refinement from a perturbed pose on a frame's labelled hull: D drops, joints get closer
    from hullcap.carve import carve_frame

    _names, gt = tk.groundtruth_joints()
    f = 4
    chi_t = sk.fit_points(gt[f])
    hull = carve_frame(tk, tk.frames[f])
    lab = tr.label(hull.centers, chi_t)
    tr.set_target(hull, lab, np.random.default_rng(1))
    start = chi_t.copy()
    start[:3] += [0.02, -0.015, 0.01]
    start[6:] += np.deg2rad(4.0) * rng.standard_normal(36)
    start = sk.clip(start)
    e0 = np.linalg.norm(sk.points(start)[:15] - gt[f, :15], axis=1).mean()
    for method in ("segments", "articulated"):
        chi, D, _Dst, info = refine_pose(sk, start, tr.icp, tr.likelihood, hull.centers, lab, method=method)
        e1 = np.linalg.norm(sk.points(chi)[:15] - gt[f, :15], axis=1).mean()
        assert info["accepted"] and D < info["D_before"]
        assert e1 < 0.7 * e0, method
    # the numba registration is its plain reference, segment for segment
    T_start = sk.fk(start)[0]
    fast = tr.icp.register(T_start, tr.likelihood, hull.centers, lab)
    ref = tr.icp.register_reference(T_start, tr.likelihood, hull.centers, lab)
    assert np.abs(fast.T - ref.T).max() < 1e-9 and fast.iterations == ref.iterations
    np.testing.assert_allclose(fast.rms, ref.rms, atol=1e-12)
    np.testing.assert_allclose(fast.inliers, ref.inliers, atol=1e-12)
    assert np.nanmax(fast.rms) < 0.02
    # grid lookups: kernel and numpy twin agree
    g = tr.likelihood.target_grids[1]
    x = hull.centers[::50] + rng.normal(0, 0.02, (len(hull.centers[::50]), 3))
    a, b = grid_nearest(g, x), grid_nearest_reference(g, x)
    assert np.allclose(a[0], b[0]) and np.allclose(a[1], b[1])
    # joint targets: two estimates per joint, one per end
    X, idx = joint_targets(sk, sk.fk(chi_t)[0])
    assert np.bincount(idx, minlength=20).tolist().count(1) == 5 + 1  # 5 ends + the pelvis
    assert np.abs(X - sk.points(chi_t)[idx]).max() < 1e-9
    assert isinstance(tr.icp, SegmentICP)


def test_cli_and_errors(scene, tmp_path, capsys):
    _root, tk, tpl = scene
    tpl.save(tmp_path / "tpl")
    assert main(["track", str(tk.root), "--out", str(tmp_path / "c"), "--frames", f"{tk.frames[0]}:{tk.frames[3]}",
                 "--template", str(tmp_path / "tpl"), "--particles", "30", "--layers", "3", "--no-progress"]) == 0
    assert "tracked 3 frames" in capsys.readouterr().out
    with np.load(tmp_path / "c" / "poses.npz") as z:
        assert list(z["frames"]) == tk.frames[:3]
    # a template of another frame is refused
    assert main(["track", str(tk.root), "--out", str(tmp_path / "d"), "--frames", f"{tk.frames[2]}:",
                 "--template", str(tmp_path / "tpl"), "--no-progress"]) == 2
    assert "frame" in capsys.readouterr().err
    with pytest.raises(HullcapError, match="icp"):
        TrackOptions(icp="nope").validate()


def test_surface_feedback_loop(scene, run_a):
    """``feedback=True``: every tracked pose goes through the surface stage's deformation and
    refinement and the refined pose starts the next frame (the paper's loop). It must track as
    well as the plain run on the same seed and keep refined poses on most frames."""
    root, tk, tpl = scene
    frames = f"{tk.frames[0]}:{tk.frames[5]}"
    opts = TrackOptions(relabel_layers=2, feedback=True)
    res = track_take(tk, root / "fb", frames=frames, config=CFG, options=opts, seed=3, template=tpl,
                     refine=surface_refiner(root / "fb"), progress=False)
    m = evaluate_run(root / "fb", tk.root)
    plain = evaluate_run(root / "a", tk.root)
    # measured (seed 3, 5 frames): 9.3 mm with feedback, 10.9 over the plain run's first 5 frames
    first5 = float(np.mean(plain["per_frame_mpjpe_mm"][:5]))
    print("feedback", m["mpjpe_mm"], "plain", first5)
    assert m["mpjpe_mm"] < 25.0 and m["mpjpe_mm"] < first5 + 3.0
    assert not np.allclose(res.chi[1:], run_a[0].chi[1:5])  # the loop changed the poses


def test_frames_with_a_severed_part_are_reported(scene, tmp_path):
    """A hole over a wrist in one camera's mask of frame 2: that frame's hull falls back to one
    miss (hullcap.carve.carve_frame), and tracking.npz and run.json say which frame did."""
    import shutil

    import cv2

    from hullcap.carve import carve_frame
    from hullcap.runfolder import load_points
    from hullcap.take import mask_path, write_mask

    root, tk, tpl = scene
    take = tmp_path / "take"
    shutil.copytree(tk.root, take)
    cut_tk = open_take(take)
    f = cut_tk.frames[2]
    names, pts = load_points(take / "groundtruth" / "joints.npz")
    for wrist in ("right_wrist", "left_wrist"):
        X = pts[2][list(names).index(wrist)]
        hits = []
        for c, cam in enumerate(cut_tk.cameras):
            m = cut_tk.masks(f)[c].copy()
            u, v = cam.project(X[None])[0]
            cv2.circle(m.view(np.uint8), (int(round(u)), int(round(v))), 10, 0, -1)
            masks = cut_tk.masks(f)
            masks[c] = m
            h = carve_frame(cut_tk, f, voxel_size=0.01, masks=masks)
            if "severed_fallback" in h.info:
                hits.append((c, m))
        if hits:
            break
    assert hits, "no camera's wrist hole severs a hand in this take"
    c, m = hits[0]
    write_mask(mask_path(take, cut_tk.cameras[c].name, f), m)
    # strict carving asked for: left to decide, the take's hole check finds the hole at frame 2
    # (one of the 3 frames it looks at) and carves every frame with one miss
    track_take(take, tmp_path / "out", frames=f"{cut_tk.frames[0]}:{cut_tk.frames[4]}", config=CFG,
               options=OPTS, seed=3, template=tpl, max_misses=0, progress=False)
    with np.load(tmp_path / "out" / "tracking.npz") as z:
        assert z["severed_fallback"].tolist() == [False, False, True, False]
    from hullcap.errors import HullcapWarning

    with pytest.warns(HullcapWarning, match="holes in the masks"):
        track_take(take, tmp_path / "auto", frames=f"{cut_tk.frames[0]}:{cut_tk.frames[4]}", config=CFG,
                   options=OPTS, seed=3, template=tpl, progress=False)
    run = json.loads((tmp_path / "auto" / "run.json").read_text())
    assert run["params"]["max_misses"] == 1
    assert run["holes_check"]["frames"] == [cut_tk.frames[k] for k in (0, 2, 3)]
    assert json.loads((tmp_path / "out" / "run.json").read_text())["severed_fallback_frames"] == [f]


def test_rescue_keeps_the_hypothesis_with_the_lower_self_labelled_D(scene):
    """A frame whose D jumped gets a second label hypothesis (from the pose of t-1, a wider
    search, relabelled by its own estimate); the frame keeps whichever pose has the lower D under
    its own labels, and a frame without a jump runs no rescue."""
    from dataclasses import replace

    from hullcap.carve import carve_frame
    from hullcap.track.confidence import confidence

    _, tk, tpl = scene
    tr = Tracker(tpl, CFG, replace(OPTS, rescue_jump=1.25))
    hull = carve_frame(tk, tk.frames[2])
    chi0 = np.zeros(tr.sk.n_dofs)
    quiet = tr.step(hull, chi0, chi0, np.random.default_rng(5), D_recent=np.full(5, 1.0))  # 1 m: no jump
    assert "rescue" not in quiet.info
    r = tr.step(hull, chi0, chi0, np.random.default_rng(5), D_recent=np.full(5, 1e-4))  # 0.1 mm: a jump
    D_first, D_rescue = r.info["rescue"]
    assert np.isclose(D_first, quiet.D)  # the same frame, seed and passes before the rescue
    if r.info.get("rescued"):  # lower D under its own labels, and the hull agrees no worse
        assert D_rescue < D_first and np.isclose(r.D, D_rescue) and not np.allclose(r.chi, quiet.chi)
        assert confidence(r.info["outside"][None], [r.info["unexplained"]])[0] >= \
            confidence(quiet.info["outside"][None], [quiet.info["unexplained"]])[0] - 1e-9
    else:
        assert np.isclose(r.D, D_first) and np.allclose(r.chi, quiet.chi)
    with pytest.raises(HullcapError, match="rescue_jump"):
        replace(OPTS, rescue_jump=0.5).validate()


def test_low_confidence_stretches():
    conf = np.array([0.2, 0.95, 0.8, 0.85, 0.99, 0.5, 0.97, 0.6])
    # the template frame (index 0) is never re-tracked
    assert low_confidence_stretches(conf, 0.9) == [(2, 3), (5, 5), (7, 7)]
    assert low_confidence_stretches(conf, 0.1) == []
    assert low_confidence_stretches(conf, 1.0) == [(1, 7)]


def test_backward_pass_mends_a_lost_frame_from_the_frames_after_it(scene, run_a):
    """Frame 5 with its right arm swung 70° forward (as a forward pass that lost the arm leaves
    it: low confidence) is tracked again backwards from the good frames after it and replaced;
    frames before the stretch are not touched, and the kept pose is near the truth again."""
    from hullcap.track.run import frame_hull

    root, tk, tpl = scene
    res, _ = run_a
    tr = Tracker(tpl, CFG, OPTS, 3)
    sk = tr.sk
    with np.load(root / "a" / "tracking.npz") as z:
        outside, unexplained, D = z["outside"].copy(), z["unexplained"].copy(), z["D"].copy()
    chi = res.chi.copy()
    k = 5
    chi[k, sk.dof_names.index("right_shoulder_rx")] += np.deg2rad(70)
    hull = frame_hull(tk, tk.frames[k], 0.01, None, 1.0)
    outside[k], unexplained[k] = tr.agreement(hull, chi[k])
    tr.set_target(hull, tr.label(hull.centers, chi[k]), np.random.default_rng(0))
    D[k] = tr.evaluate(chi[k])[0]
    conf = confidence(outside, unexplained)
    assert conf[k] < 0.6  # lost
    names, gt = tk.groundtruth_joints()
    gt = gt[:, [names.index(n) for n in sk.point_names]]

    def err(c, i):
        return np.linalg.norm(sk.points(c)[:15] - gt[i, :15], axis=1).max()

    assert err(chi[k], k) > 0.2
    asked = []
    out = track_backward(tr, lambda i: asked.append(i) or frame_hull(tk, tk.frames[i], 0.01, None, 1.0),
                         tk.frames, chi, D, outside, unexplained, seed=3, below=0.6, lead=1)
    assert out["stretches"] == [(k, k)]
    # from frame k + 1 + lead back to k: frame k + 1 again, then k
    assert asked == [k + 1, k] and out["index"].tolist() == [k + 1, k]
    r = out["results"][1]
    assert out["kept"][1] and r.D < D[k]
    # measured: 33 mm worst joint at the mended frame (the forward pass had 28 mm there)
    assert err(r.chi, k) < 0.06
    assert err(res.chi[k], k) < 0.06


def test_backward_pass_in_a_run_resumes_and_reports(scene, tmp_path, monkeypatch):
    """Frames 1-2 of 4 taken as a low-confidence stretch: they are tracked backwards from frame
    3, run.json says which were replaced, the outputs carry them, a re-run computes nothing and
    gives the same poses, and the checkpoint keeps the forward poses (a longer re-run continues
    from those, as an uninterrupted run would)."""
    import hullcap.track.backward as backward

    root, tk, tpl = scene
    monkeypatch.setattr(backward, "low_confidence_stretches", lambda conf, below: [(1, 2)])
    opts = TrackOptions(relabel_layers=2, backward_lead=0)
    frames = f"{tk.frames[0]}:{tk.frames[4]}"
    r1 = track_take(tk, tmp_path / "b", frames=frames, config=CFG, options=opts, seed=3, template=tpl,
                    progress=False)
    back = json.loads((tmp_path / "b" / "run.json").read_text())["backward"]
    assert back["stretches"] == 1 and back["retracked_frames"] == 2
    assert set(back["replaced_frames"]) <= {tk.frames[1], tk.frames[2]}
    with np.load(tmp_path / "b" / "poses.npz") as z:
        assert np.array_equal(z["chi"], r1.chi)
    r2 = track_take(tk, tmp_path / "b", frames=frames, config=CFG, options=opts, seed=3, template=tpl,
                    progress=False)
    assert r2.computed == 0 and np.array_equal(r2.chi, r1.chi) and np.array_equal(r2.D, r1.D)
    # the forward poses of an uninterrupted run with the backward pass off are the checkpoint's
    plain = track_take(tk, tmp_path / "p", frames=frames, config=CFG, options=replace(opts, backward=False),
                       seed=3, template=tpl, progress=False)
    with np.load(tmp_path / "b" / "checkpoint.npz") as z:
        assert np.array_equal(z["chi"], plain.chi)
    if back["replaced_frames"]:
        assert not np.array_equal(r1.chi, plain.chi)


def test_segment_rotation_errors(scene, run_a):
    """The rotation metrics against the true meshes: zero at the template frame, bounded on a
    well-tracked take, and the angle / twist split right on known rotations."""
    from scipy.spatial.transform import Rotation

    from hullcap.metrics import rotation_errors
    from hullcap.rigid import procrustes_rotations

    _, m = run_a
    per_frame = m["per_frame_segment_rotation_error_deg"]
    assert len(per_frame) == N_FRAMES and per_frame[0] < 1e-6
    assert set(m["per_segment_rotation_error_deg"]) == set(m["per_segment_twist_error_deg"])
    # measured (seed 3, 8 frames): 6.0 deg mean, twist about the bones 4.4; worst the left hand, 11.7
    assert m["segment_rotation_error_deg"] < 9.0 and m["segment_twist_error_deg"] < 7.0
    assert m["segment_twist_error_deg"] <= m["segment_rotation_error_deg"] + 1e-9

    rng = np.random.default_rng(0)
    R = Rotation.random(5, random_state=2).as_matrix()
    A = rng.normal(size=(40, 3))
    assert np.allclose(procrustes_rotations(A, np.einsum("fij,kj->fki", R, A) + 2.0), R, atol=1e-9)
    axes = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    est = Rotation.from_rotvec(np.radians(30) * np.array([[0, 0, 1.0], [0, 0, 1.0]])).as_matrix()[None]
    angle, twist = rotation_errors(est, np.broadcast_to(np.eye(3), est.shape), axes)
    # 30 deg about the first segment's axis is all twist; about the second's is all swing
    assert np.allclose(angle, 30.0) and np.allclose(twist, [[30.0, 0.0]], atol=1e-9)
