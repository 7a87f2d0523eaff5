"""The pose search (annealed particle filter with local memorization, paper section 5) on the
MakeHuman body: template = the body voxelized at 1.2 cm, labelled by the nearest vertex, 2 %
octree sample; target = the template voxels moved rigidly per segment by a known pose, snapped to
the voxel lattice and re-sampled with another seed; search from a realistic previous frame."""

from __future__ import annotations

import numpy as np
import pytest
from pykdtree.kdtree import KDTree

from hullcap.body import load_body
from hullcap.errors import HullcapError
from hullcap.mesh.surface import voxelize_mesh
from hullcap.sampling import octree_sample
from hullcap.skeleton import Skeleton
from hullcap.track.apf import (
    APFConfig,
    SegmentMemory,
    annealed_search,
    beta_reference,
    effective_fraction,
    place_segment,
    predict_constant_velocity,
    solve_beta,
    systematic_resample,
)
from hullcap.track.collision import SelfIntersection
from hullcap.track.likelihood import Likelihood

VOXEL = 0.012
N_TRIALS = 3
WALK = dict(left_hip_rx=25, right_hip_rx=-15, right_knee_rx=-35, left_knee_rx=-10,
            left_shoulder_rx=-20, right_shoulder_rx=25, left_elbow_rx=30, right_elbow_rx=40,
            pelvis_rz=20, waist_rz=-8, neck_rz=10, tx=0.3, ty=0.2)


class Scene:
    """The template (rest-pose voxels, labels, sample), skeleton, likelihood and collision test."""

    def __init__(self):
        body = load_body()
        self.sk = Skeleton.from_points(body.points())
        occ, origin = voxelize_mesh(body.vertices, body.faces, VOXEL)
        self.ijk = np.argwhere(occ)
        self.centres = origin + (self.ijk + 0.5) * VOXEL
        self.labels = body.labels[KDTree(body.vertices).query(self.centres)[1]].astype(np.int64)
        pick = octree_sample(self.ijk, self.labels, np.random.default_rng(0), rate=0.02, n_segments=15)
        self.lik = Likelihood(self.centres[pick], self.labels[pick], tpl_dense=(self.centres, self.labels))
        dense = octree_sample(self.ijk, self.labels, np.random.default_rng(5), rate=0.25, n_segments=15)
        self.collision = SelfIntersection(self.sk, self.centres[dense], self.labels[dense])

    def chi(self, **spec) -> np.ndarray:
        out = np.zeros(self.sk.n_dofs)
        for name, v in spec.items():
            out[self.sk.dof_names.index(name)] = v if name in ("tx", "ty", "tz") else np.deg2rad(v)
        return out

    def set_target(self, chi_true: np.ndarray, seed: int) -> None:
        """The template voxels posed by chi_true, re-voxelized and re-sampled, as the target."""
        T = self.sk.fk(chi_true)[0]
        P = np.einsum("mij,mj->mi", T[self.labels, :3, :3], self.centres) + T[self.labels, :3, 3]
        q, first = np.unique(np.floor(P / VOXEL).astype(np.int64), axis=0, return_index=True)
        L, C = self.labels[first], (q + 0.5) * VOXEL
        pick = octree_sample(q, L, np.random.default_rng(seed), rate=0.02, n_segments=15)
        self.lik.set_target(C[pick], L[pick], (C, L))

    def true_pose(self, rng) -> np.ndarray:
        chi = self.chi(**WALK)
        chi[6:] += rng.normal(0.0, np.deg2rad(8.0), self.sk.n_dofs - 6)
        return self.sk.clip(chi)

    def previous_frame(self, chi_true, rng) -> np.ndarray:
        """A realistic inter-frame change: 5–10 cm of translation, a few degrees of turn, and
        10–25° at six joints."""
        c = chi_true.copy()
        d = rng.normal(size=3)
        c[:3] += rng.uniform(0.05, 0.10) * d / np.linalg.norm(d)
        c[3] += np.deg2rad(rng.uniform(-8, 8))
        cols = rng.choice(np.arange(6, self.sk.n_dofs), 6, replace=False)
        c[cols] += np.deg2rad(rng.uniform(10, 25, 6)) * rng.choice([-1, 1], 6)
        return self.sk.clip(c)

    def joint_error(self, chi, chi_true, n=20) -> float:
        """Mean distance (m) of the first n named points (15: the joints; 20: with end points)."""
        return float(np.linalg.norm(self.sk.points(chi)[:n] - self.sk.points(chi_true)[:n], axis=1).mean())


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


@pytest.fixture(scope="module")
def trials(scene):
    """apf and apf-lm on the same targets, starts and seeds (the default budget: M=10, N=100)."""
    out = []
    for k in range(N_TRIALS):
        rng = np.random.default_rng(100 + k)
        chi_true = scene.true_pose(rng)
        scene.set_target(chi_true, 1000 + k)
        chi_prev = scene.previous_frame(chi_true, rng)
        D_true = float(scene.lik(scene.sk.fk(chi_true)[0][None])[0][0])
        res = {m: annealed_search(chi_prev, scene.sk, scene.lik, APFConfig(method=m),
                                  np.random.default_rng(k), collision=scene.collision)
               for m in ("apf", "apf-lm")}
        # the reported D is the output pose's (checked while this target is set)
        D_out = {m: float(scene.lik(scene.sk.fk(r.chi)[0][None])[0][0]) for m, r in res.items()}
        out.append(dict(chi_true=chi_true, chi_prev=chi_prev, D_true=D_true, res=res, D_out=D_out))
    return out


# --------------------------------------------------------------------------- search quality

def test_apf_lm_recovers_the_pose(scene, trials):
    start = np.mean([scene.joint_error(t["chi_prev"], t["chi_true"]) for t in trials])
    joints = [scene.joint_error(t["res"]["apf-lm"].chi, t["chi_true"], 15) for t in trials]
    points = [scene.joint_error(t["res"]["apf-lm"].chi, t["chi_true"]) for t in trials]
    # measured: start ≈ 10 cm; joints ≈ 1.8 cm, all 20 points ≈ 2.3 cm
    assert start > 0.07
    assert np.mean(joints) < 0.024 and max(joints) < 0.03, joints
    assert np.mean(points) < 0.03, points
    for t in trials:
        r = t["res"]["apf-lm"]
        assert r.D < t["D_true"] + 0.004  # within 4 mm of the true pose's distance
        assert r.n_evaluations == 10 * 100 + 1  # M·N, plus the mean's evaluation
        assert scene.sk.within_limits(r.chi)
        np.testing.assert_allclose(r.D, t["D_out"]["apf-lm"], rtol=1e-12)


def test_local_memorization_beats_plain_apf(scene, trials):
    err = {m: [scene.joint_error(t["res"][m].chi, t["chi_true"]) for t in trials] for m in ("apf", "apf-lm")}
    # same targets, starts, seeds and evaluation budget; measured ≈ 6 cm against ≈ 2.3 cm
    assert trials[0]["res"]["apf"].n_evaluations == trials[0]["res"]["apf-lm"].n_evaluations
    assert np.mean(err["apf-lm"]) < 0.6 * np.mean(err["apf"]), err
    assert all(a < b for a, b in zip(err["apf-lm"], err["apf"])), err
    for t in trials:
        assert t["res"]["apf-lm"].D < t["res"]["apf"].D
        # the articulated combination is what carries the search: it is often the best of the
        # layer it joins (the one after the layer whose memory built it)
        lm = t["res"]["apf-lm"]
        assert np.sum(np.isclose(lm.combination_D[:-1, 0], lm.layer_best_D[1:])) >= 5


def test_annealing_schedule(trials):
    for t in trials:
        for r in t["res"].values():
            assert r.betas.shape == (10,) and np.all(r.betas > 0)
            np.testing.assert_allclose(r.survival, 0.5, atol=0.01)
            assert r.betas[-1] > 3 * r.betas[0]  # the distribution sharpens as D tightens
            assert np.isclose(r.weights.sum(), 1.0) and r.particles.shape == (100, 42)
            # the best D seen only decreases (up to a layer's worse draws)
            assert r.D_best <= r.layer_best_D.min() + 1e-12


def test_seeded_reproducibility(scene, trials):
    t = trials[0]
    scene.set_target(t["chi_true"], 1000)
    runs = [annealed_search(t["chi_prev"], scene.sk, scene.lik, APFConfig(n_layers=4),
                            np.random.default_rng(s), collision=scene.collision) for s in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].chi, runs[1].chi)
    np.testing.assert_array_equal(runs[0].particles, runs[1].particles)
    np.testing.assert_array_equal(runs[0].betas, runs[1].betas)
    assert runs[0].D == runs[1].D
    assert not np.array_equal(runs[0].chi, runs[2].chi)
    # without a generator the config's seed is used
    a = annealed_search(t["chi_prev"], scene.sk, scene.lik, APFConfig(n_layers=2, seed=3))
    b = annealed_search(t["chi_prev"], scene.sk, scene.lik, APFConfig(n_layers=2), np.random.default_rng(3))
    np.testing.assert_array_equal(a.chi, b.chi)


# --------------------------------------------------------------------------- combinations

def test_combinations_merge_segments_of_different_particles(scene):
    sk = scene.sk
    rng = np.random.default_rng(11)
    chi_true = scene.true_pose(rng)
    scene.set_target(chi_true, 77)
    # five particles, each with the torso right and exactly one of the limbs/head right
    groups = [["left_upper_arm", "left_forearm", "left_hand"],
              ["right_upper_arm", "right_forearm", "right_hand"],
              ["left_thigh", "left_shank", "left_foot"],
              ["right_thigh", "right_shank", "right_foot"], ["head"]]
    cols = [np.concatenate([sk.segment_dofs(s) for s in g]) for g in groups]
    X = np.repeat(chi_true[None], len(groups), axis=0)
    for i in range(len(groups)):
        for j, c in enumerate(cols):
            if j != i:
                X[i, c] += np.deg2rad(rng.uniform(15, 30, len(c))) * rng.choice([-1, 1], len(c))
    X = sk.clip(X)
    D, Dst = scene.lik(sk.fk(X)[0])
    mem = SegmentMemory(sk)
    mem.update(X, Dst)
    for i, g in enumerate(groups):  # every segment remembered from the particle right there
        for s in g:
            assert np.argmin(Dst[:, sk.segment_index[s]]) == i
    mean = mem.mean_combination()
    art = mem.articulated_combination(X[np.argmin(D)])
    Dc = scene.lik(sk.fk(np.array([mean, art]))[0])[0]
    D_true = scene.lik(sk.fk(chi_true)[0][None])[0][0]
    assert Dc[0] < D.min() - 0.01 and Dc[1] < D.min() - 0.01  # much better than any single particle
    assert abs(Dc[0] - D_true) < 1e-6  # the mean combination is the true pose here
    assert scene.joint_error(art, chi_true) < 0.01
    # the twists too: the articulated fit takes each segment's marker from its particle
    T_art, T_true = sk.fk(art)[0], sk.fk(chi_true)[0]
    assert np.abs(sk.markers(T_art) - sk.markers(T_true)).max() < 0.01
    # the articulated targets: each point from the particle of the segment that places it
    tgt = mem.joint_targets()
    np.testing.assert_allclose(tgt, sk.points(chi_true), atol=1e-9)
    place = place_segment(sk)
    assert place[sk.point_index["left_elbow"]] == sk.segment_index["left_upper_arm"]
    assert place[sk.point_index["left_hand_end"]] == sk.segment_index["left_hand"]
    assert place[sk.point_index["pelvis"]] == sk.root


def test_combinations_are_within_limits(scene):
    sk = scene.sk
    rng = np.random.default_rng(4)
    # particles at and beyond the limits (clipped), with random per-segment fits
    lo, hi = np.maximum(sk.lower, -4.0), np.minimum(sk.upper, 4.0)
    X = sk.clip(rng.uniform(lo - 0.3, hi + 0.3, (40, sk.n_dofs)))
    mem = SegmentMemory(sk)
    with pytest.raises(HullcapError, match="fallback"):
        mem.mean_combination()
    mem.update(X[:20], rng.random((20, 15)))
    mem.update(X[20:], rng.random((20, 15)), valid=rng.random(20) < 0.5)
    assert np.all(np.isfinite(mem.D))
    mean = mem.mean_combination()
    art = mem.articulated_combination(X[0])
    assert sk.within_limits(mean) and sk.within_limits(art)
    for s in range(15):
        c = sk.segment_dofs(s)
        k = np.flatnonzero(np.all(X == mem.chi[s], axis=1))
        assert len(k) and np.allclose(mean[c], X[k[0], c])
    # an unseen segment takes the fallback
    fresh = SegmentMemory(sk)
    fresh.update(X[:1], np.where(np.arange(15) == 2, np.inf, 0.1)[None])
    m = fresh.mean_combination(chi_fallback=X[5])
    np.testing.assert_array_equal(m[sk.segment_dofs(2)], X[5, sk.segment_dofs(2)])
    np.testing.assert_array_equal(m[sk.segment_dofs(0)], X[0, sk.segment_dofs(0)])


# --------------------------------------------------------------------------- collisions

def test_search_rejects_self_intersecting_particles(scene):
    sk = scene.sk
    chi_true = scene.chi(left_shoulder_ry=-40, right_shoulder_ry=40, left_elbow_rx=20, tx=0.1)
    scene.set_target(chi_true, 5)
    # the previous frame has the left arm already inside the body
    chi_prev = chi_true.copy()
    chi_prev[sk.dof_names.index("left_shoulder_ry")] = np.deg2rad(-75)
    assert scene.collision.scores(sk.fk(chi_prev)[0])[0][0] > 0.2
    errors = []
    # one search's error varies 10-40 mm with the seed (ten seeds: median 25 mm): judge five
    for seed in range(5):
        r = annealed_search(chi_prev, sk, scene.lik, APFConfig(), np.random.default_rng(seed),
                            collision=scene.collision)
        assert r.n_rejected > 20
        assert scene.collision.scores(sk.fk(r.chi)[0])[0][0] <= 0.2
        errors.append(scene.joint_error(r.chi, chi_true))
    assert np.median(errors) < 0.03 and max(errors) < 0.045, errors
    # when every particle collides the test is suspended: the same search as without it
    cfg = APFConfig(n_layers=3, collision_threshold=-1.0, output="best")
    a = annealed_search(chi_prev, sk, scene.lik, cfg, np.random.default_rng(1), collision=scene.collision)
    b = annealed_search(chi_prev, sk, scene.lik, cfg, np.random.default_rng(1))
    assert a.n_collision_suspended == 3 and b.n_collision_suspended == 0
    np.testing.assert_array_equal(a.chi, b.chi)


# --------------------------------------------------------------------------- pieces

def test_solve_beta_kernel_matches_numpy():
    rng = np.random.default_rng(3)
    for scale in (1e-4, 0.01, 0.5):
        D = 0.01 + scale * rng.gamma(2.0, size=130)
        D[:7] = np.inf
        for alpha in (0.1, 0.5, 0.9):
            assert solve_beta(D, alpha) == pytest.approx(beta_reference(D, alpha), rel=1e-9)
    assert solve_beta(np.full(10, 0.2), 0.5) == 0.0 == beta_reference(np.full(10, 0.2), 0.5)


def test_solve_beta_hits_the_survival_rate():
    rng = np.random.default_rng(0)
    for scale in (0.001, 0.02, 0.3):
        D = 0.01 + scale * rng.gamma(2.0, size=100)
        for alpha in (0.2, 0.5, 0.8):
            b = solve_beta(D, alpha)
            assert abs(effective_fraction(D, b) - alpha) < 1e-6
    D[:10] = np.inf  # rejected particles do not count
    assert abs(effective_fraction(D, solve_beta(D, 0.5)) - 0.5) < 1e-6
    assert solve_beta(np.full(10, 0.02), 0.5) == 0.0


def test_systematic_resample():
    rng = np.random.default_rng(1)
    w = np.array([0.5, 0.25, 0.125, 0.125, 0.0])
    idx = systematic_resample(w, 8, rng)
    np.testing.assert_array_equal(np.bincount(idx, minlength=5), [4, 2, 1, 1, 0])
    idx = systematic_resample(rng.random(50), 1000, rng)
    assert idx.min() >= 0 and idx.max() < 50


def test_constant_velocity_prediction(scene):
    sk = scene.sk
    a = np.zeros(sk.n_dofs)
    b = np.zeros(sk.n_dofs)
    a[:3], b[:3] = [0.1, 0.0, 0.9], [0.05, 0.0, 0.9]
    yaw = sk.dof_names.index("pelvis_rz")
    a[yaw], b[yaw] = np.deg2rad(-178), np.deg2rad(178)  # a 4° step across ±180°
    knee = sk.dof_names.index("left_knee_rx")
    a[knee], b[knee] = np.deg2rad(-150), np.deg2rad(-100)
    p = predict_constant_velocity(a, b, sk)
    np.testing.assert_allclose(p[:3], [0.15, 0.0, 0.9])
    assert np.isclose(np.rad2deg(p[yaw]), -174.0)  # the short way round, not −178° − 356°
    assert np.isclose(p[knee], sk.lower[knee])  # −200° clipped to the −160° limit


def test_config_errors(scene):
    sk = scene.sk
    chi = np.zeros(sk.n_dofs)
    for bad in (dict(method="pso"), dict(output="median"), dict(survival=1.0), dict(n_layers=0),
                dict(n_combinations=3), dict(n_particles=3), dict(std_joint=-1.0),
                dict(std_scale=np.ones(5)), dict(shrink=1.5)):
        with pytest.raises(HullcapError):
            annealed_search(chi, sk, scene.lik, APFConfig(**bad))
    with pytest.raises(HullcapError, match="chi_prev"):
        annealed_search(np.zeros(41), sk, scene.lik)
    with pytest.raises(HullcapError, match="chi_pred"):
        annealed_search(chi, sk, scene.lik, chi_pred=np.full(42, np.nan))
    std = APFConfig(std_scale=np.r_[np.ones(6), np.full(36, 2.0)]).dof_std(sk)
    np.testing.assert_allclose(std[:3], 0.04)
    np.testing.assert_allclose(std[3:6], 0.08)
    np.testing.assert_allclose(std[6:], 0.30)
