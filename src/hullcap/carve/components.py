"""Connected components of an occupancy volume and the removal of small ones (blobs).

Components (26-neighbourhood) are found on runs of voxels along z with a union-find, so the cost
is one pass over the volume plus the runs. The size rule is shared with the dense reference
(:func:`hullcap.carve.reference.carve_reference`, which labels with ``scipy.ndimage``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["remove_small_components", "keep_sizes", "blob_rule_active"]


# =========================================================================== union-find on runs

@njit(cache=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True)
def _runs(vol):
    """Runs of nonzero voxels along k: ``row_start`` (X*Y + 1,) and ``runs`` (R, 2) [k0, k1) per row i*Y + j."""
    X, Y, Z = vol.shape
    n = 0
    for i in range(X):
        for j in range(Y):
            prev = 0
            for k in range(Z):
                v = vol[i, j, k]
                if v and not prev:
                    n += 1
                prev = v
    runs = np.empty((n, 2), np.int64)
    row_start = np.empty(X * Y + 1, np.int64)
    n = 0
    for i in range(X):
        for j in range(Y):
            row_start[i * Y + j] = n
            k = 0
            while k < Z:
                if vol[i, j, k]:
                    k0 = k
                    while k < Z and vol[i, j, k]:
                        k += 1
                    runs[n, 0] = k0
                    runs[n, 1] = k
                    n += 1
                else:
                    k += 1
    row_start[X * Y] = n
    return row_start, runs


@njit(cache=True)
def _label_runs(row_start, runs, X, Y):
    """Connected components (26-neighbourhood) of the runs: (root per run (R,), voxel count per run's root (R,))."""
    R = runs.shape[0]
    parent = np.arange(R)
    for i in range(X):
        for j in range(Y):
            a0 = row_start[i * Y + j]
            a1 = row_start[i * Y + j + 1]
            if a0 == a1:
                continue
            # rows already visited that touch row (i, j): (i-1, j-1..j+1) and (i, j-1)
            for q in range(4):
                if q < 3:
                    ni = i - 1
                    nj = j - 1 + q
                else:
                    ni = i
                    nj = j - 1
                if ni < 0 or nj < 0 or nj >= Y:
                    continue
                b = row_start[ni * Y + nj]
                b1 = row_start[ni * Y + nj + 1]
                a = a0
                while a < a1 and b < b1:
                    # diagonal contact counts: [k0, k1) touches [k0', k1') iff k0' <= k1 and k0 <= k1'
                    if runs[b, 0] <= runs[a, 1] and runs[a, 0] <= runs[b, 1]:
                        ra = _find(parent, a)
                        rb = _find(parent, b)
                        if ra != rb:
                            if ra < rb:
                                parent[rb] = ra
                            else:
                                parent[ra] = rb
                    if runs[a, 1] < runs[b, 1]:
                        a += 1
                    else:
                        b += 1
    size = np.zeros(R, np.int64)
    for r in range(R):
        root = _find(parent, r)
        parent[r] = root
        size[root] += runs[r, 1] - runs[r, 0]
    return parent, size


@njit(cache=True)
def _collect_runs(row_start, runs, keep_run, Y):
    """Indices (N, 3) int64, in C order, of the voxels of the kept runs."""
    n = 0
    for r in range(runs.shape[0]):
        if keep_run[r]:
            n += runs[r, 1] - runs[r, 0]
    out = np.empty((n, 3), np.int64)
    n = 0
    for row in range(row_start.shape[0] - 1):
        i = row // Y
        j = row - i * Y
        for r in range(row_start[row], row_start[row + 1]):
            if keep_run[r]:
                for k in range(runs[r, 0], runs[r, 1]):
                    out[n, 0] = i
                    out[n, 1] = j
                    out[n, 2] = k
                    n += 1
    return out


# =========================================================================== the size rule

def keep_sizes(sizes: np.ndarray, min_component_fraction: float, min_component_voxels: int) -> np.ndarray:
    """Which components survive the size rule.

    Parameters
    ----------
    sizes : ndarray
        (n,) voxel count of each component (0: not a component, e.g. the background label).
    min_component_fraction : float
        A survivor has at least this fraction of the largest component's count.
    min_component_voxels : int
        And at least this many voxels.

    Returns
    -------
    ndarray
        (n,) bool.
    """
    if sizes.size == 0 or sizes.max() == 0:
        return np.zeros(sizes.shape, bool)
    largest = sizes.max()
    return (sizes > 0) & (sizes >= min_component_voxels) & (sizes >= min_component_fraction * largest)


def blob_rule_active(min_component_fraction: float, min_component_voxels: int) -> bool:
    """Whether the size rule can remove anything (else labelling is skipped)."""
    return min_component_fraction > 0 or min_component_voxels > 1


def remove_small_components(vol: np.ndarray, *, min_component_fraction: float = 0.05,
                            min_component_voxels: int = 0, return_labels: bool = False):
    """The occupied voxels of ``vol`` without the small 26-connected components.

    A component survives when it has at least ``min_component_voxels`` voxels and at least
    ``min_component_fraction`` × the largest component's count (:func:`keep_sizes`). Components
    are found on runs of voxels along z (union-find), so the cost is one pass over the volume
    plus the runs.

    Parameters
    ----------
    vol : ndarray
        (X, Y, Z) occupancy, bool or any number type (non-zero: occupied).
    min_component_fraction : float
    min_component_voxels : int
    return_labels : bool
        Also return each kept voxel's component.

    Returns
    -------
    ndarray
        (N, 3) int64 voxel indices in C order; with ``return_labels`` also (N,) int64 component
        ids (any numbers, one per component).
    """
    v = np.ascontiguousarray(vol)
    v = v.view(np.uint8) if v.dtype == np.bool_ else (v != 0).view(np.uint8)
    X, Y, _ = v.shape
    row_start, runs = _runs(v)
    root = None
    if not blob_rule_active(min_component_fraction, min_component_voxels):
        keep = np.ones(len(runs), np.bool_)
    else:
        root, size = _label_runs(row_start, runs, X, Y)
        keep = keep_sizes(size, min_component_fraction, min_component_voxels)[root]
    ijk = _collect_runs(row_start, runs, keep, Y)
    if not return_labels:
        return ijk
    if root is None:
        root = _label_runs(row_start, runs, X, Y)[0]
    # _collect_runs emits the kept runs in order, each run's voxels together
    return ijk, np.repeat(root[keep], (runs[keep, 1] - runs[keep, 0]))
