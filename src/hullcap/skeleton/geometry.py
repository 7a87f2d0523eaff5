"""Small rotation geometry of the skeleton: the body frame, Rodrigues, Tait–Bryan angles, swings.

Angles in radians; rotations (3, 3) acting on column vectors.
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError

__all__ = ["body_frame", "rodrigues", "spans_plane", "swing", "tait_bryan"]


def body_frame(points: np.ndarray, names: list[str]) -> np.ndarray:
    """The body frame ``R_b`` (3, 3) of named points: columns subject-right, forward, up.

    Up is pelvis → neck; right is the mean of the left→right hip and shoulder directions made
    orthogonal to up; forward = up × right. Raises :class:`HullcapError` for degenerate points.
    """
    idx = {n: i for i, n in enumerate(names)}
    try:
        pelvis, neck = points[idx["pelvis"]], points[idx["neck"]]
        lh, rh = points[idx["left_hip"]], points[idx["right_hip"]]
        ls, rs = points[idx["left_shoulder"]], points[idx["right_shoulder"]]
    except KeyError as exc:
        raise HullcapError(f"skeleton points: the body frame needs point {exc}") from exc
    z = neck - pelvis
    nz = np.linalg.norm(z)
    if nz < 1e-6:
        raise HullcapError("skeleton points: pelvis and neck coincide; no body frame")
    z = z / nz
    x = np.zeros(3)
    for a, b in ((lh, rh), (ls, rs)):
        v = b - a
        nv = np.linalg.norm(v)
        if nv > 1e-6:
            x += v / nv
    x -= (x @ z) * z
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        raise HullcapError("skeleton points: left→right hip/shoulder directions are parallel to "
                           "pelvis→neck (or zero); no body frame")
    x /= nx
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def rodrigues(axis: np.ndarray, theta) -> np.ndarray:
    """Rotations (N, 3, 3) by angles theta (N,) about the unit ``axis`` (3,)."""
    th = np.atleast_1d(np.asarray(theta, dtype=np.float64))[:, None, None]
    w = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def tait_bryan(R: np.ndarray, seq) -> np.ndarray:
    """Angles (3,) with ``R = R_{e_i}(a) R_{e_j}(b) R_{e_k}(c)`` for distinct axes seq = (i, j, k).

    Relabelling the axes by the permutation P maps the problem to the XYZ order (angles change
    sign with an odd permutation: ``P R_u(θ) Pᵀ = R_{Pu}(det P · θ)``). At gimbal lock c = 0.
    """
    P = np.eye(3)[list(seq)]
    sigma = round(np.linalg.det(P))
    M = P @ R @ P.T
    b = np.arcsin(np.clip(M[0, 2], -1.0, 1.0))
    if abs(M[0, 2]) < 1.0 - 1e-12:
        a = np.arctan2(-M[1, 2], M[2, 2])
        c = np.arctan2(-M[0, 1], M[0, 0])
    else:
        a = np.arctan2(M[2, 1], M[1, 1])
        c = 0.0
    return sigma * np.array([a, b, c])


def spans_plane(P: np.ndarray) -> bool:
    """Whether points (K, 3) fix a rotation: at least 3 and not (nearly) collinear."""
    if len(P) < 3:
        return False
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return bool(s[1] > 1e-3 * max(s[0], 1e-12))


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction a to direction b."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return np.eye(3)
    a, b = a / na, b / nb
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half turn about any perpendicular
        p = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(a, [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)

