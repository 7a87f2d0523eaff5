"""Tracking-loss detection (hullcap.track.confidence): the label-free agreement of a pose with the
hull is high at the true pose and drops below the loss threshold when a limb or the whole body
is off its data."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.carve import carve_frame
from hullcap.demo import demo_clip_path
from hullcap.synth import synthesize
from hullcap.take import open_take
from hullcap.template import build_template
from hullcap.track.confidence import LOST_BELOW, confidence
from hullcap.track.tracker import Tracker


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("conf")
    take = synthesize(demo_clip_path(), root / "take", frames=(0, 12), fps=30, rig="ring8", seed=0).out
    tk = open_take(take)
    tpl = build_template(tk, joints="groundtruth", carve_options={"tolerance_px": 1.0})
    tr = Tracker(tpl)
    _, gt = tk.groundtruth_joints()
    f = len(tk.frames) - 1
    hull = carve_frame(tk, tk.frames[f])
    chi = tr.sk.fit_points(gt[f])
    return tr, hull, chi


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
