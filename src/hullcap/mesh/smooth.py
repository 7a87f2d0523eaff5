"""Mesh smoothing (Taubin's λ|μ filter with the umbrella operator) and decimation.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


__all__ = [
    "taubin_smooth",
    "decimate",
]


def _umbrella_operator(n: int, faces: np.ndarray) -> sp.csr_matrix:
    """Row-normalized adjacency ``W`` (mean of the one-ring): uniform Laplacian is ``W - I``."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.concatenate([e[:, 0], e[:, 1]]),
                                              np.concatenate([e[:, 1], e[:, 0]]))),
                      shape=(n, n)).tocsr()
    deg = np.asarray(a.sum(axis=1)).ravel()
    deg[deg == 0] = 1.0
    return sp.diags(1.0 / deg) @ a


def taubin_smooth(vertices: np.ndarray, faces: np.ndarray, iterations: int = 10,
                  lam: float = 0.5, mu: float = -0.53) -> np.ndarray:
    """Taubin λ|μ smoothing with the uniform Laplacian; returns new ``(V, 3)`` vertices.

    Each iteration is a shrinking step ``v += λ (W v - v)`` followed by an inflating step
    ``v += μ (W v - v)`` (μ < -λ), a low-pass filter that removes the voxel staircase while
    leaving the enclosed volume nearly unchanged.
    """
    v = np.array(vertices, dtype=np.float64, copy=True)
    if iterations <= 0:
        return v
    w = _umbrella_operator(len(v), faces)
    for _ in range(int(iterations)):
        v += lam * (w @ v - v)
        v += mu * (w @ v - v)
    return v


def decimate(vertices: np.ndarray, faces: np.ndarray, target_vertices: int, *, agg: float = 7.0
             ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric edge-collapse decimation (fast_simplification) to about ``target_vertices``.

    The count is steered through the face count (a closed genus-g mesh has F = 2V - 4 + 4g
    faces). Returns ``(vertices, faces)`` as given by the decimator (not yet repaired).
    """
    import fast_simplification

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int32)
    if target_vertices >= len(v):
        return v.copy(), f.copy()
    euler_offset = len(f) - 2 * len(v)  # F - 2V is invariant under edge collapse on a manifold
    target_faces = max(4, int(2 * target_vertices + euler_offset))
    vo, fo = fast_simplification.simplify(v, f, target_count=target_faces, agg=agg)
    return np.asarray(vo, dtype=np.float64), np.asarray(fo, dtype=np.int64)
