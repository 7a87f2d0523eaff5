"""World frames: projection-matrix decomposition and similarity transforms of a rig.

Readers that meet a file in another frame or unit convert it with :func:`transform_world` (a
similarity: rotation, uniform scale, translation), never with a reflection.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.linalg

from ..cameras import Camera
from ..errors import CalibrationError

#: 180° about x: (x, y, z) -> (x, -y, -z). Takes a frame with -z up (OpenCV checkerboards on the
#: floor) to z up; a proper rotation, so handedness is kept.
Z_DOWN_TO_Z_UP = np.diag([1.0, -1.0, -1.0, 1.0])
#: +90° about x: (x, y, z) -> (x, -z, y). Takes a y-up frame to z up.
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


# ---------------------------------------------------------------------------- geometry
def decompose_projection(P, *, where: str = "projection matrix") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a (3, 4) projection matrix ``P ~ K [R | t]`` into ``K`` (3, 3), ``R`` (3, 3), ``t`` (3,).

    RQ decomposition of ``P[:, :3]``; the result has positive focal lengths (positive diagonal of
    ``K``), ``K[2, 2] = 1`` and ``det R = +1``. ``P`` is only defined up to scale, and its sign is
    chosen so that ``det P[:, :3] > 0``, which also makes points in front of the camera have
    positive depth. ``t`` is in the units of the world that ``P`` maps from. ``where`` names the
    input in error messages.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise CalibrationError(f"{where}: expected a 3x4 matrix, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise CalibrationError(f"{where}: has non-finite values")
    M = P[:, :3]
    det = np.linalg.det(M)
    scale = np.linalg.norm(M)
    if scale == 0 or abs(det) <= 1e-12 * scale**3:
        raise CalibrationError(f"{where}: its left 3x3 block is singular (not a finite camera)")
    if det < 0:
        P = -P
        M = P[:, :3]
    K, R = scipy.linalg.rq(M)
    D = np.diag(np.sign(np.diag(K)))
    K = K @ D
    R = D @ R  # D @ D = I, so K @ R is unchanged
    t = np.linalg.solve(K, P[:, 3])
    K = K / K[2, 2]
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0  # exact zeros in RQ already; keep them exact
    K[2, 2] = 1.0
    return K, R, t


def similarity_transform(rotation=None, scale: float = 1.0, translation=None) -> np.ndarray:
    """(4, 4) similarity ``X_new = scale * rotation @ X_old + translation``.

    rotation: (3, 3) proper rotation (default identity); scale > 0; translation (3,) in new units.
    """
    Q = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    d = np.zeros(3) if translation is None else np.asarray(translation, dtype=np.float64).reshape(3)
    S = np.eye(4)
    S[:3, :3] = float(scale) * Q
    S[:3, 3] = d
    _split_similarity(S)
    return S


def _split_similarity(S) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, rotation (3, 3), translation (3,)) of a (4, 4) similarity; rejects anything else."""
    S = np.asarray(S, dtype=np.float64)
    if S.shape != (4, 4) or not np.all(np.isfinite(S)):
        raise CalibrationError(f"world transform must be a finite 4x4 matrix, got shape {S.shape}")
    if np.abs(S[3] - [0, 0, 0, 1]).max() > 1e-12:
        raise CalibrationError(f"world transform's last row must be [0, 0, 0, 1], got {S[3].tolist()}")
    A = S[:3, :3]
    det = np.linalg.det(A)
    if det <= 0:
        raise CalibrationError("world transform must keep handedness (det > 0); a reflection is not allowed")
    s = float(np.cbrt(det))
    Q = A / s
    if np.abs(Q @ Q.T - np.eye(3)).max() > 1e-9:
        raise CalibrationError("world transform is not a similarity (rotation x uniform scale + translation)")
    return s, Q, S[:3, 3].copy()


def transform_world(cameras: Sequence[Camera], S) -> list[Camera]:
    """Re-express cameras in a new world frame, ``X_new = S @ X_old`` (homogeneous).

    S: (4, 4) similarity (rotation ``Q``, uniform scale ``s`` > 0, translation ``d``; see
    :func:`similarity_transform`). Camera coordinates scale with the world (so ``t`` stays in the
    new unit): ``R_new = R Qᵀ``, ``t_new = s t − R_new d``. Images are unchanged: every world point
    projects to the same pixel before and after.
    """
    s, Q, d = _split_similarity(S)
    out = []
    for c in cameras:
        R_new = c.R @ Q.T
        out.append(c.copy(R=R_new, t=s * c.t - R_new @ d))
    return out
