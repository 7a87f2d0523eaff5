"""Linear blend skinning, batched over frames.

A *skinning matrix* of bone j is ``posed_frame_j @ inv(rest_frame_j)`` (4x4, world to world):
it maps a rest-pose point rigidly attached to bone j to its posed position. LBS blends these
matrices per vertex with the skin weights: ``v' = (sum_j w_vj M_j) @ [v, 1]``.
"""

from __future__ import annotations

import numpy as np

from .errors import HullcapError
from .rigid import rigid_inverse

__all__ = ["lbs", "skinning_matrices"]

# frames per chunk are chosen so the blended (chunk, V, 12) matrices stay near this many bytes
_CHUNK_BYTES = 64 * 2**20


def skinning_matrices(rest_frames: np.ndarray, posed_frames: np.ndarray) -> np.ndarray:
    """Skinning matrices ``posed @ inv(rest)``.

    rest_frames: (J, 4, 4) rigid bone frames of the rest pose (world); posed_frames:
    (..., J, 4, 4) posed bone world frames. Returns (..., J, 4, 4).
    """
    rest = np.asarray(rest_frames, dtype=np.float64)
    posed = np.asarray(posed_frames, dtype=np.float64)
    if rest.ndim != 3 or rest.shape[1:] != (4, 4) or posed.shape[-3:] != rest.shape:
        raise HullcapError(f"skinning_matrices: rest {rest.shape} and posed {posed.shape} frames do not match")
    rot = rest[:, :3, :3]
    if np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max() < 1e-9:
        inv = rigid_inverse(rest)
    else:  # scaled or sheared frames: the general inverse
        inv = np.linalg.inv(rest)
    return posed @ inv


def lbs(vertices: np.ndarray, weights, transforms: np.ndarray) -> np.ndarray:
    """Linear blend skinning of a rest mesh.

    vertices: (V, 3) rest positions (metres); weights: (V, J) skin weights (dense array or scipy
    sparse matrix; rows should sum to 1); transforms: (J, 4, 4) or (F, J, 4, 4) skinning
    matrices. Returns (V, 3) or (F, V, 3) float64 posed positions.

    The per-vertex blended matrices are one BLAS product ``weights @ transforms`` per chunk of
    frames, so the cost is V * J * 12 multiply-adds per frame whatever the weight sparsity.
    """
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(transforms, dtype=np.float64)
    single = t.ndim == 3
    if single:
        t = t[None]
    if v.ndim != 2 or v.shape[1] != 3:
        raise HullcapError(f"lbs: vertices of shape {v.shape}, expected (V, 3)")
    if t.ndim != 4 or t.shape[-2:] != (4, 4):
        raise HullcapError(f"lbs: transforms of shape {np.shape(transforms)}, expected (J, 4, 4) or (F, J, 4, 4)")
    n_frames, n_bones = t.shape[:2]
    if weights.shape != (len(v), n_bones):
        raise HullcapError(f"lbs: weights of shape {weights.shape}, expected ({len(v)}, {n_bones})")
    w = weights if hasattr(weights, "tocsr") else np.asarray(weights, dtype=np.float64)
    out = np.empty((n_frames, len(v), 3))
    chunk = max(1, _CHUNK_BYTES // max(1, len(v) * 12 * 8))
    for s in range(0, n_frames, chunk):
        tf = t[s:s + chunk, :, :3, :]  # (C, J, 3, 4)
        c = len(tf)
        # (V, J) @ (J, C*12) -> (V, C, 3, 4) blended matrices
        m = np.asarray(w @ tf.transpose(1, 0, 2, 3).reshape(n_bones, c * 12)).reshape(len(v), c, 3, 4)
        out[s:s + c] = (np.einsum("vcij,vj->cvi", m[..., :3], v) + m[..., 3].transpose(1, 0, 2))
    return out[0] if single else out
