"""Tracking-loss detection (hullcap.track.confidence): the label-free agreement of a pose with the
hull is high at the true pose and drops below the loss threshold when a limb or the whole body
is off its data."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.track.confidence import LOST_BELOW, confidence
from hullcap.track.tracker import Tracker


@pytest.fixture(scope="module")
def scene(demo_clip_frame):
    _, tpl, hull, truth = demo_clip_frame("ring8")
    tr = Tracker(tpl)
    return tr, hull, tr.sk.fit_points(truth)


def _conf(tr, hull, chi):
    outside, unexplained = tr.agreement(hull, chi)
    return float(confidence(outside[None], [unexplained])[0]), outside, unexplained


def test_true_pose_is_confident(scene):
    tr, hull, chi = scene
    c, outside, unexplained = _conf(tr, hull, chi)
    # measured: confidence 0.93, worst segment 7 % outside, 0.4 % of the hull unexplained
    assert c > 0.85 and outside.max() < 0.15 and unexplained < 0.03, (c, outside.round(2), unexplained)


@pytest.mark.parametrize("dof, deg, side", [("left_shoulder_rx", 60, "left"), ("right_elbow_rx", 70, "right"),
                                            ("left_hip_rx", -45, "left")])
def test_a_limb_off_its_data_is_lost(scene, dof, deg, side):
    tr, hull, chi = scene
    sk = tr.sk
    bad = chi.copy()
    bad[sk.dof_names.index(dof)] += np.deg2rad(deg)
    bad = sk.clip(bad)
    c, outside, _ = _conf(tr, hull, bad)
    assert c < LOST_BELOW, (dof, c)
    assert side in sk.segment_names[int(np.argmax(outside))]


def test_a_shifted_body_is_lost(scene):
    tr, hull, chi = scene
    bad = chi.copy()
    bad[:3] += [0.12, 0.0, 0.0]
    c, _, unexplained = _conf(tr, hull, bad)
    assert c < LOST_BELOW and unexplained > 0.05


def test_confidence_formula():
    out = np.array([[0.0, 0.1], [0.5, 0.2], [0.0, 0.0]])
    c = confidence(out, [0.0, 0.0, 0.05])  # 5 % unexplained costs half (UNEXPLAINED_SCALE 0.1)
    np.testing.assert_allclose(c, [0.9, 0.5, 0.5])
    assert np.isnan(confidence([[np.nan, np.nan]], [np.nan])[0])
