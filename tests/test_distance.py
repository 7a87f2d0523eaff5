"""The numba distance / feature transforms against scipy's exact EDT."""

import numpy as np
import pytest
from scipy import ndimage

from hullcap.distance import (_NONE, _envelope_int, feature_words, capped_distance, distance_transform,
                              feature_transform)
from hullcap.errors import HullcapError


@pytest.mark.parametrize("shape, density, seed", [((17, 23, 9), 0.02, 0), ((40, 31, 52), 0.3, 1),
                                                   ((1, 5, 70), 0.1, 2), ((30, 30, 30), 0.0005, 3)])
def test_matches_scipy(shape, density, seed):
    rng = np.random.default_rng(seed)
    occ = rng.random(shape) < density
    occ[tuple(rng.integers(0, s) for s in shape)] = True
    d_ref, idx = ndimage.distance_transform_edt(~occ, return_indices=True)
    np.testing.assert_allclose(distance_transform(occ), d_ref, rtol=0, atol=1e-9)
    ft = feature_transform(occ)
    # every feature is occupied and exactly as near as scipy's (ties may pick another voxel)
    assert occ[ft[..., 0], ft[..., 1], ft[..., 2]].all()
    grid = np.indices(shape).transpose(1, 2, 3, 0)
    np.testing.assert_allclose(np.linalg.norm(ft - grid, axis=-1), d_ref, atol=1e-9)
    # the packed keys the likelihood's solid grids use hold the same voxels
    w = feature_words(occ).reshape(shape)
    m = np.uint64(0x1FFFFF)
    np.testing.assert_array_equal(np.stack([w & m, (w >> np.uint64(21)) & m, w >> np.uint64(42)], axis=-1), ft)


def test_integer_envelope_matches_a_brute_force_minimum():
    """The division-free envelope: for every q the minimum of (q − i)² + f[i] and its lowest
    minimizer, on lines of small squared distances (where ties abound), gaps, single and empty
    lines."""
    rng = np.random.default_rng(5)
    for trial in range(400):
        n = int(rng.integers(1, 60))
        f = rng.integers(0, [2, 10, 3000][trial % 3], n).astype(np.int64) ** 2
        f[rng.random(n) < [0.0, 0.3, 0.9, 1.0][trial % 4]] = _NONE
        d, a = np.empty(n, np.int64), np.empty(n, np.int64)
        _envelope_int(f, n, np.empty(n, np.int64), np.empty(n + 1, np.int64), np.empty(n + 1, np.int64), d, a)
        have = f < _NONE
        if not have.any():
            assert (a == -1).all() and (d == _NONE).all()
            continue
        q, i = np.arange(n)[:, None], np.flatnonzero(have)[None, :]
        cost = (q - i) ** 2 + f[have][None, :]
        np.testing.assert_array_equal(d, cost.min(axis=1))
        np.testing.assert_array_equal(a, i[0, np.argmin(cost, axis=1)])  # argmin: the first, the lowest i
    # ties go to the lower index, on every axis
    occ = np.zeros((9, 9, 9), bool)
    occ[2, 4, 4] = occ[6, 4, 4] = occ[4, 1, 1] = occ[4, 1, 7] = True
    ft = feature_transform(occ)
    assert ft[4, 4, 4].tolist() == [2, 4, 4] and ft[4, 1, 4].tolist() == [4, 1, 1]
    with pytest.raises(HullcapError, match="at most"):
        feature_transform(np.ones((65537, 1, 1), bool))


def test_solid_blob():
    """A body-like solid (an ellipsoid): zero inside, the exact distance outside."""
    g = np.indices((60, 40, 90)).astype(float)
    occ = ((g[0] - 30) / 20) ** 2 + ((g[1] - 20) / 12) ** 2 + ((g[2] - 45) / 40) ** 2 <= 1
    d = distance_transform(occ)
    assert np.all(d[occ] == 0)
    np.testing.assert_allclose(d, ndimage.distance_transform_edt(~occ), atol=1e-9)


def test_errors():
    with pytest.raises(HullcapError, match="no occupied"):
        distance_transform(np.zeros((3, 3, 3), bool))
    with pytest.raises(HullcapError, match="3-D"):
        feature_transform(np.ones((3, 3), bool))


def test_capped_distance_matches_the_full_transform():
    rng = np.random.default_rng(4)
    occ = rng.random((25, 30, 35)) < 0.01
    q = rng.integers(-8, 33, (3000, 3))
    pad = 12  # the full transform of a padded volume reaches the queries outside the box
    big = np.pad(occ, pad)
    full = distance_transform(big)[tuple((q + pad).T)]
    for cap in (1, 3, 5):
        np.testing.assert_allclose(capped_distance(occ, q, cap), np.minimum(full, cap), atol=1e-12)
