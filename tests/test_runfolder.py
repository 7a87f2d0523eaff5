"""RunFolder: the run folder's names, the tracker's writers (same arrays and keys as the
tracker writes today), the two motion kinds, and the report's grouping of file families."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.runfolder import RunFolder, load_points, run_status
from hullcap.skeleton import Skeleton


@pytest.fixture(scope="module")
def sk() -> Skeleton:
    return Skeleton.from_points(load_body().points())


def _tracking_arrays(sk: Skeleton, n: int = 4, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    S = len(sk.segment_names)
    return {"frames": [3, 4, 5, 6][:n], "chi": rng.normal(0.0, 0.1, (n, sk.n_dofs)), "D": rng.random(n),
            "Dst": rng.random((n, S)), "seconds": rng.random((n, 6)), "outside": rng.random((n, S)),
            "unexplained": rng.random(n), "severed": np.array([False, True, False, False][:n])}


def test_tracking_writer_writes_the_documented_arrays(sk, tmp_path):
    """RunFolder.write_tracking_outputs (what the tracker writes at each checkpoint): the motion,
    the per-frame tracking arrays and run.json, as docs/outputs.md lists them."""
    import json

    from hullcap.track.confidence import confidence, is_lost
    from hullcap.track.tracker import STAGES

    a = _tracking_arrays(sk)
    run = {"complete": True, "frames": {"count": 4, "selected": 4}}
    conf = confidence(a["outside"], a["unexplained"])
    RunFolder(tmp_path).write_tracking_outputs(
        sk, a["frames"], a["chi"], a["D"], a["Dst"], a["seconds"], STAGES, a["outside"], a["unexplained"], conf,
        is_lost(conf), a["severed"], run)
    with np.load(tmp_path / "poses.npz") as z:
        assert sorted(z.files) == ["chi", "dof_names", "frames"]
        np.testing.assert_array_equal(z["chi"], a["chi"])
        assert list(z["dof_names"]) == list(sk.dof_names) and list(z["frames"]) == a["frames"]
    with np.load(tmp_path / "joints.npz") as z:
        np.testing.assert_array_equal(z["positions"], sk.points(a["chi"]))
        assert list(z["names"]) == list(sk.point_names)
    with np.load(tmp_path / "tracking.npz") as z:
        for key, want in (("D", a["D"]), ("segment_distance", a["Dst"]), ("seconds", a["seconds"]),
                          ("outside", a["outside"]), ("unexplained", a["unexplained"]), ("confidence", conf),
                          ("lost", is_lost(conf)), ("severed_fallback", a["severed"])):
            np.testing.assert_array_equal(z[key], want, err_msg=key)
        assert list(z["stages"]) == list(STAGES) and list(z["segment_names"]) == list(sk.segment_names)
    assert json.loads((tmp_path / "run.json").read_text()) == run
    assert not (tmp_path / "motion.bvh").exists()  # an export, written once tracking is done


def test_motion_kinds_and_readers(sk, tmp_path):
    rf = RunFolder(tmp_path)
    assert rf.motion_files("final") == {"poses": tmp_path / "poses.npz", "joints": tmp_path / "joints.npz"}
    assert rf.motion_files("tracking") == {"poses": tmp_path / "poses_tracking.npz",
                                           "joints": tmp_path / "joints_tracking.npz"}
    with pytest.raises(HullcapError, match="motion kind"):
        rf.motion_files("refined")
    a = _tracking_arrays(sk)
    rf.write_motion(sk, a["chi"], a["frames"])
    assert rf.record() == {} and rf.metrics() == {} and rf.surface_metrics() == {}
    np.testing.assert_array_equal(rf.frames(), a["frames"])
    names, pos = rf.points()
    assert names == list(sk.point_names) and pos.shape == (4, len(names), 3)
    # the surface stage keeps the tracker's motion, then replaces the final one (marked)
    rf.keep_tracking_motion()
    rf.write_refined_motion(sk, a["chi"] + 0.01, sk.dof_names, a["frames"], 30.0)
    assert str(rf.poses(optional=["stage"])["stage"]) == "surface"
    np.testing.assert_array_equal(rf.poses("tracking")["chi"], a["chi"])
    rf.keep_tracking_motion()  # a re-run keeps the tracker's copy
    np.testing.assert_array_equal(rf.poses("tracking")["chi"], a["chi"])
    assert load_points(rf.joints_path("tracking"))[0] == names


def test_run_status_of_an_empty_folder(tmp_path):
    st = RunFolder(tmp_path).status()
    assert st == run_status(tmp_path)
    assert st["complete"] is False and st["problems"] == ["no run.json (the tracker has not finished a checkpoint)"]


def test_report_groups_file_families(tmp_path):
    from hullcap.report.sections.files import file_family, files_section

    assert file_family("surfaces/000012.ply") == "surfaces/NNNNNN.ply"
    assert file_family("run.json") == "run.json"
    (tmp_path / "surfaces" / "frames").mkdir(parents=True)
    for f in range(5):
        (tmp_path / "surfaces" / f"{f:06d}.ply").write_bytes(b"x" * 2048)
        (tmp_path / "surfaces" / "frames" / f"{f:06d}.npz").write_bytes(b"x" * 100)
    (tmp_path / "run.json").write_text("{}")
    html = files_section(tmp_path, tmp_path / "report.html")
    assert "surfaces/NNNNNN.ply: 5 files" in html and "10.0 kB" in html
    assert "surfaces/frames/NNNNNN.npz: 5 files" in html and "000003" not in html
    assert "run.json" in html
