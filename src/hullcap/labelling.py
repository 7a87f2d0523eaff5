"""Labelling visual-hull voxels with the 15 segments (paper section 2.2).

:func:`label_voxels` gives each voxel the label of the nearest vertex of the (posed, deformed)
template mesh: the paper's rule, with a k-d tree (pykdtree) over the mesh vertices.

:func:`repair_extremities` is the paper's repair against drift: "relabel [hands, feet and the
head] according to the bone length and the volume, locate the bone joints and label the father
segments again", so that a labelling error of frame t (a hand spilling into the forearm because
the deformed surface was off) is not handed on to frame t + 1. As implemented, per leaf segment
``s`` (head, hands, feet) with proximal joint ``J`` (neck, wrist, ankle), end point ``E`` and
parent ``p``:

- the *chain region* is the voxels currently labelled ``s``, ``p`` and (``levels=2``, limbs only)
  the grandparent ``g`` (forearm + upper arm, shank + thigh); nothing outside it changes, so a
  repair never takes voxels from the torso or from another limb;
- inside it every voxel is re-assigned by the skeleton, like
  :func:`hullcap.mesh.segment.segment_by_planes` does for the template: it is admissible for
  ``s`` beyond the cutting plane through ``J`` (the plane of :class:`SegmentGeometry`, normal
  between the two bones), for ``p`` between that plane and ``p``'s own plane, for ``g`` before
  ``p``'s plane, and goes to the admissible segment with the nearest bone;
- *bone length*: a voxel beyond ``J``'s plane is only taken by ``s`` within
  ``(1 + length_margin) * |E - J|`` of ``J`` and within ``radius_factor * |E - J|`` of the bone
  (the rest goes to the admissible segment with the next nearest bone), which keeps the head
  plane from taking the shoulders and the hand plane from taking a thigh the hand touches;
- *volume* (optional, ``expected_counts``, e.g. the template's voxel count per segment): the
  joint is *located* by sliding ``J``'s plane along its normal, by at most ``max_shift * |E - J|``,
  until ``s`` holds its expected number of voxels; the parent is then labelled again against the
  moved joint.

A voxel whose nearest admissible bone is further than ``max_bone_distance`` keeps its label.
"""

from __future__ import annotations

import numpy as np

from .errors import HullcapError
from .mesh.planes import BOUNDARY_ADJUST, SegmentGeometry
from .skeleton_spec import load_spec

__all__ = ["label_accuracy", "label_voxels", "repair_extremities"]


def label_order(labels: np.ndarray) -> np.ndarray:
    """(N,) int64 indices that sort ``labels`` (N,) ints ≥ 0 by label, stably (ties keep their
    input order). numpy sorts 16-bit ints by radix, faster than int64 for the same order
    (docs/design-notes/template.md); the tracker sorts every frame's hull by label several times."""
    labels = np.asarray(labels).reshape(-1)
    small = len(labels) == 0 or (labels.min() >= 0 and labels.max() < 2**15)
    return np.argsort(labels.astype(np.int16) if small else labels, kind="stable").astype(np.int64, copy=False)


def label_runs(labels: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """``(order, start)``: :func:`label_order` of ``labels`` (N,) and the (n_labels + 1,) int64
    offsets of each label's run in that order (label s is ``order[start[s]:start[s + 1]]``;
    labels outside 0..n_labels−1 fall outside every run)."""
    order = label_order(labels)
    start = np.searchsorted(np.asarray(labels).reshape(-1)[order], np.arange(n_labels + 1)).astype(np.int64)
    return order, start


def label_voxels(centers: np.ndarray, mesh_vertices: np.ndarray, vertex_labels: np.ndarray,
                 *, return_distance: bool = False):
    """Label of the nearest mesh vertex for each voxel centre.

    centers: ``(N, 3)`` m; mesh_vertices: ``(V, 3)`` m of the posed/deformed template;
    vertex_labels: ``(V,)`` int segment of each vertex. Returns ``(N,) int64`` labels (and the
    ``(N,)`` distances in m with ``return_distance``).
    """
    from pykdtree.kdtree import KDTree

    c = np.ascontiguousarray(np.asarray(centers, dtype=np.float64).reshape(-1, 3))
    v = np.ascontiguousarray(np.asarray(mesh_vertices, dtype=np.float64).reshape(-1, 3))
    lab = np.asarray(vertex_labels).reshape(-1)
    if len(v) == 0:
        raise HullcapError("label_voxels: the template mesh has no vertices")
    if len(lab) != len(v):
        raise HullcapError(f"label_voxels: {len(lab)} vertex labels for {len(v)} vertices")
    if len(c) == 0:
        out = np.zeros(0, dtype=np.int64)
        return (out, np.zeros(0)) if return_distance else out
    d, i = KDTree(v).query(c, k=1)
    out = lab[i.astype(np.int64)].astype(np.int64)
    return (out, np.asarray(d, dtype=np.float64)) if return_distance else out


def label_accuracy(labels: np.ndarray, truth: np.ndarray, n_segments: int = 15) -> dict:
    """Fraction of voxels whose label equals ``truth`` overall and per segment (of the truth)."""
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    ok = labels == truth
    per = np.full(n_segments, np.nan)
    for s in range(n_segments):
        m = truth == s
        if m.any():
            per[s] = float(ok[m].mean())
    return {"overall": float(ok.mean()) if len(ok) else float("nan"), "per_segment": per}


def _leaf_chains(geo: SegmentGeometry, levels: int) -> list[list[int]]:
    """[leaf, parent, (grandparent)] per leaf segment; trunk segments end a chain."""
    chains = []
    for s in range(len(geo.names)):
        if geo.children[s] or not np.all(np.isfinite(geo.leaf_end[s])):
            continue
        chain = [s]
        a = s
        while len(chain) < levels + 1 and geo.parent[a] >= 0:
            a = int(geo.parent[a])
            chain.append(a)
            if geo.lateral[a] == 0:  # reached the trunk: relabel against it, go no further
                break
        chains.append(chain)
    return chains


def _point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((x - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)


def repair_extremities(centers: np.ndarray, labels: np.ndarray, points: np.ndarray, *,
                       spec: dict | None = None, expected_counts: np.ndarray | None = None,
                       levels: int = 2, length_margin: float = 0.25, radius_factor: float = 0.6,
                       max_shift: float = 0.3, max_bone_distance: float = 0.15,
                       plane_blend: float = 0.5, return_info: bool = False):
    """Relabel hands, feet and head, then their parents, by the skeleton (see module docstring).

    centers: ``(N, 3)`` m voxel centres; labels: ``(N,)`` int current labels (spec segment
    order); points: ``(20, 3)`` m the skeleton's named points for this frame. expected_counts:
    ``(15,)`` voxels per segment to locate the extremity joints by volume (None: bone length
    only). levels: 1 relabels the extremity against its parent, 2 also the parent against the
    grandparent (limbs). Returns the new ``(N,) int64`` labels, and with ``return_info`` a dict
    ``{"changed": int, "shift": {segment: m}}`` (how far each extremity joint was moved).
    """
    spec = spec if spec is not None else load_spec()
    c = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    lab = np.asarray(labels).astype(np.int64).reshape(-1).copy()
    if len(lab) != len(c):
        raise HullcapError(f"repair_extremities: {len(lab)} labels for {len(c)} voxels")
    if levels not in (1, 2):
        raise HullcapError(f"repair_extremities: levels must be 1 or 2, got {levels}")
    geo = SegmentGeometry(spec, points, plane_blend=plane_blend)
    # the template segmentation's planes (hullcap.mesh.segment.segment_by_bones), so that the
    # repair does not move the ankle boundary it measured back to the joint
    plane_pt, plane_n = geo.cutting_planes(BOUNDARY_ADJUST)
    S = len(geo.names)
    if expected_counts is not None:
        expected_counts = np.asarray(expected_counts, dtype=np.float64).reshape(-1)
        if expected_counts.shape != (S,):
            raise HullcapError(f"repair_extremities: expected_counts must have {S} entries")
    before = lab.copy()
    shifts: dict[str, float] = {}
    for chain in _leaf_chains(geo, levels):
        s = chain[0]
        region = np.flatnonzero(np.isin(lab, chain))
        if len(region) == 0:
            continue
        x = c[region]
        J, E = geo.proximal[s], geo.leaf_end[s]
        L = float(np.linalg.norm(E - J))
        h_s = (x - plane_pt[s]) @ plane_n[s]
        reach = (np.linalg.norm(x - J, axis=1) <= (1.0 + length_margin) * L) & \
                (_point_segment_distance(x, J, E) <= radius_factor * L)
        tau = 0.0
        if expected_counts is not None and expected_counts[s] > 0:
            # Locate the joint by volume: the plane offset that leaves s its expected voxels.
            hs = np.sort(h_s[reach])[::-1]
            n = round(float(expected_counts[s]))
            if len(hs):
                tau = float(hs[min(n, len(hs)) - 1]) if n > 0 else float(hs[0])
            tau = float(np.clip(tau, -max_shift * L, max_shift * L))
        shifts[geo.names[s]] = tau
        Js = plane_pt[s] + tau * plane_n[s]
        # Admissibility per chain member (slabs between consecutive cutting planes).
        dist = np.full((len(region), len(chain)), np.inf)
        dist[:, 0] = np.where((h_s >= tau) & reach, _point_segment_distance(x, Js, E), np.inf)
        upper_ok = h_s < tau  # below the (moved) extremity plane
        for k in range(1, len(chain)):
            a = chain[k]
            pa, da = geo.proximal[a], (Js if k == 1 else geo.proximal[chain[k - 1]])
            if k == len(chain) - 1:
                ok = upper_ok
            else:
                h_a = (x - plane_pt[a]) @ plane_n[a]
                ok = upper_ok & (h_a >= 0)
                upper_ok = upper_ok & (h_a < 0)
            dist[:, k] = np.where(ok, _point_segment_distance(x, pa, da), np.inf)
        best = np.argmin(dist, axis=1)
        dmin = dist[np.arange(len(region)), best]
        take = np.isfinite(dmin) & (dmin <= max_bone_distance)
        lab[region[take]] = np.asarray(chain)[best[take]]
    if return_info:
        return lab, {"changed": int(np.count_nonzero(lab != before)), "shift": shifts}
    return lab
