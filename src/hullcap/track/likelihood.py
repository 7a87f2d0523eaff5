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
stay over the samples. That takes the sample-to-sample spacing out of ``D`` (at the optimum of the
benchmark body 21 mm with two 2 % samples, 4.9 mm with dense sets), for ~1.5× the cost per
evaluation (1 cm grids) and a few hundred ms per frame to build the dense target grids.

Two implementations:

- :func:`reference_distances`: exact nearest-neighbour queries (k-d trees); the ground truth.
- :class:`Likelihood`: the fast path. Each segment moves rigidly, so both searches are lookups in
  grids computed once: the target segment's grid in world coordinates (per frame,
  :meth:`Likelihood.set_target`) answers ``min_j`` for the posed template points, and the template
  segment's grid in its own rest frame (per take, in the constructor) answers ``min_i`` for the
  target points mapped by ``T⁻¹``. A numba kernel, parallel over particles, transforms the points,
  looks them up and accumulates ``Dst`` for all particles in one call.

The grids (:class:`KnnGrid`) are not distance fields but *candidate* grids: every node
``origin + ijk·spacing`` stores the 4 points nearest to it (exact: a bounded z-sorted sweep), as
uint16 coordinates in 32 bytes per node (to 1/1024 of the spacing on grids of up to 64 nodes an
axis; integers, the nodes of a solid, exact), or, for points on the node lattice (voxel centres:
all of the tracker's grids), as integer node coordinates in 16 bytes (*lattice* records: the same
numbers in half the memory: a walk frame's dense grids 27.5 -> 13.7 MB with the template's; on
that frame, interleaved in one process, 100 spread particles 1.28x and the 10-layer search 1.13x
faster; benchmarks/bench_likelihood.py's "records" lines 56.0 k against 41.3 k evaluations/s on
two threads). A query goes to its nearest node and returns its
distance to the nearest of that node's 4 points: the distance to a real point (to within the
rounding, 0.017 mm at 2 cm), so never below the true nearest-point distance and equal to it
whenever the query's nearest point is among its node's 4 nearest. At the default 2 cm spacing
(benchmarks/bench_likelihood.py, adult-sized capsule body, 2 % samples) the fast D is 0.03 mm above
the reference near the optimum (D ≈ 21–25 mm there), 0.15 mm for particles 10° off and 0.6 mm for
30° off (the rounding changes D by 2e-6 mm); particle ranking Spearman ≥ 0.9998; 4 MB of grids;
~36 µs per particle on one core of this project's 2-core machine (60 µs with the float32 records
of 64 bytes before: the kernel is bound by its gathers, 12 a lookup then, 6 now). A query outside
the grid uses the nearest boundary node: still the distance to a real point, only less often the
nearest one. Dense voxel sets get grids at their own voxel spacing, built as solids from an exact
feature transform (:func:`hullcap.distance.feature_transform`, :func:`_solid_records`): an
occupied node answers itself, any other node holds its own nearest voxel and those of its face
neighbours. Lookups are then exact for 99.3–99.7 % of queries within 2 cm of a segment (the rest
0.008 mm too far on average). A walk frame's labelled hull (15 grids, 336 k nodes with the 2 cm
margin, 5.4 MB of lattice records) takes 16-18 ms on two threads and 21-29 ms on one, against
24.5-25.5 and 37.5-44.5 ms for the 3 cm margin's 410 k nodes in 32-byte records, alternated on one
machine (the ~300 ms of the z-sorted sweep before the solids).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange
from scipy.spatial import cKDTree

from ..distance import feature_words as _feature_words
from ..errors import HullcapError
from ..labelling import label_runs
from ..volume import _bounds

__all__ = ["C1", "C2", "DEFAULT_MARGIN", "DEFAULT_SPACING", "DENSE_MARGIN", "K", "N_SEGMENTS", "KnnGrid",
           "Likelihood", "decode_records", "record_scale", "reference_distances", "weights"]

#: Punishment (metres) of a segment with no target voxels (paper: 30 cm).
C1 = 0.30
#: Weight of the count-mismatch term (paper: 2).
C2 = 2.0
#: Segments of the default skeleton.
N_SEGMENTS = 15
#: Node spacing (metres) of the candidate grids; chosen from the accuracy/speed table of
#: benchmarks/bench_likelihood.py.
DEFAULT_SPACING = 0.02
#: How far (metres) the grids reach beyond their segment's points (sample sets, dense sets).
#: Dense sets: 2 cm, not 3: a walk frame's grids 17 % fewer nodes (431 k -> 359 k) and its
#: target build 16 -> 12.5 ms, for the same tracking (ring8, ground-truth init: the 07_01 walk at
#: seeds 0-4 17.8 -> 18.5 mm mean MPJPE, 4 frames over 80 mm at one seed either way (seed 1 at
#: 3 cm, 4 at 2 cm); the 09_11 run at seeds 0-1 21.6 -> 18.7 mm; the 300-frame 55_01 dance 15.1
#: -> 15.4 mm, drift 1.27-1.39 -> 1.18-1.34).
DEFAULT_MARGIN = 0.06
DENSE_MARGIN = 0.02
#: Points kept per node (the kernel's unrolled loop is written for this many).
K = 4

# A node's record, in one of two formats (a pack of grids shares one):
# - fine: 8 uint32 words (32 bytes, half a cache line). Words 0-1 hold the 4 candidates' x, words
#   2-3 their y, words 4-5 their z, each as a uint16 (candidate t in word t // 2, its low half for
#   even t) counting 1/q grid units, q = _record_scale(shape); words 6-7 are padding. Half the
#   bytes and half the gathers of float32 coordinates: the kernel's lookups are bound by the
#   gathers (benchmarks/bench_likelihood.py: 36 against 65 us per evaluation on one core).
# - lattice: 4 uint32 words (16 bytes), for points on the grid's node lattice (voxel centres:
#   every grid of the tracker) and grids of up to 1024 nodes an axis. Word t holds candidate t's
#   integer node coordinates, x in bits 0-9, y in 10-19, z in 20-29. The same numbers as the fine
#   format (integers are exact in both), in half the memory and with 4 gathers a lookup: a walk
#   frame's dense grids fit the machine's caches better, and a search's particles, which spread
#   over the grids, are looked up 1.28-1.36x faster (module docstring; tests/test_likelihood.py
#   checks both formats).
_REC = 8
_LREC = 4
_LMAX = 1024
_M10 = np.uint32(1023)
_S10, _S20 = np.uint32(10), np.uint32(20)
_LO16 = np.uint32(0xFFFF)
_SH16 = np.uint32(16)
# Above this many points a set on the node lattice is treated as a solid (see _solid_records).
_SOLID_MIN_POINTS = 256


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
    # (one numba pass: the einsum check was 8 % of a search)
    err = _rigidity_error(T) if len(T) else 0.0
    if not np.isfinite(err):
        raise HullcapError("segment transforms are not finite")
    if err > 1e-5:
        raise HullcapError(f"segment transforms are not rigid (|RᵀR − I| = {err:.2g})")
    return T


# --------------------------------------------------------------------------- reference

def reference_distances(T, tpl_points, tpl_labels, tgt_points, tgt_labels, c1: float = C1, c2: float = C2,
                        *, tpl_dense=None, tgt_dense=None, n_segments: int = N_SEGMENTS
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force eqs. 5–7 with exact nearest-neighbour queries: ``(D (N,), Dst (N, S))`` metres.

    T: (N, S, 4, 4) rigid transforms, template point ``p`` of segment ``s`` posed at ``T[n, s] @ p``;
    tpl_points (M1, 3) rest-pose template sample, tpl_labels (M1,) in 0..S-1; tgt_points (M2, 3),
    tgt_labels (M2,) the frame's labelled sample. ``tpl_dense`` / ``tgt_dense``: optional
    ``(points (K, 3), labels (K,))`` dense sets the nearest-point searches then run against (the
    counts and averages stay over the samples). ``min_i |T p_i − v_j|`` is computed as
    ``min_i |p_i − T⁻¹ v_j|`` (the same number for a rigid T).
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
    """Particle weights ``exp(−β D)`` (eq. 8) of distances ``D`` (N,) metres.

    With ``normalize`` they sum to 1, computed as ``exp(−β (D − min D))`` so that a large β (late
    annealing layers) does not underflow every weight to zero.
    """
    D = np.asarray(D, dtype=np.float64)
    if not normalize:
        return np.exp(-beta * D)
    if D.size == 0:
        return D.copy()
    w = np.exp(-beta * (D - D.min()))
    return w / w.sum()


# --------------------------------------------------------------------------- candidate grids

# Sentinel for "no point yet": fastmath kernels may not compare against inf.
_BIG = np.float32(3e38)
# Unsigned record offsets: numba drops its negative-index wraparound for them (global constants).
_U = np.uint64
_U1, _U2, _U3, _U4, _U5 = (np.uint64(i) for i in range(1, 6))


@njit(inline="always")
def _insert(bd, bi, k, d, p):
    """Insert distance d of point p into the ascending k-list (bd, bi) (d < bd[k-1])."""
    t = k - 1
    while t > 0 and bd[t - 1] > d:
        bd[t] = bd[t - 1]
        bi[t] = bi[t - 1]
        t -= 1
    bd[t] = d
    bi[t] = p


@njit(inline="always")
def _sweep(sel, m, dxy, qz, mid, fl, bd, bi, k, bound):
    """Fill (bd, bi) with the k nearest of the points sel[0:m] (z-sorted, squared xy distances dxy)
    whose squared distance is below ``bound``: a sweep outwards in z from index ``mid`` that stops
    when the z gap alone reaches the current k-th distance."""
    for t in range(k):
        bd[t] = bound
        bi[t] = -1
    worst = bound
    up, dn = mid, mid - 1
    while up < m or dn >= 0:
        if up < m:
            dz2 = (qz[sel[up]] - fl) * (qz[sel[up]] - fl)
            if dz2 >= worst:
                up = m
            else:
                d = dxy[up] + dz2
                if d < worst:
                    _insert(bd, bi, k, d, sel[up])
                    worst = bd[k - 1]
                up += 1
        if dn >= 0:
            dz2 = (fl - qz[sel[dn]]) * (fl - qz[sel[dn]])
            if dz2 >= worst:
                dn = -1
            else:
                d = dxy[dn] + dz2
                if d < worst:
                    _insert(bd, bi, k, d, sel[dn])
                    worst = bd[k - 1]
                dn -= 1


@njit(inline="always")
def _grow(r):
    """Squared bound (grid units) for a node one step from a node whose k-th distance is r."""
    return (r + np.float32(1.0)) * (r + np.float32(1.0)) * np.float32(1.0001) + np.float32(1e-4)


@njit(inline="always")
def _record_scale(nx, ny, nz):
    """Record units per grid unit of a grid of nx × ny × nz nodes: the largest power of two up
    to 1024 at which its farthest node (every candidate lies in the grid) still fits a uint16.
    Integers (the nodes of a solid) are exact; other points are rounded to 1/q grid units
    (0.02 mm on a 2 cm grid of up to 64 nodes an axis)."""
    m = max(max(nx, ny), nz) - 1
    q = 1024.0
    while q * m > 65535.0:
        q *= 0.5
    return q


@njit(inline="always")
def _encode(v, q):
    """Grid units ``v`` as a record's uint16 (in a uint32)."""
    return np.uint32(min(max(np.floor(v * q + 0.5), 0.0), 65535.0))


@njit(inline="always")
def _lattice_word(x, y, z):
    """A lattice record's word of integer node coordinates x, y, z (each 0..1023)."""
    return np.uint32(x) | (np.uint32(y) << _S10) | (np.uint32(z) << _S20)


@njit(inline="always")
def _store(rec, g, cx, cy, cz, q):
    """Node g's record from its 4 candidates ``cx``, ``cy``, ``cz`` (4,) grid units (lattice
    records: rounded to the nearest node, which they are on to float rounding)."""
    if rec.shape[1] == _LREC:
        for t in range(4):
            rec[g, t] = _lattice_word(np.int64(np.rint(cx[t])), np.int64(np.rint(cy[t])),
                                      np.int64(np.rint(cz[t])))
        return
    for w in range(2):
        rec[g, w] = _encode(cx[2 * w], q) | (_encode(cx[2 * w + 1], q) << _SH16)
        rec[g, 2 + w] = _encode(cy[2 * w], q) | (_encode(cy[2 * w + 1], q) << _SH16)
        rec[g, 4 + w] = _encode(cz[2 * w], q) | (_encode(cz[2 * w + 1], q) << _SH16)
    rec[g, 6] = 0
    rec[g, 7] = 0


@njit(inline="always")
def _candidate(rec, g, t, iq):
    """Candidate t (0..3) of node g's record: ``(x, y, z)`` grid units (``iq`` = 1 / the grid's
    :func:`_record_scale`; lattice records hold integers and ignore it)."""
    if rec.shape[1] == _LREC:
        w = rec[g, t]
        return np.float64(w & _M10), np.float64((w >> _S10) & _M10), np.float64((w >> _S20) & _M10)
    w = t >> 1
    sh = np.uint32(16 * (t & 1))
    return (np.float64((rec[g, w] >> sh) & _LO16) * iq, np.float64((rec[g, 2 + w] >> sh) & _LO16) * iq,
            np.float64((rec[g, 4 + w] >> sh) & _LO16) * iq)


@njit(inline="always")
def _inv_scales(shape):
    """1 / :func:`_record_scale` of each grid of a pack (shape (S, 3)): the ``iq`` that
    :func:`_candidate` takes (lattice records ignore it)."""
    out = np.empty(shape.shape[0])
    for s in range(shape.shape[0]):
        out[s] = 1.0 / _record_scale(shape[s, 0], shape[s, 1], shape[s, 2])
    return out


def record_scale(shape) -> float:
    """:func:`_record_scale` of a grid shape (3,), in Python."""
    return float(_record_scale(int(shape[0]), int(shape[1]), int(shape[2])))


def decode_records(records: np.ndarray, scale: float) -> np.ndarray:
    """Candidates (n, 4, 3) float64 grid units of records (n, 8) (fine, at ``scale``) or (n, 4)
    (lattice) uint32 (the numpy twins' view)."""
    r = np.asarray(records)
    if r.shape[1] == _LREC:
        return np.stack([r & 1023, (r >> 10) & 1023, (r >> 20) & 1023], axis=-1).astype(np.float64)
    w = np.stack([r[:, 0:2], r[:, 2:4], r[:, 4:6]], axis=-1)  # (n, 2, 3)
    halves = np.stack([w & 0xFFFF, w >> 16], axis=2)  # (n, 2 words, 2 halves, 3)
    return halves.reshape(len(r), 4, 3).astype(np.float64) / scale


@njit(parallel=True, fastmath=True, cache=True)
def _knn_kernel(qx, qy, qz, nx, ny, nz, k, rec):
    """Record g (:func:`_store`) holds the 4 nearest of the points q to node g = (i·ny + j)·nz + l
    (grid units; q sorted by z), nearest first. Exact: the search of a node is bounded by
    its neighbours' k-th distance + 1 (triangle inequality), a row (i, j, ·) only looks at the
    points within its largest bound, and a node that finds fewer than k points under its bound
    (float rounding at the bound) is searched again unbounded."""
    n = len(qx)
    kk = min(k, n)
    scale = _record_scale(nx, ny, nz)
    for i in prange(nx):
        cx, cy, cz = np.empty(k), np.empty(k), np.empty(k)
        fi = np.float32(i)
        dxy = np.empty(n, np.float32)
        sel = np.empty(n, np.int64)
        allx = np.empty(n, np.float32)
        every = np.arange(n)
        prev = np.full(nz, _BIG, np.float32)  # k-th distance (grid units) along the row j − 1
        bd = np.empty(k, np.float32)
        bi = np.empty(k, np.int64)
        for j in range(ny):
            fj = np.float32(j)
            reach = np.float32(0.0)
            for l in range(nz):
                reach = max(reach, prev[l])
            reach = _grow(reach) if reach < _BIG else _BIG
            m = 0
            for p in range(n):
                d = (fi - qx[p]) * (fi - qx[p]) + (fj - qy[p]) * (fj - qy[p])
                allx[p] = d
                if d <= reach:
                    sel[m] = p
                    dxy[m] = d
                    m += 1
            mid = 0
            last = _BIG
            for l in range(nz):
                fl = np.float32(l)
                while mid < m and qz[sel[mid]] < fl:
                    mid += 1
                g = (i * ny + j) * nz + l
                b = min(last, prev[l])
                bound = _grow(b) if b < _BIG else _BIG
                _sweep(sel, m, dxy, qz, mid, fl, bd, bi, k, bound)
                if bi[kk - 1] < 0:
                    _sweep(every, n, allx, qz, np.searchsorted(qz, fl), fl, bd, bi, k, _BIG)
                for t in range(k):
                    p = bi[t] if bi[t] >= 0 else bi[0]  # fewer than k points: repeat the nearest
                    cx[t], cy[t], cz[t] = qx[p], qy[p], qz[p]
                _store(rec, g, cx, cy, cz, scale)
                last = np.sqrt(bd[kk - 1])
                prev[l] = last


@njit(inline="always")
def _word(a, b, q):
    """Two integer coordinates (grid units) as a record word, at scale q (an integer ≥ 1)."""
    return np.uint32(a) * q | (np.uint32(b) * q) << _SH16


_K21 = np.uint64(0x1FFFFF)
_S21, _S42 = np.uint64(21), np.uint64(42)


@njit(inline="always")
def _add_key(w, w0, cw, m):
    """Candidate key w added to the m distinct keys cw[0:m] (cw[0] = w0) unless already there;
    returns the new count."""
    if w == w0:
        return m
    for u in range(1, m):
        if cw[u] == w:
            return m
    cw[m] = w
    return m + 1


@njit(inline="always")
def _key_xyz(w):
    """Node coordinates (x, y, z) int64 of a feature key ``x | y << 21 | z << 42``."""
    return np.int64(w & _K21), np.int64((w >> _S21) & _K21), np.int64(w >> _S42)


@njit(nogil=True, cache=True)
def _solid_records(occ, fw, k, rec):
    """Candidate records (fine or lattice, by ``rec``'s width) of a dense set on the node lattice
    from its feature transform as keys ``fw`` (flat, :func:`hullcap.distance._feature_words`): an
    occupied node holds itself (the exact answer for every query in its cell); any other node
    the ``k`` nearest (to it) distinct nearest-occupied-nodes of itself and its 6 face
    neighbours (−x, +x, −y, +y, −z, +z, in that order; where the nearest point changes inside a
    node's cell, it is usually one of those: the 26 neighbours measured only 0.1-0.3 % more exact
    lookups for ~4x the build time). One comparison per neighbour (keys, not coordinate triples),
    the bounds tests per row, and most nodes (every neighbour's nearest its own) write their
    record without a selection."""
    nx, ny, nz = occ.shape
    lattice = rec.shape[1] == _LREC
    q = np.uint32(_record_scale(nx, ny, nz))  # ≥ 1: KnnGrid.layout caps the node counts
    sx, sy = ny * nz, nz
    cw = np.empty(7, np.uint64)
    cd = np.empty(7, np.int64)
    cx = np.empty(k, np.int64)
    cy = np.empty(k, np.int64)
    cz = np.empty(k, np.int64)
    for i in range(nx):
        im, ip = i > 0, i < nx - 1
        for j in range(ny):
            jm, jp = j > 0, j < ny - 1
            base = (i * ny + j) * nz
            for l in range(nz):
                g = base + l
                w0 = fw[g]
                m = 1
                if not occ[i, j, l]:
                    cw[0] = w0
                    if im:
                        m = _add_key(fw[g - sx], w0, cw, m)
                    if ip:
                        m = _add_key(fw[g + sx], w0, cw, m)
                    if jm:
                        m = _add_key(fw[g - sy], w0, cw, m)
                    if jp:
                        m = _add_key(fw[g + sy], w0, cw, m)
                    if l > 0:
                        m = _add_key(fw[g - 1], w0, cw, m)
                    if l < nz - 1:
                        m = _add_key(fw[g + 1], w0, cw, m)
                if m > 1:
                    for u in range(m):
                        x, y, z = _key_xyz(cw[u])
                        cd[u] = (x - i) * (x - i) + (y - j) * (y - j) + (z - l) * (z - l)
                    # the k nearest of the m distinct candidates to this node (partial selection)
                    for t in range(min(k, m)):
                        b = t
                        for u in range(t + 1, m):
                            if cd[u] < cd[b]:
                                b = u
                        if b != t:
                            cw[t], cw[b] = cw[b], cw[t]
                            cd[t], cd[b] = cd[b], cd[t]
                    for t in range(m, k):  # fewer than k: repeat the nearest
                        cw[t] = cw[0]
                else:
                    for t in range(k):
                        cw[t] = w0
                if lattice:
                    for t in range(4):
                        x, y, z = _key_xyz(cw[t])
                        rec[g, t] = _lattice_word(x, y, z)
                    continue
                for t in range(4):
                    cx[t], cy[t], cz[t] = _key_xyz(cw[t])
                rec[g, 0], rec[g, 1] = _word(cx[0], cx[1], q), _word(cx[2], cx[3], q)
                rec[g, 2], rec[g, 3] = _word(cy[0], cy[1], q), _word(cy[2], cy[3], q)
                rec[g, 4], rec[g, 5] = _word(cz[0], cz[1], q), _word(cz[2], cz[3], q)
                rec[g, 6], rec[g, 7] = 0, 0


@njit(cache=True)
def _off_lattice(P, lo, h):
    """max over points P (M, 3) of |(P − lo)/h − rint((P − lo)/h)|: 0 for nodes of the lattice."""
    worst = 0.0
    for q in range(P.shape[0]):
        for e in range(3):
            u = (P[q, e] - lo[e]) / h
            worst = max(worst, abs(u - np.rint(u)))
    return worst


@njit(nogil=True, cache=True)
def _solid_from_points(P, lo, h, nx, ny, nz, k, rec):
    """:func:`_solid_records` of lattice points P (M, 3) metres on the grid (origin ``lo``, spacing
    ``h``, nx × ny × nz nodes): occupancy, feature transform and records in one serial call (a
    pack runs several side by side: :func:`_solid_pack_kernel`)."""
    occ = np.zeros((nx, ny, nz), np.bool_)
    for q in range(P.shape[0]):
        i = int(np.rint((P[q, 0] - lo[0]) / h))
        j = int(np.rint((P[q, 1] - lo[1]) / h))
        l = int(np.rint((P[q, 2] - lo[2]) / h))
        occ[i, j, l] = True
    _solid_records(occ, _feature_words(occ), k, rec)


@njit(parallel=True, cache=True)
def _solid_pack_kernel(P, start, lo, h, shape, offset, order, bin_start, k, rec):
    """The solids of a pack in one parallel region: set t (points ``P[start[t]:start[t + 1]]``,
    grid origin ``lo[t]``, spacing ``h[t]``, ``shape[t]``, records from row ``offset[t]``) is
    built by :func:`_solid_from_points`; the bins ``order[bin_start[b]:bin_start[b + 1]]`` (sets
    balanced by node count) run side by side, one per thread: one barrier for the whole pack
    instead of one per volume, and no extra threads beside numba's (measured against a thread
    pool of the same builds: 21 against 24 ms a pack alone, 42 against 40 ms beside a busy
    process)."""
    for b in prange(len(bin_start) - 1):
        for e in range(bin_start[b], bin_start[b + 1]):
            t = order[e]
            n = shape[t, 0] * shape[t, 1] * shape[t, 2]
            _solid_from_points(P[start[t]:start[t + 1]], lo[t], h[t], shape[t, 0], shape[t, 1], shape[t, 2], k,
                               rec[offset[t]:offset[t] + n])


def _balanced_bins(sizes: np.ndarray, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices of ``sizes`` grouped into ``n_bins`` bins of about equal total (largest first to
    the lightest bin): ``(order, bin_start)`` as :func:`_solid_pack_kernel` takes them."""
    bins = [[] for _ in range(max(1, n_bins))]
    load = np.zeros(len(bins))
    for t in np.argsort(-np.asarray(sizes), kind="stable"):
        b = int(np.argmin(load))
        bins[b].append(int(t))
        load[b] += sizes[t]
    order = np.array([t for b in bins for t in b], np.int64)
    return order, np.concatenate([[0], np.cumsum([len(b) for b in bins])]).astype(np.int64)


def _aligned_records(n: int, zero: bool = True, words: int = _REC) -> np.ndarray:
    """(n, words) uint32 records (8: fine, 4: lattice) whose rows start on their own size's
    boundaries (no record straddles a cache line), zeroed unless ``zero`` is False (records that
    the builders overwrite whole)."""
    raw = (np.zeros if zero else np.empty)(n * words + 16, np.uint32)
    shift = (-raw.ctypes.data % 64) // 4
    return raw[shift:shift + n * words].reshape(n, words)


class KnnGrid:
    """The ``K`` (4) nearest points of every node of a grid around a point set.

    ``points`` (M ≥ 1, 3) metres; ``spacing`` metres between nodes; ``margin`` metres the grid
    reaches beyond the points' bounding box. Attributes: ``origin`` (3,) metres (node (0, 0, 0), on
    the lattice of spacing ``spacing`` through the first point), ``spacing``, ``shape`` (3,) node
    counts (each ≥ 2), ``records`` (X·Y·Z, W) uint32: row ``(i·Y + j)·Z + l`` holds the node's 4
    nearest points in grid units ``(p − origin) / spacing`` (:meth:`candidates` decodes them),
    nearest first (a set of fewer than 4 points repeats its nearest). Points on the node lattice
    (voxel centres) in a grid of up to 1024 nodes an axis get *lattice* records (W = 4, 16 bytes:
    integer node coordinates, ``scale`` 1); other sets *fine* records (W = 8, 32 bytes: uint16
    counts of 1/``scale`` grid units, :func:`_store`; ``scale`` :func:`record_scale`, 1024 for
    grids of up to 64 nodes an axis, halved for each doubling beyond). A set of more than 256
    points all on the node lattice is a *solid* (:func:`_solid_records`): a node that is one of
    the points holds itself 4 times (the exact answer for every query nearest to it), any other
    node its nearest point and the nearest of its face neighbours' nearest points.
    ``records``: optional (X·Y·Z, W) uint32 array to fill (a slice of a pack of grids; its W
    chooses the format, lattice only for a set on the lattice).
    """

    def __init__(self, points, spacing: float = DEFAULT_SPACING, margin: float = DEFAULT_MARGIN, *,
                 records: np.ndarray | None = None, _layout=None, _solid: bool | None = None,
                 _lattice: bool | None = None, _deferred: bool = False):
        # _layout / _solid / _lattice: what :class:`_GridPack` already computed for this set;
        # _deferred: a solid whose records the pack fills (:func:`_solid_pack_kernel`)
        P, h, lo, shape = self.layout(points, spacing, margin) if _layout is None else _layout
        self.origin, self.spacing, self.shape = lo, h, shape
        n_nodes = int(np.prod(shape))
        if _lattice is None:
            _lattice = self._on_lattice(P, lo, h)
        if records is None:
            records = _aligned_records(n_nodes, words=self._words(_lattice, shape))
        elif (records.shape not in ((n_nodes, _REC), (n_nodes, _LREC)) or records.dtype != np.uint32
              or (records.shape[1] == _LREC and self._words(_lattice, shape) != _LREC)):
            raise HullcapError(f"candidate grid: records must be ({n_nodes}, {_REC}) uint32, or ({n_nodes}, "
                               f"{_LREC}) for points on the node lattice of a grid of at most {_LMAX} nodes an axis")
        self.records = records
        self.scale = 1.0 if records.shape[1] == _LREC else record_scale(shape)
        if _solid is None:
            _solid = self._is_solid(len(P), _lattice)
        if _solid and _deferred:
            return
        if _solid:
            _solid_from_points(np.ascontiguousarray(P), np.asarray(lo, np.float64), float(h), int(shape[0]),
                               int(shape[1]), int(shape[2]), K, self.records)
            return
        q = ((P - lo) / h).astype(np.float32)
        q = q[np.argsort(q[:, 2], kind="stable")]
        _knn_kernel(q[:, 0].copy(), q[:, 1].copy(), q[:, 2].copy(), int(shape[0]), int(shape[1]), int(shape[2]),
                    K, self.records)

    @staticmethod
    def _words(on_lattice: bool, shape) -> int:
        """Record width of a grid of ``shape`` nodes: lattice records (4 words) for points on
        its node lattice in at most 1024 nodes an axis, else fine ones (8)."""
        return _LREC if on_lattice and int(np.max(shape)) <= _LMAX else _REC

    @staticmethod
    def _is_solid(n_points: int, on_lattice: bool) -> bool:
        """Whether a set is built as a solid: more than 256 points, all on the node lattice."""
        return on_lattice and n_points > _SOLID_MIN_POINTS

    @staticmethod
    def _on_lattice(P, lo, h) -> bool:
        """Whether points P all lie on the nodes of the lattice of origin lo and spacing h (voxel
        centres of that spacing)."""
        return _off_lattice(np.ascontiguousarray(P, dtype=np.float64), np.asarray(lo, np.float64), float(h)) < 1e-4

    @staticmethod
    def layout(points, spacing: float, margin: float):
        """``(points (M, 3) float64, spacing, origin (3,), shape (3,))`` of the grid around
        ``points``: nodes on the lattice through the first point, so that points on a voxel
        lattice of this spacing (hull voxel centres) sit on nodes, where lookups are exact."""
        P = np.asarray(points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
            raise HullcapError(f"candidate grid: need (M ≥ 1, 3) points, got {P.shape}")
        if not (np.isfinite(spacing) and spacing > 0):
            raise HullcapError(f"candidate grid spacing {spacing!r} m must be positive")
        if not (np.isfinite(margin) and margin >= 0):
            raise HullcapError(f"candidate grid margin {margin!r} m must be ≥ 0")
        h = float(spacing)
        pmin, pmax = _bounds(np.ascontiguousarray(P))
        lo = P[0] + np.floor((pmin - margin - P[0]) / h) * h
        shape = np.maximum(np.ceil((pmax + margin - lo) / h - 1e-9).astype(np.int64) + 1, 2)
        if shape.max() > 65536:  # the records' uint16 coordinates
            raise HullcapError(f"candidate grid of {shape.tolist()} nodes: at most 65536 an axis "
                               f"(points spread over {float((pmax - pmin).max()):.1f} m at {h} m spacing)")
        return P, h, lo, shape

    @property
    def n_nodes(self) -> int:
        return int(np.prod(self.shape))

    def query(self, x) -> np.ndarray:
        """Distance (M,) metres from each point ``x`` (M, 3) to the nearest of its nearest node's k
        points (the kernel's rule, in float64 numpy; nodes clamped to the grid)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        u = (x - self.origin) / self.spacing
        node = np.floor(np.clip(u, 0, self.shape - 1) + 0.5).astype(np.int64)
        g = (node[:, 0] * self.shape[1] + node[:, 1]) * self.shape[2] + node[:, 2]
        cand = self.candidates(g)
        return np.sqrt(((cand - u[:, None, :]) ** 2).sum(-1).min(1)) * self.spacing

    def candidates(self, nodes=None) -> np.ndarray:
        """The 4 candidates (n, 4, 3) float64 grid units of flat node indices ``nodes`` (n,)
        (None: every node), decoded from :attr:`records`."""
        r = self.records if nodes is None else self.records[np.asarray(nodes, dtype=np.int64)]
        return decode_records(r, self.scale)


class _GridPack:
    """The segments' grids built into one record array for the kernel: ``sets[s]`` is
    ``(points, spacing, margin)`` or None (a segment that is never looked up); ``lattice``:
    lattice records where every grid can hold them (False: fine records always)."""

    def __init__(self, sets: list, spare: np.ndarray | None = None, lattice: bool = True):
        # spare: a record array no longer in use (the last frame's); reused when large enough,
        # which spares the page faults of a fresh allocation of tens of MB per frame
        S = len(sets)
        self.shape = np.full((S, 3), 2, np.int64)
        self.origin = np.zeros((S, 3))
        self.spacing = np.ones(S)
        sizes = np.zeros(S, np.int64)
        solid = [False] * S
        on_lattice = [True] * S
        layouts = [None] * S
        for s, spec in enumerate(sets):
            if spec is not None:
                layouts[s] = KnnGrid.layout(*spec)
                P, self.spacing[s], self.origin[s], self.shape[s] = layouts[s]
                sizes[s] = int(np.prod(self.shape[s]))
                on_lattice[s] = KnnGrid._on_lattice(P, self.origin[s], self.spacing[s])
                solid[s] = KnnGrid._is_solid(len(P), on_lattice[s])
        # one record format for the pack: lattice records when every grid can hold them
        fits = all(KnnGrid._words(on_lattice[s], self.shape[s]) == _LREC for s in range(S) if sets[s] is not None)
        self.words = _LREC if lattice and fits else _REC
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        if sizes.sum() * self.words >= 2**31:  # word offsets are int32 in the kernel
            raise HullcapError(f"likelihood grids too large ({int(sizes.sum())} nodes): use a coarser spacing")
        n = max(int(sizes.sum()), 1)
        if spare is not None and len(spare) >= n and spare.shape[1] == self.words:
            buf = spare  # every node's record is written below: no zeroing needed
        else:
            # room to grow: the next frame's hull is rarely much larger
            buf = _aligned_records(n if spare is None else int(1.25 * n), zero=spare is None, words=self.words)
        self.buffer = buf  # the whole array, the next pack's spare
        self.records = buf[:n]
        # each grid fills its own slice of the pack (one copy of the records, none made); the
        # solids all in one parallel kernel, the few small point sets by the sweep
        self.grids = [None if sets[s] is None else
                      KnnGrid(*sets[s], records=self.records[self.offset[s]:self.offset[s] + sizes[s]],
                              _layout=layouts[s], _solid=solid[s], _lattice=on_lattice[s],
                              _deferred=True)
                      for s in range(S)]
        todo = [s for s in range(S) if solid[s]]
        if todo:
            pts = [np.ascontiguousarray(layouts[s][0], dtype=np.float64) for s in todo]
            start = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int64)
            order, bin_start = _balanced_bins(sizes[todo], min(numba.get_num_threads(), len(todo)))
            _solid_pack_kernel(np.concatenate(pts), start, self.origin[todo].copy(), self.spacing[todo].copy(),
                               self.shape[todo].copy(), self.offset[todo].copy(), order, bin_start, K,
                               self.records)
        self.flat = self.records.reshape(-1)

    @property
    def n_nodes(self) -> int:
        return int(sum(g.n_nodes for g in self.grids if g is not None))

    @property
    def nbytes(self) -> int:
        return int(self.records.nbytes)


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
    lattice = words == _LREC
    q = np.float32(1.0) if lattice else np.float32(_record_scale(nx, ny, nz))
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
            x0, y0, z0 = (ux - np.float32(w0 & _M10), uy - np.float32((w0 >> _S10) & _M10),
                          uz - np.float32(w0 >> _S20))
            x1, y1, z1 = (ux - np.float32(w1 & _M10), uy - np.float32((w1 >> _S10) & _M10),
                          uz - np.float32(w1 >> _S20))
            x2, y2, z2 = (ux - np.float32(w2 & _M10), uy - np.float32((w2 >> _S10) & _M10),
                          uz - np.float32(w2 >> _S20))
            x3, y3, z3 = (ux - np.float32(w3 & _M10), uy - np.float32((w3 >> _S10) & _M10),
                          uz - np.float32(w3 >> _S20))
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
        x0, x1 = ux - np.float32(w0 & _LO16), ux - np.float32(w0 >> _SH16)
        x2, x3 = ux - np.float32(w1 & _LO16), ux - np.float32(w1 >> _SH16)
        y0, y1 = uy - np.float32(w2 & _LO16), uy - np.float32(w2 >> _SH16)
        y2, y3 = uy - np.float32(w3 & _LO16), uy - np.float32(w3 >> _SH16)
        z0, z1 = uz - np.float32(w4 & _LO16), uz - np.float32(w4 >> _SH16)
        z2, z3 = uz - np.float32(w5 & _LO16), uz - np.float32(w5 >> _SH16)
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
    segment: one segment's grids stay in cache across the chunk's particles (CPU time per
    evaluation 4-23 % lower than particle by particle in 3 of 4 measurements on the benchmark
    body, 14 % higher in one: the machine is shared)."""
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

    Built once per take from the template sample in the rest pose: ``tpl_points`` (M1, 3) metres,
    ``tpl_labels`` (M1,) in 0..S-1, and optionally ``tpl_dense = (points, labels)``, the dense
    labelled template voxels for the ``min_i`` search. ``spacing`` (metres) is the node spacing of
    the sample grids (see the module docstring) and ``template_margin`` / ``target_margin``
    (metres) how far they reach beyond their segment's points; ``lattice_records``: the 16-byte
    records where the grids allow them (False: the 32-byte fine ones, for comparisons: the same
    D to float rounding). Grids of dense sets use
    ``dense_spacing`` (default: the sets' own voxel lattice spacing when they lie on one, where the
    lookups are exact; else ``spacing``) and ``dense_margin``. Then per frame :meth:`set_target`,
    and ``likelihood(T)`` for any number of particles.

    Attributes: ``n1`` (S,) template sample count per segment, ``n2`` (S,) the target's (after
    :meth:`set_target`), ``template_grids`` / ``target_grids`` (lists of :class:`KnnGrid`, None
    for segments that are never looked up).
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

    def _grids(self, P, L, dense, wanted, margin, spare=None) -> "_GridPack":
        """Per-segment grids of the sample (P, L), or of the dense set when given (``spare``:
        see :class:`_GridPack`)."""
        if dense is None:
            pts, lab, h, m = P, L, self.spacing, margin
        else:
            pts, lab, m = dense[0], dense[1], self.dense_margin
            h = self.dense_spacing or self._dense_h(pts) or self.spacing
        # one gather by label, each segment's set a contiguous view of it (np.take: a walk
        # frame's 69 k hull voxels 0.3 ms against 1.2 for pts[order], the same rows)
        order, cut = label_runs(lab, self.n_segments)
        by_label = np.ascontiguousarray(np.take(pts, order, axis=0), dtype=np.float64)
        return _GridPack([(by_label[cut[s]:cut[s + 1]], h, m) if wanted[s] else None
                          for s in range(self.n_segments)], spare=spare, lattice=self.lattice_records)

    def _dense_h(self, P: np.ndarray) -> float | None:
        """The lattice spacing of a dense set: the template's, when the set lies on a lattice of
        that spacing (hull voxels of the same take), else measured (:func:`_lattice_spacing`)."""
        h = self._h_dense
        if h is not None and len(P):
            P = np.ascontiguousarray(P, dtype=np.float64)
            if _off_lattice(P, P[0].copy(), float(h)) < 1e-4:
                return h
        return _lattice_spacing(P)

    def set_target(self, tgt_points, tgt_labels, tgt_dense=None) -> None:
        """Set the frame's labelled target sample ``tgt_points`` (M2, 3) metres, ``tgt_labels``
        (M2,) and optionally its dense labelled voxels ``tgt_dense = (points, labels)``; builds the
        per-segment target grids (the per-frame cost that the benchmark reports), in the
        previous target's record memory when it is large enough (the previous target's grids are
        then no longer valid)."""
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
        """``(D (N,), Dst (N, S))`` metres for rigid segment transforms ``T`` (N, S, 4, 4)."""
        self._need_target()
        T = np.ascontiguousarray(_check_transforms(T, self.n_segments))
        out = np.empty((len(T), self.n_segments))
        ga, gb = self._ga, self._gb
        _dst_kernel(T, *self._p1, *self._p2,
                    ga.flat, ga.words, ga.offset, ga.shape, ga.origin, ga.spacing,
                    gb.flat, gb.words, gb.offset, gb.shape, gb.origin, gb.spacing, self.c1, self.c2,
                    max(1, min(len(T), numba.get_num_threads())), out)
        return out.mean(axis=1), out

    def numpy_twin(self, T) -> tuple[np.ndarray, np.ndarray]:
        """The kernel's arithmetic in plain float64 numpy (:meth:`KnnGrid.query`), for tests."""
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
        """:func:`reference_distances` on this object's template and target (same options)."""
        self._need_target()
        return reference_distances(T, self.tpl_points, self.tpl_labels, self.tgt_points, self.tgt_labels,
                                   self.c1, self.c2, tpl_dense=self.tpl_dense, tgt_dense=self.tgt_dense,
                                   n_segments=self.n_segments)

    @property
    def grid_bytes(self) -> int:
        """Memory (bytes) of the template and target candidate grids."""
        return self._gb.nbytes + (0 if self._ga is None else self._ga.nbytes)
