"""Automatic skeleton on a frame-0 hull, measured against the synthetic takes' init_joints."""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.autofit import (
    coarse_volume,
    default_body_points,
    find_extremities,
    fit_skeleton_to_hull,
)
from hullcap.carve import Hull
from hullcap.errors import HullcapError
from hullcap.skeleton_spec import point_names
from hullcap.volume import VoxelGrid

NAMES = point_names()


def _first_frame(tmp_path_factory, shared_data, clip, shape=None):
    from hullcap.carve import carve
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    out = tmp_path_factory.mktemp(f"fit_{clip}") / "take"
    synthesize(shared_data / "motion" / "cmu" / f"{clip}.bvh", out, frames=(1, 5), shape=shape)
    take = open_take(out)
    gt = take.init_joints()
    return carve(take.cameras, take.masks(take.frames[0])), np.array([gt[n] for n in NAMES])


@pytest.fixture(scope="module")
def traffic(tmp_path_factory, shared_data):
    """CMU 13_26 (directing traffic) first frame: arms out from the body, feet apart."""
    return _first_frame(tmp_path_factory, shared_data, "13_26")


@pytest.fixture(scope="module")
def tall_walker(tmp_path_factory, shared_data):
    """CMU 07_01 (walk) first frame on a tall body (height slider 0.7, 1.96 m): one forearm
    raised in front of the chest, legs in stride."""
    return _first_frame(tmp_path_factory, shared_data, "07_01", {"height": 0.7})


def _turn(hull: Hull, quarter_turns: int) -> tuple[Hull, np.ndarray]:
    """The hull turned about the world z axis by a multiple of 90 degrees (exactly), and R."""
    a = np.pi / 2 * quarter_turns
    R = np.round(np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]))
    c = hull.centers @ R.T
    vs = hull.grid.voxel_size
    origin = c.min(0) - 0.5 * vs
    ijk = np.round((c - origin) / vs - 0.5).astype(np.int64)
    return Hull(VoxelGrid(origin, vs, ijk.max(0) + 1), ijk), R


def _errors(pts, gt):
    return np.linalg.norm(pts - gt, axis=1)


# Measured (cm, mean / max over the 20 points, seed 0): 13_26 1.5 / 2.9 (left hand end), 07_01 on
# the tall body 2.5 / 5.0 (right hand end); before the fit's lower-bias polish 2.5 / 5.5 and
# 2.9 / 5.7, which the 13_26 bound fails; the bounds leave about 40-60 % margin.
@pytest.mark.parametrize("case, mean_cm, max_cm", [("traffic", 2.2, 4.5), ("tall_walker", 3.6, 8.0)])
def test_fit_matches_ground_truth(request, case, mean_cm, max_cm):
    hull, gt = request.getfixturevalue(case)
    pts, info = fit_skeleton_to_hull(hull, rng=np.random.default_rng(0), return_info=True)
    e = _errors(pts, gt)
    assert pts.shape == (20, 3)
    assert info["tips"] == 5
    assert e.mean() < mean_cm / 100, dict(zip(NAMES, np.round(e * 100, 1)))
    assert e.max() < max_cm / 100, dict(zip(NAMES, np.round(e * 100, 1)))


def test_fit_does_not_depend_on_the_heading(traffic):
    """The same hull turned by 180 degrees (the subject faces -y, away from the default body):
    measured 2.9 / 7.5 cm mean / max against the turned ground truth (90 and 270 degrees:
    3.3 / 7.4 and 2.6 / 5.1)."""
    hull, gt = traffic
    turned, R = _turn(hull, 2)
    pts, info = fit_skeleton_to_hull(turned, rng=np.random.default_rng(0), return_info=True)
    e = _errors(pts, gt @ R.T)
    assert e.mean() < 0.045 and e.max() < 0.105, dict(zip(NAMES, np.round(e * 100, 1)))
    from hullcap.skeleton import body_frame

    true_forward = body_frame(gt @ R.T, NAMES)[:, 1]
    true_forward[2] = 0.0
    true_forward /= np.linalg.norm(true_forward)
    assert np.asarray(info["forward"]) @ true_forward > np.cos(np.radians(30.0))


def test_default_body_points_scale_to_the_height():
    for h in (1.5, 1.8):
        p = default_body_points(h)
        top = p[NAMES.index("head_top"), 2]
        assert 0.98 * h < top <= h
        assert abs(p[NAMES.index("pelvis"), 2] / h - 0.53) < 0.03
        # x is the subject's right, y forward
        assert p[NAMES.index("right_shoulder"), 0] > p[NAMES.index("left_shoulder"), 0]
        assert p[NAMES.index("left_toe_end"), 1] > p[NAMES.index("left_ankle"), 1]


def test_coarse_volume_majority_rule():
    ijk = np.argwhere(np.ones((4, 4, 4), bool)) + 10
    ijk = np.vstack([ijk, [[20, 20, 20]]])  # a lone fine voxel: 1 of 8 is not a coarse voxel
    hull = Hull(VoxelGrid(np.zeros(3), 0.01, (32, 32, 32)), ijk)
    occ, origin, vs = coarse_volume(hull, 0.02)
    assert vs == pytest.approx(0.02)
    np.testing.assert_allclose(origin, [0.10, 0.10, 0.10])
    assert occ.sum() == 8 and occ[:2, :2, :2].all()


def test_find_extremities_of_a_star():
    """A block with five arms: the five arm ends are the tips; a 4 cm bump is not."""
    from hullcap.autofit.hull import voxel_graph as _graph

    vs = 0.02
    occ = np.zeros((60, 60, 60), bool)
    occ[25:35, 25:35, 25:35] = True
    ends = {(30, 30, 59): None, (30, 30, 0): None, (0, 30, 30): None, (59, 30, 30): None, (30, 0, 30): None}
    for e in ends:
        e = np.array(e)
        for s in np.linspace(0, 1, 200):
            p = np.round(np.array([30, 30, 30]) + s * (e - 30)).astype(int)
            occ[max(p[0] - 1, 0):p[0] + 2, max(p[1] - 1, 0):p[1] + 2, max(p[2] - 1, 0):p[2] + 2] = True
    occ[30, 36:37, 29:32] = True  # a bump on the block
    g, ijk = _graph(occ, vs)
    centers = (ijk + 0.5) * vs
    root = int(np.argmin(np.linalg.norm(centers - centers.mean(0), axis=1)))
    tips, _, _, d_tips = find_extremities(g, centers, root, height=1.2)
    assert len(tips) == 5 and len(d_tips) == 5
    got = np.round(centers[tips] / vs - 0.5).astype(int)
    for e in ends:
        assert np.min(np.linalg.norm(got - np.array(e), axis=1)) <= 2


def test_fit_rejects_bad_input(traffic):
    hull, _ = traffic
    with pytest.raises(HullcapError, match="Generator"):
        fit_skeleton_to_hull(hull, rng=0)
    flat = Hull(VoxelGrid(np.zeros(3), 0.01, (50, 50, 5)), np.argwhere(np.ones((50, 50, 5), bool)))
    with pytest.raises(HullcapError, match="tall"):
        fit_skeleton_to_hull(flat, rng=np.random.default_rng(0))
    empty = Hull(VoxelGrid(np.zeros(3), 0.01, (5, 5, 5)), np.zeros((0, 3), int))
    with pytest.raises(HullcapError, match="empty"):
        fit_skeleton_to_hull(empty, rng=np.random.default_rng(0))


def test_normal_equations_kernel_matches_numpy():
    from hullcap.autofit.refine import normal_equations, normal_equations_reference

    rng = np.random.default_rng(3)
    J = rng.normal(size=(500, 43))
    J[rng.random(J.shape) < 0.6] = 0.0  # the fit's Jacobians are mostly zeros
    r = rng.normal(size=500)
    A, g = normal_equations(J, r)
    A0, g0 = normal_equations_reference(J, r)
    np.testing.assert_allclose(A, A0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g0, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(A, A.T)
