"""Nothing a user already has is lost: outputs never land in or over inputs, a take is replaced
whole or not at all, one writer per run folder, a re-run never discards finished frames, an
interrupted run says so, and a folder that cannot be written is a clear error.

Each case goes through the CLI as a user runs it and checks exit 2, the message's key words and
that every file that was there before is unchanged (sha256 before and after).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hullcap.config import config_toml, default_config
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapWarning
from hullcap.folders import LOCK_NAME, FolderLock, staged_take
from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.track.options import TrackOptions
from hullcap.track.run import track_take
from hullcap.track.tracker import Tracker

from cli_helpers import VOXEL, assert_error, digest, run_cli
from test_bad_input import _dancer_capture

FAST = ["--particles", "20", "--layers", "2", "--no-backward", "--no-recover", "--icp", "none",
        "--voxel-size", VOXEL, "--no-progress"]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("safety")
    synthesize(demo_clip_path(), root / "take", frames=(0, 3), fps=30, rig="ring8", seed=0)
    return root


@pytest.fixture
def take(base, tmp_path) -> Path:
    shutil.copytree(base / "take", tmp_path / "take")
    return tmp_path / "take"


@pytest.fixture(scope="module")
def tracked(base, tmp_path_factory) -> Path:
    """A finished 3-frame tracking run (cheap settings)."""
    from hullcap.cli import main

    out = tmp_path_factory.mktemp("tracked") / "run"
    assert main(["track", str(base / "take"), "--out", str(out), "--init-joints", "truth", *FAST]) == 0
    return out


# ------------------------------------------------------------------------------------ import
def _capture_with_own_folders(base: Path, d: Path) -> Path:
    """A dancer-layout capture that also holds the user's own ``masks/`` and ``images/``."""
    src = _dancer_capture(base, d)
    for sub in ("masks", "images"):
        (src / sub / "cam00").mkdir(parents=True)
        (src / sub / "cam00" / "000000.png").write_bytes(b"the user's own file " + sub.encode())
    return src


@pytest.mark.parametrize("where", ["same", "inside", "around"])
def test_import_never_writes_into_or_around_its_source(capsys, base, tmp_path, where):
    src = _capture_with_own_folders(base, tmp_path / "capture")
    before = digest(tmp_path)
    out = {"same": src, "inside": src / "take", "around": tmp_path}[where]
    rc, err = run_cli(capsys, "import", src, "--out", out, "--no-support-check", "--overwrite")
    words = {"same": ["is the input"], "inside": ["is inside the input"], "around": ["contains the input"]}[where]
    assert_error(rc, err, "import", out, *words)
    assert digest(tmp_path) == before


def test_import_over_a_folder_that_is_not_a_take_refuses(capsys, base, tmp_path):
    """A folder with masks/ and images/ but no hullcap take.json is the user's, even with --overwrite."""
    src = _dancer_capture(base, tmp_path / "capture")
    other = _capture_with_own_folders(base, tmp_path / "mine")
    before = digest(other)
    rc, err = run_cli(capsys, "import", src, "--out", other, "--no-support-check", "--overwrite")
    assert_error(rc, err, "import", other, "not a hullcap take", "refusing")
    assert digest(other) == before


def test_import_overwrite_replaces_the_take_and_keeps_the_users_files(capsys, base, tmp_path):
    src = _dancer_capture(base, tmp_path / "capture")
    out = tmp_path / "t"
    assert run_cli(capsys, "import", src, "--out", out, "--no-support-check")[0] == 0
    (out / "notes.txt").write_text("my notes")
    rc, err = run_cli(capsys, "import", src, "--out", out, "--no-support-check")
    assert_error(rc, err, "import", out, "a take is already there", "--overwrite")
    # a smaller capture (two cameras) replaces the four-camera take whole: no stale camera left
    small = _dancer_capture(base, tmp_path / "small", cams=("cam00", "cam04"))
    assert run_cli(capsys, "import", small, "--out", out, "--no-support-check", "--overwrite")[0] == 0
    assert sorted(p.name for p in (out / "masks").iterdir()) == ["cam00", "cam04"]
    assert open_take(out).camera_names == ["cam00", "cam04"]
    assert (out / "notes.txt").read_text() == "my notes"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".t.")]  # no staging left beside it


# ------------------------------------------------------------------------------------- synth
def test_synth_into_an_existing_take_needs_overwrite_and_replaces_it_whole(capsys, take, tmp_path):
    before = digest(take)
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", "ring4",
                      "--out", take)
    assert_error(rc, err, "synth", take, "a take is already there", "--overwrite")
    assert digest(take) == before
    (take / "notes.txt").write_text("keep")
    rc, err = run_cli(capsys, "synth", "--motion", demo_clip_path(), "--frames", "0:2", "--rig", "ring4",
                      "--out", take, "--overwrite")
    assert rc == 0, err
    assert len(open_take(take).cameras) == 4
    assert len([p for p in (take / "masks").iterdir()]) == 4  # the ring8 take's other 4 cameras are gone
    assert (take / "notes.txt").read_text() == "keep"
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "hulls", "--voxel-size", VOXEL)
    assert rc == 0, err


def test_a_failing_synth_leaves_the_previous_take_and_no_partial_folder(take, monkeypatch):
    from hullcap import render

    before = digest(take)
    calls = {"n": 0}

    def failing(*a, **k):
        calls["n"] += 1
        if calls["n"] > 1:
            raise RuntimeError("renderer died")
        return render.render_silhouettes(*a, **k)

    monkeypatch.setattr(render, "render_silhouettes", failing)
    with pytest.raises(RuntimeError, match="renderer died"):
        synthesize(demo_clip_path(), take, frames=(0, 3), fps=30, rig="ring4", overwrite=True)
    assert digest(take) == before
    assert not [p for p in take.parent.iterdir() if p.name.startswith(f".{take.name}.")]


def test_staged_take_finishes_what_a_killed_writer_left(tmp_path):
    """A writer killed while moving the new take into place: the next writer restores or tidies."""
    out = tmp_path / "t"
    child = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(Path(__file__).parents[1] / 'src')!r})
        from hullcap.folders import staged_take
        with staged_take({str(out)!r}) as d:
            open(os.path.join(d, "take.json"), "w").write('{{"format": "hullcap-take"}}')
            os._exit(9)  # killed while writing
        """)
    assert subprocess.run([sys.executable, "-c", child]).returncode == 9
    assert not out.exists()
    assert [p.name.split("-")[0] for p in tmp_path.iterdir()] == [".t.partial"]
    with staged_take(out) as d:
        (d / "take.json").write_text('{"format": "hullcap-take"}')
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t"]  # the dead writer's half take is gone


# --------------------------------------------------------------------------------- run folders
def test_outputs_inside_a_take_are_refused(capsys, take):
    before = digest(take)
    for out in (take, take / "masks" / "hulls", take / "groundtruth" / "run"):
        rc, err = run_cli(capsys, "carve", take, "--out", out, "--voxel-size", VOXEL)
        assert_error(rc, err, "carve", out, "inside")
        rc, err = run_cli(capsys, "track", take, "--out", out, "--init-joints", "truth", *FAST)
        assert_error(rc, err, "track", out, "inside")
    assert digest(take) == before


def test_a_second_writer_of_a_run_folder_is_refused(capsys, base, tmp_path):
    out = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from hullcap.folders import FolderLock\n"
         "with FolderLock(sys.argv[1], 'run'):\n    print('locked', flush=True); time.sleep(120)", str(out)],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        before = digest(out)
        rc, err = run_cli(capsys, "track", base / "take", "--out", out, "--init-joints", "truth", *FAST)
        assert_error(rc, err, "track", out, "being written by another hullcap", f"pid {holder.pid}")
        assert digest(out) == before
    finally:
        holder.kill()
        holder.wait()
    # the holder died without unlocking: the kernel released its lock and the next run goes on
    assert (out / LOCK_NAME).exists()
    rc, err = run_cli(capsys, "track", base / "take", "--out", out, "--init-joints", "truth", *FAST,
                      "--frames", "0:2")
    assert rc == 0, err
    assert not (out / LOCK_NAME).exists()


def test_the_lock_is_reentrant_within_a_process(tmp_path):
    with FolderLock(tmp_path, "run"):
        with FolderLock(tmp_path, "track"):
            assert (tmp_path / LOCK_NAME).exists()
        assert (tmp_path / LOCK_NAME).exists()
    assert not (tmp_path / LOCK_NAME).exists()


@pytest.mark.parametrize("frames", ["0:2", "1:3", "0:3:2"])
def test_a_rerun_never_discards_finished_frames(capsys, base, tracked, tmp_path, frames):
    run = tmp_path / "run"
    shutil.copytree(tracked, run)
    before = digest(run)
    rc, err = run_cli(capsys, "track", base / "take", "--out", run, "--init-joints", "truth", *FAST,
                      "--frames", frames)
    words = ["used other parameters", "first_frame"] if frames == "1:3" else ["3 finished frames", "would discard", "another --out"]
    assert_error(rc, err, "track", *words)
    assert digest(run) == before


def test_an_interrupted_run_says_it_is_incomplete(capsys, base, tmp_path, monkeypatch):
    out = tmp_path / "run"
    real = Tracker.step
    calls = {"n": 0}

    def step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(Tracker, "step", step)
    with pytest.raises(KeyboardInterrupt):
        track_take(base / "take", out, init_joints="truth", voxel_size=float(VOXEL), seed=0, progress=False,
                   options=TrackOptions(checkpoint_every=1, backward=False))
    monkeypatch.setattr(Tracker, "step", real)
    rec = json.loads((out / "run.json").read_text())
    assert rec["frames"]["count"] == 2 and rec["frames"]["selected"] == 3 and rec["complete"] is False
    rc, err = run_cli(capsys, "eval", out)
    assert rc == 0 and "hullcap eval: warning:" in err and "the run is incomplete (2 of 3 frames tracked)" in err
    from hullcap.metrics import evaluate_run

    with pytest.warns(HullcapWarning, match=r"2 of 3 frames tracked"):
        res = evaluate_run(out)
    assert res["complete"] is False and res["incomplete"] == ["2 of 3 frames tracked"]
    from hullcap.report import write_report

    with pytest.warns(HullcapWarning, match="incomplete"):
        html = write_report(out).read_text()
    assert "Incomplete run: 2 of 3 frames tracked" in html
    # re-running the same command finishes it, and then nothing warns
    track_take(base / "take", out, init_joints="truth", voxel_size=float(VOXEL), seed=0, progress=False,
               options=TrackOptions(checkpoint_every=1, backward=False))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", HullcapWarning)
        assert evaluate_run(out)["complete"] is True


def test_run_json_records_the_overrides_used(capsys, base, tmp_path):
    cfg = default_config()
    cfg["run"].update(surface=False, report=False, exports=False, voxel_size=float(VOXEL))
    cfg["search"].update(n_particles=20, n_layers=2)
    cfg["tracking"].update(backward=False, recover=False)
    path = tmp_path / "cfg.toml"
    path.write_text(config_toml(cfg))
    out = tmp_path / "run"
    rc, err = run_cli(capsys, "run", base / "take", "--out", out, "--config", path, "--seed", "7",
                      "--init-joints", "truth", "--frames", "0:2", "--no-progress")
    assert rc == 0, err
    rec = json.loads((out / "run.json").read_text())
    assert rec["config"]["run"]["seed"] == 7 and rec["config"]["run"]["init_joints"] == "truth"
    assert rec["params"]["seed"] == 7 and rec["complete"] is True


# ------------------------------------------------------------------------- folders that refuse writes
def test_a_full_disk_before_the_run_is_a_clear_error(capsys, base, tmp_path, monkeypatch):
    import shutil as sh

    real = sh.disk_usage
    monkeypatch.setattr(sh, "disk_usage", lambda p: real(p)._replace(free=1024))
    out = tmp_path / "run"
    rc, err = run_cli(capsys, "track", base / "take", "--out", out, "--init-joints", "truth", *FAST)
    assert_error(rc, err, "track", tmp_path, "disk is full", "write elsewhere")
    assert not out.exists()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_a_folder_that_stops_taking_writes_mid_run_is_a_clear_error(capsys, base, tracked, tmp_path, monkeypatch,
                                                                   code):
    """The disk fills (or turns read-only) while the run writes: exit 2 naming the folder; every
    file written before is complete and unchanged."""
    import hullcap.io_utils as io

    run = tmp_path / "run"
    shutil.copytree(tracked, run)
    before = digest(run)
    real = io.np.savez_compressed

    def full(file, *a, **k):
        raise OSError(code, os.strerror(code), str(file))

    monkeypatch.setattr(io.np, "savez_compressed", full)
    rc, err = run_cli(capsys, "track", base / "take", "--out", run, "--init-joints", "truth", *FAST,
                      "--frames", "0:3")
    monkeypatch.setattr(io.np, "savez_compressed", real)
    # a finished run re-written: its outputs' writes fail, the old files stay as they were
    assert_error(rc, err, "track", run, "cannot write there", os.strerror(code))
    assert digest(run) == before
    assert not [p for p in run.rglob(".*.tmp*")]
    np.testing.assert_array_equal(np.load(run / "joints.npz")["positions"],
                                  np.load(tracked / "joints.npz")["positions"])
