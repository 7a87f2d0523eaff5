"""Importing real capture layouts as takes: the INRIA dancer (silhouettes + P matrices) and the
Utrecht studio (videos + background subtraction), checked by carving what was imported; errors."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy import ndimage

from hullcap.carve import carve, silhouette_coverage
from hullcap.cli import import_ as import_cli
from hullcap.errors import CalibrationError, HullcapError, TakeError
from hullcap.importers import detect_layout, import_take
from hullcap.take import open_take

SILH = "silh_{cam}_00023_0000008550.pbm"


@pytest.fixture(scope="module")
def dancer_src(shared_data) -> Path:
    return shared_data / "real" / "inria-dancer"


@pytest.fixture(scope="module")
def utrecht_src(shared_data) -> Path:
    return shared_data / "real" / "utrecht-4cam"


@pytest.fixture(scope="module")
def dancer_take(dancer_src, tmp_path_factory) -> Path:
    return import_take(dancer_src, tmp_path_factory.mktemp("dancer") / "take")


@pytest.fixture(scope="module")
def utrecht_take(utrecht_src, tmp_path_factory) -> Path:
    # a few frames around 200: only frames 0..201 are decoded
    return import_take(utrecht_src, tmp_path_factory.mktemp("utrecht") / "take", frames="199:202")


def n_components(vol: np.ndarray) -> int:
    return ndimage.label(vol, structure=np.ones((3, 3, 3), bool))[1]


# ---------------------------------------------------------------------------- dancer

def test_dancer_import_is_a_valid_take(dancer_take, dancer_src):
    assert detect_layout(dancer_src) == "dancer"
    take = open_take(dancer_take)
    assert take.camera_names == [f"cam{i:02d}" for i in range(8)]
    assert take.frames == [8550]
    assert all((c.width, c.height) == (780, 582) for c in take.cameras)
    src = take.meta["source"]
    assert src["kind"] == "masks" and src["sequence"] == "00023" and src["images"] == 8
    for i, cam in enumerate(take.cameras):
        img = take.image(8550, i)
        assert img is not None and img.shape == (582, 780, 3)
        # copied, not re-encoded
        orig = dancer_src / "actual_images" / f"{cam.name}_00023_0000008550.png"
        assert (dancer_take / "images" / cam.name / "008550.png").read_bytes() == orig.read_bytes()
        # the support check only drops what no other view sees (specks, a stand): < 5 % of a view
        raw = cv2.imread(str(dancer_src / SILH.format(cam=cam.name)), cv2.IMREAD_GRAYSCALE) > 127
        m = take.mask(8550, i)
        assert not np.any(m & ~raw)
        assert np.count_nonzero(raw & ~m) < 0.05 * np.count_nonzero(raw)
    # camera 04 sees a stand (a 582-pixel component) that no other camera confirms
    assert src["cleanup"]["pixels_dropped"]["cam04"] >= 582


def test_dancer_hull_is_one_figure_covering_every_view(dancer_take):
    take = open_take(dancer_take)
    masks = take.masks(8550)
    # unseen="carve": a camera that does not see a voxel counts as a miss, so max_misses=1 tolerates
    # one bad silhouette without keeping the volume only two or three cameras see
    hull = carve(take.cameras, masks, voxel_size=0.01, max_misses=1, unseen="carve")
    assert n_components(hull.dense()) == 1
    lo, hi = hull.bounds()
    assert 1.6 <= hi[2] - lo[2] <= 1.7
    assert -0.06 <= lo[2] <= 0.03  # feet on the floor (z = 0)
    cov = silhouette_coverage(hull, take.cameras, masks)
    assert cov.min() >= 0.93, cov  # measured 0.949 (cam03, a pole on the head) to 0.999


def test_dancer_raw_masks_are_the_silhouettes(dancer_src, tmp_path):
    out = import_take(dancer_src, tmp_path / "raw", support=False, images=False)
    take = open_take(out)
    for i, cam in enumerate(take.cameras):
        raw = cv2.imread(str(dancer_src / SILH.format(cam=cam.name)), cv2.IMREAD_GRAYSCALE) > 127
        assert np.array_equal(take.mask(8550, i), raw)
    assert not (out / "images").exists()


def test_cli_imports_and_refuses_to_clobber(dancer_src, tmp_path, capsys):
    p = argparse.ArgumentParser()
    import_cli.configure(p)
    out = tmp_path / "cli"
    args = p.parse_args([str(dancer_src), "--out", str(out), "--no-images", "--frames", "8550:8551"])
    assert import_cli.main(args) == 0
    assert "8 cameras, 1 frames" in capsys.readouterr().out
    assert open_take(out).frames == [8550]
    with pytest.raises(TakeError, match="a take is already there; pass --overwrite"):
        import_cli.main(args)
    args = p.parse_args([str(dancer_src), "--out", str(out), "--no-images", "--overwrite"])
    assert import_cli.main(args) == 0
    # a non-take folder is never overwritten
    other = tmp_path / "notes"
    other.mkdir()
    (other / "important.txt").write_text("keep me")
    with pytest.raises(TakeError, match="not a hullcap take"):
        import_take(dancer_src, other, overwrite=True)
    assert (other / "important.txt").read_text() == "keep me"


# ---------------------------------------------------------------------------- dancer errors

def _copy_dancer(src: Path, dst: Path, *, calibration=True, images=False) -> Path:
    dst.mkdir()
    for p in src.glob("silh_*.pbm"):
        shutil.copyfile(p, dst / p.name)
    if calibration:
        shutil.copytree(src / "calibration", dst / "calibration")
    if images:
        shutil.copytree(src / "actual_images", dst / "actual_images")
    return dst


def test_error_neither_layout(tmp_path):
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "readme.txt").write_text("hello")
    with pytest.raises(TakeError, match="not a capture layout") as ei:
        import_take(tmp_path / "stuff", tmp_path / "out")
    assert str(tmp_path / "stuff") in str(ei.value)
    with pytest.raises(TakeError, match="does not exist"):
        import_take(tmp_path / "nowhere", tmp_path / "out")


def test_error_missing_calibration(dancer_src, tmp_path):
    src = _copy_dancer(dancer_src, tmp_path / "src", calibration=False)
    with pytest.raises(CalibrationError, match="calibration folder is missing") as ei:
        import_take(src, tmp_path / "out")
    assert str(src / "calibration") in str(ei.value)
    assert not (tmp_path / "out").exists()


def test_error_silhouette_without_calibration(dancer_src, tmp_path):
    src = _copy_dancer(dancer_src, tmp_path / "src")
    extra = src / SILH.format(cam="cam08")
    shutil.copyfile(src / SILH.format(cam="cam00"), extra)
    with pytest.raises(CalibrationError, match="cam08") as ei:
        import_take(src, tmp_path / "out")
    assert str(extra) in str(ei.value) and "cam08.xml" in str(ei.value)


def test_error_calibration_without_silhouettes(dancer_src, tmp_path):
    src = _copy_dancer(dancer_src, tmp_path / "src")
    (src / SILH.format(cam="cam05")).unlink()
    with pytest.raises(TakeError, match="no silhouettes") as ei:
        import_take(src, tmp_path / "out")
    assert "cam05.xml" in str(ei.value)


def test_error_mismatched_silhouette_size(dancer_src, tmp_path):
    src = _copy_dancer(dancer_src, tmp_path / "src", images=True)
    bad = src / SILH.format(cam="cam03")
    m = cv2.imread(str(bad), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(bad), cv2.resize(m, (390, 291), interpolation=cv2.INTER_NEAREST))
    with pytest.raises(TakeError, match="390x291 but camera 'cam03' is 780x582") as ei:
        import_take(src, tmp_path / "out")
    assert str(bad) in str(ei.value)
    assert not (tmp_path / "out" / "take.json").exists()  # no half-written take looks complete


def test_error_mismatched_image_size(dancer_src, tmp_path):
    src = _copy_dancer(dancer_src, tmp_path / "src", images=True)
    bad = src / "actual_images" / "cam06_00023_0000008550.png"
    # the image gives the camera its size, so the silhouette is the one that disagrees
    cv2.imwrite(str(bad), np.zeros((100, 120, 3), np.uint8))
    with pytest.raises(TakeError, match="silhouette is 780x582 but camera 'cam06' is 120x100") as ei:
        import_take(src, tmp_path / "out")
    assert SILH.format(cam="cam06") in str(ei.value) and str(bad) in str(ei.value)


def test_error_frames_outside_the_capture(dancer_src, tmp_path):
    with pytest.raises(TakeError, match="selects no frame"):
        import_take(dancer_src, tmp_path / "out", frames="0:100")


# ---------------------------------------------------------------------------- Utrecht videos

def test_utrecht_import_is_a_valid_take(utrecht_take, utrecht_src):
    assert detect_layout(utrecht_src) == "video"
    take = open_take(utrecht_take)
    assert take.camera_names == ["cam1", "cam2", "cam3", "cam4"]
    assert take.frames == [199, 200, 201]
    assert take.fps == 50.0
    for cam in take.cameras:
        assert (cam.width, cam.height) == (644, 486)
        assert 1.4 < cam.center[2] < 2.4  # metres above the floor: z up, mm converted
    per_cam = take.meta["source"]["cameras"]
    for i, cam in enumerate(take.cameras):
        info = per_cam[cam.name]
        # per-camera threshold from the background video's own noise
        assert 8.0 <= info["threshold"] <= 25.0 and info["false_positive_rate"] < 1e-3
        img = take.image(200, i)
        assert img is not None and img.shape == (486, 644, 3)
    # camera 2 moved by ~1.4 px between the background and the take; the plate was re-aligned
    assert np.hypot(*per_cam["cam2"]["shift_px"]) == pytest.approx(1.39, abs=0.15)
    # the checkerboard standing in camera 3's take (not in its background) was dropped
    assert per_cam["cam3"]["pixels_dropped_by_support_check"] > 3 * 2000


def test_utrecht_masks_are_plausible(utrecht_take):
    take = open_take(utrecht_take)
    for f in take.frames:
        for i, cam in enumerate(take.cameras):
            m = take.mask(f, i)
            frac = np.count_nonzero(m) / m.size
            assert 0.02 <= frac <= 0.40, (f, cam.name, frac)
            lab = ndimage.label(m, structure=np.ones((3, 3), bool))[0]
            sizes = np.bincount(lab.ravel())[1:]
            assert sizes.max() >= 0.97 * sizes.sum(), (f, cam.name, sorted(sizes)[::-1][:4])


def test_utrecht_hull_covers_each_mask(utrecht_take):
    take = open_take(utrecht_take)
    masks = take.masks(200)
    hull = carve(take.cameras, masks, voxel_size=0.01, max_misses=1, unseen="carve")
    cov = silhouette_coverage(hull, take.cameras, masks)
    assert cov.min() >= 0.95, cov  # measured 0.994, 1.000, 0.957, 1.000
    # the strict hull: every camera agrees; camera 3's view of the head top is ~5 cm off the others
    # (calibration, high above the floor checkerboard), the rest is explained to ~98 %
    strict = carve(take.cameras, masks, voxel_size=0.01, max_misses=0)
    cov0 = silhouette_coverage(strict, take.cameras, masks)
    assert cov0.min() >= 0.92 and np.median(cov0) >= 0.97, cov0  # measured 0.979, 0.995, 0.931, 0.979
    hi = strict.bounds()[1]
    assert 1.7 <= hi[2] <= 1.9  # the top of the horse head above the floor


def test_utrecht_errors(utrecht_src, tmp_path):
    # a camera without its background video, named in the message
    src = tmp_path / "src"
    for d in utrecht_src.iterdir():
        if d.is_dir():
            (src / d.name).mkdir(parents=True)
            for f in ("config.xml", "video.avi") + (() if d.name == "cam2" else ("background.avi",)):
                (src / d.name / f).symlink_to(d / f)
    with pytest.raises(TakeError, match="background video") as ei:
        import_take(src, tmp_path / "out", frames="0:2")
    assert str(src / "cam2" / "background.avi") in str(ei.value)
    with pytest.raises(HullcapError, match="STOP"):
        import_take(utrecht_src, tmp_path / "out2", frames="5:3")
