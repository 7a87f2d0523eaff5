"""Marker files for biomechanics tools: ``joints.trc`` (OpenSim / Pose2Sim) and ``joints.c3d``.

A small tracked run is exported; the C3D is read back by the independent ``c3d`` package and
the TRC by a plain tab-split parser written here, and both must land on ``joints.npz`` within
0.01 mm at every frame (after the mm conversion, or after undoing the TRC's Y-up axes), with the
take's frame rate and the 20 names. The CLI writes both on ``--format trc,c3d`` and refuses a run
folder without ``joints.npz`` with an error naming it.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import c3d
import numpy as np
import pytest

from hullcap.cli import main
from hullcap.demo import demo_clip_path
from hullcap.errors import HullcapError, HullcapWarning
from hullcap.export import export_run
from hullcap.export.markers import write_c3d, write_run_markers, write_trc
from hullcap.runfolder import DEFAULT_FPS
from hullcap.runfolder import load_points
from hullcap.skeleton_spec import point_names
from hullcap.synth import synthesize

from cli_helpers import VOXEL, assert_error, digest, run_cli

#: a rate other than the default, so that a file written at the default cannot pass
FPS = 25.0
TOL_M = 1e-5  # 0.01 mm
FAST = ["--particles", "20", "--layers", "2", "--no-backward", "--no-recover", "--icp", "none",
        "--voxel-size", VOXEL, "--no-progress"]


@pytest.fixture(scope="module")
def tracked(tmp_path_factory) -> Path:
    """A finished 3-frame tracking run of a take at :data:`FPS` (cheap settings)."""
    root = tmp_path_factory.mktemp("markers")
    synthesize(demo_clip_path(), root / "take", frames=(0, 3), fps=FPS, rig="ring8", seed=0)
    out = root / "run"
    assert main(["track", str(root / "take"), "--out", str(out), "--init-joints", "truth", *FAST]) == 0
    return out


@pytest.fixture(scope="module")
def exported(tracked, tmp_path_factory) -> Path:
    run = tmp_path_factory.mktemp("exported") / "run"
    shutil.copytree(tracked, run)
    res = export_run(run, tables=False, glb=False)
    assert [p.name for p in res["paths"]] == ["joints.trc", "joints.c3d"]
    return run


def read_trc(path: Path) -> tuple[dict, list[str], np.ndarray, np.ndarray, np.ndarray]:
    """A plain TRC parser: (header fields, marker names, Frame# (N,), Time (N,), XYZ (N, M, 3))."""
    lines = path.read_text(encoding="utf-8").split("\n")
    assert lines[0].split("\t") == ["PathFileType", "4", "(X/Y/Z)", path.name]
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t")))
    names = [n for n in lines[3].split("\t")[2:] if n]
    m = int(header["NumMarkers"])
    assert lines[4].split("\t") == ["", ""] + [f"{a}{i}" for i in range(1, m + 1) for a in "XYZ"]
    assert lines[5] == ""
    rows = [ln.split("\t") for ln in lines[6:] if ln]
    vals = np.array([[float(c) if c else np.nan for c in r[2:]] for r in rows]).reshape(len(rows), m, 3)
    return header, names, np.array([int(r[0]) for r in rows]), np.array([float(r[1]) for r in rows]), vals


def read_c3d(path: Path) -> tuple[c3d.Reader, np.ndarray, np.ndarray]:
    """The ``c3d`` package's view: (reader, points (N, M, 3) mm, residuals (N, M))."""
    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "No analog data found": a marker-only file
        r = c3d.Reader(fh)
        frames = [pts.copy() for _, pts, _ in r.read_frames()]
    arr = np.array(frames)
    return r, arr[:, :, :3], arr[:, :, 3]


def world_from_trc(p: np.ndarray) -> np.ndarray:
    """Undo the TRC's axes: (X, Y, Z)_trc = (y, z, x) of the z-up world (Pose2Sim's zup2yup),
    so (x, y, z) = (Z, X, Y)."""
    return np.stack([p[..., 2], p[..., 0], p[..., 1]], axis=-1)


# ============================================================================ the run's files
def test_c3d_reads_back_as_joints(exported):
    names, pos = load_points(exported / "joints.npz")
    r, pts, res = read_c3d(exported / "joints.c3d")
    assert r.point_rate == pytest.approx(FPS)
    assert [str(x).strip() for x in r.point_labels] == names == point_names()
    assert r.get("POINT:UNITS").string_value.strip() == "mm"
    assert pts.shape == pos.shape
    assert np.all(res >= 0)
    np.testing.assert_allclose(pts / 1000.0, pos, rtol=0, atol=TOL_M)


def test_trc_reads_back_as_joints(exported):
    names, pos = load_points(exported / "joints.npz")
    header, trc_names, fr, t, vals = read_trc(exported / "joints.trc")
    assert float(header["DataRate"]) == FPS and float(header["CameraRate"]) == FPS
    assert int(header["NumFrames"]) == len(pos) and int(header["NumMarkers"]) == 20
    assert header["Units"] == "m"
    assert trc_names == names
    np.testing.assert_array_equal(fr, np.arange(1, len(pos) + 1))
    np.testing.assert_allclose(t, np.arange(len(pos)) / FPS, atol=1e-6)
    np.testing.assert_allclose(world_from_trc(vals), pos, rtol=0, atol=TOL_M)
    # Y up: the head is above the ankles on the TRC's second axis
    assert np.all(vals[:, names.index("head_top"), 1] > vals[:, names.index("left_ankle"), 1] + 0.5)


# =========================================================================== gaps and values
def test_gaps_and_missing_values_are_blank_in_trc_and_invalid_in_c3d(tmp_path):
    names = ["a", "b"]
    pos = np.arange(18, dtype=float).reshape(3, 2, 3) / 10.0
    pos[1, 1, 2] = np.nan
    frames = [3, 4, 7]
    _, _, fr, t, vals = read_trc(write_trc(tmp_path / "m.trc", names, pos, 50.0, frames))
    np.testing.assert_array_equal(fr, [1, 2, 3, 4, 5])
    np.testing.assert_allclose(t, np.arange(5) / 50.0, atol=1e-6)
    assert np.all(np.isnan(vals[2:4])) and np.all(np.isnan(vals[1, 1]))
    np.testing.assert_allclose(world_from_trc(vals[[0, 4]]), pos[[0, 2]], atol=TOL_M)
    r, pts, res = read_c3d(write_c3d(tmp_path / "m.c3d", names, pos, 50.0, frames))
    assert r.point_rate == pytest.approx(50.0) and pts.shape == (5, 2, 3)
    assert np.all(res[2:4] < 0) and res[1, 1] < 0 and res[1, 0] >= 0
    np.testing.assert_allclose(pts[[0, 4]] / 1000.0, pos[[0, 2]], atol=TOL_M)


@pytest.mark.parametrize("frames, words", [([0, 0, 1], "strictly increasing"), ([2, 1, 0], "strictly increasing"),
                                           ([0, 1], "frame numbers"), ([0, 1, 10**9], "untracked")])
def test_bad_frame_numbers_are_refused(tmp_path, frames, words):
    for writer in (write_trc, write_c3d):
        with pytest.raises(HullcapError, match=words):
            writer(tmp_path / "m.x", ["a"], np.zeros((3, 1, 3)), 30.0, frames)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("fps", [0, -30, float("nan"), float("inf"), True, "30"])
def test_bad_rates_are_refused(tmp_path, fps):
    for writer in (write_trc, write_c3d):
        with pytest.raises(HullcapError, match="frame rate"):
            writer(tmp_path / "m.x", ["a"], np.zeros((2, 1, 3)), fps)


def test_unknown_rate_is_the_default_with_a_warning(tracked, tmp_path):
    run = shutil.copytree(tracked, tmp_path / "run")
    rec = json.loads((run / "run.json").read_text())
    # every record of the take points where there is none (RunFolder.take_path tries them all)
    rec["take"] = rec["take_abs"] = rec["params"]["take"] = str(tmp_path / "gone")
    rec.pop("made_in", None)
    (run / "run.json").write_text(json.dumps(rec))
    with pytest.warns(HullcapWarning, match="frame rate is unknown"):
        write_run_markers(run)
    header = read_trc(run / "joints.trc")[0]
    assert float(header["DataRate"]) == DEFAULT_FPS


# ===================================================================================== CLI
def test_cli_format_trc_c3d_writes_both_and_only_them(capsys, tracked, tmp_path):
    run = shutil.copytree(tracked, tmp_path / "run")
    before = digest(run)
    rc, err = run_cli(capsys, "export", run, "--format", "trc,c3d")
    assert rc == 0, err
    after = digest(run)
    assert set(after) - set(before) == {"joints.trc", "joints.c3d"}
    assert {k: v for k, v in after.items() if k in before} == before


def test_cli_unknown_format_is_an_error(capsys, tracked, tmp_path):
    run = shutil.copytree(tracked, tmp_path / "run")
    before = digest(run)
    rc, err = run_cli(capsys, "export", run, "--format", "trc,xls")
    assert_error(rc, err, "export", "--format", "xls")
    assert digest(run) == before


def test_cli_run_without_joints_names_it(capsys, tracked, tmp_path):
    run = shutil.copytree(tracked, tmp_path / "run")
    (run / "joints.npz").unlink()
    before = digest(run)
    for fmt in ("trc", "c3d", "trc,c3d,csv"):
        rc, err = run_cli(capsys, "export", run, "--format", fmt)
        assert_error(rc, err, "export", str(run / "joints.npz"), "missing")
        assert digest(run) == before
