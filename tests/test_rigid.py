"""hullcap.rigid: the shared rigid solvers give the bits of the copies they replaced, and
hullcap.threads: numba's thread count set and restored."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hullcap.errors import HullcapError
from hullcap.rigid import kabsch, pose_points, procrustes, rigid_inverse, twist_angle, wrap_angle
from hullcap.threads import numba_threads


def _old_icp_kabsch(A, B, w=None):
    """track/icp.py's kabsch_weighted before hullcap.rigid (weights on the A side)."""
    w = np.ones(len(A)) if w is None else w
    ws = float(w.sum())
    ca, cb = (w @ A) / ws, (w @ B) / ws
    H = ((A - ca) * w[:, None]).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    T = np.eye(4)
    T[:3, :3] = Vt.T @ D @ U.T
    T[:3, 3] = cb - T[:3, :3] @ ca
    return T


def _old_surface_kabsch(A, B, w=None):
    """surface/reference.py's kabsch before hullcap.rigid (weights on the B side)."""
    w = np.ones(len(A)) if w is None else w
    sw = w.sum()
    ca, cb = (w @ A) / sw, (w @ B) / sw
    H = (A - ca).T @ ((B - cb) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d if d != 0 else 1.0]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T


def _old_icp_inverse(T):
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _pairs(rng, n):
    A = rng.normal(size=(n, 3)) * rng.choice([0.01, 0.3, 2.0])
    R = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    B = A @ R.T + rng.normal(size=3) + rng.normal(size=(n, 3)) * 1e-3
    return A, B


def test_kabsch_matches_both_former_copies_bit_for_bit():
    rng = np.random.default_rng(0)
    for _ in range(300):
        A, B = _pairs(rng, int(rng.integers(3, 400)))
        T = kabsch(A, B)
        assert np.array_equal(T, _old_icp_kabsch(A, B))  # the ICP's callers are unweighted
        assert np.array_equal(T, _old_surface_kabsch(A, B))
        w = rng.uniform(0, 1, len(A))
        assert np.array_equal(kabsch(A, B, w), _old_surface_kabsch(A, B, w))


def test_kabsch_recovers_a_rigid_motion_and_rejects_bad_input():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 3))
    R = Rotation.random(random_state=2).as_matrix()
    T = kabsch(A, A @ R.T + [0.1, -0.2, 0.3])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.1, -0.2, 0.3], atol=1e-12)
    assert np.linalg.det(kabsch(A, A * [-1, 1, 1])[:3, :3]) > 0  # a reflection is not a rotation
    np.testing.assert_allclose(procrustes(A, A @ R.T), R, atol=1e-12)
    with pytest.raises(HullcapError):
        kabsch(A, A[:10])
    with pytest.raises(HullcapError):
        kabsch(A, A, np.zeros(50))


def test_rigid_inverse_matches_the_former_icp_copy_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 5000
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=4).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3)) * rng.choice([0.01, 1.0, 100.0], size=(n, 1))
    batched = rigid_inverse(T)
    for i in range(n):
        old = _old_icp_inverse(T[i])
        assert np.array_equal(rigid_inverse(T[i]), old) and np.array_equal(batched[i], old)
    np.testing.assert_allclose(batched @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)


def test_pose_points_and_angles():
    rng = np.random.default_rng(5)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, :3] = Rotation.random(3, random_state=6).as_matrix()
    T[:, :3, 3] = rng.normal(size=(3, 3))
    lab = rng.integers(0, 3, 20)
    p = rng.normal(size=(20, 3))
    want = np.array([T[l, :3, :3] @ x + T[l, :3, 3] for l, x in zip(lab, p)])
    np.testing.assert_allclose(pose_points(T, lab, p), want, atol=1e-14)
    assert np.allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi / 2]), [-np.pi, -np.pi, -np.pi / 2])
    b = np.array([0.0, 0.0, 1.0])
    R = Rotation.from_rotvec(np.outer([0.3, -1.2], b)).as_matrix()
    np.testing.assert_allclose(twist_angle(R, b), [0.3, -1.2], atol=1e-12)


def test_numba_threads_sets_and_restores():
    nt = numba.get_num_threads()
    with numba_threads(1) as n:
        assert n == 1 and numba.get_num_threads() == 1
    assert numba.get_num_threads() == nt
    with numba_threads(10 ** 6) as n:  # never raised above the current count
        assert n == nt == numba.get_num_threads()
    with pytest.raises(RuntimeError):
        with numba_threads(1):
            raise RuntimeError("inside")
    assert numba.get_num_threads() == nt
