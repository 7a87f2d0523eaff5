"""The "points" rest alignment of :func:`hullcap.retarget.retarget`: a clip standing at the rig's points.

For a clip whose joints stand where the rig's bone heads are (hullcap's own ``motion.bvh`` on the
body: each joint a named point of the skeleton spec) each driven rig bone ``b`` (clip joint
``j``) and the undriven bones it carries are turned at rest onto the clip's rest pose:
first the undriven bone carrying each of those points is bent about its head so the point is
as far from b's head as the clip's is from j (:func:`bend_links`: the clip's segments are rigid
at the shape of the skeleton's rest, which may bend where the rig's rest is straight); then
``A_b`` best takes the rig's vectors from b's head to the points matching j's children and End
Site onto the clip's (:func:`points_alignment`), and each undriven link ending at a driven bone's
head is aimed at that bone's clip joint (:func:`aim_links`). The bones' world rotations are
then ``D_j(t) A_b`` (driven) and ``Q_parent A_parent^T A_u`` (undriven), as in
:mod:`hullcap.retarget`: with rigid clip segments the rig's points follow the clip's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import MotionError
from .retarget import shortest_rotation
from .rigid import procrustes

__all__ = ["aim_links", "bend_links", "chain_end", "driving_ancestor", "points_alignment", "point_pairs"]


def chain_end(rig, b: int, src: np.ndarray) -> int:
    """The last bone on rig bone b's chain of single, undriven children (b itself if none)."""
    parents = np.asarray(rig.parents)
    while True:
        kids = np.flatnonzero(parents == b)
        if len(kids) != 1 or src[kids[0]] >= 0:
            return int(b)
        b = int(kids[0])


def driving_ancestor(parents: np.ndarray, src: np.ndarray, c: int) -> int:
    """The nearest ancestor of rig bone c that a clip joint drives (-1: none)."""
    p = parents[c]
    while p >= 0 and src[p] < 0:
        p = parents[p]
    return int(p)


def point_pairs(motion, rig, src: np.ndarray, p0: np.ndarray, e0: np.ndarray,
                end_points: Mapping[str, tuple[str, np.ndarray]] | None) -> dict[int, list[tuple]]:
    """{driven rig bone b: [(rig rest point (3,), carrying bone, clip vector (3,))]}.

    src: (J,) the clip joint driving each rig bone (-1: undriven); p0, e0: (Jc, 3) the clip's rest
    joints and End Sites (metres, z up, NaN where none); end_points: rig bone name -> (carrying
    rig bone name, (3,) rest point) that an End Site of the joint driving the bone stands for.
    Pairs of b (clip joint j): each clip child k of j driving a rig bone c whose nearest driven
    ancestor is b (c's head moves rigidly with b's group, as k's joint with j): ``head_c`` carried
    by c's parent, with ``p_k - p_j``; j's End Site: ``end_points[b]`` (default: the tail of
    :func:`chain_end`'s bone), with ``e_j - p_j``.
    """
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    drives = {int(src[c]): c for c in range(len(parents)) if src[c] >= 0}
    out: dict[int, list[tuple]] = {}
    for b in np.flatnonzero(src >= 0):
        j = int(src[b])
        pairs = []
        for k in motion.children(j):
            c = drives.get(int(k))
            if c is not None and driving_ancestor(parents, src, c) == b:
                pairs.append((heads[c], int(parents[c]), p0[k] - p0[j]))
        if motion.end_sites[j] is not None and np.all(np.isfinite(e0[j])):
            if end_points and rig.names[b] in end_points:
                carrier, point = end_points[rig.names[b]]
                if carrier not in rig.names:
                    raise MotionError(f"end_points: {rig.names[b]!r}'s point is carried by {carrier!r}, not a rig bone")
                pairs.append((np.asarray(point, dtype=np.float64), rig.names.index(carrier), e0[j] - p0[j]))
            else:
                last = chain_end(rig, b, src)
                pairs.append((np.asarray(rig.tails[last], dtype=np.float64), last, e0[j] - p0[j]))
        out[int(b)] = pairs
    return out


def bend_links(rig, src: np.ndarray, pairs: dict[int, list[tuple]]) -> tuple[np.ndarray, dict[int, list[tuple]]]:
    """Rest bends (J, 3, 3) of undriven carrying bones, world rotations about their heads, and the pairs bent.

    Bones in order (parents first), each group's rest positions chained through the bends so far:
    a bone u carrying b's point X (u undriven, not b) turns about its head H in the plane of
    (b's head A, H, X) so that ``|X - A|`` is the clip's length (law of cosines with
    ``a = |H - A|``, ``r = |X - H|``; clamped to what the two links reach). Returns each bone's
    accumulated rest bend ``B_u`` (identity for driven bones and their unbent groups) and the
    pairs with their rig points moved by the bends.
    """
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    J = len(parents)
    B = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    H = heads.copy()  # bent rest heads (each group relative to its driven bone's head)
    carried = {(u, b): (x, c) for b, prs in pairs.items() for x, u, c in prs if u != b}
    for u in range(J):
        p = parents[u]
        if p >= 0:
            H[u] = H[p] + B[p] @ (heads[u] - heads[p])
        if src[u] >= 0:
            continue
        B[u] = B[p] if p >= 0 else np.eye(3)
        for (cu, b), (x, c) in carried.items():
            if cu != u:
                continue
            A, X = H[b], H[u] + B[u] @ (x - heads[u])
            a, r, d = np.linalg.norm(A - H[u]), np.linalg.norm(X - H[u]), np.linalg.norm(c)
            n = np.cross(A - H[u], X - H[u])
            if a < 1e-9 or r < 1e-9 or np.linalg.norm(n) < 1e-12:
                continue
            phi = np.arccos(np.clip((a * a + r * r - d * d) / (2 * a * r), -1.0, 1.0))
            phi0 = np.arccos(np.clip(np.dot(A - H[u], X - H[u]) / (a * r), -1.0, 1.0))
            B[u] = Rotation.from_rotvec((phi - phi0) * n / np.linalg.norm(n)).as_matrix() @ B[u]
    bent = {}
    for b, prs in pairs.items():
        bent[b] = [(H[u] + B[u] @ (x - heads[u]) - H[b] + heads[b], u, c) for x, u, c in prs]
    return B, bent


def points_alignment(motion, rig, src: np.ndarray, p0: np.ndarray, e0: np.ndarray,
                     end_points: Mapping[str, tuple[str, np.ndarray]] | None) -> tuple[np.ndarray, np.ndarray]:
    """Rest alignments (J, 3, 3) of ``retarget(alignment="points")`` and the bones they align (J,).

    The pairs of :func:`point_pairs`, bent by :func:`bend_links`; for driven bone b the rotation
    best taking its rig vectors (point - head_b) onto the clip directions at the rig's lengths
    (Procrustes), the shortest rotation for one direction, the parent's with none; then
    :func:`aim_links`, which gives the undriven bones their own (bent, aimed) alignments.
    """
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    J = len(rig.names)
    B, bent = bend_links(rig, src, point_pairs(motion, rig, src, p0, e0, end_points))
    A = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    aligned = np.zeros(J, dtype=bool)
    for b in range(J):
        p = parents[b]
        Ap = A[p] if p >= 0 else np.eye(3)
        if src[b] < 0:  # set by aim_links
            A[b] = Ap
            continue
        prs = [(x - heads[b], c / np.linalg.norm(c) * np.linalg.norm(x - heads[b])) for x, _, c in bent[b]
               if np.linalg.norm(x - heads[b]) > 1e-9 and np.linalg.norm(c) > 1e-9]
        if not prs:
            A[b] = Ap
            continue
        a, c = (np.array(v) for v in zip(*prs))  # (K, 3) each, clip directions at the rig's lengths
        if np.linalg.matrix_rank(a, tol=1e-6 * float(np.abs(a).max())) < 2:
            A[b] = shortest_rotation(a[0] / np.linalg.norm(a[0]), c[0] / np.linalg.norm(c[0]))
        else:
            A[b] = procrustes(a, c)
        aligned[b] = True
    return aim_links(rig, src, A, p0, B), aligned


def aim_links(rig, src, A: np.ndarray, p0: np.ndarray, B: np.ndarray | None = None) -> np.ndarray:
    """Alignments (J, 3, 3) with each undriven bone that ends at a driven bone's head aimed at its clip joint.

    The rig at the clip's rest (heads chained by ``A`` from the root at its clip joint): an
    undriven bone u takes its parent's alignment times its rest bend relative to the parent's
    (``A_p B_p^T B_u``, B of :func:`bend_links`; none given: ``A_p``); one whose tail is the head of a driven child c turns about its head by the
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
        A[u] = A[p] if B is None or np.array_equal(B[u], B[p]) else A[p] @ B[p].T @ B[u]
        ends = [c for c in np.flatnonzero(parents == u) if src[c] >= 0 and np.linalg.norm(heads[c] - tails[u]) < 1e-9]
        if ends:
            d_rig = A[u] @ (tails[u] - heads[u])
            d_clip = p0[src[ends[0]]] - H[u]
            if np.linalg.norm(d_rig) > 1e-9 and np.linalg.norm(d_clip) > 1e-9:
                A[u] = shortest_rotation(d_rig / np.linalg.norm(d_rig), d_clip / np.linalg.norm(d_clip)) @ A[u]
    return A
