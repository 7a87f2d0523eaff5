"""Label-free limb recovery (hullcap.track.recover): a limb swung off its data is brought back
by a search against the hull alone, and the score kernel equals its numpy twin."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.track.confidence import confidence
from hullcap.track.options import TrackOptions
from hullcap.track.recover import _Scorer, score_reference
from hullcap.track.tracker import Tracker


@pytest.fixture(scope="module")
def scene(demo_clip_frame):
    # the take's own template (auto segmentation from the true joints), as the tracker uses it
    _, tpl, hull, truth = demo_clip_frame("ring8")
    tr = Tracker(tpl)
    return tr, hull, tr.sk.fit_points(truth), truth


@pytest.fixture(scope="module")
def plain(scene):
    """The same tracker without recovery."""
    return Tracker(scene[0].template, options=TrackOptions(recover=False))


def _limb_error_mm(tr, chi, truth, side, part):
    names = tr.sk.point_names
    idx = [i for i, n in enumerate(names) if n.startswith(side) and any(p in n for p in part)]
    return 1000 * float(np.linalg.norm(tr.sk.points(chi)[idx] - truth[idx], axis=1).max())


CASES = [("left_shoulder_rx", 60, "left", ("elbow", "wrist", "hand")),
         ("right_elbow_rx", 70, "right", ("wrist", "hand")),
         ("left_hip_rx", -45, "left", ("knee", "ankle"))]  # the toe: the labelled polish's job


def _swung(tr, chi, dof, deg):
    bad = chi.copy()
    bad[tr.sk.dof_names.index(dof)] += np.deg2rad(deg)
    return tr.sk.clip(bad)


@pytest.mark.parametrize("dof, deg, side, part", CASES)
def test_the_search_brings_a_swung_limb_back(scene, dof, deg, side, part):
    """The label-free search alone (no labels, no polish), from the limb swung off its data;
    judged by the median of three seeds (one seed in four leaves the hip's case at confidence
    0.36-0.45, on the limits of today and before)."""
    tr, hull, chi, truth = scene
    bad = _swung(tr, chi, dof, deg)
    outside, unexplained = tr.agreement(hull, bad)
    assert tr.recovery.triggered(outside, unexplained)
    err0 = _limb_error_mm(tr, bad, truth, side, part)
    c0 = confidence(outside[None], [unexplained])[0]
    errs, confs = [], []
    for seed in range(3):
        fixed, info = tr.recovery.recover(hull, bad, outside, unexplained, np.random.default_rng(seed))
        errs.append(_limb_error_mm(tr, fixed, truth, side, part))
        confs.append(confidence(*[np.atleast_1d(a) for a in tr.agreement(hull, fixed)])[0])
        # only the recovered limbs' DOFs move
        moved = [lb["dofs"] for lb in tr.recovery.limbs if info.get(lb["name"], [0, 0, False])[2]]
        others = np.setdiff1d(np.arange(tr.sk.n_dofs), np.concatenate(moved))
        np.testing.assert_allclose(fixed[others], bad[others], atol=1e-12)
    # measured (seeds 0-2): 430-610 mm -> medians 50-56 mm, confidence 0 -> 0.77-0.92 (the
    # polish in Tracker.step takes it further, next test)
    err1, c1 = float(np.median(errs)), float(np.median(confs))
    assert err1 < 0.25 * err0 and err1 < 120, (dof, err0, errs)
    assert c1 > c0 + 0.5, (c0, confs)


@pytest.mark.parametrize("dof, deg, side, part", [("left_shoulder_rx", 60, "left", ("elbow", "wrist")),
                                                  ("right_shoulder_rx", -70, "right", ("elbow", "wrist")),
                                                  ("left_hip_rx", -45, "left", ("knee", "ankle"))])
def test_a_frame_after_a_lost_limb_finds_it_again(scene, plain, dof, deg, side, part):
    """A tracker step whose previous pose lost a limb: with recovery the limb is back within a
    few centimetres; without it the labelled search keeps it where it was. The searches are
    chaotic: judged by the median of three seeds, never one draw."""
    tr, hull, chi, truth = scene
    bad = _swung(tr, chi, dof, deg)
    runs = []
    for seed in (1, 2, 3):
        r = tr.step(hull, bad, bad, np.random.default_rng(seed))
        r0 = plain.step(hull, bad, bad, np.random.default_rng(seed))
        e, e0 = (_limb_error_mm(tr, x.chi, truth, side, part) for x in (r, r0))
        c, c0 = (confidence(np.asarray(x.info["outside"])[None], [x.info["unexplained"]])[0] for x in (r, r0))
        runs.append((bool(r.info.get("recovered")), e, c, e0, c0))
    print(dof, [tuple(round(v, 2) for v in x[1:]) for x in runs])
    recovered = sum(x[0] for x in runs)
    e, c, e0, c0 = (float(np.median([x[k] for x in runs])) for k in (1, 2, 3, 4))
    assert recovered >= 2 and e < 60 and c > 0.6, runs
    assert e0 > 100 and c0 < c - 0.3, runs  # still lost


def test_true_pose_is_not_moved(scene):
    """The true pose is never moved: at most a segment at the edge of the trigger (the fitted
    truth leaves a bulging upper arm a few per cent outside the hull) starts a search, and the
    search keeps the pose, whatever its seed."""
    tr, hull, chi, truth = scene
    outside, unexplained = tr.agreement(hull, chi)
    o = tr.recovery.options
    assert unexplained <= o.trigger_unexplained and outside.max() < o.trigger_outside + 0.05, (outside, unexplained)
    assert len(tr.recovery.triggered(outside, unexplained)) <= 1
    for seed in range(3):
        fixed, info = tr.recovery.recover(hull, chi, outside, unexplained, np.random.default_rng(seed))
        assert not any(kept for _, _, kept in info.values()) and np.array_equal(fixed, chi), info


def test_score_kernel_matches_numpy(scene):
    tr, hull, chi, _ = scene
    rec = tr.recovery
    field, origin, vs = rec._field(hull)
    lb = rec.limbs[1]
    U = hull.centers[::97]
    rng = np.random.default_rng(3)
    X = np.repeat(chi[None], 6, axis=0)
    X[:, lb["dofs"]] += rng.normal(0, 0.4, (6, len(lb["dofs"])))
    T = tr.sk.fk(X)[0]
    got = _Scorer(lb["seg"], lb["P"], field, origin, vs, U, 0.1, 15, lb["grids"])(T)[0]
    grids = {s: g for s, g in enumerate(lb["grids"].grids) if g is not None}
    want = score_reference(T, lb["seg"], lb["P"], field, origin, vs, U, 0.1, grids)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)  # float32 grid records
    assert np.ptp(got) > 1e-3  # the poses differ, and so do their scores
    # the coverage term's candidate grids against exact nearest points: never nearer, and off by
    # a fraction of a millimetre on these scores of centimetres
    exact = score_reference(T, lb["seg"], lb["P"], field, origin, vs, U, 0.1)
    assert np.all(got >= exact - 1e-6)
    assert np.max(got - exact) < 5e-4


def test_recovery_can_be_switched_off():
    assert TrackOptions(recover=False).recover is False
