"""Skin weights by bone heat restricted by the segmentation (paper eq. 9).

Baran & Popović's "bone heat" (Pinocchio, 2007) solves, for each segment ``i``, the steady state
of heat diffusion over the surface with every vertex heated by its bone::

    (H − Δ) w^i = H p^i                                             (eq. 9)

- ``Δ`` is the cotangent Laplace–Beltrami operator with the negative semidefinite sign. We take
  the intrinsic-Delaunay cotan Laplacian of robust-laplacian (plain cotan weights go negative on
  marching-cubes meshes and break the maximum principle: weights outside [0, 1]) and
  *mass-normalize* it, ``Δ = −M⁻¹ L`` (``L`` positive semidefinite "weak" Laplacian, ``M`` lumped
  vertex areas), as Pinocchio does. With that choice ``Δ`` has units 1/m² like ``H``, so the
  weights do not change when the mesh is scaled or refined (a weak Laplacian without ``M⁻¹``
  would make the diffusion length shrink with the edge length). Multiplying by ``M`` gives the
  symmetric positive definite system ``(M H + L) w^i = M H p^i`` that is factorized once (sparse
  LU) and solved for all 15 right-hand sides.
- ``H_jj = c / d(j)²`` with ``d(j)`` the distance from vertex ``j`` to the bone of its segment
  (``c = 1``, Baran & Popović's value with this normalization of ``Δ``, Meyer et al.'s): heat is
  strong close to a bone and weak far from it, so the transition between two segments spreads
  over about the limb radius (the comparison with MakeHuman's own weights:
  docs/design-notes/surface.md).
- ``p^i_j = 1`` where vertex ``j`` belongs to segment ``i``: the segmentation replaces Pinocchio's
  "nearest visible bone" (``restrict=True``, the paper's variant). With ``restrict=False`` it is
  plain Pinocchio without the visibility test: ``p`` and ``d`` come from the nearest bone.

A segment's bone is the union of the line segments from its proximal joint to each distal point
(the torso segments have several: waist and hips, neck and shoulders), see :func:`skeleton_bones`.
Solutions are clamped to ``≥ 0`` (round-off; the maximum principle holds for the
intrinsic-Delaunay Laplacian), tiny weights (below ``prune``) are dropped, and rows normalized to
sum to 1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..errors import HullcapError

__all__ = ["skin_weights", "skeleton_bones", "bone_distances", "weight_difference"]

#: Distances below this (m) are clamped so that a vertex lying on a bone gets a finite heat.
_MIN_DISTANCE = 1e-4


def skeleton_bones(skeleton) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per segment of a :class:`hullcap.skeleton.Skeleton` its rest bone: ``(proximal (3,), distal (K, 3))``."""
    return [(sp_.proximal.copy(), np.atleast_2d(sp_.distal).copy()) for sp_ in skeleton.segment_points_rest()]


def _point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distance from points x (N, 3) to the line segment a–b (3,) (a point when a == b)."""
    ab = b - a
    den = float(ab @ ab)
    t = np.zeros(len(x)) if den < 1e-18 else np.clip((x - a) @ ab / den, 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)


def bone_distances(vertices: np.ndarray, bones: Sequence) -> np.ndarray:
    """(V, S) distance (m) from each vertex to each segment's bone (min over its line segments):
    eq. 9's ``d(j)``.

    Parameters
    ----------
    vertices : (V, 3) ndarray
        Metres.
    bones : sequence
        Per segment ``(proximal (3,), distal (3,) or (K, 3))``, metres.

    Returns
    -------
    (V, S) ndarray
        Metres.
    """
    v = np.asarray(vertices, dtype=np.float64)
    out = np.empty((len(v), len(bones)))
    for s, (prox, dist) in enumerate(bones):
        prox = np.asarray(prox, dtype=np.float64).reshape(3)
        dist = np.asarray(dist, dtype=np.float64).reshape(-1, 3)
        if len(dist) == 0:
            dist = prox[None]
        out[:, s] = np.min([_point_segment_distance(v, prox, d) for d in dist], axis=0)
    return out


def skin_weights(vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
                 bones: Sequence, *, restrict: bool = True, c: float = 1.0,
                 prune: float = 1e-4, laplacian=None) -> np.ndarray:
    """Skin weights ``W (V, S)`` by eq. 9, one sparse factorization for all segments.

    Parameters
    ----------
    vertices : (V, 3) ndarray
        Metres.
    faces : (F, 3) int ndarray
    vertex_labels : (V,) int ndarray
        Segment of each vertex (0..S-1): eq. 9's ``p^i``.
    bones : sequence
        S entries ``(proximal (3,), distal (3,) or (K, 3))`` in the same frame as the vertices
        (e.g. :func:`skeleton_bones`), metres.
    restrict : bool
        Use the segmentation for ``p`` and ``d`` (the paper) instead of the nearest bone.
    c : float
        The heat constant of ``H = c / d²``.
    prune : float
        Weights below this are set to 0 before the rows are normalized.
    laplacian : tuple, optional
        Precomputed ``(L, M)`` of robust-laplacian for these vertices/faces.

    Returns
    -------
    W : (V, S) ndarray
        float64, rows summing to 1, ``W ≥ 0``.

    References
    ----------
    Paper section 6.1, eq. 9 (after Baran & Popović's bone heat, the paper's [10]).
    """
    import robust_laplacian

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lab = np.asarray(vertex_labels, dtype=np.int64).reshape(-1)
    S = len(bones)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise HullcapError(f"skin_weights: need vertices (V, 3) and faces (F, 3), got {v.shape}, {f.shape}")
    if lab.shape != (len(v),):
        raise HullcapError(f"skin_weights: {lab.shape[0]} labels for {len(v)} vertices")
    if S == 0 or lab.min() < 0 or lab.max() >= S:
        raise HullcapError(f"skin_weights: labels must lie in [0, {S}) for {S} bones")
    if not c > 0:
        raise HullcapError(f"skin_weights: the heat constant c must be positive, got {c}")

    dist = bone_distances(v, bones)
    own = lab if restrict else np.argmin(dist, axis=1)
    d = np.maximum(dist[np.arange(len(v)), own], _MIN_DISTANCE)
    h = c / d**2
    L, M = laplacian if laplacian is not None else robust_laplacian.mesh_laplacian(v, f)
    mass = np.asarray(M.diagonal(), dtype=np.float64)
    mh = mass * h
    A = (sp.csc_matrix(L) + sp.diags(mh)).tocsc()
    P = np.zeros((len(v), S))
    P[np.arange(len(v)), own] = mh
    lu = sla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    W = lu.solve(P)
    W[W < prune] = 0.0
    rs = W.sum(axis=1, keepdims=True)
    # A row can only vanish if every weight was pruned (impossible: the own segment's weight is
    # ≥ its share of the heat); guard anyway by falling back to the label.
    bad = rs[:, 0] <= 0
    if bad.any():
        W[bad] = 0.0
        W[bad, own[bad]] = 1.0
        rs[bad] = 1.0
    return W / rs


def weight_difference(W: np.ndarray, W_ref: np.ndarray) -> dict:
    """How far skin weights ``W (V, S)`` are from reference weights (same shape).

    Returns ``l1_mean``: mean over vertices of ``Σ_i |W − W_ref|`` (0 … 2); ``tv_mean``: half of
    it (total-variation distance, 0 … 1, the fraction of a vertex's weight on the wrong
    segments); ``abs_mean``: the mean of ``|W − W_ref|`` over all entries; ``l1_p95``;
    ``argmax_agree``: fraction of vertices whose dominant segment agrees.
    """
    W = np.asarray(W, dtype=np.float64)
    R = np.asarray(W_ref, dtype=np.float64)
    if W.shape != R.shape:
        raise HullcapError(f"weight_difference: shapes {W.shape} and {R.shape} differ")
    l1 = np.abs(W - R).sum(axis=1)
    return {"l1_mean": float(l1.mean()), "tv_mean": float(0.5 * l1.mean()),
            "abs_mean": float(np.abs(W - R).mean()), "l1_p95": float(np.percentile(l1, 95)),
            "argmax_agree": float(np.mean(W.argmax(1) == R.argmax(1)))}
