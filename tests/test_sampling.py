import numpy as np
from pykdtree.kdtree import KDTree

from hullcap.sampling import allocate_reference, _argsort_codes, octree_leaves, octree_sample


def _body_like_voxels():
    """A torso-sized ellipsoid with two thin 'arms' (1 cm voxels): thick and thin parts together."""
    g = np.indices((70, 40, 110)).reshape(3, -1).T
    torso = (((g - [35, 20, 55]) / [15, 10, 40]) ** 2).sum(1) < 1
    arm_l = (np.abs(g[:, 1] - 20) < 3) & (np.abs(g[:, 2] - 80) < 3) & (g[:, 0] < 20)
    arm_r = (np.abs(g[:, 1] - 20) < 3) & (np.abs(g[:, 2] - 80) < 3) & (g[:, 0] > 50)
    m = torso | arm_l | arm_r
    labels = np.where(arm_l[m], 1, np.where(arm_r[m], 2, 0))
    return g[m], labels


def test_rate_and_every_segment_in_proportion():
    ijk, labels = _body_like_voxels()
    s = octree_sample(ijk, labels, np.random.default_rng(0), rate=0.02)
    assert abs(len(s) / len(ijk) - 0.02) < 0.002
    counts = np.bincount(labels[s], minlength=3)
    sizes = np.bincount(labels, minlength=3)
    assert np.all(counts >= 8)
    # each segment gets its share (or the floor of 8 samples for tiny parts)
    np.testing.assert_allclose(counts, np.maximum(8, np.round(0.02 * sizes)), atol=1)


def test_samples_spread_more_evenly_than_uniform_random():
    ijk, _ = _body_like_voxels()
    pts = ijk.astype(float)
    d_oct, d_rnd = [], []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        s = octree_sample(ijk, None, rng)
        r = rng.choice(len(ijk), len(s), replace=False)
        d_oct.append(KDTree(pts[s]).query(pts)[0].mean())
        d_rnd.append(KDTree(pts[r]).query(pts)[0].mean())
    # stratified picks leave voxels closer to their nearest sample than random picks do
    assert np.mean(d_oct) < 0.98 * np.mean(d_rnd)


def test_seeded_and_reproducible():
    ijk, labels = _body_like_voxels()
    a = octree_sample(ijk, labels, np.random.default_rng(7))
    b = octree_sample(ijk, labels, np.random.default_rng(7))
    c = octree_sample(ijk, labels, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert len(np.unique(a)) == len(a)


def test_leaves_are_full_cells():
    ijk, _ = _body_like_voxels()
    leaf = octree_leaves(ijk)
    counts = np.bincount(leaf)
    assert counts.sum() == len(ijk)
    # a solid body decomposes into far fewer leaves than voxels (big interior cells stop early)
    assert len(counts) < len(ijk) / 10


def test_allocate_exact_total():
    c = np.array([5, 1, 0, 30, 2])
    share = allocate_reference(c, 7)
    assert share.sum() == 7 and np.all(share <= c)


def test_leaf_kernel_matches_numpy_reference():
    from hullcap.sampling import _leaves, leaves_reference, _levels, _morton

    ijk, _ = _body_like_voxels()
    code = _morton(ijk)
    code = code[np.argsort(code, kind="stable")]
    for fill in (0.5, 0.75, 1.0):
        np.testing.assert_array_equal(_leaves(code, _levels(ijk), fill), leaves_reference(code, _levels(ijk), fill))


def test_morton_runs_match_numpy_reference():
    """The sampler's one-pass codes per segment are the numpy codes of each segment alone."""
    from hullcap.sampling import _levels, _morton, _morton_runs

    ijk, lab = _body_like_voxels()
    ijk = ijk - 7  # negative indices: codes are relative to each segment's own corner
    order = np.argsort(lab, kind="stable")
    ls = lab[order]
    segs = np.unique(lab)
    bounds = np.stack([np.searchsorted(ls, segs), np.searchsorted(ls, segs, side="right")], 1)
    code, levels = np.empty(len(ijk), np.int64), np.empty(len(segs), np.int64)
    _morton_runs(ijk.astype(np.int64), order.astype(np.int64), bounds, code, levels)
    assert len(segs) == 3
    for (a, b), lev in zip(bounds, levels):
        sub = ijk[order[a:b]]
        np.testing.assert_array_equal(code[a:b], _morton(sub))
        assert lev == _levels(sub)


def test_sampler_kernels_match_numpy_reference():
    """The numba sampler picks exactly the reference's voxels for the same generator state:
    random labelled sets, with and without ``n_segments``, and the body-like set."""
    from hullcap.sampling import allocate_reference, _allocate_kernel, octree_sample_reference

    rng = np.random.default_rng(11)
    cases = [_body_like_voxels()]
    for _ in range(12):
        n = int(rng.integers(1, 4000))
        cases.append((rng.integers(-40, 120, (n, 3)), rng.integers(0, 15, n)))
    for k, (ijk, lab) in enumerate(cases):
        for kw in ({"n_segments": 15}, {}):
            a = octree_sample(ijk, lab, np.random.default_rng(k), rate=0.05, **kw)
            b = octree_sample_reference(ijk, lab, np.random.default_rng(k), rate=0.05, **kw)
            np.testing.assert_array_equal(a, b)
    for _ in range(50):
        c = rng.integers(0, 30, int(rng.integers(1, 40)))
        total = int(rng.integers(0, c.sum() + 1))
        got = np.empty(len(c), np.int64)
        _allocate_kernel(c.astype(np.int64), total, got)
        np.testing.assert_array_equal(got, allocate_reference(c, total))


def test_radix_argsort_of_codes_is_numpys_stable_argsort():
    rng = np.random.default_rng(7)
    for hi, n in ((2**12, 500), (2**21, 5000), (2**40, 3000), (1, 10), (2**16, 0)):
        codes = rng.integers(0, hi, n).astype(np.int64)  # duplicates too: the order must be stable
        assert np.array_equal(_argsort_codes(codes), np.argsort(codes, kind="stable"))
