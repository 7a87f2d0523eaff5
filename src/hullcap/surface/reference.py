"""Pose refinement and the reference surface (paper section 6.3, eq. 12).

The deformed surface ``G*_t`` of frame t (LBS by the tracked pose, then fitted to the
silhouettes) is a better estimate of where each segment is than the tracked pose itself. Per
segment ``i`` the rigid transform that best maps the template's segment ``G^i`` (rest) onto the
deformed one is the least-squares problem of eq. 12,

    T_i = argmin Σ_j w_j ||v*_j − T_i v_j||²     (j: vertices labelled i)

solved in closed form (Kabsch / Umeyama without scale, :func:`hullcap.rigid.kabsch`). The weight of a vertex is
its skin weight for the segment (``W[j, i]``): vertices near a joint, which LBS blends with the
neighbour and the deformation bends, count less than the segment's core. Then, optionally, the
segmented volumetric sample of the template is registered to the frame's labelled target
points by ICP started from those transforms (:func:`icp_segments`: per segment, point-to-point,
nearest target point of the same label, pairs beyond ``max_distance`` or above the
``trim`` quantile of the distances dropped). The template skinned by the refined transforms is
the reference surface ``G_t`` handed to the next frame (:func:`refine_pose`).

Point-to-point ICP of a volume sample only feels the segment's boundary (an interior point
matches some target point wherever it is), so it converges to about the target's sampling
spacing, not beyond; on the synthetic walk it brings the sample-to-hull rms down but changes the
reference surface little (benchmarks/bench_surface.py ``--icp``).

Segments are refined independently, as in the paper: the refined transforms need not keep the
joints together (LBS blends across the joints anyway). Segments with too few vertices or sample
points keep their starting transform.
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError
from ..rigid import kabsch
from ..skinning import lbs

__all__ = ["segment_transforms", "icp_segments", "refine_pose"]


def _check_T(T, S, name):
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (S, 4, 4):
        raise HullcapError(f"{name}: transforms of shape {T.shape}, expected ({S}, 4, 4)")
    return T.copy()


def segment_transforms(template_vertices: np.ndarray, deformed_vertices: np.ndarray,
                       vertex_labels: np.ndarray, W: np.ndarray | None = None, *,
                       n_segments: int = 15, T_init: np.ndarray | None = None,
                       min_vertices: int = 6) -> np.ndarray:
    """Eq. 12 per segment: the rigid transforms mapping the rest template segments onto the
    deformed ones (weighted Kabsch).

    Parameters
    ----------
    template_vertices, deformed_vertices : (V, 3) ndarray
        ``G`` at rest and ``G*_t``, metres, same topology.
    vertex_labels : (V,) int ndarray
        Segment of each vertex.
    W : (V, S) ndarray, optional
        Skin weights used as per-vertex weights (None: uniform).
    n_segments : int
        S.
    T_init : (S, 4, 4) ndarray, optional
        Kept for segments with fewer than ``min_vertices`` vertices (None: identity).
    min_vertices : int

    Returns
    -------
    T : (S, 4, 4) ndarray
        Rest → posed world.

    References
    ----------
    Paper section 6.3, eq. 12.
    """
    A = np.asarray(template_vertices, dtype=np.float64)
    B = np.asarray(deformed_vertices, dtype=np.float64)
    lab = np.asarray(vertex_labels, dtype=np.int64).reshape(-1)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != 3:
        raise HullcapError(f"segment_transforms: vertices of shapes {A.shape} and {B.shape}")
    if lab.shape != (len(A),):
        raise HullcapError(f"segment_transforms: {len(lab)} labels for {len(A)} vertices")
    if W is not None and np.shape(W) != (len(A), n_segments):
        raise HullcapError(f"segment_transforms: weights of shape {np.shape(W)}, expected ({len(A)}, {n_segments})")
    T = np.tile(np.eye(4), (n_segments, 1, 1)) if T_init is None else _check_T(T_init, n_segments, "segment_transforms")
    for s in range(n_segments):
        idx = np.flatnonzero(lab == s)
        if len(idx) < min_vertices:
            continue
        w = None if W is None else np.asarray(W[idx, s], dtype=np.float64)
        if w is not None and w.sum() <= 1e-9:
            w = None
        T[s] = kabsch(A[idx], B[idx], w)
    return T


def icp_segments(T_init: np.ndarray, sample: np.ndarray, sample_labels: np.ndarray,
                 target: np.ndarray, target_labels: np.ndarray, *, iterations: int = 15,
                 max_distance: float = 0.05, trim: float = 0.9, tol: float = 1e-5,
                 min_points: int = 6, return_info: bool = False):
    """Per-segment point-to-point ICP of a labelled sample onto labelled target points.

    Each segment's sample, moved by its transform, is paired with the nearest target point of
    the same label (pykdtree); pairs further than ``max_distance`` or beyond the ``trim``
    quantile of the distances are dropped; the transform is re-solved from the rest sample
    (:func:`hullcap.rigid.kabsch`) until it moves no point by more than ``tol`` or after
    ``iterations``. A segment with fewer than ``min_points`` points or pairs keeps its current
    transform. Posing is written out as ``p @ Rᵀ + t`` (matmul), not
    :func:`hullcap.rigid.pose_points` (einsum): the two round differently.

    Parameters
    ----------
    T_init : (S, 4, 4) ndarray
        Start transforms (rest → posed).
    sample, sample_labels : (N, 3) ndarray, (N,) int ndarray
        Points of the template's volume (rest), metres, and their segments.
    target, target_labels : (M, 3) ndarray, (M,) int ndarray
        The frame's labelled points, metres.
    iterations, min_points : int
    max_distance, tol : float
        Metres.
    trim : float
        Quantile in (0, 1].
    return_info : bool

    Returns
    -------
    T : (S, 4, 4) ndarray
        (and with ``return_info`` a dict of per-segment ``iterations``, ``rms_before``,
        ``rms_after``, metres over the kept pairs).

    References
    ----------
    Paper section 6.3: the ICP started from eq. 12's transforms.
    """
    from pykdtree.kdtree import KDTree

    S = len(T_init)
    T = _check_T(T_init, S, "icp_segments")
    P = np.asarray(sample, dtype=np.float64).reshape(-1, 3)
    Q = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    pl = np.asarray(sample_labels, dtype=np.int64).reshape(-1)
    ql = np.asarray(target_labels, dtype=np.int64).reshape(-1)
    if len(pl) != len(P) or len(ql) != len(Q):
        raise HullcapError("icp_segments: labels and points differ in length")
    if not (0 < trim <= 1) or not max_distance > 0:
        raise HullcapError("icp_segments: need 0 < trim <= 1 and max_distance > 0")
    info = {"iterations": np.zeros(S, np.int64), "rms_before": np.full(S, np.nan),
            "rms_after": np.full(S, np.nan)}
    for s in range(S):
        ps = P[pl == s]
        qs = np.ascontiguousarray(Q[ql == s])
        if len(ps) < min_points or len(qs) < min_points:
            continue
        tree = KDTree(qs)
        Ts = T[s]
        for it in range(iterations):
            moved = ps @ Ts[:3, :3].T + Ts[:3, 3]
            d, j = tree.query(np.ascontiguousarray(moved), k=1)
            d = np.asarray(d, dtype=np.float64)
            keep = d <= max_distance
            if trim < 1 and keep.sum() > min_points:
                keep &= d <= np.quantile(d[keep], trim)
            if keep.sum() < min_points:
                break
            rms = float(np.sqrt(np.mean(d[keep] ** 2)))
            if it == 0:
                info["rms_before"][s] = rms
            info["rms_after"][s] = rms
            Tn = kabsch(ps[keep], qs[np.asarray(j, dtype=np.int64)[keep]])
            shift = np.abs(ps @ (Tn[:3, :3] - Ts[:3, :3]).T + (Tn[:3, 3] - Ts[:3, 3])).max()
            Ts = Tn
            info["iterations"][s] = it + 1
            if shift < tol:
                break
        T[s] = Ts
    return (T, info) if return_info else T


def refine_pose(template_vertices: np.ndarray, deformed_vertices: np.ndarray,
                vertex_labels: np.ndarray, W: np.ndarray, *, T_init: np.ndarray | None = None,
                sample: np.ndarray | None = None, sample_labels: np.ndarray | None = None,
                target: np.ndarray | None = None, target_labels: np.ndarray | None = None,
                icp_iterations: int = 15, max_distance: float = 0.05, trim: float = 0.9,
                return_info: bool = False):
    """Eq. 12 and the reference surface: refined segment transforms and the template skinned by them.

    Parameters
    ----------
    template_vertices : (V, 3) ndarray
        The template at rest, metres.
    deformed_vertices : (V, 3) ndarray
        The frame's deformed surface (eq. 11, same topology), metres.
    vertex_labels : (V,) int ndarray
    W : (V, S) ndarray
        Skin weights (the Kabsch weights and the LBS).
    T_init : (S, 4, 4) ndarray, optional
        The tracked transforms, kept for segments too small to fit.
    sample, sample_labels : optional
        The template's segmented volumetric sample (rest, metres) and its labels; with
        ``target``/``target_labels`` (the frame's labelled hull sample) the Kabsch transforms are
        refined by :func:`icp_segments` (``icp_iterations``, ``max_distance``, ``trim``).
    return_info : bool

    Returns
    -------
    T : (S, 4, 4) ndarray
        The refined transforms.
    reference_vertices : (V, 3) ndarray
        ``G_t``: the template skinned by them (eq. 10), metres (and with ``return_info`` a
        dict: ``T_kabsch`` and, with ICP, its per-segment info).

    References
    ----------
    Paper section 6.3, eq. 12, then eq. 10.
    """
    Wa = np.asarray(W, dtype=np.float64)
    if Wa.ndim != 2:
        raise HullcapError(f"refine_pose: weights of shape {Wa.shape}, expected (V, S)")
    S = Wa.shape[1]
    T = segment_transforms(template_vertices, deformed_vertices, vertex_labels, Wa, n_segments=S,
                           T_init=T_init)
    info = {"T_kabsch": T.copy()}
    have = [x is not None for x in (sample, sample_labels, target, target_labels)]
    if any(have) and not all(have):
        raise HullcapError("refine_pose: ICP needs sample, sample_labels, target and target_labels")
    if all(have) and icp_iterations > 0:
        T, icp = icp_segments(T, sample, sample_labels, target, target_labels, iterations=icp_iterations,
                              max_distance=max_distance, trim=trim, return_info=True)
        info["icp"] = icp
    ref = lbs(np.asarray(template_vertices, dtype=np.float64), Wa, T)
    return (T, ref, info) if return_info else (T, ref)
