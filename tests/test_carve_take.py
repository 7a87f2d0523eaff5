"""Carving a synthetic take: the issue's quality floors against ground truth, and `hullcap carve`."""

import numpy as np
import pytest

from hullcap.carve import SEVERED_FRACTION, Hull, carve_frame, silhouette_coverage
from hullcap.cli import main
from hullcap.mesh.surface import voxelize_mesh
from hullcap.synth import synthesize
from hullcap.take import open_take


@pytest.fixture(scope="module")
def run_take(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("carve") / "run"
    synthesize(shared_data / "motion/cmu/09_11.bvh", out, frames=(1, 25), fps=30, rig="ring8", seed=1)
    return out


def test_hull_keeps_groundtruth_interior_and_covers_masks(run_take):
    take = open_take(run_take)
    with np.load(run_take / "groundtruth/meshes.npz") as z:
        verts, faces = z["vertices"].astype(float), z["faces"]
    for f in (0, 5):
        hull = carve_frame(take, f, voxel_size=0.01)
        # ground-truth interior voxels on the hull's own grid
        occ, origin = voxelize_mesh(verts[f], faces, 0.01, origin=hull.grid.origin, shape=hull.grid.shape)
        kept = hull.dense()[occ].mean()
        assert kept >= 0.99, f"frame {f}: {kept:.4f} of ground-truth interior voxels kept"
        cov = silhouette_coverage(hull, take.cameras, take.masks(f))
        assert cov.min() >= 0.99, f"frame {f}: coverage {cov}"
        # and the hull is a hull, not the room: at most ~1.6x the body's volume with 8 views
        assert hull.n_voxels < 1.6 * occ.sum()


def test_carve_command_writes_and_resumes(run_take, tmp_path, capsys):
    out = tmp_path / "hulls"
    assert main(["carve", str(run_take), "--out", str(out), "--frames", "2:5"]) == 0
    files = sorted(out.glob("*.npz"))
    assert [p.name for p in files] == ["000002.npz", "000003.npz", "000004.npz"]
    h = Hull.load_npz(files[0])
    assert h.n_voxels > 20000
    stamp = files[0].stat().st_mtime_ns
    assert main(["carve", str(run_take), "--out", str(out), "--frames", "2:5"]) == 0
    assert files[0].stat().st_mtime_ns == stamp  # not recomputed


def test_carve_command_errors(run_take, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["carve", str(run_take), "--out", str(tmp_path / "file")]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["carve", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_a_limb_severed_in_one_view_is_kept_by_the_fallback(run_take):
    """A hole over the wrist in one camera's mask cuts the hand off the strict hull, and blob
    removal deletes it; carve_frame carves that frame again with one miss and keeps the hand."""
    import cv2

    from hullcap.runfolder import load_points

    take = open_take(run_take)
    f = 5
    names, pts = load_points(run_take / "groundtruth/joints.npz")
    wrist = pts[f][list(names).index("right_wrist")]
    hand = pts[f][list(names).index("right_hand_end")]
    masks = take.masks(f)
    cut = [m.copy() for m in masks]
    u, v = take.cameras[0].project(wrist[None])[0]
    cv2.circle(cut[0].view(np.uint8), (int(round(u)), int(round(v))), 10, 0, -1)  # 10 px: the wrist's width
    strict = carve_frame(take, f, voxel_size=0.01, masks=cut, severed_fallback=False)
    robust = carve_frame(take, f, voxel_size=0.01, masks=cut)
    clean = carve_frame(take, f, voxel_size=0.01, masks=masks)
    lost = strict.info["voxels_before_blob_removal"] - strict.n_voxels
    assert lost > SEVERED_FRACTION * strict.info["voxels_before_blob_removal"]
    assert "severed_fallback" in robust.info and robust.info["max_misses"] == 1
    assert "severed_fallback" not in clean.info and clean.info["max_misses"] == 0

    def near_hand(h):  # hull voxels within 4 cm of the true hand end
        return int((np.linalg.norm(h.centers - hand, axis=1) < 0.04).sum())

    assert near_hand(clean) > 20
    assert near_hand(strict) < 0.2 * near_hand(clean)
    assert near_hand(robust) >= 0.9 * near_hand(clean)


def test_holed_masks_are_found_and_carved_with_one_miss(run_take, tmp_path, shared_data):
    """Two holes per mask carve tunnels through the strict hull; masks_with_holes finds them (the
    other cameras' silhouettes show body the hull lacks, and one miss explains it), the clean
    take and a take with false-positive blobs stay strict, and the one-miss hull of the holed
    take keeps the ground-truth interior the strict one loses."""
    from hullcap.carve import HOLES_UNCOVERED, masks_with_holes
    from hullcap.synth import Noise

    clean = masks_with_holes(open_take(run_take))
    assert clean["max_misses"] == 0 and len(clean["frames"]) == 3
    assert max(max(u) for u in clean["uncovered"]) < 0.3 * HOLES_UNCOVERED  # measured: none
    motion = shared_data / "motion/cmu/09_11.bvh"
    # the whole run: the rig sized to it sees a small subject, on which 2 holes per mask are large
    holed = synthesize(motion, tmp_path / "holed", frames=(1, 166), fps=30, rig="ring8", seed=1,
                       noise=Noise(holes=2)).out
    blobs = synthesize(motion, tmp_path / "blobs", frames=(1, 13), fps=30, rig="ring8", seed=1,
                       noise=Noise(blobs=3)).out
    tk = open_take(holed)
    found = masks_with_holes(tk)
    # measured: up to 2.6-6.5 % of a silhouette's inside uncovered by the strict hull per frame,
    # 0.06 % at most with one miss; the blobs leave 2-3.6 % uncovered with one miss as without
    assert found["max_misses"] == 1
    assert masks_with_holes(open_take(blobs))["max_misses"] == 0
    with np.load(holed / "groundtruth/meshes.npz") as z:
        verts, faces = z["vertices"].astype(float), z["faces"]
    for f in found["frames"]:
        strict = carve_frame(tk, f, voxel_size=0.01, severed_fallback=False)
        loose = carve_frame(tk, f, voxel_size=0.01, max_misses=1)
        occ, _ = voxelize_mesh(verts[f], faces, 0.01, origin=strict.grid.origin, shape=strict.grid.shape)
        occ_l, _ = voxelize_mesh(verts[f], faces, 0.01, origin=loose.grid.origin, shape=loose.grid.shape)
        kept_strict, kept_loose = strict.dense()[occ].mean(), loose.dense()[occ_l].mean()
        # measured at the first frame: 84.6 % strict, 98.7 % with one miss
        assert kept_loose >= 0.97 and kept_strict < kept_loose - 0.05
