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


def octree_leaves(ijk: np.ndarray, fill: float = 0.75) -> np.ndarray:
    """Leaf id (N,) int64 of each voxel in the octree decomposition of the voxel set ``ijk`` (N, 3) int.

    Leaves are numbered 0..n_leaves-1; voxels of one leaf share an id.
    """
    ijk = np.asarray(ijk, dtype=np.int64)
    n = len(ijk)
    if n == 0:
        return np.zeros(0, np.int64)
    rel = ijk - ijk.min(axis=0)
    side = int(rel.max()) + 1
    levels = max(0, int(np.ceil(np.log2(side))))
    leaf = np.full(n, -1, np.int64)
    next_id = 0
    for level in range(levels, -1, -1):
        todo = np.nonzero(leaf < 0)[0]
        if len(todo) == 0:
            break
        cell = rel[todo] >> level
        key = (cell[:, 0] << 42) | (cell[:, 1] << 21) | cell[:, 2]
        uniq, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
        full = counts >= fill * (8.0 ** level) if level > 0 else np.ones(len(uniq), bool)
        if not np.any(full):
            continue
        ids = np.full(len(uniq), -1, np.int64)
        ids[full] = next_id + np.arange(int(full.sum()))
        next_id += int(full.sum())
        leaf[todo] = ids[inv]
    return leaf


def _morton(ijk: np.ndarray) -> np.ndarray:
    """Morton (z-order) code (N,) int64 of non-negative voxel indices below 2^21."""
    rel = (np.asarray(ijk, np.int64) - np.asarray(ijk, np.int64).min(axis=0)).astype(np.uint64)
    code = np.zeros(len(rel), np.uint64)
    for b in range(21):
        for a in range(3):
            code |= ((rel[:, a] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + a)
    return code.astype(np.int64)


def _allocate(counts: np.ndarray, total: int) -> np.ndarray:
    """Integer shares of ``total`` proportional to ``counts`` (largest remainder), each ≤ its count."""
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


def octree_sample(ijk: np.ndarray, labels: np.ndarray | None, rng: np.random.Generator, *, rate: float = 0.02,
                  fill: float = 0.75, min_per_segment: int = 8, n_segments: int | None = None) -> np.ndarray:
    """Indices (M,) into ``ijk`` of an octree sample of about ``rate`` of the voxels.

    ijk: (N, 3) int voxel indices; labels: (N,) int segment of each voxel (or None: one segment);
    every segment present gets ``max(min_per_segment, round(rate × its voxels))`` samples (all of
    its voxels if it has fewer). Returns sorted indices. Deterministic for a given ``rng`` state.
    """
    ijk = np.asarray(ijk)
    labels = np.zeros(len(ijk), np.int64) if labels is None else np.asarray(labels, np.int64)
    chosen = []
    segs = np.unique(labels) if n_segments is None else np.arange(n_segments)
    for s in segs:
        idx = np.nonzero(labels == s)[0]
        if len(idx) == 0:
            continue
        want = min(len(idx), max(min_per_segment, int(round(rate * len(idx)))))
        leaf = octree_leaves(ijk[idx], fill)
        # inside each leaf: voxels in Morton (z-curve) order, `share` picks evenly spaced along it with a
        # random phase, so the picks are spread through the leaf rather than clumped (stratified sampling)
        order = np.lexsort((_morton(ijk[idx]), leaf))
        leaf_sorted = leaf[order]
        starts = np.flatnonzero(np.r_[True, leaf_sorted[1:] != leaf_sorted[:-1]])
        counts = np.diff(np.r_[starts, len(idx)])
        share = _allocate(counts, want)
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
