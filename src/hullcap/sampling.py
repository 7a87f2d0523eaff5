"""Octree sampling of a labelled voxel set (paper section 3).

The occupied voxels' bounding box is enlarged to a cube of side ``2^L`` voxels and split
recursively into eight; a cell whose occupied fraction exceeds ``fill`` (75 %) stops splitting
and becomes a leaf. Each leaf then contributes its share (``rate`` × its voxel count) of samples,
chosen at random inside it, so samples are spread evenly through the volume, not clustered where
the hull is thick. Sampling is done per segment, so every non-empty segment gets samples in
proportion to its volume and at least ``min_per_segment``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .labelling import label_order


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """Bits of v (uint64, < 2^21) moved to every third position (bit b → bit 3b)."""
    v = v & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


def _morton(ijk: np.ndarray) -> np.ndarray:
    """Morton (z-order) code (N,) int64 of voxel indices relative to their minimum (below 2^21):
    bit b of axis a goes to bit 3b + a, so ``code >> 3L`` is the voxel's octree cell at level L."""
    ijk = np.asarray(ijk, np.int64)
    rel = (ijk - ijk.min(axis=0)).astype(np.uint64)
    code = _spread_bits(rel[:, 0]) | (_spread_bits(rel[:, 1]) << np.uint64(1)) | (_spread_bits(rel[:, 2]) << np.uint64(2))
    return code.astype(np.int64)


#: :func:`_spread_bits` of one value, compiled (the same code: numba runs it on scalars).
_spread_bits_1 = njit(inline="always")(_spread_bits)


@njit(cache=True)
def _morton_runs(ijk, idx, bounds, code, levels):
    """code[q] = :func:`_morton` of voxel ``ijk[idx[q]]`` relative to the minimum of its run
    ``bounds[r, 0] <= q < bounds[r, 1]`` (the voxels of one segment), and levels[r] =
    :func:`_levels` of the run, in one pass per run."""
    for r in range(bounds.shape[0]):
        a, b = bounds[r, 0], bounds[r, 1]
        levels[r] = 0
        if a == b:
            continue
        lo0 = lo1 = lo2 = np.int64(2**62)
        hi0 = hi1 = hi2 = -np.int64(2**62)
        for q in range(a, b):
            p = idx[q]
            lo0, hi0 = min(lo0, ijk[p, 0]), max(hi0, ijk[p, 0])
            lo1, hi1 = min(lo1, ijk[p, 1]), max(hi1, ijk[p, 1])
            lo2, hi2 = min(lo2, ijk[p, 2]), max(hi2, ijk[p, 2])
        side = max(hi0 - lo0, hi1 - lo1, hi2 - lo2) + 1
        while (np.int64(1) << levels[r]) < side:
            levels[r] += 1
        for q in range(a, b):
            p = idx[q]
            c = (_spread_bits_1(np.uint64(ijk[p, 0] - lo0))
                 | (_spread_bits_1(np.uint64(ijk[p, 1] - lo1)) << np.uint64(1))
                 | (_spread_bits_1(np.uint64(ijk[p, 2] - lo2)) << np.uint64(2)))
            code[q] = np.int64(c)


def leaves_reference(code: np.ndarray, levels: int, fill: float) -> np.ndarray:
    """Leaf id (N,) of voxels sorted by Morton code ``code`` (N,): the cells of level L are the
    runs of equal ``code >> 3L``, and a cell inside a leaf of a coarser level is wholly inside it,
    so each level only looks at the first voxel of each run. Leaves are numbered coarse to fine.
    Plain numpy: the reference of the numba :func:`_leaves_kernel` the sampler uses."""
    n = len(code)
    leaf = np.full(n, -1, np.int64)
    next_id = 0
    for level in range(levels, -1, -1):
        key = code >> (3 * level)
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
        counts = np.diff(np.r_[starts, n])
        new = leaf[starts] < 0
        if level > 0:
            new &= counts >= fill * (8.0 ** level)
        if not new.any():
            continue
        ids = np.full(len(starts), -1, np.int64)
        ids[new] = next_id + np.arange(int(new.sum()))
        next_id += int(new.sum())
        run = np.repeat(ids, counts)
        leaf = np.where(run >= 0, run, leaf)
        if level > 0 and not (leaf < 0).any():
            break
    return leaf


@njit(cache=True)
def _leaves_kernel(code, levels, fill, leaf):
    """:func:`leaves_reference` in one scan of the sorted codes per level (numba)."""
    n = len(code)
    for q in range(n):
        leaf[q] = -1
    next_id = 0
    for level in range(levels, -1, -1):
        sh = 3 * level
        need = fill * 8.0 ** level
        i = 0
        while i < n:
            key = code[i] >> sh
            j = i + 1
            while j < n and (code[j] >> sh) == key:
                j += 1
            if leaf[i] < 0 and (level == 0 or j - i >= need):
                for q in range(i, j):
                    leaf[q] = next_id
                next_id += 1
            i = j


def _leaves(code_sorted: np.ndarray, levels: int, fill: float) -> np.ndarray:
    leaf = np.empty(len(code_sorted), np.int64)
    _leaves_kernel(np.ascontiguousarray(code_sorted, dtype=np.int64), int(levels), float(fill), leaf)
    return leaf


def _levels(ijk: np.ndarray) -> int:
    side = int((ijk.max(axis=0) - ijk.min(axis=0)).max()) + 1
    return max(0, int(np.ceil(np.log2(side))))


def octree_leaves(ijk: np.ndarray, fill: float = 0.75) -> np.ndarray:
    """Leaf id (N,) int64 of each voxel in the octree decomposition of the voxel set ``ijk`` (N, 3) int.

    The voxels' bounding box (from its minimum corner) is a cube of side ``2^L``; a cell whose
    occupied fraction reaches ``fill`` is a leaf. Leaves are numbered 0..n_leaves-1; voxels of
    one leaf share an id.
    """
    ijk = np.asarray(ijk, dtype=np.int64)
    if len(ijk) == 0:
        return np.zeros(0, np.int64)
    code = _morton(ijk)
    order = np.argsort(code, kind="stable")
    leaf = np.empty(len(ijk), np.int64)
    leaf[order] = _leaves(code[order], _levels(ijk), fill)
    return leaf


def allocate_reference(counts: np.ndarray, total: int) -> np.ndarray:
    """Integer shares of ``total`` proportional to ``counts`` (largest remainder), each ≤ its count.
    Plain numpy: the reference of the numba :func:`_allocate_kernel` the sampler uses."""
    counts = np.asarray(counts, np.int64)
    if total <= 0 or counts.sum() == 0:
        return np.zeros_like(counts)
    exact = counts * (total / counts.sum())
    share = np.minimum(np.floor(exact).astype(np.int64), counts)
    rest = total - int(share.sum())
    if rest > 0:
        order = np.argsort(-(exact - share), kind="stable")
        room = counts[order] - share[order]
        give = order[room > 0][:rest]
        share[give] += 1
    return share


@njit(cache=True)
def _allocate_kernel(counts, total, share):
    """:func:`allocate_reference` (numba; the same integers)."""
    n = len(counts)
    csum = 0
    for i in range(n):
        csum += counts[i]
    for i in range(n):
        share[i] = 0
    if total <= 0 or csum == 0:
        return
    f = total / csum
    exact = np.empty(n)
    given = 0
    for i in range(n):
        exact[i] = counts[i] * f
        share[i] = min(np.int64(np.floor(exact[i])), counts[i])
        given += share[i]
    rest = total - given
    if rest > 0:
        key = np.empty(n)
        for i in range(n):
            key[i] = -(exact[i] - share[i])
        order = np.argsort(key, kind="mergesort")
        for i in order:
            if rest == 0:
                break
            if counts[i] - share[i] > 0:
                share[i] += 1
                rest -= 1


@njit(cache=True)
def _octree_plan(codes, bounds, levels, wants, fill, order, st, cn, kk, nk):
    """Per run r (``bounds[r]``, one segment, Morton codes ``codes``, ``order`` its voxels in
    Morton order as local indices): the leaves that get samples: start in that order, voxel
    count and share (``st``, ``cn``, ``kk``, flattened over runs, ``nk[r]`` of them for run r).
    Returns the number of such leaves."""
    e = 0
    for r in range(bounds.shape[0]):
        a, b = bounds[r, 0], bounds[r, 1]
        n = b - a
        nk[r] = 0
        if n == 0:
            continue
        cs = codes[a:b][order[a:b]]
        leaf = np.empty(n, np.int64)
        _leaves_kernel(cs, levels[r], fill, leaf)
        m = 1
        for q in range(1, n):
            if leaf[q] != leaf[q - 1]:
                m += 1
        starts = np.empty(m, np.int64)
        counts = np.empty(m, np.int64)
        starts[0] = 0
        t = 0
        for q in range(1, n):
            if leaf[q] != leaf[q - 1]:
                t += 1
                starts[t] = q
        for t in range(m):
            counts[t] = (starts[t + 1] if t + 1 < m else n) - starts[t]
        share = np.empty(m, np.int64)
        _allocate_kernel(counts, wants[r], share)
        for t in range(m):
            if share[t] > 0:
                st[e], cn[e], kk[e] = starts[t], counts[t], share[t]
                e += 1
                nk[r] += 1
    return e


@njit(cache=True)
def _octree_pick(by_label, bounds, order, st, cn, kk, nk, phase, out):
    """The picks of :func:`_octree_plan`'s leaves: ``share`` evenly spaced voxels along each
    leaf's Morton run from a random ``phase``; out (indices into the voxel set), returns how many."""
    q = 0
    e = 0
    for r in range(bounds.shape[0]):
        a = bounds[r, 0]
        for _ in range(nk[r]):
            for j in range(kk[e]):
                pos = st[e] + np.int64(np.floor((j + phase[e]) * cn[e] / kk[e]))
                out[q] = by_label[a + order[a + pos]]
                q += 1
            e += 1
    return q


def _argsort_codes(codes: np.ndarray) -> np.ndarray:
    """Stable argsort of non-negative int64 codes by LSD radix passes of 16 bits (numpy sorts
    16-bit keys by radix): the same order as numpy's int64 stable sort, faster
    (docs/design-notes/template.md)."""
    order = np.argsort((codes & 0xFFFF).astype(np.uint16), kind="stable")
    top = int(codes.max(initial=0))
    shift = 16
    while top >> shift:
        digit = ((codes[order] >> shift) & 0xFFFF).astype(np.uint16)
        order = order[np.argsort(digit, kind="stable")]
        shift += 16
    return order


def octree_sample(ijk: np.ndarray, labels: np.ndarray | None, rng: np.random.Generator, *, rate: float = 0.02,
                  fill: float = 0.75, min_per_segment: int = 8, n_segments: int | None = None) -> np.ndarray:
    """Indices (M,) into ``ijk`` of an octree sample of about ``rate`` of the voxels.

    ijk: (N, 3) int voxel indices; labels: (N,) int segment of each voxel (or None: one segment);
    every segment present gets ``max(min_per_segment, round(rate × its voxels))`` samples (all of
    its voxels if it has fewer). Returns sorted indices. Deterministic for a given ``rng`` state.
    """
    ijk = np.asarray(ijk)
    labels = np.zeros(len(ijk), np.int64) if labels is None else np.asarray(labels, np.int64)
    # one stable sort by label (radix on small ints), then one Morton sort per segment
    by_label = label_order(labels)
    lab_sorted = labels[by_label]
    segs = np.unique(labels) if n_segments is None else np.arange(n_segments)
    bounds = np.stack([np.searchsorted(lab_sorted, segs), np.searchsorted(lab_sorted, segs, side="right")], 1) \
        if len(segs) else np.zeros((0, 2), np.int64)
    # the Morton codes of every segment relative to its own corner, in one numba pass (the
    # numpy bit spreading per segment was most of the sampler's time)
    by_label, bounds = by_label.astype(np.int64), bounds.astype(np.int64)
    codes = np.empty(len(ijk), np.int64)
    levels = np.empty(len(bounds), np.int64)
    _morton_runs(np.ascontiguousarray(ijk, dtype=np.int64), by_label, bounds, codes, levels)
    n_run = bounds[:, 1] - bounds[:, 0]
    wants = np.array([min(int(n), max(min_per_segment, int(round(rate * int(n))))) for n in n_run], np.int64)
    # inside each leaf: voxels in Morton (z-curve) order (leaves are runs of it), a leaf's share
    # is picked evenly spaced along it with a random phase, so the picks are spread through the
    # leaf rather than clumped (stratified sampling); one phase per leaf, drawn in run order
    order = np.empty(len(ijk), np.int64)
    for a, b in bounds:
        order[a:b] = _argsort_codes(codes[a:b])
    st, cn, kk = (np.empty(len(ijk), np.int64) for _ in range(3))
    nk = np.empty(len(bounds), np.int64)
    n_leaves = _octree_plan(codes, bounds, levels, wants, float(fill), order, st, cn, kk, nk)
    phase = rng.random(n_leaves)
    out = np.empty(int(kk[:n_leaves].sum()), np.int64)
    _octree_pick(by_label, bounds, order, st, cn, kk, nk, phase, out)
    return np.sort(out)


def octree_sample_reference(ijk: np.ndarray, labels: np.ndarray | None, rng: np.random.Generator, *,
                            rate: float = 0.02, fill: float = 0.75, min_per_segment: int = 8,
                            n_segments: int | None = None) -> np.ndarray:
    """Plain numpy :func:`octree_sample` (one segment at a time), the reference its numba
    kernels are tested against: the same indices for the same ``rng`` state."""
    ijk = np.asarray(ijk)
    labels = np.zeros(len(ijk), np.int64) if labels is None else np.asarray(labels, np.int64)
    segs = np.unique(labels) if n_segments is None else np.arange(n_segments)
    chosen = []
    for s in segs:
        idx = np.flatnonzero(labels == s)
        if len(idx) == 0:
            continue
        want = min(len(idx), max(min_per_segment, int(round(rate * len(idx)))))
        sub = ijk[idx]
        code = _morton(sub)
        order = np.argsort(code, kind="stable")
        leaf_sorted = leaves_reference(code[order], _levels(sub), fill)
        starts = np.flatnonzero(np.r_[True, leaf_sorted[1:] != leaf_sorted[:-1]])
        counts = np.diff(np.r_[starts, len(idx)])
        share = allocate_reference(counts, want)
        has = share > 0
        st, c, k = starts[has], counts[has], share[has]
        reps = np.repeat(np.arange(len(k)), k)
        j = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)
        phase = rng.random(len(k))
        pos = st[reps] + np.floor((j + phase[reps]) * c[reps] / k[reps]).astype(np.int64)
        chosen.append(idx[order[pos]])
    if not chosen:
        return np.zeros(0, np.int64)
    return np.sort(np.concatenate(chosen))
