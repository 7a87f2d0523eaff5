"""A run keeps finding its take when a relative take path was recorded and the run is read from
another directory (report, eval, view's loader, glTF export), and says what it leaves out, naming
the recorded path, when the take is gone (:meth:`hullcap.runfolder.RunFolder.take_path`)."""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path

import pytest

from hullcap.cli import main
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapWarning
from hullcap.runfolder import RunFolder
from hullcap.synth import synthesize

FPS = 24  # not the 25 or 30 the readers fall back to, so a found take shows in the rate


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """``root/made/{take,run}``: a take tracked by ``hullcap track take --out run`` started in
    ``root/made`` (so run.json records the take as the relative path ``take``)."""
    root = tmp_path_factory.mktemp("takepath")
    made = root / "made"
    made.mkdir()
    synthesize(demo_clip_path(), made / "take", frames=(0, 3), fps=FPS, rig="ring8", seed=0)
    here = os.getcwd()
    os.chdir(made)
    try:
        assert main(["track", "take", "--out", "run", "--frames", "0:2", "--init-joints", "truth",
                     "--voxel-size", "0.02", "--particles", "20", "--layers", "2"]) == 0
    finally:
        os.chdir(here)
    assert json.loads((made / "run" / "run.json").read_text())["take"] == "take"
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    return made, elsewhere


def _copy(made: Path, dst: Path) -> Path:
    shutil.copytree(made, dst)
    return dst


def test_take_found_from_another_directory(made, monkeypatch, tmp_path):
    src, elsewhere = made
    monkeypatch.chdir(elsewhere)
    rf = RunFolder(src / "run")
    assert rf.take_path() == ((src / "take").resolve(), "")
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullcapWarning)
        from hullcap.metrics import evaluate_run
        from hullcap.report.rundata import load_run, open_report_take
        from hullcap.viewer import open_run_take

        run = _copy(src, tmp_path / "copy") / "run"
        m = evaluate_run(run)
        assert m["mpjpe_mm"] > 0 and "per_frame_mpjpe_mm" in m
        take, note = open_report_take(None, load_run(run))
        assert note == "" and take.fps == FPS and len(take.cameras) == 8
        vt = open_run_take(run)
        assert vt.fps == FPS and vt.has_groundtruth


def test_old_record_without_absolute_paths(made, monkeypatch, tmp_path):
    """A record of the older kind (relative ``take`` and ``out`` only) is found through ``out``,
    or else the run folder's parent."""
    src, elsewhere = made
    root = _copy(src, tmp_path / "old")
    rec = json.loads((root / "run" / "run.json").read_text())
    for key in ("take_abs", "made_in"):
        rec.pop(key)
    rec["params"].pop("take")
    (root / "run" / "run.json").write_text(json.dumps(rec))
    monkeypatch.chdir(elsewhere)
    assert RunFolder(root / "run").take_path()[0] == (root / "take").resolve()
    rec["out"] = str(root / "run")
    (root / "run" / "run.json").write_text(json.dumps(rec))
    assert RunFolder(root / "run").take_path()[0] == (root / "take").resolve()


def test_take_gone_warns_naming_the_path(made, monkeypatch, tmp_path, capsys):
    src, elsewhere = made
    root = _copy(src, tmp_path / "moved")
    rj = root / "run" / "run.json"
    rj.write_text(rj.read_text().replace(str(src), str(root)))  # the copy's own absolute paths
    shutil.move(root / "take", tmp_path / "away")
    run = root / "run"
    monkeypatch.chdir(elsewhere)
    path, reason = RunFolder(run).take_path()
    assert path is None and "'take'" in reason and str(root / "take") in reason

    from hullcap.export.gltf_run import write_run_glb
    from hullcap.metrics import evaluate_run
    from hullcap.report.rundata import load_run, open_report_take
    from hullcap.viewer import open_run_take

    for call, says in ((lambda: evaluate_run(run), "ground-truth metrics"),
                       (lambda: open_report_take(None, load_run(run)), "cameras"),
                       (lambda: open_run_take(run), "cameras"),
                       (lambda: write_run_glb(run, tmp_path / "a.glb"), "30 frames/s")):
        with pytest.warns(HullcapWarning) as rec:
            call()
        msg = " ".join(str(w.message) for w in rec)
        assert "'take'" in msg and str(root / "take") in msg and says in msg, msg
    with pytest.warns(HullcapWarning):
        take, note = open_report_take(None, load_run(run))
    assert take is None and "'take'" in note and "cameras" in note
    with pytest.warns(HullcapWarning):
        assert "mpjpe_mm" not in evaluate_run(run)

    rc = main(["report", str(run)])
    err = capsys.readouterr().err
    assert rc == 0 and "Traceback" not in err
    html = (run / "report.html").read_text()
    assert "which is not there" in html
