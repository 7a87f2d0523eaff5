"""The tracker's likelihood (paper eqs. 5–8): the numba fast path against the brute-force reference
on a body-like labelled voxel set (15 capsules along a standing skeleton, 1 cm voxels, 2 % octree
sample), posed by a known articulated motion."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import spearmanr

from hullcap.errors import HullcapError
from hullcap.sampling import octree_sample
from hullcap.spatial import KnnGrid
from hullcap.track.likelihood import C1, Likelihood, distances_reference, weights

# --------------------------------------------------------------------------- a capsule body

#: Parents of the 15 segments in skeleton.json order (lower torso is the root).
PARENTS = np.array([-1, 0, 1, 1, 3, 4, 1, 6, 7, 0, 9, 10, 0, 12, 13])


def _mirror(p):
    return (-p[0], p[1], p[2])


def _body_spec():
    """Joint centres (15, 3) and capsules (15 × (a, b, radius, y-scale)) of a 1.75 m standing body,
    arms slightly abducted; x is the subject's right, y forward, z up."""
    L_sh, L_el, L_wr = (-0.19, 0, 1.44), (-0.27, 0, 1.16), (-0.33, 0, 0.91)
    L_hip, L_kn, L_an = (-0.09, 0, 0.93), (-0.10, 0, 0.51), (-0.10, 0, 0.09)
    joints = [(0, 0, 0.95), (0, 0, 1.12), (0, 0, 1.50), L_sh, L_el, L_wr,
              _mirror(L_sh), _mirror(L_el), _mirror(L_wr), L_hip, L_kn, L_an,
              _mirror(L_hip), _mirror(L_kn), _mirror(L_an)]
    left_arm = [((-0.20, 0, 1.40), (-0.27, 0, 1.17), 0.050, 1.0),
                ((-0.27, 0, 1.15), (-0.33, 0, 0.93), 0.040, 1.0),
                ((-0.335, 0, 0.89), (-0.355, 0, 0.78), 0.035, 1.0)]
    left_leg = [((-0.09, 0, 0.86), (-0.10, 0, 0.53), 0.075, 1.0),
                ((-0.10, 0, 0.49), (-0.10, 0, 0.12), 0.052, 1.0),
                ((-0.10, -0.03, 0.05), (-0.10, 0.15, 0.04), 0.040, 1.0)]
    mirror = lambda parts: [(_mirror(a), _mirror(b), r, sy) for a, b, r, sy in parts]
    caps = ([((0, 0, 0.90), (0, 0, 1.06), 0.15, 0.72), ((0, 0, 1.20), (0, 0, 1.36), 0.16, 0.68),
             ((0, 0.01, 1.55), (0, 0.01, 1.64), 0.095, 1.0)]
            + left_arm + mirror(left_arm) + left_leg + mirror(left_leg))
    return np.array(joints, float), caps


def segment_transforms(rotvecs: np.ndarray, translation: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """Rigid transforms (N, 15, 4, 4) of a tree of joint rotations.

    rotvecs (N, 15, 3): each segment's rotation about its joint centre relative to its parent
    (radians, world axes of the rest pose); translation (N, 3) metres added at the root.
    """
    rotvecs = np.asarray(rotvecs, float)
    N = len(rotvecs)
    local = np.tile(np.eye(4), (N, 15, 1, 1))
    R = Rotation.from_rotvec(rotvecs.reshape(-1, 3)).as_matrix().reshape(N, 15, 3, 3)
    local[..., :3, :3] = R
    local[..., :3, 3] = joints - np.einsum("nsij,sj->nsi", R, joints)
    T = np.empty_like(local)
    for s in range(15):
        T[:, s] = local[:, s] if PARENTS[s] < 0 else T[:, PARENTS[s]] @ local[:, s]
    T[:, :, :3, 3] += np.asarray(translation, float)[:, None, :]
    return T


def voxelize(T: np.ndarray | None = None, voxel: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The capsule body posed by ``T`` (15, 4, 4) (rest when None) on the world 1 cm lattice:
    ``(ijk (K, 3), centres (K, 3) metres, labels (K,))``; a voxel belongs to the capsule it is deepest in."""
    _, caps = _body_spec()
    T = np.tile(np.eye(4), (15, 1, 1)) if T is None else T
    cand_ijk, cand_depth, cand_seg = [], [], []
    for s, (a, b, r, sy) in enumerate(caps):
        a, b, scale = np.array(a, float), np.array(b, float), np.array([1.0, 1.0 / sy, 1.0])
        ends = np.stack([a, b]) @ T[s, :3, :3].T + T[s, :3, 3]
        lo = np.floor((ends.min(0) - r) / voxel).astype(int)
        hi = np.ceil((ends.max(0) + r) / voxel).astype(int)
        ijk = np.stack(np.meshgrid(*[np.arange(lo[d], hi[d]) for d in range(3)], indexing="ij"), -1).reshape(-1, 3)
        q = ((ijk + 0.5) * voxel - T[s, :3, 3]) @ T[s, :3, :3]  # into the rest frame
        ab = b - a
        u = np.clip((q - a) @ ab / (ab @ ab), 0, 1)
        depth = np.linalg.norm((q - a - u[:, None] * ab) * scale, axis=1) - r
        inside = depth < 0
        cand_ijk.append(ijk[inside])
        cand_depth.append(depth[inside])
        cand_seg.append(np.full(int(inside.sum()), s))
    ijk, depth, seg = np.concatenate(cand_ijk), np.concatenate(cand_depth), np.concatenate(cand_seg)
    # a voxel inside several capsules goes to the one it is deepest in
    order = np.lexsort((depth, ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    ijk, seg = ijk[order], seg[order]
    first = np.r_[True, np.any(ijk[1:] != ijk[:-1], axis=1)]
    ijk, seg = ijk[first], seg[first]
    return ijk, (ijk + 0.5) * voxel, seg


def body_case(seed: int = 0):
    """Template sample of the rest body, a target posed by a known articulated motion, its sample
    and the true transforms (1, 15, 4, 4)."""
    rng = np.random.default_rng(seed)
    joints, _ = _body_spec()
    ijk0, x0, l0 = voxelize()
    s0 = octree_sample(ijk0, l0, rng, n_segments=15)
    rot = np.zeros((1, 15, 3))
    rot[0, 0] = [0, 0, 0.4]           # turn the whole body
    rot[0, 3] = [0, 0.6, 0]           # raise the left arm sideways
    rot[0, 4] = [0.9, 0, 0]           # bend the left elbow
    rot[0, 9] = [-0.5, 0, 0]          # left hip flexion
    rot[0, 10] = [0.8, 0, 0]          # left knee
    rot[0, 1] = [0.15, 0, 0.1]        # waist
    T_true = segment_transforms(rot, np.array([[0.3, -0.2, 0.02]]), joints)
    ijk1, x1, l1 = voxelize(T_true[0])
    s1 = octree_sample(ijk1, l1, rng, n_segments=15)
    return dict(tpl=(x0[s0], l0[s0]), tpl_dense=(x0, l0), tgt=(x1[s1], l1[s1]), tgt_dense=(x1, l1),
                rot=rot, trans=np.array([[0.3, -0.2, 0.02]]), T=T_true, joints=joints)


def particles(case, n: int, deg: float, metres: float, rng: np.random.Generator) -> np.ndarray:
    """n particles around the true pose: joint rotations perturbed by ``deg`` (rms per axis) and
    the root by ``metres``."""
    rot = case["rot"] + rng.normal(0, np.deg2rad(deg), (n, 15, 3))
    trans = case["trans"] + rng.normal(0, metres, (n, 3))
    return segment_transforms(rot, trans, case["joints"])


@pytest.fixture(scope="module")
def case():
    return body_case(0)


@pytest.fixture(scope="module")
def lik(case):
    L = Likelihood(*case["tpl"])
    L.set_target(*case["tgt"])
    return L


# --------------------------------------------------------------------------- tests

def test_body_is_adult_sized(case):
    """The fixture resembles a hull: ~65 k voxels at 1 cm, ~1,300 sample points, all 15 segments."""
    n_vox = len(case["tpl_dense"][1])
    assert 55_000 < n_vox < 80_000
    assert 1_100 < len(case["tpl"][1]) < 1_700
    assert np.all(np.bincount(case["tpl"][1], minlength=15) >= 8)
    assert np.all(np.bincount(case["tgt"][1], minlength=15) >= 8)


def test_reference_minimum_at_truth(case):
    """D at the true transforms is the sample noise (~1–2 cm: two independent 2 % samples) and grows
    monotonically as the particles move away; with dense sets the noise drops to a few mm."""
    rng = np.random.default_rng(1)
    D0, Dst0 = distances_reference(case["T"], *case["tpl"], *case["tgt"])
    assert 0.005 < D0[0] < 0.025
    assert np.all(Dst0 < 0.05)
    means = [D0[0]]
    for deg, m in [(3, 0.01), (8, 0.03), (20, 0.08)]:
        D, _ = distances_reference(particles(case, 40, deg, m, rng), *case["tpl"], *case["tgt"])
        means.append(D.mean())
        assert D.min() > D0[0] - 0.002
    assert np.all(np.diff(means) > 0.003), means
    Dd, _ = distances_reference(case["T"], *case["tpl"], *case["tgt"], tpl_dense=case["tpl_dense"],
                                tgt_dense=case["tgt_dense"])
    assert Dd[0] < 0.006 and Dd[0] < 0.5 * D0[0]


def test_reference_matches_cdist(case):
    """The k-d tree reference equals a literal reading of eqs. 5–7 (all-pairs distances, posed template)."""
    from scipy.spatial.distance import cdist
    rng = np.random.default_rng(2)
    T = particles(case, 3, 10, 0.03, rng)
    D, Dst = distances_reference(T, *case["tpl"], *case["tgt"])
    (p1, l1), (p2, l2) = case["tpl"], case["tgt"]
    for n in range(3):
        for s in range(15):
            v1 = p1[l1 == s] @ T[n, s, :3, :3].T + T[n, s, :3, 3]
            v2 = p2[l2 == s]
            d = cdist(v1, v2)
            n1, n2 = len(v1), len(v2)
            want = d.min(1).mean() + 2.0 * abs(n1 - n2) / (n1 * n2) * d.min(0).sum()
            assert Dst[n, s] == pytest.approx(want, abs=1e-12)
    assert np.allclose(D, Dst.mean(1))


@pytest.mark.parametrize("deg,metres,tol", [(0, 0, 1e-4), (1, 0.003, 1e-4), (3, 0.01, 1e-4), (10, 0.03, 5e-4),
                                             (30, 0.10, 2e-3)])
def test_fast_matches_reference(case, lik, deg, metres, tol):
    """Fast D within 0.1 mm of the reference near the optimum (mean abs error; measured 0.02–0.04),
    never below it (it is the distance to a real point), per-segment Dst close, same ranking."""
    rng = np.random.default_rng(3)
    T = case["T"] if deg == 0 else particles(case, 60, deg, metres, rng)
    D, Dst = lik(T)
    Dr, Dstr = lik.reference(T)
    assert np.mean(np.abs(D - Dr)) < tol
    assert np.all(Dst >= Dstr - 1e-6)
    assert np.percentile(np.abs(Dst - Dstr), 99) < 15 * tol
    if len(D) > 1:
        assert spearmanr(D, Dr)[0] > (0.999 if deg <= 3 else 0.9995)


def test_kernel_matches_numpy_twin(case, lik):
    """The numba kernel does what its float64 numpy twin does (float32 rounding apart)."""
    T = np.concatenate([particles(case, 20, d, m, np.random.default_rng(9)) for d, m in [(2, 0.01), (40, 0.3)]])
    D, Dst = lik(T)
    Dt, Dstt = lik.dst_reference(T)
    assert np.abs(Dst - Dstt).max() < 2e-6
    assert np.abs(D - Dt).max() < 1e-6


def test_ranking_across_scales(case, lik):
    """One population mixing near and far particles is ranked like the reference, best first."""
    rng = np.random.default_rng(4)
    T = np.concatenate([particles(case, 30, d, m, rng) for d, m in [(1, 0.003), (4, 0.01), (15, 0.05), (40, 0.15)]])
    D, _ = lik(T)
    Dr, _ = lik.reference(T)
    assert spearmanr(D, Dr)[0] > 0.999
    assert Dr[np.argmin(D)] - Dr.min() < 2e-4


def test_dense_sets(case):
    """With dense template and target sets the optimum drops to a few mm and the fast path still
    follows the reference."""
    L = Likelihood(*case["tpl"], tpl_dense=case["tpl_dense"])  # grids at the voxels' own 1 cm
    L.set_target(*case["tgt"], tgt_dense=case["tgt_dense"])
    assert L.target_grids[0].spacing == pytest.approx(0.01)
    rng = np.random.default_rng(5)
    T = np.concatenate([case["T"], particles(case, 40, 3, 0.01, rng)])
    D, _ = L(T)
    Dr, _ = L.reference(T)
    assert np.all(D >= Dr - 1e-6)
    # measured: 0.065 mm with the 2 cm dense margin (0.040 mm at 3 cm: queries beyond a grid
    # take its boundary node's candidates, real points but not always the nearest)
    assert np.mean(np.abs(D - Dr)) < 8e-5
    assert spearmanr(D, Dr)[0] > 0.999
    assert D[0] < 0.008


def test_empty_segments_give_c1(case):
    """A segment without target points (or template points) costs exactly c1 in both paths."""
    (p1, l1), (p2, l2) = case["tpl"], case["tgt"]
    keep = l2 != 5
    L = Likelihood(p1, l1)
    L.set_target(p2[keep], l2[keep])
    T = particles(case, 5, 5, 0.02, np.random.default_rng(6))
    D, Dst = L(T)
    _, Dstr = L.reference(T)
    assert np.all(Dst[:, 5] == C1) and np.all(Dstr[:, 5] == C1)
    assert np.allclose(D, Dst.mean(1))
    keep1 = l1 != 11
    L = Likelihood(p1[keep1], l1[keep1])
    L.set_target(p2, l2)
    _, Dst = L(T)
    assert np.all(Dst[:, 11] == C1)
    _, Dstr = distances_reference(T, p1[keep1], l1[keep1], p2, l2)
    assert np.all(Dstr[:, 11] == C1)


def test_knn_grid_exact():
    """Every node stores its exact 4 nearest points; a query returns the distance to a real point
    (never below the true nearest distance) and is exact for nearly all queries inside the grid."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(7)
    P = rng.uniform(-0.1, 0.1, (150, 3))
    g = KnnGrid(P, 0.02, 0.04)
    nodes = np.indices(g.shape).reshape(3, -1).T * g.spacing + g.origin
    d4, _ = cKDTree(P).query(nodes, k=4)
    stored = g.candidates() * g.spacing + g.origin
    # stored to 1/1024 of the 2 cm spacing: 0.01 mm per coordinate
    assert np.abs(np.sqrt(((stored - nodes[:, None]) ** 2).sum(-1)) - d4).max() < 2e-5
    inside = rng.uniform(-0.12, 0.12, (5000, 3))
    true = cKDTree(P).query(inside)[0]
    got = g.query(inside)
    q = np.sqrt(3) / 2 * g.spacing / g.scale  # the rounding's reach: 0.017 mm
    assert g.scale == 1024 and np.all(got >= true - q)
    assert np.mean(got - true < q) > 0.95 and np.mean(got - true) < 2e-4
    far = rng.uniform(-1, 1, (500, 3))
    assert np.all(g.query(far) >= cKDTree(P).query(far)[0] - q)
    one = KnnGrid(P[:2], 0.02, 0.02)  # fewer points than K: the records repeat the nearest
    assert np.allclose(one.query(P[:2]), 0, atol=q)


def test_knn_grid_solid(case):
    """A dense voxel set on the node lattice (the solid build: occupied nodes answer themselves,
    the rest search the boundary voxels) answers queries exactly near the body."""
    from scipy.spatial import cKDTree
    P, L = case["tgt_dense"]
    seg = P[L == 1]
    g = KnnGrid(seg, 0.01, 0.03)
    rng = np.random.default_rng(11)
    q = seg[rng.integers(0, len(seg), 4000)] + rng.normal(0, 0.02, (4000, 3))
    true = cKDTree(seg).query(q)[0]
    got = g.query(q)
    assert np.all(got >= true - 1e-7)
    assert np.mean(np.abs(got - true) < 1e-7) > 0.99 and np.mean(got - true) < 2e-5


def test_reproducible_and_batch_independent(case, lik):
    """Same seed, same case, same numbers; a particle's D does not depend on the batch around it."""
    c2 = body_case(0)
    assert np.array_equal(c2["tgt"][0], case["tgt"][0])
    T = particles(case, 20, 8, 0.02, np.random.default_rng(8))
    _, Dst = lik(T)
    L2 = Likelihood(*c2["tpl"])
    L2.set_target(*c2["tgt"])
    assert np.array_equal(L2(T)[1], Dst)
    assert np.allclose(lik(T[5:6])[1][0], Dst[5], atol=1e-12)
    assert not np.array_equal(body_case(1)["tgt"][0], case["tgt"][0])
    import numba
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert np.array_equal(lik(T)[1], Dst)  # particles are independent: no thread-count effect
    finally:
        numba.set_num_threads(before)


def test_weights():
    D = np.array([0.01, 0.02, 5.0])
    assert np.allclose(weights(D, 3.0), np.exp(-3.0 * D))
    w = weights(D, 2000.0, normalize=True)
    assert np.isclose(w.sum(), 1.0) and w[0] > w[1] > 0


def test_input_errors(case):
    p1, l1 = case["tpl"]
    with pytest.raises(HullcapError, match="labels"):
        Likelihood(p1, l1 + 15)
    with pytest.raises(HullcapError, match="shape"):
        Likelihood(p1[:, :2], l1)
    L = Likelihood(p1, l1)
    with pytest.raises(HullcapError, match="set_target"):
        L(case["T"])
    L.set_target(*case["tgt"])
    bad = case["T"].copy()
    bad[0, 3, :3, :3] *= 1.1
    with pytest.raises(HullcapError, match="rigid"):
        L(bad)
    with pytest.raises(HullcapError, match="shape"):
        L(case["T"][:, :14])
    with pytest.raises(HullcapError, match="dense"):
        L.set_target(*case["tgt"], tgt_dense=(case["tgt"][0][:10], case["tgt"][1][:10]))
    with pytest.raises(HullcapError, match="spacing"):
        Likelihood(p1, l1, spacing=0.0)


def test_record_format():
    """Records hold uint16 coordinates at a power-of-two scale that keeps every node of the grid
    in range: integers (solid nodes) exact, other points rounded to 1/scale grid units; a grid
    hundreds of nodes long (a 3 m limb at 1 cm) still answers as the exact search does."""
    from scipy.spatial import cKDTree
    from hullcap.spatial.records import decode_records, record_scale
    assert record_scale((10, 10, 10)) == 1024 and record_scale((64, 2, 2)) == 1024
    assert record_scale((65, 2, 2)) == 512 and record_scale((2, 2, 600)) == 64
    rng = np.random.default_rng(3)
    P = np.c_[np.linspace(0, 3, 400), rng.normal(0, 0.02, (400, 2))]
    g = KnnGrid(P, 0.01, 0.02)
    assert g.shape.max() > 300 and g.scale == 128
    assert g.records.dtype == np.uint32 and g.records.shape == (g.n_nodes, 8)
    x = P[rng.integers(0, 400, 3000)] + rng.normal(0, 0.01, (3000, 3))
    true = cKDTree(P).query(x)[0]
    got = g.query(x)
    q = np.sqrt(3) / 2 * g.spacing / g.scale
    assert np.all(got >= true - q) and np.mean(got - true < q) > 0.99
    # a solid's nodes are integers, stored exactly, in lattice records (16 bytes, scale 1)
    ijk = np.indices((5, 6, 7)).reshape(3, -1).T
    solid = KnnGrid(ijk * 0.01, 0.01, 0.0)
    assert solid.records.shape == (solid.n_nodes, 4) and solid.scale == 1
    c = decode_records(solid.records, solid.scale)
    assert np.array_equal(c, np.rint(c)) and np.array_equal(c[:, 0], ijk)


@pytest.mark.parametrize("n, margin", [(150, 0.02), (2500, 0.03), (9000, 0.0)])
def test_lattice_records_hold_the_fine_records_candidates(n, margin):
    """Points on the node lattice get 16-byte lattice records: the same candidates, in the same
    order, as the 32-byte fine records of the same set (the sweep for small sets, the solid build
    for large ones), and the same answers."""
    from hullcap.spatial.records import aligned_records
    rng = np.random.default_rng(n)
    ijk = np.unique(rng.integers(0, 30, (n, 3)) * [1, 1, 2], axis=0)
    P = ijk * 0.01 + [0.3, -0.2, 0.004]
    lat = KnnGrid(P, 0.01, margin)
    fine = KnnGrid(P, 0.01, margin, records=aligned_records(lat.n_nodes, words=8))
    assert lat.records.shape[1] == 4 and fine.records.shape[1] == 8 and lat.scale == 1
    np.testing.assert_array_equal(lat.candidates(), fine.candidates())
    x = P[rng.integers(0, len(P), 2000)] + rng.normal(0, 0.02, (2000, 3))
    np.testing.assert_array_equal(lat.query(x), fine.query(x))
    # off the lattice, or more than 1024 nodes an axis: fine records
    assert KnnGrid(P + 0.003 * rng.random(P.shape), 0.01, margin).records.shape[1] == 8
    assert KnnGrid(np.r_[P[:1], P[:1] + [[10.5, 0, 0]]], 0.01, 0.0).records.shape[1] == 8


def test_lattice_and_fine_packs_give_the_same_distances(case):
    """The kernel reads either record format: the tracker's dense voxel grids in lattice or fine
    records give the same D (float32 summation order apart)."""
    L = [Likelihood(*case["tpl"], tpl_dense=case["tpl_dense"], lattice_records=f) for f in (True, False)]
    for lk in L:
        lk.set_target(*case["tgt"], tgt_dense=case["tgt_dense"])
    assert (L[0]._ga.words, L[0]._gb.words, L[1]._ga.words, L[1]._gb.words) == (4, 4, 8, 8)
    assert L[0].grid_bytes * 2 == L[1].grid_bytes
    T = np.concatenate([case["T"], particles(case, 40, 10, 0.03, np.random.default_rng(2))])
    (Da, Sa), (Db, Sb) = L[0](T), L[1](T)
    assert np.abs(Sa - Sb).max() < 1e-7 and np.abs(Da - Db).max() < 1e-8
    np.testing.assert_allclose(L[0].dst_reference(T)[0], L[1].dst_reference(T)[0], rtol=0, atol=1e-12)
