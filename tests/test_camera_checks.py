"""Implausible cameras, --max-misses and runaway grids are refused before carving; a hull that
lost most of a camera's silhouette warns (issue "Runaway and silent garbage").

Each fault edits a copy of a tiny synthetic take's cameras.json as a user's tool would and runs
``hullcap carve`` on it: exit 2 naming the camera and what is wrong, within seconds (the check
runs before any large allocation) and with the output folder unchanged (or not created). The
no-false-positive tests run the rig check over every rig the project has: the synthetic rigs,
the INRIA and Utrecht captures, and the calibration samples that load.
"""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hullcap.calibration import load_cameras
from hullcap.cameras import Camera
from hullcap.carve import carve, carve_frame
from hullcap.demo import demo_clip_path
from hullcap.errors import CalibrationError, HullcapError, HullcapWarning
from hullcap.rigcheck import check_rig, rig_problems
from hullcap.synth import make_rig, synthesize
from hullcap.take import open_take

from cli_helpers import VOXEL, assert_error, copy_of, digest, run_cli, small_take

#: No fault may take longer than this to be refused (the runaway it replaces took minutes).
QUICK_S = 20.0


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A valid 3-frame ring8 take and, in ``hulls/``, its frame 0 carved."""
    return small_take(tmp_path_factory.mktemp("camera-checks"), "ring8")


@pytest.fixture
def take(base, tmp_path) -> Path:
    return copy_of(base / "take", tmp_path / "take")


@pytest.fixture
def out(base, tmp_path) -> Path:
    return copy_of(base / "hulls", tmp_path / "out")


def edit_cameras(take: Path, change) -> None:
    """Apply ``change(doc)`` to the take's cameras.json (a dict as stored)."""
    p = take / "cameras.json"
    doc = json.loads(p.read_text())
    change(doc)
    p.write_text(json.dumps(doc))


def _cam(doc, i=2) -> dict:
    return doc["cameras"][i]


def _millimetres(doc):
    for c in doc["cameras"]:
        c["t"] = [v * 1000 for v in c["t"]]


def _skew(doc):
    _cam(doc)["K"][0][1] = 1e4


def _k1(doc):
    _cam(doc)["dist"] = [1e3, 0.0, 0.0, 0.0, 0.0]


def _tiny_focal(doc):
    _cam(doc)["K"][0][0] = 1e-3


def _principal_far(doc):
    _cam(doc)["K"][0][2] = 10 * _cam(doc)["width"]


def _looks_away(doc):
    """cam02 turned 180° about its own vertical axis, staying where it is."""
    c = _cam(doc)
    F = np.diag([-1.0, 1.0, -1.0])
    R, t = np.array(c["R"]), np.array(c["t"])
    c["R"], c["t"] = (F @ R).tolist(), (F @ t).tolist()  # centre -Rᵀt unchanged


def _one_camera_in_mm(doc):
    _cam(doc, 5)["t"] = [v * 1000 for v in _cam(doc, 5)["t"]]


FAULTS = {
    "t x1000": (_millimetres, ["cameras.json", "m apart", "millimetres", "divide", "1000"]),
    "one camera's t x1000": (_one_camera_in_mm, ["cameras.json", "'cam05'", "millimetres"]),
    "K[0,1] = 1e4": (_skew, ["cameras.json", "'cam02'", "skew"]),
    "k1 = 1e3": (_k1, ["cameras.json", "'cam02'", "distortion", "k1 = 1000"]),
    "fx = 1e-3": (_tiny_focal, ["cameras.json", "'cam02'", "focal length fx", "field of view"]),
    "principal point at 10 x the width": (_principal_far, ["cameras.json", "'cam02'", "principal point"]),
    "rotated 180° to look away": (_looks_away, ["cameras.json", "'cam02'", "looks away", "behind it"]),
}


@pytest.mark.parametrize("fault", FAULTS, ids=list(FAULTS))
def test_implausible_camera_is_refused_before_carving(capsys, take, out, fault):
    """Errors (exit 2), not warnings: each of these makes every hull garbage."""
    change, parts = FAULTS[fault]
    edit_cameras(take, change)
    before = digest(out)
    t0 = time.perf_counter()
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--voxel-size", VOXEL)
    assert time.perf_counter() - t0 < QUICK_S
    assert_error(rc, err, "carve", *parts)
    assert digest(out) == before


def test_refused_take_creates_no_output_folder(capsys, take, tmp_path):
    edit_cameras(take, _millimetres)
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "new", "--voxel-size", VOXEL)
    assert_error(rc, err, "carve", "millimetres")
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("command", ["carve", "template"])
@pytest.mark.parametrize("misses", [7, 8, 20])
def test_max_misses_must_leave_two_cameras_to_agree(capsys, take, out, command, misses):
    before = digest(out)
    rc, err = run_cli(capsys, command, take, "--out", out, "--voxel-size", VOXEL, "--max-misses", misses)
    assert_error(rc, err, command, f"max_misses (--max-misses) {misses}", "8 cameras", "at most 6")
    assert digest(out) == before


def test_max_misses_at_the_limit_still_carves(capsys, take, tmp_path):
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "h", "--voxel-size", VOXEL,
                      "--frames", "0:1", "--max-misses", 6)
    assert rc == 0, err


def test_library_carve_checks_max_misses_and_the_rig(base):
    tk = open_take(base / "take")
    masks = tk.masks(0)
    with pytest.raises(HullcapError, match=r"max_misses \(--max-misses\) 7 with 8 cameras"):
        carve(tk.cameras, masks, voxel_size=0.02, max_misses=7)
    mm = [c.copy(t=c.t * 1000) for c in tk.cameras]
    with pytest.raises(CalibrationError, match="millimetres"):
        carve(mm, masks, voxel_size=0.02)


def test_grid_too_large_for_memory_is_refused_with_the_estimate(capsys, take, out):
    before = digest(out)
    t0 = time.perf_counter()
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--voxel-size", "0.001")
    assert time.perf_counter() - t0 < QUICK_S
    assert_error(rc, err, "carve", "frame 1", "voxels", "GB", "available", "--voxel-size")
    assert digest(out) == before


def test_library_carve_refuses_a_huge_box(base):
    tk = open_take(base / "take")
    with pytest.raises(HullcapError, match="larger --voxel-size"):
        carve(tk.cameras, tk.masks(0), voxel_size=0.001, bbox=np.array([[-50.0, -50, -1], [50, 50, 10]]))


# ------------------------------------------------------------------------------ after carving
def _shift_camera(doc):
    _cam(doc)["t"][0] += 0.2  # cam02 20 cm off: plausible, but its cone cuts the others'


def test_camera_whose_silhouette_the_hull_lost_warns(capsys, take, tmp_path):
    """A warning (exit 0): the hull is poor, not meaningless; named once per camera, with the frame."""
    edit_cameras(take, _shift_camera)
    rc, err = run_cli(capsys, "carve", take, "--out", tmp_path / "h", "--voxel-size", VOXEL)
    assert rc == 0, err
    warn = [ln for ln in err.splitlines() if ln.startswith("hullcap carve: warning: ")]
    assert len(warn) == 1, err
    assert "frame 0" in warn[0] and "'cam02'" in warn[0] and "%" in warn[0], warn[0]


def _jitter_all(doc):
    rng = np.random.default_rng(0)
    for c in doc["cameras"]:
        c["t"] = (np.array(c["t"]) + rng.normal(0.0, 0.16, 3)).tolist()


def test_hull_that_lost_every_silhouette_is_an_error(capsys, take, out):
    edit_cameras(take, _jitter_all)
    before = digest(out)
    rc, err = run_cli(capsys, "carve", take, "--out", out, "--voxel-size", VOXEL)
    assert_error(rc, err, "carve", "frame 1", "of every camera's silhouette", "calibration does not fit")
    assert digest(out) == before


# ------------------------------------------------------------------------------ no false positives
def _no_findings(cams, what):
    found = rig_problems(cams)
    assert not found, f"{what}: {[p.message for p in found]}"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_rig(cams)


@pytest.mark.parametrize("rig", ["ring8", "ring4", "corners4"])
def test_synthetic_rigs_pass(rig):
    _no_findings(make_rig(rig), rig)


@pytest.mark.parametrize("rig", ["ring8", "ring4", "corners4"])
def test_good_synthetic_takes_carve_without_warnings(tmp_path, rig):
    synthesize(demo_clip_path(), tmp_path / "take", frames=(0, 2), fps=30, rig=rig, seed=0)
    tk = open_take(tmp_path / "take")
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullcapWarning)
        for f in tk.frames:
            carve_frame(tk, f, voxel_size=0.02)


@pytest.mark.parametrize("capture", ["inria-dancer", "utrecht-4cam"])
def test_real_captures_import_and_carve_without_warnings(capsys, shared_data, tmp_path, capture):
    src = shared_data / "real" / capture
    _no_findings(load_cameras(src / "calibration" if capture == "inria-dancer" else src), capture)
    extra = ["--frames", "0:20:10"] if capture == "utrecht-4cam" else []
    rc, err = run_cli(capsys, "import", src, "--out", tmp_path / "take", "--no-images", *extra)
    assert rc == 0, err
    rc, err = run_cli(capsys, "carve", tmp_path / "take", "--out", tmp_path / "hulls", "--voxel-size", VOXEL)
    assert rc == 0 and "warning" not in err, err


#: Samples whose rig is in millimetres: the check must say so (they load as metres).
MILLIMETRE_SAMPLES = {"aniposelib/calib_12cam-allen-mouse_calibration.toml",
                      "aniposelib/calib_7cam-allen-mouse_calibration.toml",
                      "aniposelib/calib_motobs_7cam.toml",
                      "freemocap/freemocap_test_data_camera_calibration.toml"}


def _loadable_samples(root: Path) -> dict[str, list[Camera]]:
    out = {}
    for p in sorted(root.glob("*/*")):
        if p.suffix in (".md", ".txt"):
            continue
        # EasyMocap files carry no image size; mm TOML rigs are refused unless their unit is given
        for kw in ({}, {"image_size": (1920, 1080)}, {"units": "m"}):
            try:
                out[str(p.relative_to(root))] = load_cameras(p, **kw)
                break
            except CalibrationError:
                continue
    return out


def test_every_loadable_calibration_sample(shared_data):
    """Metric real rigs: no error, no warning. Millimetre rigs: an error saying millimetres."""
    samples = _loadable_samples(shared_data / "calibration-samples")
    assert len(samples) >= 8, sorted(samples)
    assert MILLIMETRE_SAMPLES <= set(samples)
    for name, cams in samples.items():
        if name in MILLIMETRE_SAMPLES:
            with pytest.raises(CalibrationError, match="millimetres.*divide every camera's t by 1000"):
                check_rig(cams, warn=False)
            scaled = [c.copy(t=c.t / 1000) for c in cams]
            assert not any(p.error for p in rig_problems(scaled)), name
        else:
            _no_findings(cams, name)


# ------------------------------------------------------------------------------ properties
def _ring(n, radius, height, f, size, rng, k1=0.0):
    w, h = size
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + rng.uniform(-0.2, 0.2)
        eye = [radius * np.cos(a), radius * np.sin(a), height + rng.uniform(-0.5, 0.5)]
        target = rng.uniform(-0.1, 0.1, 3) + [0, 0, 1.0]
        cams.append(Camera.look_at(f"c{i}", eye, target, f=f, width=w, height=h, dist=[k1, 0, 0, 0, 0]))
    return cams


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 12), radius=st.floats(2.5, 15.0), height=st.floats(0.5, 4.0),
       fov=st.floats(20.0, 80.0), k1=st.floats(-0.03, 0.05), seed=st.integers(0, 2 ** 31 - 1),
       size=st.sampled_from([(640, 480), (1000, 1000), (1920, 1080), (1088, 1920)]))
def test_plausible_rings_pass_and_their_unit_mistakes_do_not(n, radius, height, fov, k1, seed, size):
    rng = np.random.default_rng(seed)
    f = size[0] / (2 * np.tan(np.radians(fov) / 2))
    cams = _ring(n, radius, height, f, size, rng, k1)
    assert not rig_problems(cams), [p.message for p in rig_problems(cams)]
    with pytest.raises(CalibrationError, match="m apart.*millimetres.*divide every camera's t by 1000"):
        check_rig([c.copy(t=c.t * 1000) for c in cams], warn=False)
    # centimetres: a 20 m rig in cm and a 2 m rig in mm look alike, so only the refusal is certain
    with pytest.raises(CalibrationError, match="m apart.*(centi|milli)metres"):
        check_rig([c.copy(t=c.t * 100) for c in cams], warn=False)
