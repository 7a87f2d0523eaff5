"""15-part segmentation of the template mesh from its skeleton (paper section 2.1).

Inputs everywhere: ``vertices (V, 3) float64`` m, ``faces (F, 3) int``, the 20 named points of
the skeleton spec ``points (20, 3)`` m in the spec's ``points`` order (pelvis, 14 joints, 5
ends), and the spec (the packaged ``data/skeleton.json`` by default). Labels are ``(V,) int64``
indices into the spec's ``segments`` list.

Geometry taken from the spec: every segment has a proximal joint (``joint``); its bone runs to
its *distal point*: the ``end`` point for leaves (head, hands, feet), the joint of its only
child, or for a segment with several children (the two torso segments) the joint of the child
that is not one of a left/right pair (lower torso -> waist, upper torso -> neck). The *cutting
plane* of a segment passes through its proximal joint; the *near side* is the bone's side.

:func:`segment_template` follows the paper (as docs/PAPER-NOTES read it):

1. start points: the vertex nearest each leaf end (head top, hand ends, toe ends);
2. for a segment, heat-method geodesic distance ``d`` from its sources (one potpourri3d solver
   for all); vertices that are not yet labelled and lie on the far side of the cutting plane
   are "not this segment"; with ``k`` the smallest ``d`` among them, the unlabelled vertices
   with ``d < k`` (the connected part touching the sources) get the label;
3. the unlabelled vertices adjacent to the new segment (the boundary ring, the paper's
   "virtual point" next to all vertices at distance ``k``) are the sources of the next segment
   up the chain: hand -> forearm -> upper arm, foot -> shank -> thigh;
4. the trunk: the head is a leaf (step 2 from the head top with the neck plane); what is left
   is split by the waist plane into upper and lower torso.

Where the paper is vague or, measured against the MakeHuman rig's own labels, wrong, this
implementation chooses:

- *plane orientation* (``plane_blend``, default 0.5): the normal is the mean of the bone
  direction and the incoming direction (parent joint -> this joint), i.e. about the bisector
  of the two bones. The paper's normal along the bone (``plane_blend=0``) is vertical at the
  ankle (the bone runs to the toes), which hands the heel to the shank, and at the shoulders
  of an A-pose it puts the armpit and the flank on the arm's side.
- *settling on the plane* (``grow``, default 1.5): the geodesic ball ``d < k`` touches the
  plane at one point and stays short of it elsewhere (the head stops at the back of the neck
  while the chin and throat are still above the neck plane). After it, the segment also takes
  the unlabelled near-side vertices connected to it with ``d < grow * k``; the geodesic cap
  keeps a plane that cuts the surface twice from leaking. ``grow=1`` is the paper's rule.
- *limb roots* (upper arms, thighs): the far side also includes the other body half (beyond
  the mid-sagittal plane through the pelvis), so a thigh's band cannot run across the crotch
  into the other thigh when the legs are close together.
- *clean-up*: each label keeps only its largest connected piece; stray pieces and vertices no
  step labelled take the label of the nearest labelled vertex along mesh edges (multi-source
  Dijkstra), which keeps every segment connected;
- *empty segments* (k = 0, e.g. a joint point outside the surface): the segment takes the
  vertices that :func:`segment_by_planes` gives it, so every segment is non-empty.

Measured on the MakeHuman body voxelized at 1 cm (tests/test_segment.py), surface area with the
rig's label: about 0.945 with the defaults, 0.89 with the paper's literal rule
(``plane_blend=0, grow=1``), 0.935 for the planes baseline.

:func:`segment_by_planes` is the plain baseline: each vertex goes to the nearest bone among the
segments whose slab (between its cutting plane and its children's) contains it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import HullcapError
from ..skeleton_spec import load_spec
from .surface import edge_graph

__all__ = ["segment_template", "segment_by_planes", "SegmentGeometry", "segment_geometry"]


class SegmentGeometry:
    """Bones and cutting planes of the 15 segments for one set of skeleton points.

    Attributes (S = number of segments): ``names`` list[str]; ``parent`` (S,) int (-1 root);
    ``children`` list of lists; ``proximal`` (S, 3) joint positions m; ``distal`` (S, 3);
    ``normal`` (S, 3) unit cutting-plane normals (pointing to the near side); ``lateral``
    (S,) int: -1/+1 for the left/right members of mirrored pairs, 0 otherwise; ``side_axis``
    (3,) unit vector from the left to the right half; ``mid_point`` (3,) a point on the
    mid-sagittal plane; ``leaf_end`` (S, 3) end points of leaves (NaN elsewhere).
    """

    def __init__(self, spec: dict, points: np.ndarray, plane_blend: float = 0.5):
        segs = spec["segments"]
        names = [s["name"] for s in segs]
        pnames = list(spec["points"])
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape != (len(pnames), 3):
            raise HullcapError(f"skeleton points must have shape ({len(pnames)}, 3), "
                               f"got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise HullcapError("skeleton points contain non-finite values")
        P = {n: pts[i] for i, n in enumerate(pnames)}
        idx = {n: i for i, n in enumerate(names)}
        S = len(segs)
        self.names = names
        self.parent = np.array([idx[s["parent"]] if s["parent"] else -1 for s in segs])
        self.children = [[j for j in range(S) if self.parent[j] == i] for i in range(S)]
        self.lateral = np.zeros(S, dtype=np.int64)
        for i, n in enumerate(names):
            if n.startswith("left_") and "right_" + n[5:] in idx:
                self.lateral[i] = -1
            elif n.startswith("right_") and "left_" + n[6:] in idx:
                self.lateral[i] = 1
        self.proximal = np.array([P[s["joint"]] for s in segs])
        self.leaf_end = np.full((S, 3), np.nan)
        distal = np.zeros((S, 3))
        for i, s in enumerate(segs):
            ch = self.children[i]
            if "end" in s:
                distal[i] = P[s["end"]]
                self.leaf_end[i] = P[s["end"]]
            elif len(ch) == 1:
                distal[i] = self.proximal[ch[0]]
            elif ch:
                central = [c for c in ch if self.lateral[c] == 0]
                pick = central if central else ch
                far = max(pick, key=lambda c: np.linalg.norm(self.proximal[c] - self.proximal[i]))
                distal[i] = self.proximal[far]
            else:
                raise HullcapError(f"segment {s['name']!r} has neither children nor an end point")
        self.distal = distal
        bone = distal - self.proximal
        blen = np.linalg.norm(bone, axis=1)
        if np.any(blen < 1e-6):
            bad = [names[i] for i in np.flatnonzero(blen < 1e-6)]
            raise HullcapError(f"zero-length bones for segments {bad}")
        self.bone_length = blen
        axis = bone / blen[:, None]

        # Left-to-right axis from the mirrored joints (shoulders, hips, ...).
        side = np.zeros(3)
        for i in np.flatnonzero(self.lateral == 1):
            j = idx["left_" + names[i][6:]]
            side += self.proximal[i] - self.proximal[j]
        if np.linalg.norm(side) < 1e-9:
            side = np.array([1.0, 0.0, 0.0])
        self.side_axis = side / np.linalg.norm(side)
        root = int(np.flatnonzero(self.parent < 0)[0])
        self.root = root
        self.mid_point = self.proximal[root].copy()

        # Cutting planes: normal between the incoming direction (parent joint -> this joint)
        # and the bone, weighted by plane_blend (0: along the bone, 1: along the incoming).
        normal = axis.copy()
        for i in range(S):
            p = self.parent[i]
            if plane_blend > 0 and p >= 0:
                inc = self.proximal[i] - self.proximal[p]
                if np.linalg.norm(inc) > 1e-9:
                    n = (1.0 - plane_blend) * axis[i] + plane_blend * inc / np.linalg.norm(inc)
                    if np.linalg.norm(n) > 1e-9:
                        normal[i] = n / np.linalg.norm(n)
        self.normal = normal
        self.axis = axis

    def near_side(self, vertices: np.ndarray, s: int) -> np.ndarray:
        """(V,) signed distance (m) of each vertex to segment ``s``'s plane; >= 0 near side."""
        return (vertices - self.proximal[s]) @ self.normal[s]

    def wrong_half(self, vertices: np.ndarray, s: int) -> np.ndarray:
        """(V,) bool: vertex lies in the other body half than limb-root segment ``s``.

        Only limb roots (a lateral segment with a central parent: upper arms, thighs) use the
        mid-sagittal plane; a hand may well cross the midline.
        """
        p = self.parent[s]
        if self.lateral[s] == 0 or p < 0 or self.lateral[p] != 0:
            return np.zeros(len(vertices), dtype=bool)
        return ((vertices - self.mid_point) @ self.side_axis) * self.lateral[s] < 0

    def bone_distance(self, vertices: np.ndarray) -> np.ndarray:
        """(V, S) Euclidean distance (m) from each vertex to each bone segment."""
        a, b = self.proximal, self.distal
        ab = b - a
        t = np.einsum("vsk,sk->vs", vertices[:, None, :] - a[None], ab) / np.sum(ab * ab, 1)
        t = np.clip(t, 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        return np.linalg.norm(vertices[:, None, :] - closest, axis=2)


def segment_geometry(points: np.ndarray, spec: dict | None = None, **kw) -> SegmentGeometry:
    """:class:`SegmentGeometry` for ``points (20, 3)`` and ``spec`` (default packaged)."""
    return SegmentGeometry(spec if spec is not None else load_spec(), points, **kw)


def _check_mesh(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise HullcapError(f"template vertices must be (V>=4, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise HullcapError(f"template faces must be (F, 3) indices into the vertices, got {f.shape}")
    return v, f


def segment_by_planes(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                      spec: dict | None = None, *, connect: bool = True,
                      plane_blend: float = 0.5) -> np.ndarray:
    """Baseline labels ``(V,)``: nearest bone among the segments whose slab holds the vertex.

    A vertex is admissible for segment ``s`` when it is on the near side of ``s``'s cutting plane
    and on the far side of every child's plane; it goes to the admissible segment with the
    nearest bone (to the nearest bone of all when none is admissible). With ``connect`` the
    same clean-up as :func:`segment_template` makes each segment one connected piece.
    """
    v, f = _check_mesh(vertices, faces)
    geo = segment_geometry(points, spec, plane_blend=plane_blend)
    S = len(geo.names)
    dist = geo.bone_distance(v)
    side = np.stack([geo.near_side(v, s) for s in range(S)], axis=1)  # (V, S)
    ok = side >= 0
    for s in range(S):
        for c in geo.children[s]:
            ok[:, s] &= side[:, c] < 0
        ok[:, s] &= ~geo.wrong_half(v, s)
    masked = np.where(ok, dist, np.inf)
    lab = np.argmin(masked, axis=1)
    none = ~ok.any(axis=1)
    lab[none] = np.argmin(dist[none], axis=1)
    if connect:
        lab = _clean_labels(edge_graph(v, f), lab, S)
    return lab.astype(np.int64)


def _components_within(graph: sp.csr_matrix, mask: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components of the subgraph induced by ``mask``: (count, label or -1)."""
    idx = np.flatnonzero(mask)
    out = np.full(graph.shape[0], -1, dtype=np.int64)
    if len(idx) == 0:
        return 0, out
    n, lab = connected_components(graph[idx][:, idx], directed=False)
    out[idx] = lab
    return n, out


def _fill_from_labelled(graph: sp.csr_matrix, lab: np.ndarray) -> np.ndarray:
    """Give each vertex with ``lab < 0`` the label of the nearest labelled vertex (edge paths)."""
    src = np.flatnonzero(lab >= 0)
    todo = lab < 0
    if not todo.any() or len(src) == 0:
        return lab
    _, _, sources = dijkstra(graph, directed=False, indices=src, min_only=True,
                             return_predecessors=True)
    out = lab.copy()
    reach = todo & (sources >= 0)
    out[reach] = lab[sources[reach]]
    return out


def _clean_labels(graph: sp.csr_matrix, lab: np.ndarray, S: int, rounds: int = 4) -> np.ndarray:
    """Keep each label's largest connected piece; refill the rest from labelled neighbours."""
    lab = lab.copy()
    for _ in range(rounds):
        lab = _fill_from_labelled(graph, lab)
        changed = False
        for s in range(S):
            n, comp = _components_within(graph, lab == s)
            if n > 1:
                sizes = np.bincount(comp[comp >= 0], minlength=n)
                stray = (comp >= 0) & (comp != int(np.argmax(sizes)))
                lab[stray] = -1
                changed = True
        if not changed:
            break
    return _fill_from_labelled(graph, lab)


def segment_template(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                     spec: dict | None = None, *, plane_blend: float = 0.5,
                     grow: float = 1.5, solver=None, return_info: bool = False):
    """Labels ``(V,) int64`` of the 15 segments (spec order) by geodesics and cutting planes.

    vertices ``(V, 3)`` m and faces ``(F, 3)`` of a closed template mesh; points ``(20, 3)`` m
    the spec's named points (joints and ends) for this mesh's pose. ``solver`` may pass a
    prebuilt ``potpourri3d.MeshHeatMethodDistanceSolver`` for these vertices and faces.
    With ``return_info`` also returns a dict with per-segment ``k`` (the geodesic bound, m) and
    the names of segments that needed the planes fallback. See the module docstring for the
    algorithm and the choices made where the paper is vague.
    """
    import potpourri3d as pp3d

    v, f = _check_mesh(vertices, faces)
    spec = spec if spec is not None else load_spec()
    geo = SegmentGeometry(spec, points, plane_blend=plane_blend)
    S = len(geo.names)
    graph = edge_graph(v, f)
    if solver is None:
        solver = pp3d.MeshHeatMethodDistanceSolver(v, f.astype(np.int64))
    lab = np.full(len(v), -1, dtype=np.int64)
    kvals = {}
    rings: dict[int, np.ndarray] = {}
    fallback: list[str] = []

    # Processing order: leaves, then each parent once all its children are done, except the
    # trunk (central segments with several children), which the waist plane splits at the end.
    trunk = [s for s in range(S) if geo.lateral[s] == 0 and len(geo.children[s]) > 1]
    order: list[int] = []
    pending = [s for s in range(S) if s not in trunk]
    while pending:
        ready = [s for s in pending
                 if all(c in order or c in trunk for c in geo.children[s])]
        if not ready:
            raise HullcapError("skeleton spec has a cycle or an unreachable segment")
        order += ready
        pending = [s for s in pending if s not in ready]

    for s in order:
        free = lab < 0
        side = geo.near_side(v, s)
        if geo.children[s]:
            src = np.concatenate([rings.get(c, np.zeros(0, np.int64)) for c in geo.children[s]])
            src = np.unique(src[free[src]])
        else:
            end = geo.leaf_end[s]
            cand = np.flatnonzero(free & (side >= 0))
            if len(cand) == 0:
                cand = np.flatnonzero(free)
            src = cand[[int(np.argmin(np.linalg.norm(v[cand] - end, axis=1)))]]
        if len(src) == 0:
            kvals[geo.names[s]] = 0.0
            continue
        d = solver.compute_distance_multisource(src.tolist()) if len(src) > 1 \
            else solver.compute_distance(int(src[0]))
        d = np.asarray(d, dtype=np.float64)
        notme = free & ((side < 0) | geo.wrong_half(v, s))
        notme[src] = False
        k = float(d[notme].min()) if notme.any() else np.inf
        kvals[geo.names[s]] = k
        cand = free & (d < k)
        cand[src] = True
        # Only the part connected to the sources belongs to this segment.
        n, comp = _components_within(graph, cand)
        keep = np.isin(comp, np.unique(comp[src]))
        keep &= cand
        if grow > 1.0 and np.isfinite(k):
            # Let the boundary settle on the cutting plane: extend over free near-side vertices
            # connected to the band, up to grow * k from the sources.
            ext = keep | (free & (side >= 0) & ~geo.wrong_half(v, s) & (d < grow * k))
            n, comp = _components_within(graph, ext)
            keep = ext & np.isin(comp, np.unique(comp[src]))
        lab[keep] = s
        # Boundary ring: free vertices adjacent to the new segment.
        nb = graph[np.flatnonzero(keep)].indices
        ring = np.unique(nb)
        rings[s] = ring[lab[ring] < 0]

    # Trunk: split what is left by the cutting planes of the trunk segments (children first).
    free = lab < 0
    trunk_order = sorted(trunk, key=lambda s: -_depth(geo.parent, s))
    for s in trunk_order:
        if s == geo.root:
            lab[free & (lab < 0)] = s
        else:
            sel = free & (lab < 0) & (geo.near_side(v, s) >= 0)
            lab[sel] = s
    lab = _clean_labels(graph, lab, S)

    # Every segment non-empty: borrow the baseline's region for the missing ones.
    counts = np.bincount(lab, minlength=S)
    if np.any(counts == 0):
        base = segment_by_planes(v, f, points, spec, connect=False,
                                 plane_blend=plane_blend)
        for s in np.flatnonzero(counts == 0):
            fallback.append(geo.names[s])
            lab[base == s] = s
        lab = _clean_labels(graph, lab, S)
    if np.any(np.bincount(lab, minlength=S) == 0):
        missing = [geo.names[s] for s in np.flatnonzero(np.bincount(lab, minlength=S) == 0)]
        raise HullcapError(f"segmentation left segments empty: {missing}; check the skeleton "
                           "points against the template")
    if return_info:
        return lab, {"k": kvals, "fallback": fallback}
    return lab


def _depth(parent: np.ndarray, s: int) -> int:
    d = 0
    while parent[s] >= 0:
        s = int(parent[s])
        d += 1
    return d
