"""The "points" rest alignment of :func:`hullcap.retarget.retarget`: a clip standing at the rig's points.

For a clip whose joints stand where the rig's bone heads are (hullcap's own ``motion.bvh`` on the
body: each joint a named point of the skeleton spec) each driven rig bone ``b`` (clip joint
``j``) and the undriven bones it carries are turned at rest onto the clip's rest pose:
``A_b`` best takes the rig's vectors from b's head to the points matching j's children and End
Site onto the clip's (:func:`points_alignment`), and each undriven link ending at a driven bone's
head is then aimed at that bone's clip joint (:func:`aim_links`). The bones' world rotations are
then ``D_j(t) A_b`` (driven) and ``Q_parent A_parent^T A_u`` (undriven), as in
:mod:`hullcap.retarget`: with rigid clip segments the rig's points follow the clip's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .retarget import shortest_rotation
from .rigid import procrustes

__all__ = ["aim_links", "chain_end", "driving_ancestor", "points_alignment"]


def chain_end(rig, b: int, src: np.ndarray) -> np.ndarray:
    """(3,) the tail of the last bone on b's chain of single, undriven children (b's own tail if none)."""
    parents = np.asarray(rig.parents)
    while True:
        kids = np.flatnonzero(parents == b)
        if len(kids) != 1 or src[kids[0]] >= 0:
            return np.asarray(rig.tails[b], dtype=np.float64)
        b = int(kids[0])


def driving_ancestor(parents: np.ndarray, src: np.ndarray, c: int) -> int:
    """The nearest ancestor of rig bone c that a clip joint drives (-1: none)."""
    p = parents[c]
    while p >= 0 and src[p] < 0:
        p = parents[p]
    return int(p)


def points_alignment(motion, rig, src: np.ndarray, p0: np.ndarray, e0: np.ndarray,
                     end_points: Mapping[str, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    """Rest alignments (J, 3, 3) of ``retarget(alignment="points")`` and the bones they align (J,).

    src: (J,) the clip joint driving each rig bone (-1: undriven); p0, e0: (Jc, 3) the clip's
    rest joints and End Sites (metres, z up, NaN where none); end_points: rig bone name -> (3,)
    rest point that an End Site of the joint driving the bone stands for. Pairs for driven bone
    b (clip joint j): each clip child k of j driving a rig bone c whose nearest driven ancestor
    is b (so c's head moves rigidly with b, as k's joint with j): rig ``head_c - head_b`` with
    clip ``p_k - p_j``; j's End Site with ``end_points[b]`` (default: :func:`chain_end`). The
    rotation best taking the rig vectors onto the clip directions at the rig's lengths
    (Procrustes), the shortest rotation for one direction, the parent's with none; then
    :func:`aim_links`.
    """
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    J = len(rig.names)
    A = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    aligned = np.zeros(J, dtype=bool)
    drives = {int(src[c]): c for c in range(J) if src[c] >= 0}
    for b in range(J):
        j = int(src[b])
        if j < 0:
            A[b] = A[parents[b]] if parents[b] >= 0 else np.eye(3)
            continue
        rig_v, clip_v = [], []
        for k in motion.children(j):
            c = drives.get(int(k))
            if c is not None and driving_ancestor(parents, src, c) == b:
                rig_v.append(heads[c] - heads[b])
                clip_v.append(p0[k] - p0[j])
        if motion.end_sites[j] is not None and np.all(np.isfinite(e0[j])):
            end = end_points.get(rig.names[b]) if end_points else None
            rig_v.append((chain_end(rig, b, src) if end is None else np.asarray(end, dtype=np.float64)) - heads[b])
            clip_v.append(e0[j] - p0[j])
        pairs = [(r, c / np.linalg.norm(c) * np.linalg.norm(r)) for r, c in zip(rig_v, clip_v)
                 if np.linalg.norm(r) > 1e-9 and np.linalg.norm(c) > 1e-9]
        if not pairs:
            A[b] = A[parents[b]] if parents[b] >= 0 else np.eye(3)
            continue
        a, c = (np.array(x) for x in zip(*pairs))  # (K, 3) each, clip directions at the rig's lengths
        if np.linalg.matrix_rank(a, tol=1e-6 * float(np.abs(a).max())) < 2:
            A[b] = shortest_rotation(a[0] / np.linalg.norm(a[0]), c[0] / np.linalg.norm(c[0]))
        else:
            A[b] = procrustes(a, c)
        aligned[b] = True
    return aim_links(rig, src, A, p0), aligned


def aim_links(rig, src, A: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Alignments (J, 3, 3) with each undriven bone that ends at a driven bone's head aimed at its clip joint.

    The rig at the clip's rest (heads chained by ``A`` from the root at its clip joint): an
    undriven bone u whose tail is the head of a driven child c turns about its head by the
    shortest rotation onto c's clip joint, so the links between clip joints (LowerBack, Spine1,
    the clavicles) take the clip's rest shape, not only its orientation; bones below u follow.
    """
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    tails = np.asarray(rig.tails, dtype=np.float64)
    A = A.copy()
    H = np.empty_like(heads)  # rest heads of the aligned rig, placed on the clip's rest
    for u in range(len(parents)):
        p = parents[u]
        H[u] = p0[src[u]] if p < 0 else H[p] + A[p] @ (heads[u] - heads[p])
        if src[u] >= 0 or p < 0:
            continue
        A[u] = A[p]
        ends = [c for c in np.flatnonzero(parents == u) if src[c] >= 0 and np.linalg.norm(heads[c] - tails[u]) < 1e-9]
        if ends:
            d_rig = A[u] @ (tails[u] - heads[u])
            d_clip = p0[src[ends[0]]] - H[u]
            if np.linalg.norm(d_rig) > 1e-9 and np.linalg.norm(d_clip) > 1e-9:
                A[u] = shortest_rotation(d_rig / np.linalg.norm(d_rig), d_clip / np.linalg.norm(d_clip)) @ A[u]
    return A
