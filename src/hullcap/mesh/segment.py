"""15-part segmentation of the template mesh from its skeleton (paper section 2.1).

Inputs everywhere: ``vertices (V, 3) float64`` m, ``faces (F, 3) int``, the 20 named points of
the skeleton spec ``points (20, 3)`` m in the spec's ``points`` order (pelvis, 14 joints, 5
ends), and the spec (the packaged ``data/skeleton.json`` by default). Labels are ``(V,) int64``
indices into the spec's ``segments`` list.

Geometry taken from the spec: every segment has a proximal joint (``joint``); its bone runs to
its *distal point*: the ``end`` point for leaves (head, hands, feet), the joint of its only
child, or for a segment with several children (the two torso segments) the joint of the child
that is not one of a left/right pair (lower torso -> waist, upper torso -> neck). The *cutting
plane* of a segment passes through its proximal joint; the *near side* is the bone's side. The
left-to-right axis comes from the limb roots only (shoulders, hips): in a walk the knees and
ankles of the two legs are far apart front to back and would tilt it.

Three methods (their scores against the rig's part labels, and the measurements behind each
choice: docs/design-notes/mesh.md, ``benchmarks/bench_segmentation.py``):

:func:`segment_by_bones` (the template stage's default) labels every vertex with the segment of
lowest cost ``(d_s + w * v_s) / r_s``: ``d_s`` the distance to the segment's bone, ``v_s`` how
far the vertex lies on the wrong side of the segment's cutting planes (its own, and its
children's), ``r_s`` the segment's radius estimated from the mesh. Choices:

- *radius-normalized distance*: a hull merges an arm hanging against the flank or a hand on the
  thigh into one surface, where geodesics shortcut through the contact and a plain nearest bone
  hands the flank to the forearm; in units of each segment's own radius the flank is nearer the
  torso. The radius is the 25th percentile of the bone distance of the mid-bone vertices (bone
  parameter 0.2-0.8) that the hard slabs give the segment: low enough to ignore the hull's
  phantom volume and contacts.
- *soft slabs* (``slab_weight`` w = 5): the rig's part boundaries are not quite the planes. The
  root (lower torso) has no plane of its own: buttocks and crotch lie below the pelvis point.
- *pelvic girdle*: the lower torso's distance is to the pelvis bone or to the segments from the
  pelvis to the hip joints: the hip flanks beside the joints belong to it.
- *no mid-sagittal test*: with :meth:`SegmentGeometry.wrong_half` a thigh crossing the midline
  (crossed legs in a dance) lost half of itself to the other thigh.
- *boundary adjustments* (:data:`BOUNDARY_ADJUST`): the rig's thigh, knee and ankle boundaries
  sit at consistent offsets and tilts from the joints over takes and shapes; the elbow, wrist,
  shoulder and neck show none.
- *clean-up*: a stray piece of a label smaller than ``keep_fraction`` of its largest piece goes
  to the neighbouring label of lowest total cost (one piece per label would drop real pieces
  where legs merged in the hull split a shank's label in two).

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

On hull templates it is weak: where an upper arm or a thigh touches the body in the hull, the
geodesics shortcut through the contact, the band collapses (k close to 0) and the trunk takes
the limb. Where the paper is vague or, measured against the MakeHuman rig's own labels, wrong,
this implementation chooses:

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
  the mid-sagittal plane through the pelvis) along the upper half of the bone, so a thigh's
  band cannot run across the crotch into the other thigh when the legs are close together.
- *clean-up*: each label keeps only its largest connected piece; stray pieces and vertices no
  step labelled take the label of the nearest labelled vertex along mesh edges (multi-source
  Dijkstra), which keeps every segment connected;
- *empty segments* (k = 0, e.g. a joint point outside the surface): the segment takes the
  vertices that :func:`segment_by_planes` gives it, so every segment is non-empty.

:func:`segment_by_planes` is the plain baseline: each vertex goes to the nearest bone among the
segments whose slab (between its cutting plane and its children's; the root has no plane of
its own) contains it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import HullcapError
from ..skeleton_spec import load_spec
from .planes import BOUNDARY_ADJUST, SegmentGeometry
from .topology import edge_graph

__all__ = [
    "bone_costs",
    "segment_by_bones",
    "segment_by_planes",
    "segment_geometry",
    "segment_template",
]


def _point_segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) distance (m) from points ``x (N, 3)`` to the segment ``a``-``b``."""
    ab = b - a
    t = np.clip((x - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(x - (a + t[:, None] * ab), axis=1)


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
    (any side for the root) and on the far side of every child's plane (and, for limb roots, in
    their body half: :meth:`SegmentGeometry.wrong_half`); it goes to the admissible segment with the
    nearest bone (to the nearest bone of all when none is admissible). With ``connect`` the
    same clean-up as :func:`segment_template` makes each segment one connected piece.
    """
    v, f = _check_mesh(vertices, faces)
    geo = segment_geometry(points, spec, plane_blend=plane_blend)
    S = len(geo.names)
    dist = geo.bone_distance(v)
    side = np.stack([geo.near_side(v, s) for s in range(S)], axis=1)  # (V, S)
    ok = side >= 0
    ok[:, geo.root] = True  # the buttocks and the crotch lie below the pelvis point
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


def segment_by_bones(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray,
                     spec: dict | None = None, *, plane_blend: float = 0.5,
                     slab_weight: float = 5.0, radius_quantile: float = 25.0,
                     keep_fraction: float = 0.1, adjust: dict | None = BOUNDARY_ADJUST,
                     return_info: bool = False):
    """Labels ``(V,) int64``: lowest radius-normalized bone distance with soft cutting planes.

    vertices ``(V, 3)`` m and faces ``(F, 3)`` of a closed template mesh (a visual hull's);
    points ``(20, 3)`` m the spec's named points for this mesh's pose. The cost of segment ``s``
    at a vertex is ``(d_s + slab_weight * v_s) / r_s`` (module docstring): ``d_s`` the distance
    to its bone (the lower torso's also to the pelvis-hip segments), ``v_s`` the distance (m)
    by which the vertex lies behind ``s``'s cutting plane or beyond one of its children's
    (planes adjusted by ``adjust``, :data:`BOUNDARY_ADJUST`; None: through the joints),
    ``r_s`` (m) the ``radius_quantile`` percentile of ``d_s`` over the mid-bone vertices the
    hard slabs give ``s``. Pieces of a label smaller than ``keep_fraction`` of its largest piece
    (by area) go to the neighbouring label of lowest total cost; a segment no vertex chose
    takes the vertices where choosing it costs least, so every segment is non-empty. With
    ``return_info`` also returns ``{"radius": {name: m}, "filled": [names]}``.
    """
    from .surface import vertex_areas

    v, f = _check_mesh(vertices, faces)
    if not (slab_weight >= 0 and 0 < radius_quantile <= 100 and keep_fraction >= 0):
        raise HullcapError(f"segment_by_bones: need slab_weight >= 0, 0 < radius_quantile <= 100 "
                           f"and keep_fraction >= 0, got {slab_weight}, {radius_quantile}, "
                           f"{keep_fraction}")
    geo = segment_geometry(points, spec, plane_blend=plane_blend)
    S = len(geo.names)
    cost, radius = _bone_costs(v, geo, adjust, slab_weight, radius_quantile)
    lab = np.argmin(cost, axis=1)
    graph = edge_graph(v, f)
    area = vertex_areas(v, f)
    lab = _absorb_stray_pieces(graph, lab, cost, area, S, keep_fraction)
    lab, filled = _fill_empty(graph, lab, cost, S)
    if np.any(np.bincount(lab, minlength=S) == 0):
        missing = [geo.names[s] for s in np.flatnonzero(np.bincount(lab, minlength=S) == 0)]
        raise HullcapError(f"segmentation left segments empty: {missing}; check the skeleton "
                           "points against the template")
    lab = lab.astype(np.int64)
    if return_info:
        return lab, {"radius": dict(zip(geo.names, radius.round(4).tolist())),
                     "filled": [geo.names[i] for i in filled]}
    return lab


def bone_costs(x: np.ndarray, points: np.ndarray, radius: np.ndarray, spec: dict | None = None, *,
               plane_blend: float = 0.5, slab_weight: float = 5.0,
               adjust: dict | None = BOUNDARY_ADJUST) -> np.ndarray:
    """The costs ``(N, S)`` of :func:`segment_by_bones` at any points ``x (N, 3)`` m (voxel
    centres, say) for skeleton ``points (20, 3)`` m and given segment radii ``radius (S,)`` m
    (those a mesh segmentation measured: its ``return_info`` radii, in spec order)."""
    geo = segment_geometry(points, spec, plane_blend=plane_blend)
    x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
    radius = np.asarray(radius, dtype=np.float64)
    if radius.shape != (len(geo.names),) or not np.all(radius > 0):
        raise HullcapError(f"bone_costs: need {len(geo.names)} positive radii, got {radius.shape}")
    cost, _ = _bone_costs(x, geo, adjust, slab_weight, 25.0, radius=radius)
    return cost


def _bone_costs(v: np.ndarray, geo: SegmentGeometry, adjust: dict | None, slab_weight: float,
                radius_quantile: float, radius: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Costs ``(V, S)`` of :func:`segment_by_bones` and the radii ``(S,)`` m behind them (measured
    on ``v`` unless given)."""
    S = len(geo.names)
    root = geo.root
    dist = geo.bone_distance(v)
    for c in geo.children[root]:
        if geo.lateral[c] != 0:
            dist[:, root] = np.minimum(dist[:, root],
                                       _point_segment_distance(v, geo.proximal[root], geo.proximal[c]))
    plane_pt, plane_n = geo.cutting_planes(adjust)
    side = np.einsum("vsk,sk->vs", v[:, None, :] - plane_pt[None], plane_n)  # (V, S), >= 0 near
    viol = np.zeros_like(dist)
    for s in range(S):
        if s != root:
            viol[:, s] += np.maximum(0.0, -side[:, s])
        for c in geo.children[s]:
            viol[:, s] += np.maximum(0.0, side[:, c])

    if radius is not None:
        return (dist + slab_weight * viol) / radius[None], radius
    # Radii from the hard slabs' nearest-bone labels, on the middle of each bone (the ends mix
    # with the neighbours' surfaces).
    ok = viol <= 0.0
    hard = np.argmin(np.where(ok, dist, np.inf), axis=1)
    none = ~ok.any(axis=1)
    hard[none] = np.argmin(dist[none], axis=1)
    a, b = geo.proximal, geo.distal
    ab = b - a
    tpar = np.einsum("vsk,sk->vs", v[:, None, :] - a[None], ab) / np.sum(ab * ab, axis=1)
    radius = np.empty(S)
    for s in range(S):
        mine = hard == s
        mid = mine & (tpar[:, s] > 0.2) & (tpar[:, s] < 0.8)
        pick = mid if mid.sum() >= 10 else mine
        # no vertex at all: a limb's typical radius (about 0.15 of its bone) as a prior
        radius[s] = (np.percentile(dist[pick, s], radius_quantile) if pick.any()
                     else 0.15 * geo.bone_length[s])
    radius = np.maximum(radius, np.maximum(0.005, 0.02 * geo.bone_length))
    return (dist + slab_weight * viol) / radius[None], radius


def _fill_empty(graph: sp.csr_matrix, lab: np.ndarray, cost: np.ndarray, S: int,
                fraction: float = 0.002) -> tuple[np.ndarray, list[int]]:
    """Give each segment no vertex chose the connected patch where choosing it costs least.

    The patch: the ``fraction`` of vertices with the least regret ``cost[:, s] - cost[:, lab]``
    that is connected to the least-regret vertex, minus the vertices of any label it would
    empty. Returns the labels and the segments filled.
    """
    lab = lab.copy()
    filled = []
    idx = np.arange(len(lab))
    for s in np.flatnonzero(np.bincount(lab, minlength=S) == 0):
        regret = cost[:, s] - cost[idx, lab]
        seed = int(np.argmin(regret))
        near = regret <= np.quantile(regret, fraction)
        _, comp = _components_within(graph, near)
        take = np.flatnonzero(near & (comp == comp[seed]))
        counts = np.bincount(lab, minlength=S)
        taken = np.bincount(lab[take], minlength=S)
        take = take[taken[lab[take]] < counts[lab[take]]]
        lab[take] = s
        filled.append(int(s))
    return lab, filled


def _absorb_stray_pieces(graph: sp.csr_matrix, lab: np.ndarray, cost: np.ndarray,
                         area: np.ndarray, S: int, keep_fraction: float,
                         rounds: int = 8) -> np.ndarray:
    """Give each label piece smaller than ``keep_fraction`` of its label's largest piece (by
    area) to the neighbouring label with the lowest summed ``cost (V, S)`` over the piece."""
    lab = lab.copy()
    for _ in range(rounds):
        changed = False
        for s in range(S):
            n, comp = _components_within(graph, lab == s)
            if n <= 1:
                continue
            idx = np.flatnonzero(comp >= 0)
            piece_area = np.bincount(comp[idx], weights=area[idx], minlength=n)
            small = piece_area < keep_fraction * piece_area.max()
            small[int(np.argmax(piece_area))] = False
            for k in np.flatnonzero(small):
                members = idx[comp[idx] == k]
                nb = np.unique(graph[members].indices)
                others = np.unique(lab[nb])
                others = others[others != s]
                if len(others) == 0:
                    continue
                lab[members] = others[int(np.argmin(cost[members][:, others].sum(axis=0)))]
                changed = True
        if not changed:
            break
    return lab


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


def _processing_order(geo: SegmentGeometry) -> tuple[list[int], list[int]]:
    """(trunk, order): leaves, then each parent once all its children are done, except the
    trunk (central segments with several children), which the waist plane splits at the end."""
    S = len(geo.names)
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
    return trunk, order


def _label_segment(s, geo, v, graph, solver, lab, kvals, rings, grow) -> None:
    """Steps 2-3 for segment ``s``, in place: the geodesic band ``d < k`` from its sources (the
    leaf end, or its children's boundary rings) gets label ``s``; ``kvals`` gets its ``k`` and
    ``rings`` its boundary ring (the sources of its parent)."""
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
        return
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
    _, comp = _components_within(graph, cand)
    keep = np.isin(comp, np.unique(comp[src]))
    keep &= cand
    if grow > 1.0 and np.isfinite(k):
        # Let the boundary settle on the cutting plane: extend over free near-side vertices
        # connected to the band, up to grow * k from the sources.
        ext = keep | (free & (side >= 0) & ~geo.wrong_half(v, s) & (d < grow * k))
        _, comp = _components_within(graph, ext)
        keep = ext & np.isin(comp, np.unique(comp[src]))
    lab[keep] = s
    # Boundary ring: free vertices adjacent to the new segment.
    nb = graph[np.flatnonzero(keep)].indices
    ring = np.unique(nb)
    rings[s] = ring[lab[ring] < 0]


def _split_trunk(geo, v, lab, trunk) -> None:
    """Step 4, in place: what is left is split by the cutting planes of the trunk segments
    (children first); the root takes the rest."""
    free = lab < 0
    trunk_order = sorted(trunk, key=lambda s: -_depth(geo.parent, s))
    for s in trunk_order:
        if s == geo.root:
            lab[free & (lab < 0)] = s
        else:
            sel = free & (lab < 0) & (geo.near_side(v, s) >= 0)
            lab[sel] = s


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

    trunk, order = _processing_order(geo)
    for s in order:
        _label_segment(s, geo, v, graph, solver, lab, kvals, rings, grow)
    _split_trunk(geo, v, lab, trunk)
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
