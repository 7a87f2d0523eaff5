"""A take whose surfaces exceed one glTF file's morph-value budget is split into consecutive,
self-contained files (``animation.glb``, ``animation_part2.glb``, …) that together keep every
frame's surface, with a HullcapWarning; a take within the budget is one file, byte for byte
what the single-file writer gives.

The run folder is fabricated (template from a one-frame synthetic take, poses perturbed from the
fitted rest pose, surfaces = LBS plus a per-vertex offset the skin alone cannot reproduce), so a
long take costs no tracking.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from cli_helpers import run_cli
from hullcap.errors import HullcapWarning
from hullcap.export.gltf import DEFAULT_MAX_MORPH_VALUES, write_animation_glb
from hullcap.export.gltf_run import write_run_glb
from test_export import Glb, _run_validator, _to_hullcap

FPS = 30.0
TOL_M = 1e-5  # 0.01 mm


def _make_run(root, n_frames: int, first_frame: int = 5):
    """A run folder with ``n_frames`` poses and surfaces (skin weights stored with the surfaces)."""
    from hullcap.demo import demo_clip_path
    from hullcap.io_utils import save_npz
    from hullcap.skeleton import Skeleton
    from hullcap.skinning import lbs
    from hullcap.synth import synthesize
    from hullcap.template import Template

    take = root / "take"
    if not take.exists():
        synthesize(demo_clip_path(), take, frames=(0, 1), fps=FPS, rig="ring8", seed=0)
    with np.load(take / "groundtruth/joints.npz") as z:
        P0 = z["positions"][0]
    with np.load(take / "groundtruth/meshes.npz") as z:
        rest, faces, labels = z["vertices"][0].astype(np.float64), z["faces"].astype(np.int64), z["labels"].astype(np.int64)
    sk = Skeleton.from_points(P0)
    chi0 = sk.fit_points(P0, robust=False)
    rng = np.random.default_rng(3)
    t = np.arange(n_frames)[:, None]
    chi = chi0 + 0.15 * np.sin(t * 0.05 + rng.uniform(0, 6, chi0.shape))
    T = np.asarray(sk.fk(chi)[0])
    W = np.zeros((len(rest), 15))
    W[np.arange(len(rest)), labels] = 0.7
    W[np.arange(len(rest)), (labels + 1) % 15] += 0.3
    surf = lbs(rest, W, T) + 0.004 * np.sin(t[:, :, None] * 0.1 + rest[None] * 20.0)
    frames = np.arange(first_frame, first_frame + n_frames)
    run = root / f"run{n_frames}"
    Template(vertices=rest, faces=faces, vertex_labels=labels, points=P0, voxel_ijk=np.zeros((0, 3)),
             voxel_labels=np.zeros(0), sample=np.zeros(0), voxel_size=0.01, grid_origin=np.zeros(3)).save(run / "template")
    save_npz(run / "poses.npz", chi=chi, frames=frames)
    save_npz(run / "surfaces" / "surfaces.npz", vertices=surf, faces=faces, frames=frames, weights=W)
    return run, {"rest": rest, "faces": faces, "labels": labels, "P0": P0, "T": T, "W": W,
                 "surfaces": surf, "frames": frames}


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("longglb")


def _check_parts(paths, m, n_parts: int):
    """Every file: self-contained (one scene, its own frame range), and together every frame's
    skinned morph target on ``surfaces/`` within 0.01 mm, in frame order without gaps."""
    assert len(paths) == n_parts
    seen = []
    for i, p in enumerate(paths):
        glb = Glb(p)
        ex = glb.g.asset.extras["hullcap"]
        part = ex["part"]
        assert part["index"] == i + 1 and part["of"] == n_parts
        fr = ex["frames"]
        assert part["frames"] == [fr[0], fr[-1]] and ex["morph_targets"] == len(fr)
        assert f"frames {fr[0]}-{fr[-1]}" in glb.g.scenes[0].name
        prim = glb.g.meshes[0].primitives[0]
        assert len(prim.targets) == len(fr)
        for k, f in enumerate(fr):
            j = int(np.flatnonzero(m["frames"] == f)[0])
            got = _to_hullcap(glb.skinned(k / FPS))
            err = np.linalg.norm(got - m["surfaces"][j], axis=1).max()
            assert err < TOL_M, (p.name, f, err)
        seen += fr
    assert seen == [int(x) for x in m["frames"]]


def test_long_take_at_default_budget_is_split_and_keeps_every_surface(root):
    """The issue's case: just over the packaged budget for this mesh."""
    V = 13380
    n = DEFAULT_MAX_MORPH_VALUES // V + 1
    run, m = _make_run(root, n)
    assert len(m["rest"]) == V and n * V > DEFAULT_MAX_MORPH_VALUES
    with pytest.warns(HullcapWarning, match=r"written as 2 glTF files") as rec:
        info = write_run_glb(run, fps=FPS)
    assert any("max_morph_values" in str(r.message) for r in rec)
    paths = [run / "animation.glb", run / "animation_part2.glb"]
    assert [str(p) for p in paths] == info["paths"] and info["morph_targets"] == n and info["frames"] == n
    _check_parts(paths, m, 2)
    # the skinned mesh alone is far from the surfaces: the morph targets carry them
    glb = Glb(paths[0])
    from hullcap.skinning import lbs
    from test_export import _written_weights
    assert np.linalg.norm(lbs(m["rest"], _written_weights(glb), m["T"][0]) - m["surfaces"][0], axis=1).max() > 1e-3


def test_small_budget_three_parts_through_cli_validated_and_stale_parts_removed(root, capsys):
    run, m = _make_run(root, 12)
    V = len(m["rest"])
    rc, err = run_cli(capsys, "export", run, "--format", "glb", "--max-morph-values", 5 * V)
    assert rc == 0, err
    assert "warning" in err and "written as 3 glTF files" in err and "Traceback" not in err
    paths = [run / "animation.glb", run / "animation_part2.glb", run / "animation_part3.glb"]
    _check_parts(paths, m, 3)
    assert Glb(paths[2]).g.asset.extras["hullcap"]["part"]["time_offset_s"] == pytest.approx(10 / FPS)
    res = _run_validator(paths)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count(": 0 errors") == 3, res.stdout
    # a re-export within the budget is one file again, and the old parts are gone
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullcapWarning)
        info = write_run_glb(run, fps=FPS)
    assert info["paths"] == [str(run / "animation.glb")]
    assert sorted(p.name for p in run.glob("animation*")) == ["animation.glb"]


def test_short_take_is_one_file_byte_identical_to_the_single_file_writer(root):
    run, m = _make_run(root, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", HullcapWarning)
        info = write_run_glb(run, fps=FPS)
    ref = root / "ref.glb"
    write_animation_glb(ref, m["rest"], m["faces"], m["labels"], m["P0"], m["T"], m["W"], FPS, m["surfaces"],
                        frames=m["frames"])
    assert (run / "animation.glb").read_bytes() == ref.read_bytes()
    assert info["morph_targets"] == 6 and info["paths"] == [str(run / "animation.glb")]
    assert "part" not in Glb(ref).g.asset.extras["hullcap"]
    assert not list(run.glob("animation_part*"))


def test_single_file_writer_warns_when_it_drops_surfaces(root, tmp_path):
    _, m = _make_run(root, 3)
    with pytest.warns(HullcapWarning, match="per-frame surfaces not written"):
        info = write_animation_glb(tmp_path / "a.glb", m["rest"], m["faces"], m["labels"], m["P0"], m["T"],
                                   m["W"], FPS, m["surfaces"], max_morph_values=len(m["rest"]))
    assert info["morph_targets"] == 0


def test_mesh_larger_than_the_budget_gets_one_frame_per_file(root, tmp_path):
    run, m = _make_run(root, 3)
    with pytest.warns(HullcapWarning, match="one frame alone exceeds it"):
        info = write_run_glb(run, tmp_path / "x.glb", fps=FPS, max_morph_values=len(m["rest"]) - 1)
    paths = [tmp_path / "x.glb", tmp_path / "x_part2.glb", tmp_path / "x_part3.glb"]
    assert info["paths"] == [str(p) for p in paths] and info["morph_targets"] == 3
    _check_parts(paths, m, 3)
