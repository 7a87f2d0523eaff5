"""Per-camera evidence (hullcap.track.views): on a 4-camera hull the phantom volume is not
unexplained data, a limb swung off its data is; the kernel equals its numpy twin; and a short
4-camera take tracks within a tolerance that the hull-only likelihood misses."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.template import build_template
from hullcap.track.tracker import Tracker
from hullcap.track.views import ViewCoverage, _uncovered_kernel, uncovered_reference


@pytest.fixture(scope="module")
def ring4(demo_clip_frame):
    tk, tpl, hull, truth = demo_clip_frame("ring4")
    tr = Tracker(tpl)
    views = ViewCoverage(tk.cameras, tk.masks(tk.frames[-1]), 0.01, centre=hull.centers.mean(axis=0))
    return tr, hull, views, tr.sk.fit_points(truth)


def test_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    uvs = rng.uniform(-20, 220, size=(3, 500, 2))
    uvs[0, :10] = np.nan
    ev = rng.random((3, 40, 50)) < 0.3
    out = np.zeros(500, bool)
    _uncovered_kernel(uvs, 5, ev, out)
    np.testing.assert_array_equal(out, uncovered_reference(uvs, 5, ev))
    assert 0 < out.sum() < 500


def test_phantom_volume_is_not_unexplained(ring4):
    """At the true pose the 4-camera hull has voxels far from the body (phantom), which the
    hull-only agreement counts and the per-camera one does not."""
    tr, hull, views, chi = ring4
    _, plain = tr.agreement(hull, chi)
    _, seen = tr.agreement(hull, chi, views=views)
    assert plain > 0.004, plain  # the phantom volume is there
    assert seen < 0.25 * plain and seen < 0.003, (plain, seen)


@pytest.mark.parametrize("dof, deg", [("left_shoulder_rx", 60), ("right_elbow_rx", 70)])
def test_a_swung_limb_is_unexplained_in_some_camera(ring4, dof, deg):
    """The real limb's voxels lie on mask pixels the swung model leaves uncovered."""
    tr, hull, views, chi = ring4
    bad = chi.copy()
    bad[tr.sk.dof_names.index(dof)] += np.deg2rad(deg)
    bad = tr.sk.clip(bad)
    _, seen_true = tr.agreement(hull, chi, views=views)
    _, seen_bad = tr.agreement(hull, bad, views=views)
    assert seen_bad > max(0.005, 4 * seen_true), (seen_true, seen_bad)


def test_the_phantom_filter_keeps_the_body(ring4):
    """Of the hull voxels within 1 cm of the true-posed template none is dropped as phantom, and
    some of those far from it are."""
    tr, hull, views, chi = ring4
    keep = tr.not_phantom(hull.centers, chi, views)
    d = tr.labeller.label(hull.centers, tr.sk.fk(chi)[0])[1]
    assert keep[d <= 0.01].all()
    assert (~keep).sum() > 0.5 * (d > 0.06).sum() > 0


N_FRAMES = 10
#: The median over seeds 0-2 of the 10-frame 4-camera walk's MPJPE must stay under this (mm);
#: without the per-camera evidence (``views = false``, the hull-only tracker) it is far above.
RING4_MPJPE_MM = 26.0


def test_a_four_camera_walk_tracks(tmp_path, shared_data):
    """CMU 07_01 on the ring4 rig, ground-truth init, 10 frames: the median MPJPE over three
    seeds under :data:`RING4_MPJPE_MM`, no frame lost."""
    from hullcap.metrics import evaluate_run
    from hullcap.track.run import track_take

    take = synthesize(shared_data / "motion" / "cmu" / "07_01.bvh", tmp_path / "take",
                      frames=(1, 1 + 4 * N_FRAMES), fps=30.0, rig="ring4").out
    tk = open_take(take)
    with pytest.warns(Warning):  # the 4-camera template's lopsided hands are reported
        tpl = build_template(tk, joints="groundtruth", carve_options={"tolerance_px": 1.0})
    mpjpe, lost = [], 0
    for seed in range(3):
        track_take(tk, tmp_path / f"run{seed}", seed=seed, template=tpl, progress=False)
        m = evaluate_run(tmp_path / f"run{seed}", tk.root)
        mpjpe.append(m["mpjpe_mm"])
        lost += len(m["lost_frames"])
    assert float(np.median(mpjpe)) < RING4_MPJPE_MM, mpjpe
    assert lost == 0, (mpjpe, lost)


def test_posed_splat_matches_numpy(ring4):
    tr, _, views, chi = ring4
    from hullcap.cameras import camera_arrays
    from hullcap.track.views import _splat_posed_kernel, splat_posed_reference

    T = tr.sk.fk(chi)[0]
    ref = splat_posed_reference(T, tr.labels, tr.centres, views.cams, views.pool, views.h, views.w)
    img = np.zeros_like(ref)
    Rs, ts, Ks, ds = camera_arrays(views.cams)
    _splat_posed_kernel(T, tr.labels, tr.centres, Rs, ts, Ks, ds, views.pool, img)
    assert ref.sum() > 1000
    assert np.mean(img != ref) < 1e-4  # a cell boundary's rounding at most
