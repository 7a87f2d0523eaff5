"""Rigid geometry shared by the tracker, the skeleton fit, the surface stage and the metrics.

- :func:`procrustes` / :func:`kabsch`: the least-squares rotation of paired vectors, and the rigid
  transform of paired points with optional weights (Kabsch / Umeyama without scale, with the
  reflection fix); :func:`procrustes_rotations` the rotations of one point set onto many frames.
- :func:`rigid_inverse`: the inverse ``[Rᵀ, −Rᵀ t]`` of rigid transforms.
- :func:`pose_points`: points moved by the transform of their segment.
- :func:`twist_angle`, :func:`wrap_angle`: swing–twist angle about an axis, angle wrapping.

Units: whatever the points are in (metres throughout hullcap), radians. Transforms are (4, 4)
homogeneous matrices ``[[R, t], [0, 1]]`` acting on column vectors.

The numba kernels that solve the same problems inline (the ICP's registration kernel,
:mod:`hullcap.track.icp`) cannot call these; their numpy twins do, and are tested against them.
"""

from __future__ import annotations

import numpy as np

from .errors import HullcapError

__all__ = ["kabsch", "pose_points", "procrustes", "procrustes_rotations", "rigid_inverse", "twist_angle",
           "wrap_angle"]


def procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation minimizing ``Σ_i |R a_i − b_i|²`` (no translation, no scale).

    Parameters
    ----------
    a, b : (K, 3) ndarray
        Paired vectors (already centred when a translation is fitted too, :func:`kabsch`).

    Returns
    -------
    R : (3, 3) ndarray
        A proper rotation (det +1: the reflection fix flips the last singular direction).
    """
    H = a.T @ b
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ D @ U.T


def kabsch(A: np.ndarray, B: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """The rigid transform minimizing ``Σ_i w_i |R a_i + t − b_i|²`` (Kabsch / Umeyama, no scale).

    Parameters
    ----------
    A, B : (N, 3) ndarray
        Corresponding points (N ≥ 3, not collinear, for a unique rotation).
    weights : (N,) ndarray, optional
        Weights ≥ 0, not all zero (None: all 1).

    Returns
    -------
    T : (4, 4) ndarray
        ``[[R, t], [0, 1]]`` with R proper (det +1).

    Raises
    ------
    HullcapError
        Point sets of different or empty shapes, negative or non-finite weights, all weights zero.

    Notes
    -----
    Centroids ``Σ w a / Σ w``, ``H = (A − ā)ᵀ ((B − b̄) w)``, ``R`` by :func:`procrustes`,
    ``t = b̄ − R ā``. Without weights the products by the unit weights are exact, so the result
    is the plain unweighted solution bit for bit (tests/test_rigid.py).
    """
    A = np.asarray(A, dtype=np.float64).reshape(-1, 3)
    B = np.asarray(B, dtype=np.float64).reshape(-1, 3)
    if A.shape != B.shape or len(A) == 0:
        raise HullcapError(f"kabsch: point sets of shapes {A.shape} and {B.shape}")
    w = np.ones(len(A)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape != (len(A),) or np.any(w < 0) or not np.isfinite(w).all():
        raise HullcapError("kabsch: weights must be (N,) finite and >= 0")
    sw = w.sum()
    if sw <= 0:
        raise HullcapError("kabsch: all weights are zero")
    ca = (w @ A) / sw
    cb = (w @ B) / sw
    R = procrustes(A - ca, (B - cb) * w[:, None])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T


def procrustes_rotations(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The rotations of one point set onto each frame's copy of it (Kabsch, no reflection).

    Parameters
    ----------
    A : (K, 3) ndarray
        Points of the reference frame.
    B : (F, K, 3) ndarray
        The same points in each of F frames.

    Returns
    -------
    R : (F, 3, 3) ndarray
        ``R_f`` minimizing ``Σ_i |R_f (a_i − ā) − (b_fi − b̄_f)|²``.

    Notes
    -----
    Batched over frames with einsum (a different float order from :func:`procrustes`, kept: the
    metrics' reported numbers come from it).
    """
    A0 = np.asarray(A, dtype=np.float64) - np.mean(A, axis=0)
    B = np.asarray(B, dtype=np.float64)
    B0 = B - B.mean(axis=1, keepdims=True)
    H = np.einsum("ki,fkj->fij", A0, B0)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("fij,fjk->fik", U, Vt)))
    d[d == 0] = 1.0
    D = np.zeros((len(B), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return np.einsum("fji,fjk,fkl->fil", Vt, D, np.swapaxes(U, 1, 2))


def rigid_inverse(frames: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms: ``[Rᵀ, −Rᵀ t]`` (exact for rotations).

    Parameters
    ----------
    frames : (..., 4, 4) ndarray
        Rigid transforms.

    Returns
    -------
    (..., 4, 4) ndarray
        Their inverses (bottom row ``[0, 0, 0, 1]``).
    """
    f = np.asarray(frames, dtype=np.float64)
    out = np.zeros_like(f)
    rt = np.swapaxes(f[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, f[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def pose_points(T: np.ndarray, labels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points moved by the transform of their segment: ``R_l p + t_l``.

    Parameters
    ----------
    T : (S, 4, 4) ndarray
        Per-segment rigid transforms (rest → posed).
    labels : (N,) int ndarray
        Segment of each point, in 0..S-1.
    points : (N, 3) ndarray
        Rest-pose points.

    Returns
    -------
    (N, 3) ndarray
        The posed points.
    """
    return np.einsum("nij,nj->ni", T[labels, :3, :3], points) + T[labels, :3, 3]


def wrap_angle(a):
    """Angles (radians) wrapped into [-π, π).

    Parameters
    ----------
    a : array_like
        Angles, radians.

    Returns
    -------
    ndarray
        ``(a + π) mod 2π − π``, same shape.
    """
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def twist_angle(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Twist angles of rotations about a unit axis (swing–twist decomposition).

    Parameters
    ----------
    R : (N, 3, 3) ndarray
        Rotations.
    b : (3,) ndarray
        Unit axis.

    Returns
    -------
    (N,) ndarray
        ``2 atan2(v · b, w)`` radians, with ``q = (w, v)`` R's quaternion, computed from the matrix
        (``4 w v = axial(R − Rᵀ)``, ``4 w² = 1 + tr R``).
    """
    ax = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    return 2.0 * np.arctan2(ax @ b, 1.0 + np.trace(R, axis1=1, axis2=2))
