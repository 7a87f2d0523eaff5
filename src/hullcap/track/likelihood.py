"""The tracker's likelihood: per-segment punitive distances between the posed template sample and
the frame's labelled hull (paper section 5, eqs. 5–8).

For segment ``s`` let ``v1`` be the template sample points of ``s`` posed by the particle (``n1`` of
them) and ``v2`` the target sample points labelled ``s`` (``n2``). Then::

    Dst_s = mean_i min_j |v1_i − v2_j| + α_s                                       (eq. 5)
    α_s   = c1                                         if n2 = 0                    (eq. 6)
          = c2 |n1 − n2| / (n1 n2) · Σ_j min_i |v1_i − v2_j|   otherwise
    D     = mean over the 15 segments of Dst_s                                     (eq. 7)
    w     = exp(−β D)                                                              (eq. 8)

with ``c1 = 0.30 m`` and ``c2 = 2``; a segment whose template sample is empty also gets ``c1`` (its
distance is undefined, and the empty-target case gives ``c1`` in the same spirit). Units: metres.

Optionally the nearest-point searches run against the *dense* labelled voxel sets the samples were
drawn from (``tpl_dense`` / ``tgt_dense``): ``min_j`` then runs over the whole target segment and
``min_i`` over the whole posed template segment, while the means, sums and counts ``n1``, ``n2``
stay over the samples. That takes the sample-to-sample spacing out of ``D``, for a higher cost
per evaluation and the per-frame build of the dense target grids.

Two implementations:

- :func:`distances_reference`: exact nearest-neighbour queries (k-d trees); the ground truth.
- :class:`Likelihood`: the fast path. Each segment moves rigidly, so both searches are lookups in
  grids computed once: the target segment's grid in world coordinates (per frame,
  :meth:`Likelihood.set_target`) answers ``min_j`` for the posed template points, and the template
  segment's grid in its own rest frame (per take, in the constructor) answers ``min_i`` for the
  target points mapped by ``T⁻¹``. A numba kernel, parallel over particles, transforms the points,
  looks them up and accumulates ``Dst`` for all particles in one call.

The grids are the candidate grids of :mod:`hullcap.spatial` (:class:`hullcap.spatial.grid.KnnGrid`,
one pack per side, :class:`hullcap.spatial.grid.GridPack`): a lookup returns the distance to a
real point, never below the true nearest-point distance and equal to it whenever the query's
nearest point is among its node's candidates, so the fast ``D`` is slightly above the reference's
and ranks particles the same way. Accuracy, speed and memory figures (and what was tried):
docs/design-notes/geometry.md.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from ..errors import HullcapError
from ..labelling import label_runs
from ..spatial.grid import DEFAULT_MARGIN, DEFAULT_SPACING, GridPack, off_lattice
from ..spatial.records import LATTICE_WORDS, MASK10, MASK16, SHIFT10, SHIFT16, SHIFT20
from ..spatial.records import node_record_scale


__all__ = ["C1", "C2", "DENSE_MARGIN", "N_SEGMENTS", "Likelihood", "distances_reference", "weights"]


#: Punishment (metres) of a segment with no target voxels (paper: 30 cm).
C1 = 0.30
#: Weight of the count-mismatch term (paper: 2).
C2 = 2.0
#: Segments of the default skeleton.
N_SEGMENTS = 15
#: How far (metres) the grids of dense sets reach beyond their segment's voxels (sample sets:
#: ``DEFAULT_MARGIN``); 2 cm rather than 3: fewer nodes for the same tracking
#: (docs/design-notes/geometry.md).
DENSE_MARGIN = 0.02


# --------------------------------------------------------------------------- input checks

def _check_labelled(points, labels, what: str, n_segments: int) -> tuple[np.ndarray, np.ndarray]:
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise HullcapError(f"{what}: points must have shape (M, 3), got {P.shape}")
    L = np.asarray(labels)
    if L.shape != (len(P),):
        raise HullcapError(f"{what}: labels must have shape ({len(P)},), got {L.shape}")
    if len(L) and not np.issubdtype(L.dtype, np.integer):
        if not np.all(np.isfinite(L)) or not np.array_equal(L, np.round(L)):
            raise HullcapError(f"{what}: labels must be integers")
    L = L.astype(np.int64)
    if not np.all(np.isfinite(P)):
        raise HullcapError(f"{what}: {int((~np.isfinite(P).all(1)).sum())} points are not finite")
    if len(L) and (L.min() < 0 or L.max() >= n_segments):
        raise HullcapError(f"{what}: labels must lie in 0..{n_segments - 1}, got {L.min()}..{L.max()}")
    return P, L


def _check_dense(dense, sample_labels: np.ndarray, what: str, n_segments: int):
    if dense is None:
        return None
    if not (isinstance(dense, (tuple, list)) and len(dense) == 2):
        raise HullcapError(f"{what}: expected a (points, labels) pair")
    P, L = _check_labelled(dense[0], dense[1], what, n_segments)
    have = np.bincount(L, minlength=n_segments)
    need = np.bincount(sample_labels, minlength=n_segments)
    bad = np.nonzero((need > 0) & (have == 0))[0]
    if len(bad):
        raise HullcapError(f"{what}: segments {bad.tolist()} have sample points but no dense points")
    return P, L


@njit(cache=True)
def _rigidity_error(T):
    """max over transforms T (N, S, 4, 4) of |RᵀR − I| (inf where an entry is not finite)."""
    err = 0.0
    for n in range(T.shape[0]):
        for s in range(T.shape[1]):
            for a in range(4):
                for b in range(4):
                    if not np.isfinite(T[n, s, a, b]):
                        return np.inf
            for a in range(3):
                for b in range(3):
                    d = T[n, s, 0, a] * T[n, s, 0, b] + T[n, s, 1, a] * T[n, s, 1, b] + T[n, s, 2, a] * T[n, s, 2, b]
                    err = max(err, abs(d - (1.0 if a == b else 0.0)))
    return err


def _check_transforms(T, n_segments: int) -> np.ndarray:
    T = np.ascontiguousarray(T, dtype=np.float64)
    if T.ndim == 3:
        T = T[None]
    if T.ndim != 4 or T.shape[1:] != (n_segments, 4, 4):
        raise HullcapError(f"segment transforms must have shape (N, {n_segments}, 4, 4), got {T.shape}")
    # the fast path maps target points into the rest frame with R^T: only right for rigid motions
    # (one numba pass: cheaper than an einsum check; docs/design-notes/geometry.md)
    err = _rigidity_error(T) if len(T) else 0.0
    if not np.isfinite(err):
        raise HullcapError("segment transforms are not finite")
    if err > 1e-5:
        raise HullcapError(f"segment transforms are not rigid (|RᵀR − I| = {err:.2g})")
    return T


# --------------------------------------------------------------------------- reference

def distances_reference(T, tpl_points, tpl_labels, tgt_points, tgt_labels, c1: float = C1, c2: float = C2,
                        *, tpl_dense=None, tgt_dense=None, n_segments: int = N_SEGMENTS
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force eqs. 5–7 with exact nearest-neighbour queries (k-d trees): the ground truth.

    Parameters
    ----------
    T : (N, S, 4, 4) ndarray
        Rigid transforms; template point ``p`` of segment ``s`` is posed at ``T[n, s] @ p``.
    tpl_points, tpl_labels : (M1, 3) ndarray, (M1,) int ndarray
        Rest-pose template sample, metres, and its segments in 0..S-1.
    tgt_points, tgt_labels : (M2, 3) ndarray, (M2,) int ndarray
        The frame's labelled sample.
    c1, c2 : float
        Eq. 6's constants (metres, unitless).
    tpl_dense, tgt_dense : tuple, optional
        ``(points (K, 3), labels (K,))`` dense sets the nearest-point searches run against (the
        counts and averages stay over the samples).
    n_segments : int
        S.

    Returns
    -------
    D : (N,) ndarray
        Eq. 7, metres.
    Dst : (N, S) ndarray
        Eq. 5 per segment, metres.

    Notes
    -----
    ``min_i |T p_i − v_j|`` is computed as ``min_i |p_i − T⁻¹ v_j|`` (the same number for a
    rigid T).

    References
    ----------
    Paper section 5, eqs. 5–7 (/work/shared/PAPER.txt).
    """
    T = _check_transforms(T, n_segments)
    P1, L1 = _check_labelled(tpl_points, tpl_labels, "template sample", n_segments)
    P2, L2 = _check_labelled(tgt_points, tgt_labels, "target sample", n_segments)
    d1 = _check_dense(tpl_dense, L1, "dense template", n_segments)
    d2 = _check_dense(tgt_dense, L2, "dense target", n_segments)
    N = len(T)
    Dst = np.empty((N, n_segments))
    for s in range(n_segments):
        v1, v2 = P1[L1 == s], P2[L2 == s]
        n1, n2 = len(v1), len(v2)
        if n1 == 0 or n2 == 0:
            Dst[:, s] = c1
            continue
        near2 = cKDTree(v2 if d2 is None else d2[0][d2[1] == s])
        near1 = cKDTree(v1 if d1 is None else d1[0][d1[1] == s])
        R, t = T[:, s, :3, :3], T[:, s, :3, 3]
        posed = np.einsum("nij,mj->nmi", R, v1) + t[:, None, :]
        mean_a = near2.query(posed.reshape(-1, 3))[0].reshape(N, n1).mean(axis=1)
        rest = np.einsum("nji,nmj->nmi", R, v2[None] - t[:, None, :])
        sum_b = near1.query(rest.reshape(-1, 3))[0].reshape(N, n2).sum(axis=1)
        Dst[:, s] = mean_a + c2 * abs(n1 - n2) / (n1 * n2) * sum_b
    return Dst.mean(axis=1), Dst


def weights(D, beta: float = 1.0, *, normalize: bool = False) -> np.ndarray:
    """Particle weights ``exp(−β D)`` (eq. 8).

    Parameters
    ----------
    D : (N,) array_like
        Distances, metres.
    beta : float
        β, per metre.
    normalize : bool
        Make them sum to 1, computed as ``exp(−β (D − min D))`` so that a large β (late
        annealing layers) does not underflow every weight to zero.

    Returns
    -------
    (N,) ndarray

    References
    ----------
    Paper section 5, eq. 8.
    """
    D = np.asarray(D, dtype=np.float64)
    if not normalize:
        return np.exp(-beta * D)
    if D.size == 0:
        return D.copy()
    w = np.exp(-beta * (D - D.min()))
    return w / w.sum()


# Unsigned record offsets: numba drops its negative-index wraparound for them (global constants).
_U = np.uint64
_U1, _U2, _U3, _U4, _U5 = (np.uint64(i) for i in range(1, 6))


# --------------------------------------------------------------------------- kernel

@njit(inline="always", fastmath=True)
def _sum_nearest(px, py, pz, a0, a1, m00, m01, m02, m03, m10, m11, m12, m13, m20, m21, m22, m23,
                 rec, words, off, nx, ny, nz, node, u):
    """Σ over points a0..a1 of the distance (grid units) from u = M p to the nearest of the 4
    candidates of u's nearest node (clamped to the grid), in records of ``words`` words (8 fine,
    4 lattice). Two passes so that LLVM vectorizes both: the transform and node index (plain
    SIMD), then the record loads (6 gathers of packed uint16 pairs, or 4 of packed 10-bit
    integers: the int32 word offsets and unsigned indices are what let it emit them)."""
    zero, half = np.float32(0.0), np.float32(0.5)
    lattice = words == LATTICE_WORDS
    q = np.float32(1.0) if lattice else np.float32(node_record_scale(nx, ny, nz))
    lx, ly, lz = np.float32(nx - 1), np.float32(ny - 1), np.float32(nz - 1)
    o, sy, sz = np.int32(off), np.int32(ny), np.int32(nz)
    n = a1 - a0
    for k in range(n):
        x, y, z = px[a0 + k], py[a0 + k], pz[a0 + k]
        ux = m00 * x + m01 * y + m02 * z + m03
        uy = m10 * x + m11 * y + m12 * z + m13
        uz = m20 * x + m21 * y + m22 * z + m23
        ix = np.int32(min(max(ux, zero), lx) + half)
        iy = np.int32(min(max(uy, zero), ly) + half)
        iz = np.int32(min(max(uz, zero), lz) + half)
        node[k] = (o + (ix * sy + iy) * sz + iz) * np.int32(words)
        u[0, k] = ux * q
        u[1, k] = uy * q
        u[2, k] = uz * q
    acc = np.float32(0.0)
    if lattice:
        for k in range(n):
            b = _U(node[k])
            ux, uy, uz = u[0, k], u[1, k], u[2, k]
            w0, w1, w2, w3 = rec[b], rec[b + _U1], rec[b + _U2], rec[b + _U3]
            x0, y0, z0 = (ux - np.float32(w0 & MASK10), uy - np.float32((w0 >> SHIFT10) & MASK10),
                          uz - np.float32(w0 >> SHIFT20))
            x1, y1, z1 = (ux - np.float32(w1 & MASK10), uy - np.float32((w1 >> SHIFT10) & MASK10),
                          uz - np.float32(w1 >> SHIFT20))
            x2, y2, z2 = (ux - np.float32(w2 & MASK10), uy - np.float32((w2 >> SHIFT10) & MASK10),
                          uz - np.float32(w2 >> SHIFT20))
            x3, y3, z3 = (ux - np.float32(w3 & MASK10), uy - np.float32((w3 >> SHIFT10) & MASK10),
                          uz - np.float32(w3 >> SHIFT20))
            d0 = x0 * x0 + y0 * y0 + z0 * z0
            d1 = x1 * x1 + y1 * y1 + z1 * z1
            d2 = x2 * x2 + y2 * y2 + z2 * z2
            d3 = x3 * x3 + y3 * y3 + z3 * z3
            acc += np.sqrt(min(min(d0, d1), min(d2, d3)))
        return np.float64(acc)
    for k in range(n):
        b = _U(node[k])
        ux, uy, uz = u[0, k], u[1, k], u[2, k]
        w0, w1, w2, w3, w4, w5 = rec[b], rec[b + _U1], rec[b + _U2], rec[b + _U3], rec[b + _U4], rec[b + _U5]
        x0, x1 = ux - np.float32(w0 & MASK16), ux - np.float32(w0 >> SHIFT16)
        x2, x3 = ux - np.float32(w1 & MASK16), ux - np.float32(w1 >> SHIFT16)
        y0, y1 = uy - np.float32(w2 & MASK16), uy - np.float32(w2 >> SHIFT16)
        y2, y3 = uy - np.float32(w3 & MASK16), uy - np.float32(w3 >> SHIFT16)
        z0, z1 = uz - np.float32(w4 & MASK16), uz - np.float32(w4 >> SHIFT16)
        z2, z3 = uz - np.float32(w5 & MASK16), uz - np.float32(w5 >> SHIFT16)
        d0 = x0 * x0 + y0 * y0 + z0 * z0
        d1 = x1 * x1 + y1 * y1 + z1 * z1
        d2 = x2 * x2 + y2 * y2 + z2 * z2
        d3 = x3 * x3 + y3 * y3 + z3 * z3
        acc += np.sqrt(min(min(d0, d1), min(d2, d3)))
    return np.float64(acc) / q


@njit(parallel=True, fastmath=True, cache=True)
def _dst_kernel(T, p1x, p1y, p1z, start1, p2x, p2y, p2z, start2,
                ga_rec, ga_words, ga_off, ga_shape, ga_origin, ga_h,
                gb_rec, gb_words, gb_off, gb_shape, gb_origin, gb_h, c1, c2, n_chunks, out):
    """out[n, s] = Dst_s of particle n. Term A looks the template points, posed by T, up in the
    target grids ga; term B looks the target points, mapped by T⁻¹, up in the template's rest-frame
    grids gb (``*_words``: each pack's record format, :func:`_sum_nearest`). The grid scale and origin are folded into one affine map per (particle, segment).
    The particles come in ``n_chunks`` contiguous chunks (one per thread), each chunk segment by
    segment: one segment's grids stay in cache across the chunk's particles (measured:
    docs/design-notes/geometry.md)."""
    N, S = out.shape
    most = 1
    for s in range(S):
        most = max(most, start1[s + 1] - start1[s], start2[s + 1] - start2[s])
    for c in prange(n_chunks):
        node = np.empty(most, np.int32)
        u = np.empty((3, most), np.float32)
        for s in range(S):
            a0, a1 = start1[s], start1[s + 1]
            b0, b1 = start2[s], start2[s + 1]
            n1, n2 = a1 - a0, b1 - b0
            n_lo, n_hi = N * c // n_chunks, N * (c + 1) // n_chunks
            if n1 == 0 or n2 == 0:
                for n in range(n_lo, n_hi):
                    out[n, s] = c1
                continue
            f = np.float32
            # term A of the chunk's particles, then term B: one grid at a time in cache
            for n in range(n_lo, n_hi):
                # u = (R p + t − origin) / h
                ih = 1.0 / ga_h[s]
                out[n, s] = _sum_nearest(
                    p1x, p1y, p1z, a0, a1,
                    f(T[n, s, 0, 0] * ih), f(T[n, s, 0, 1] * ih), f(T[n, s, 0, 2] * ih),
                    f((T[n, s, 0, 3] - ga_origin[s, 0]) * ih),
                    f(T[n, s, 1, 0] * ih), f(T[n, s, 1, 1] * ih), f(T[n, s, 1, 2] * ih),
                    f((T[n, s, 1, 3] - ga_origin[s, 1]) * ih),
                    f(T[n, s, 2, 0] * ih), f(T[n, s, 2, 1] * ih), f(T[n, s, 2, 2] * ih),
                    f((T[n, s, 2, 3] - ga_origin[s, 2]) * ih),
                    ga_rec, ga_words, ga_off[s], ga_shape[s, 0], ga_shape[s, 1], ga_shape[s, 2], node, u) * ga_h[s]
            for n in range(n_lo, n_hi):
                # u = (Rᵀ (v − t) − origin) / h
                r00, r01, r02, t0 = T[n, s, 0, 0], T[n, s, 0, 1], T[n, s, 0, 2], T[n, s, 0, 3]
                r10, r11, r12, t1 = T[n, s, 1, 0], T[n, s, 1, 1], T[n, s, 1, 2], T[n, s, 1, 3]
                r20, r21, r22, t2 = T[n, s, 2, 0], T[n, s, 2, 1], T[n, s, 2, 2], T[n, s, 2, 3]
                ih = 1.0 / gb_h[s]
                q0 = -(r00 * t0 + r10 * t1 + r20 * t2) - gb_origin[s, 0]
                q1 = -(r01 * t0 + r11 * t1 + r21 * t2) - gb_origin[s, 1]
                q2 = -(r02 * t0 + r12 * t1 + r22 * t2) - gb_origin[s, 2]
                sum_b = _sum_nearest(
                    p2x, p2y, p2z, b0, b1,
                    f(r00 * ih), f(r10 * ih), f(r20 * ih), f(q0 * ih),
                    f(r01 * ih), f(r11 * ih), f(r21 * ih), f(q1 * ih),
                    f(r02 * ih), f(r12 * ih), f(r22 * ih), f(q2 * ih),
                    gb_rec, gb_words, gb_off[s], gb_shape[s, 0], gb_shape[s, 1], gb_shape[s, 2], node, u) * gb_h[s]
                out[n, s] = out[n, s] / n1 + c2 * abs(n1 - n2) / (n1 * n2) * sum_b


def _lattice_spacing(P: np.ndarray) -> float | None:
    """The spacing (metres) of the cubic lattice the points lie on (voxel centres), or None."""
    if len(P) < 2:
        return None
    near = cKDTree(P).query(P[: min(len(P), 4096)], k=2)[0][:, 1]
    h = float(f"{np.median(near):.9g}")  # 0.01, not 0.009999999999999995
    if not h > 0:
        return None
    off = (P - P[0]) / h
    return h if np.abs(off - np.rint(off)).max() < 1e-4 else None


def _by_segment(P: np.ndarray, L: np.ndarray, n_segments: int):
    """SoA float32 coordinates sorted by label, and start offsets (S + 1,)."""
    order, start = label_runs(L, n_segments)
    Ps = P[order].astype(np.float32)
    return Ps[:, 0].copy(), Ps[:, 1].copy(), Ps[:, 2].copy(), start


# --------------------------------------------------------------------------- fast path

class Likelihood:
    """Fast eqs. 5–7 for batches of particles against one frame's target.

    Built once per take from the template sample in the rest pose; then per frame
    :meth:`set_target`, and ``likelihood(T)`` for any number of particles.

    Parameters
    ----------
    tpl_points, tpl_labels : (M1, 3) ndarray, (M1,) int ndarray
        The rest-pose template sample, metres, and its segments in 0..S-1.
    spacing : float
        Node spacing of the sample grids, metres (see the module docstring).
    template_margin, target_margin : float
        How far the grids reach beyond their segment's points, metres.
    tpl_dense : tuple, optional
        ``(points (K, 3), labels (K,))``: the dense labelled template voxels for the ``min_i``
        search.
    dense_spacing, dense_margin : float
        The grids of dense sets (default spacing: the sets' own voxel lattice spacing when they
        lie on one, where the lookups are exact; else ``spacing``), metres.
    c1, c2 : float
        Eq. 6's constants (metres, unitless).
    n_segments : int
        S.
    lattice_records : bool
        The 16-byte records where the grids allow them (False: the 32-byte fine ones, for
        comparisons: the same D to float rounding).

    Attributes
    ----------
    n1, n2 : (S,) ndarray
        Sample counts per segment of the template and (after :meth:`set_target`) the target.
    template_grids, target_grids : list of KnnGrid
        Per segment (None for segments that are never looked up).

    References
    ----------
    Paper section 5, eqs. 5–7 (``D``; :func:`weights` is eq. 8); :func:`distances_reference`
    is the exact version.
    """

    def __init__(self, tpl_points, tpl_labels, *, spacing: float = DEFAULT_SPACING,
                 template_margin: float = DEFAULT_MARGIN, target_margin: float = DEFAULT_MARGIN,
                 tpl_dense=None, dense_spacing: float | None = None, dense_margin: float = DENSE_MARGIN,
                 c1: float = C1, c2: float = C2, n_segments: int = N_SEGMENTS, lattice_records: bool = True):
        P, L = _check_labelled(tpl_points, tpl_labels, "template sample", n_segments)
        self.lattice_records = bool(lattice_records)
        dense = _check_dense(tpl_dense, L, "dense template", n_segments)
        if not (np.isfinite(spacing) and spacing > 0):
            raise HullcapError(f"likelihood grid spacing {spacing!r} m must be positive")
        self.n_segments, self.spacing = n_segments, float(spacing)
        self.dense_spacing, self.dense_margin = dense_spacing, float(dense_margin)
        self.target_margin, self.c1, self.c2 = float(target_margin), float(c1), float(c2)
        self.tpl_points, self.tpl_labels, self.tpl_dense = P, L, dense
        self.n1 = np.bincount(L, minlength=n_segments)
        self._p1 = _by_segment(P, L, n_segments)
        self._h_dense = None if dense is None else _lattice_spacing(dense[0])
        self._gb = self._grids(P, L, dense, self.n1 > 0, template_margin)
        self.template_grids = self._gb.grids
        self._ga = None

    def _grids(self, P, L, dense, wanted, margin, spare=None) -> "GridPack":
        """Per-segment grids of the sample (P, L), or of the dense set when given (``spare``:
        see :class:`GridPack`)."""
        if dense is None:
            pts, lab, h, m = P, L, self.spacing, margin
        else:
            pts, lab, m = dense[0], dense[1], self.dense_margin
            h = self.dense_spacing or self._dense_h(pts) or self.spacing
        # one gather by label, each segment's set a contiguous view of it (np.take: faster than
        # pts[order] for the same rows)
        order, cut = label_runs(lab, self.n_segments)
        by_label = np.ascontiguousarray(np.take(pts, order, axis=0), dtype=np.float64)
        return GridPack([(by_label[cut[s]:cut[s + 1]], h, m) if wanted[s] else None
                         for s in range(self.n_segments)], spare=spare, lattice=self.lattice_records)

    def _dense_h(self, P: np.ndarray) -> float | None:
        """The lattice spacing of a dense set: the template's, when the set lies on a lattice of
        that spacing (hull voxels of the same take), else measured (:func:`_lattice_spacing`)."""
        h = self._h_dense
        if h is not None and len(P):
            P = np.ascontiguousarray(P, dtype=np.float64).view()
            P.flags.writeable = False  # always read-only (hull points are): one specialisation
            if off_lattice(P, P[0].copy(), float(h)) < 1e-4:
                return h
        return _lattice_spacing(P)

    def set_target(self, tgt_points, tgt_labels, tgt_dense=None) -> None:
        """Set the frame's target: builds the per-segment target grids (the per-frame cost that
        the benchmark reports), in the previous target's record memory when it is large enough
        (the previous target's grids are then no longer valid).

        Parameters
        ----------
        tgt_points, tgt_labels : (M2, 3) ndarray, (M2,) int ndarray
            The frame's labelled target sample (``Vox_2`` of eqs. 5-6), metres.
        tgt_dense : tuple, optional
            ``(points (K, 3), labels (K,))``, the frame's dense labelled voxels.
        """
        P, L = _check_labelled(tgt_points, tgt_labels, "target sample", self.n_segments)
        dense = _check_dense(tgt_dense, L, "dense target", self.n_segments)
        self.tgt_points, self.tgt_labels, self.tgt_dense = P, L, dense
        self.n2 = np.bincount(L, minlength=self.n_segments)
        self._p2 = _by_segment(P, L, self.n_segments)
        spare = None if self._ga is None else self._ga.buffer
        self._ga = None
        self._ga = self._grids(P, L, dense, (self.n2 > 0) & (self.n1 > 0), self.target_margin, spare)
        self.target_grids = self._ga.grids

    def _need_target(self) -> None:
        if self._ga is None:
            raise HullcapError("likelihood: set_target() must be called before evaluating particles")

    def __call__(self, T) -> tuple[np.ndarray, np.ndarray]:
        """The distances of N particles.

        Parameters
        ----------
        T : (N, S, 4, 4) ndarray
            Rigid segment transforms (rest → posed world) of each particle.

        Returns
        -------
        D : (N,) ndarray
            Eq. 7, metres.
        Dst : (N, S) ndarray
            Eq. 5 per segment (with eq. 6's α), metres.

        References
        ----------
        Paper section 5, eqs. 5–7.
        """
        self._need_target()
        T = np.ascontiguousarray(_check_transforms(T, self.n_segments))
        out = np.empty((len(T), self.n_segments))
        ga, gb = self._ga, self._gb
        _dst_kernel(T, *self._p1, *self._p2,
                    ga.flat, ga.words, ga.offset, ga.shape, ga.origin, ga.spacing,
                    gb.flat, gb.words, gb.offset, gb.shape, gb.origin, gb.spacing, self.c1, self.c2,
                    max(1, min(len(T), numba.get_num_threads())), out)
        return out.mean(axis=1), out

    def dst_reference(self, T) -> tuple[np.ndarray, np.ndarray]:
        """The numba kernel's arithmetic (the same grid lookups, :meth:`KnnGrid.query`) in plain
        float64 numpy, for tests; :meth:`reference` is the exact (k-d tree) answer instead."""
        self._need_target()
        T = _check_transforms(T, self.n_segments)
        N, S = len(T), self.n_segments
        Dst = np.full((N, S), self.c1)
        for s in range(S):
            v1, v2 = self.tpl_points[self.tpl_labels == s], self.tgt_points[self.tgt_labels == s]
            n1, n2 = len(v1), len(v2)
            if n1 == 0 or n2 == 0:
                continue
            R, t = T[:, s, :3, :3], T[:, s, :3, 3]
            posed = np.einsum("nij,mj->nmi", R, v1) + t[:, None, :]
            mean_a = self.target_grids[s].query(posed.reshape(-1, 3)).reshape(N, n1).mean(axis=1)
            rest = np.einsum("nji,nmj->nmi", R, v2[None] - t[:, None, :])
            sum_b = self.template_grids[s].query(rest.reshape(-1, 3)).reshape(N, n2).sum(axis=1)
            Dst[:, s] = mean_a + self.c2 * abs(n1 - n2) / (n1 * n2) * sum_b
        return Dst.mean(axis=1), Dst

    def reference(self, T) -> tuple[np.ndarray, np.ndarray]:
        """:func:`distances_reference` on this object's template and target (same options)."""
        self._need_target()
        return distances_reference(T, self.tpl_points, self.tpl_labels, self.tgt_points, self.tgt_labels,
                                   self.c1, self.c2, tpl_dense=self.tpl_dense, tgt_dense=self.tgt_dense,
                                   n_segments=self.n_segments)

    @property
    def template_pack(self) -> GridPack:
        """The template's grids, one pack (rest frames): what other kernels (ICP) look up in."""
        return self._gb

    @property
    def target_pack(self) -> GridPack | None:
        """The frame's target grids, one pack (world; None before :meth:`set_target`)."""
        return self._ga

    @property
    def grid_bytes(self) -> int:
        """Memory (bytes) of the template and target candidate grids."""
        return self._gb.nbytes + (0 if self._ga is None else self._ga.nbytes)
