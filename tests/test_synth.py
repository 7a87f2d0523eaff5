"""The synthetic studio: takes are valid, their masks are the exact projection of the ground truth."""

import json
import shutil

import cv2
import numpy as np
import pytest

from hullcap.calibration import read_cameras_json, write_cameras_json
from hullcap.errors import HullcapError, TakeError
from hullcap.render import render_silhouettes
from hullcap.synth import Noise, make_rig, synthesize
from hullcap.take import open_take, read_mask, write_mask


@pytest.fixture(scope="module")
def walk_take(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("synth") / "walk"
    synthesize(shared_data / "motion/cmu/07_01.bvh", out, frames=(1, 41), fps=30, rig="ring8", seed=3)
    return out


def test_take_is_valid_and_complete(walk_take):
    take = open_take(walk_take)
    assert take.frames == list(range(10))
    assert len(take.cameras) == 8 and all((c.width, c.height) == (1000, 1000) for c in take.cameras)
    names, pos = take.groundtruth_joints()
    assert pos.shape == (10, 20, 3) and names[0] == "pelvis" and "right_toe_end" in names
    init = take.init_joints()
    np.testing.assert_allclose(init["left_knee"], pos[0, names.index("left_knee")])
    with np.load(walk_take / "groundtruth/meshes.npz") as z:
        assert z["vertices"].shape[0] == 10 and len(z["labels"]) == z["vertices"].shape[1]
        assert set(np.unique(z["labels"])) == set(range(15))
    # a plausible adult: 1.5–1.9 m tall, standing on the floor
    with np.load(walk_take / "groundtruth/meshes.npz") as z:
        v = z["vertices"].astype(float)
    assert 1.5 < v[0, :, 2].max() < 1.9
    assert -0.05 < v[:, :, 2].min() < 0.08


def test_masks_are_exact_projection_of_groundtruth(walk_take):
    take = open_take(walk_take)
    with np.load(walk_take / "groundtruth/meshes.npz") as z:
        verts, faces = z["vertices"].astype(np.float64), z["faces"]
    for f in (0, 9):
        ref = render_silhouettes(verts[f], faces, take.cameras)
        for cam, m, r in zip(take.cameras, take.masks(f), ref):
            # float32 storage of the vertices moves edges by < 1e-6 m: allow a handful of edge pixels
            assert np.count_nonzero(m ^ r) <= 3, cam.name
            assert m.sum() > 5000


def test_subject_stays_inside_every_view(walk_take):
    take = open_take(walk_take)
    for f in take.frames:
        for m in take.masks(f):
            border = np.concatenate([m[0], m[-1], m[:, 0], m[:, -1]])
            assert not border.any()


def test_noise_is_named_seeded_and_applied(walk_take, tmp_path, shared_data):
    noisy = tmp_path / "noisy"
    synthesize(shared_data / "motion/cmu/07_01.bvh", noisy, frames=(1, 13), fps=30, rig="ring8", seed=3,
               noise=Noise.parse(["erode=2,blobs=3", "missing=cam02:0.5", "calib=0.5:5"]))
    take = open_take(noisy)
    assert take.meta["missing"]["cam02"]  # listed, so the take still validates
    assert len(take.meta["missing"]["cam02"]) == 2
    clean = open_take(walk_take)
    m_clean = clean.masks(0)[0]
    m_noisy = read_mask(noisy / "masks/cam00/000000.png")
    # erosion by 2 px removes silhouette pixels; blobs add some outside the body
    assert np.count_nonzero(m_clean & ~m_noisy) > 500
    assert np.count_nonzero(m_noisy & ~m_clean) > 20
    true = read_cameras_json(noisy / "groundtruth/cameras_true.json")
    for c, t in zip(take.cameras, true):
        ang = np.degrees(np.arccos(np.clip((np.trace(c.R @ t.R.T) - 1) / 2, -1, 1)))
        assert abs(ang - 0.5) < 1e-6
        assert abs(np.linalg.norm(c.center - t.center) - 0.005) < 1e-9


def test_noise_parse_rejects_unknown():
    with pytest.raises(HullcapError, match="unknown noise"):
        Noise.parse(["sparkle=3"])


def test_distorted_corner_rig_and_file_rig(tmp_path, shared_data):
    out = tmp_path / "corners"
    synthesize(shared_data / "motion/cmu/09_11.bvh", out, frames=(1, 9), fps=30, rig="corners4")
    take = open_take(out)
    assert [(c.width, c.height) for c in take.cameras] == [(644, 486)] * 4
    assert all(c.has_distortion for c in take.cameras)
    # a user's rig file, used as is; a rig the subject walks out of is refused, naming the cameras
    cams = make_rig("ring4", (0, 0), area_radius=0.6)
    write_cameras_json(tmp_path / "tight.json", cams)
    with pytest.raises(TakeError, match="leaves the views"):
        synthesize(shared_data / "motion/cmu/07_01.bvh", tmp_path / "tight", frames=(1, 200), fps=10,
                   rig=str(tmp_path / "tight.json"))


def test_take_validation_names_the_problem(walk_take, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(walk_take, bad)
    (bad / "masks/cam03/000004.png").unlink()
    with pytest.raises(TakeError, match=r"frame 4 is missing for camera 'cam03'"):
        open_take(bad)
    shutil.rmtree(bad)
    shutil.copytree(walk_take, bad)
    import cv2

    cv2.imwrite(str(bad / "masks/cam01/000002.png"), np.zeros((10, 20), np.uint8))
    with pytest.raises(TakeError, match=r"000002.png: mask is 20x10 but camera 'cam01' is 1000x1000"):
        open_take(bad)
    shutil.rmtree(bad)
    shutil.copytree(walk_take, bad)
    shutil.rmtree(bad / "masks/cam05")
    with pytest.raises(TakeError, match="cam05"):
        open_take(bad)
    meta = json.loads((walk_take / "take.json").read_text())
    meta["cameras"] = meta["cameras"][:-1]
    shutil.rmtree(bad)
    shutil.copytree(walk_take, bad)
    (bad / "take.json").write_text(json.dumps(meta))
    with pytest.raises(TakeError, match="cameras.json has"):
        open_take(bad)
    (bad / "masks/cam00/000001.png").write_bytes(b"\x89PNG\r\n\x1a\n\0\0")
    with pytest.raises(TakeError):
        open_take(bad)
    with pytest.raises(TakeError, match="is a file"):
        open_take(bad / "take.json")


def test_masks_are_written_as_1_bit_png_and_read_back_exactly(tmp_path):
    # the tracker decodes every mask of every frame: 1-bit PNGs decode ~3x faster than 8-bit
    rng = np.random.default_rng(0)
    m = rng.random((37, 53)) < 0.4
    m[5:20, 10:40] = True
    path = tmp_path / "m.png"
    write_mask(path, m)
    head = path.read_bytes()[:33]
    assert head[12:16] == b"IHDR" and head[24] == 1 and head[25] == 0  # bit depth 1, greyscale
    assert np.array_equal(read_mask(path, (37, 53)), m)
    # 8-bit 0/255 masks from other tools still read the same
    cv2.imwrite(str(tmp_path / "g.png"), np.where(m, 255, 0).astype(np.uint8))
    assert np.array_equal(read_mask(tmp_path / "g.png"), m)
