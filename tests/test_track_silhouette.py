"""The silhouette term of a sparse rig's likelihood (hullcap.track.silhouette): the kernel equals
its numpy twin, the true pose leaves almost no mask cell uncovered where a yawed body or a swung
limb leaves many, and the tracker ranks by it on a 4-camera rig when it is turned on."""

from __future__ import annotations


import numpy as np
import pytest

from hullcap.track.options import TrackOptions
from hullcap.track.silhouette import SilhouetteLikelihood, SilhouetteTerm, sample_spacing
from hullcap.track.tracker import Tracker
from hullcap.track.views import ViewCoverage, template_views


@pytest.fixture(scope="module")
def ring4(demo_clip_frame):
    tk, tpl, hull, truth = demo_clip_frame("ring4")
    tr = Tracker(tpl)
    term = SilhouetteTerm(tk.cameras, tk.masks(tk.frames[-1]), *tr.sample, sample_spacing(tr.sample[0]),
                          hull.centers.mean(axis=0))
    return tk, tpl, tr, hull, term, tr.sk.fit_points(truth)


def _m(tr, term, chi):
    return float(term(tr.sk.fk(chi)[0][None])[0])


def _moved(tr, chi, dof, deg):
    bad = chi.copy()
    bad[tr.sk.dof_names.index(dof)] += np.deg2rad(deg)
    return tr.sk.clip(bad)


def test_kernel_matches_numpy(ring4):
    _, _, tr, _, term, chi = ring4
    rng = np.random.default_rng(1)
    T = np.stack([tr.sk.fk(chi + rng.normal(0, 0.05, chi.shape))[0] for _ in range(12)])
    m = term(T)
    np.testing.assert_array_equal(m, term.reference(T))
    assert (m > 0).all() and (m < 1).all()


def test_the_true_pose_covers_the_masks(ring4):
    """Under half a percent of the mask cells uncovered at the true pose (the sample's own gaps)."""
    _, _, tr, _, term, chi = ring4
    assert term.masks.sum() > 1000
    assert _m(tr, term, chi) < 0.005


@pytest.mark.parametrize("dof, deg, floor", [("pelvis_rz", 25, 0.02), ("pelvis_rz", -25, 0.02),
                                             ("left_shoulder_rx", 60, 0.01), ("right_elbow_rx", 70, 0.008)])
def test_a_wrong_pose_leaves_the_masks_uncovered(ring4, dof, deg, floor):
    """A body yawed by 25° (which a 4-camera hull's polygonal cross-section fits nearly as well)
    or a swung limb leaves several times the true pose's share of mask cells uncovered."""
    _, _, tr, _, term, chi = ring4
    m_true, m_bad = _m(tr, term, chi), _m(tr, term, _moved(tr, chi, dof, deg))
    assert m_bad > max(floor, 4 * m_true), (m_true, m_bad)


def test_the_wrapped_likelihood_adds_the_weighted_term(ring4):
    _, _, tr, hull, term, chi = ring4
    tr.set_target(hull, tr.label(hull.centers, chi), np.random.default_rng(0))
    T = tr.sk.fk(np.stack([chi, _moved(tr, chi, "pelvis_rz", 25)]))[0]
    D, Dst = tr.likelihood(T)
    D2, Dst2 = SilhouetteLikelihood(tr.likelihood, term, 10.0)(T)
    np.testing.assert_allclose(D2 - D, 10.0 * term(T))
    np.testing.assert_allclose(Dst2 - Dst, np.repeat(10.0 * term(T)[:, None], Dst.shape[1], axis=1))


def test_the_tracker_uses_it_on_a_sparse_rig_only(ring4):
    """On the 4-camera rig a step from the true pose ends with little of the masks uncovered and
    reports it; with ``silhouette = 0`` (the default) the term is not used."""
    tk, tpl, _, hull, _, chi = ring4
    f = tk.frames[-1]
    views = ViewCoverage(tk.cameras, tk.masks(f), 0.01, centre=hull.centers.mean(axis=0))
    tr = Tracker(tpl, options=TrackOptions(silhouette=10.0), views=template_views(tk, tpl, 0.01))
    assert tr.use_views
    r = tr.step(hull, chi, chi, np.random.default_rng(0), views=views)
    assert 0 <= r.info["silhouette_miss"] < 0.02, r.info["silhouette_miss"]
    assert 0 < r.D < 0.05
    off = Tracker(tpl, views=template_views(tk, tpl, 0.01))  # the default: off
    assert "silhouette_miss" not in off.step(hull, chi, chi, np.random.default_rng(0), views=views).info
    assert not isinstance(off.likelihood, SilhouetteLikelihood)
