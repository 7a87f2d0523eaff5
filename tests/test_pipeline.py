"""`hullcap run` end to end on a short synthetic take: every stage, its floors, resume, config."""

import json

import numpy as np
import pytest

from hullcap.cli import main
from hullcap.config import default_config, load_config
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapError
from hullcap.pipeline import run_take
from hullcap.synth import synthesize


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipe")
    take = synthesize(demo_clip_path(), root / "take", frames=(0, 7), fps=30, rig="ring8", seed=0).out
    metrics = run_take(take, root / "run", init_joints="truth", progress=False)
    return root, metrics


def test_every_stage_wrote_its_outputs(run):
    root, _ = run
    out = root / "run"
    for name in ("joints.npz", "poses.npz", "tracking.npz", "motion.bvh", "run.json", "metrics.json",
                 "surface_metrics.json", "joints.csv", "metrics.csv", "joints.trc", "joints.c3d", "animation.glb",
                 "report.html",
                 "surfaces/surfaces.npz", "surfaces/000003.ply", "template/template.npz",
                 "joints_tracking.npz", "poses_tracking.npz"):
        assert (out / name).is_file(), name
    rec = json.loads((out / "run.json").read_text())
    assert set(rec["pipeline_seconds"]) >= {"track", "surface", "metrics", "exports", "report"}
    assert rec["config"]["run"]["method"] == "apf-lm"


def test_quality_against_ground_truth(run):
    _, m = run
    assert m["frames"] == 7
    assert m["mpjpe_mm"] < 35.0
    assert m["segment_distance_cm"] < 2.0
    assert m["silhouette_mismatch"] < 0.05
    assert m["silhouette_mismatch"] < 0.5 * m["silhouette_mismatch_skinned"]  # the deformation does the work
    assert m["surface_error_mm"] < 15.0
    # the surface-based refinement (eq. 12) improves on tracking alone
    assert m["mpjpe_mm"] < m["tracking_mpjpe_mm"]


def test_refined_pose_only_where_the_silhouettes_agree(run):
    """A frame keeps its tracked pose unless the refined one, skinned, matches the silhouettes
    no worse; surface_metrics.json lists the frames that took the refined pose."""
    root, _ = run
    out = root / "run"
    sm = json.loads((out / "surface_metrics.json").read_text())
    with np.load(out / "poses.npz") as a, np.load(out / "poses_tracking.npz") as b:
        frames, chi, chi_t = list(a["frames"]), a["chi"], b["chi"]
    kept = set(sm["refined_frames"])
    assert 0 < len(kept) <= len(frames) and kept <= set(frames)
    for i, f in enumerate(frames):
        if f not in kept:
            np.testing.assert_array_equal(chi[i], chi_t[i])
        with np.load(out / "surfaces" / "frames" / f"{f:06d}.npz") as z:
            assert bool(z["refined"]) == (f in kept)


def test_rerun_resumes_without_recomputing(run):
    root, m = run
    out = root / "run"
    stamps = {p: p.stat().st_mtime_ns for p in (out / "surfaces/frames").glob("*.npz")}
    m2 = run_take(root / "take", out, init_joints="truth", progress=False)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    assert json.loads((out / "run.json").read_text())["frames_computed_this_run"] == 0
    assert m2["mpjpe_mm"] == pytest.approx(m["mpjpe_mm"], abs=1e-9)


def test_config_file_and_errors(tmp_path, capsys):
    assert main(["config", "--default"]) == 0
    text = capsys.readouterr().out
    (tmp_path / "c.toml").write_text(text.replace("n_particles = 100", "n_particles = 40"))
    cfg = load_config(tmp_path / "c.toml")
    assert cfg["search"]["n_particles"] == 40
    assert cfg["surface"] == default_config()["surface"]
    (tmp_path / "bad.toml").write_text("[search]\nparticles = 3\n")
    with pytest.raises(HullcapError, match=r"bad.toml: unknown key\(s\) in \[search\]: particles"):
        load_config(tmp_path / "bad.toml")
    (tmp_path / "worse.toml").write_text("[search\n")
    with pytest.raises(HullcapError, match="not valid TOML"):
        load_config(tmp_path / "worse.toml")
    (tmp_path / "afile").write_text("")
    assert main(["run", str(tmp_path), "--out", str(tmp_path / "afile")]) == 2


def test_surface_frames_side_by_side_equal_one_at_a_time(run, tmp_path):
    """The surface stage computes frames on two threads where it can; one at a time (as in a
    one-thread batch worker) gives the same meshes and poses, bit for bit."""
    import shutil

    import numba

    from hullcap.surface.stage import _frame_workers, surface_run
    from hullcap.take import open_take

    root, _ = run
    copy = tmp_path / "serial"
    shutil.copytree(root / "run", copy)
    shutil.rmtree(copy / "surfaces")
    shutil.copy(copy / "poses_tracking.npz", copy / "poses.npz")
    shutil.copy(copy / "joints_tracking.npz", copy / "joints.npz")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert _frame_workers(5) == 1
        m = surface_run(copy, open_take(root / "take"), progress=False)
    finally:
        numba.set_num_threads(before)
    assert m["surface_seconds"]["workers"] == 1
    with np.load(root / "run" / "surfaces" / "surfaces.npz") as a, np.load(copy / "surfaces" / "surfaces.npz") as b:
        assert np.array_equal(a["vertices"], b["vertices"])
    with np.load(root / "run" / "poses.npz") as a, np.load(copy / "poses.npz") as b:
        assert np.array_equal(a["chi"], b["chi"])


def test_carving_tolerance_for_an_imperfect_calibration(tmp_path):
    """With cameras off by 0.3° and 5 mm (synthetic calibration noise) the strict hull loses thin
    parts; run.tolerance_px reaches the template and every tracked frame's carve, and a few pixels
    bring them back."""
    from hullcap.synth import Noise

    take = synthesize(demo_clip_path(), tmp_path / "take", frames=(0, 3), fps=30, rig="ring8", seed=1,
                      noise=Noise(calib_deg=0.3, calib_mm=5.0)).out
    cfg = default_config()
    cfg["search"].update(n_particles=20, n_layers=2)
    cfg["tracking"].update(relabel=False)
    cfg["run"].update(surface=False, report=False, exports=False)
    voxels = {}
    for tol in (1.0, 3.0):
        cfg["run"]["tolerance_px"] = tol
        out = tmp_path / f"run{tol:g}"
        try:
            run_take(take, out, config=cfg, init_joints="truth", progress=False)
        except HullcapError as exc:  # the strict hull may lose a hand: then the message says what to do
            assert tol == 1.0 and "tolerance" in str(exc)
            continue
        run = json.loads((out / "run.json").read_text())
        assert run["params"]["tolerance_px"] == tol
        with np.load(out / "template" / "template.npz") as z:
            voxels[tol] = len(z["voxel_labels"])
    assert 3.0 in voxels and (1.0 not in voxels or voxels[3.0] > 1.05 * voxels[1.0])


def test_demo_json_prints_the_metrics_alone(tmp_path, capsys):
    """`hullcap demo --json`: stdout is one JSON object (no progress bars or tables), so that it
    pipes into a JSON reader. The demo take is pre-rendered short here (the demo renders it only
    when the folder has none)."""
    synthesize(demo_clip_path(), tmp_path / "take", frames=(0, 4), fps=30, rig="ring8", seed=0)
    assert main(["demo", "--out", str(tmp_path), "--frames", "0:3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 3 and doc["mpjpe_mm"] < 60.0
    # a re-run with other parameters (as after an upgrade) moves the old run aside and starts afresh
    assert main(["demo", "--out", str(tmp_path), "--frames", "0:2", "--seed", "1", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["frames"] == 2 and "starting afresh" in err
    old = [p for p in tmp_path.glob("run-*") if p.is_dir()]
    assert len(old) == 1 and json.loads((old[0] / "run.json").read_text())["seed"] == 0
    assert json.loads((tmp_path / "run" / "run.json").read_text())["seed"] == 1
