"""Automatic skeleton for frame 0: the default skeleton fitted to a visual hull.

The paper takes the first frame's skeleton "by hand or automatically" (section 2). The automatic
path here fits the MakeHuman body's 20 named points, with bone lengths scaled to the subject, to
the hull of a subject standing roughly upright (arms anywhere they do not merge with the body):

1. *coarse volume*: the hull at about 2 cm (a coarse voxel is occupied when at least half of its
   fine voxels are), its 26-neighbour voxel graph, the distance field of the outside;
2. *up and size*: up is world +z (the convention); the height is the hull's vertical extent
   (or ``height``); the default body is the MakeHuman body whose height slider gives that
   height, scaled exactly to it;
3. *extremities*: the root is the voxel deepest inside the body (largest inscribed ball) in the
   torso's height band; geodesic distance (Dijkstra on the voxel graph) from it; the tips of the
   limbs and head are found farthest-first, each one's branch being the voxels near a shortest
   path to it (a tip counts when its own branch is at least ``0.1 * height`` long). A branch
   whose path leaves the root downwards is a leg; of the upward ones the head is the thickest
   near its tip (inscribed ball within 12 cm of the tip: about 7 cm against 2-4 cm for a
   hand), the others are arms. An arm tip closer to the root than a hand can be is read as an
   elbow (the hand rests on the body, where the hull has no tip);
4. *heading*: forward is the ankle -> toe direction of the planted foot (lowest ankle, foot
   level; else the mean of the level feet), snapped to the normal of the torso's principal
   horizontal axis when the torso section is clearly wider than deep and the two agree within
   30 degrees; with no level foot the torso normal's sign comes from the knees (a knee bends
   forward of its hip-ankle line), else both signs are refined and the better fit wins;
   right = forward × up, and the side of a limb is that of its path near the root;
5. *initial pose*: joints along each shortest path from its tip by the default bone lengths
   (hand end → wrist → elbow, toe end → ankle → knee, head top → neck), moved to the centroid
   of the hull around them; the torso points of the default body turned to the heading at the
   root; :meth:`hullcap.skeleton.Skeleton.fit_points` turns these targets into a pose;
6. *refinement*: a volumetric sample of the default body (its voxels at 2 cm, each carried
   rigidly by its segment's transform) is matched to the hull both ways, a two-sided chamfer:
   the model points' distance outside the hull (distance field) and the hull points' distance
   to the nearest model point (ICP correspondences, re-found every iteration), over the 42
   DOFs plus a global scale, by Levenberg–Marquardt with the joint limits as bounds; first
   with the targets as soft constraints, then without. Arms are where it falls into local
   minima (a forearm merged with the chest, a hand on the hip), so each arm is then refitted
   alone from the other reading of its tip (hand <-> elbow) and from a few random in-limit
   starts, keeping the lowest cost, and everything is polished once more.

The result is the skeleton's 20 points for the fitted pose. Measured against ground truth on
the first frames of synthetic takes (ring8, 1 cm; 7 CMU clips and 3 body shapes): about 4 cm
mean per point (tests/test_autofit.py holds the bounds). What it cannot see: a hand pressed
against the body is placed where the volume allows; a crouch is not "standing" (the height
from the hull is then too small; pass ``height``).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy import ndimage as ndi

from .errors import HullcapError

__all__ = ["coarse_volume", "default_body_points", "find_extremities", "fit_skeleton_to_hull"]

_FIT_VOXEL = 0.02  # m: the fit's working resolution
# 26-neighbour offsets with positive lexicographic order (each undirected edge once)
_OFFS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                  if (i, j, k) > (0, 0, 0)], dtype=np.int64)


# ============================================================================ default body

def _body_for_height(height: float):
    """The MakeHuman body whose height slider comes closest to ``height`` m (then exact scale)."""
    from .body import load_body

    sliders = np.linspace(0.0, 1.0, 9)
    hs = np.array([load_body(height=float(s)).height for s in sliders])
    s = float(np.interp(height, hs, sliders))
    for _ in range(3):  # the slider -> height map is smooth: a few secant steps settle it
        b = load_body(height=s)
        i = int(np.clip(np.searchsorted(hs, b.height), 1, len(hs) - 1))
        slope = (hs[i] - hs[i - 1]) / (sliders[i] - sliders[i - 1])
        s = float(np.clip(s + (height - b.height) / slope, 0.0, 1.0))
    return load_body(height=s), s


def default_body_points(height: float = 1.7) -> np.ndarray:
    """The default skeleton's 20 points (rest pose, facing +y, soles at z = 0) for a subject
    ``height`` m tall: the MakeHuman body of that height (slider, then exact scale). (20, 3) m."""
    body, _ = _body_for_height(height)
    return body.points() * (height / body.height)


def _model_sample(height: float, rng: np.random.Generator, n: int = 2500):
    """Default body of ``height`` m: rest points (20, 3), and a volumetric sample: rest voxel
    centres (M, 3) and their segment labels (M,)."""
    from pykdtree.kdtree import KDTree

    from .mesh.surface import voxelize_mesh

    body, _ = _body_for_height(height)
    k = height / body.height
    v = body.vertices * k
    occ, org = voxelize_mesh(v, body.faces, _FIT_VOXEL)
    c = org + (np.argwhere(occ) + 0.5) * _FIT_VOXEL
    _, i = KDTree(v).query(c, k=1)
    lab = body.labels[i.astype(np.int64)]
    # Stratified by segment so hands and feet keep enough points to be fitted.
    S = len(body.segment_names)
    counts = np.bincount(lab, minlength=S)
    want = np.maximum(np.minimum(counts, 40), np.round(n * counts / counts.sum()).astype(int))
    pick = np.concatenate([rng.choice(np.flatnonzero(lab == s), size=min(want[s], counts[s]), replace=False)
                           for s in range(S) if counts[s]])
    return body.points() * k, c[pick], lab[pick]


# ============================================================================ coarse volume

def coarse_volume(hull, voxel_size: float = _FIT_VOXEL):
    """The hull at about ``voxel_size``: ``(occ (X, Y, Z) bool, origin (3,), vs)``.

    A coarse voxel (``f`` fine voxels a side, ``f = round(voxel_size / hull voxel)``) is occupied
    when at least half of its fine voxels are. The box is the hull's, not the carve grid's.
    """
    ijk = np.asarray(hull.ijk, dtype=np.int64)
    if len(ijk) == 0:
        raise HullcapError("autofit: the hull is empty")
    vs0 = float(hull.grid.voxel_size)
    f = max(1, round(voxel_size / vs0))
    lo = ijk.min(0)
    rel = ijk - lo
    big = rel // f
    shape = big.max(0) + 1
    cnt = np.zeros(tuple(shape), dtype=np.int32)
    np.add.at(cnt, tuple(big.T), 1)
    occ = cnt * 2 >= f ** 3
    if not occ.any():
        occ = cnt > 0
    origin = hull.grid.origin + lo * vs0
    return occ, origin, vs0 * f


def _graph(occ: np.ndarray, vs: float):
    """26-neighbour graph of the occupied voxels: (csr (N, N) weights m, ijk (N, 3))."""
    import scipy.sparse as sp

    ijk = np.argwhere(occ)
    index = np.full(occ.shape, -1, dtype=np.int64)
    index[tuple(ijk.T)] = np.arange(len(ijk))
    rows, cols, w = [], [], []
    shape = np.array(occ.shape)
    for o in _OFFS:
        nb = ijk + o
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        j = np.full(len(ijk), -1)
        j[ok] = index[tuple(nb[ok].T)]
        m = j >= 0
        rows.append(np.flatnonzero(m))
        cols.append(j[m])
        w.append(np.full(int(m.sum()), vs * float(np.linalg.norm(o))))
    r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    g = sp.coo_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(len(ijk), len(ijk))).tocsr()
    return g, ijk


def _dijkstra(g, src, pred: bool = False):
    from scipy.sparse.csgraph import dijkstra

    return dijkstra(g, directed=False, indices=int(src), return_predecessors=pred)


def find_extremities(g, centers: np.ndarray, root: int, height: float, *, max_tries: int = 30,
                     min_branch: float = 0.1, cover: float = 0.1):
    """Tips of the body's branches, farthest first (geodesic from ``root``).

    g: voxel graph; centers (N, 3) m; root: node index; height m. A voxel is covered by tip e
    when it lies within ``cover`` m of excess path length of a shortest root → e path
    (``d_e(v) + d_root(v) - d_root(e) < cover``); the next tip is the farthest uncovered voxel,
    kept when its branch (half its excess to the nearest tip so far) is at least
    ``min_branch * height`` long. Returns ``(tips list[int], d_root (N,), pred (N,), d_tips
    list of (N,))``, ``d_tips[i]`` the geodesic distance from ``tips[i]``.
    """
    d_root, pred = _dijkstra(g, root, pred=True)
    reach = np.isfinite(d_root)
    covered = ~reach
    covered[root] = True
    tips: list[int] = []
    d_tips: list[np.ndarray] = []
    for _ in range(max_tries):
        cand = np.where(covered, -np.inf, d_root)
        e = int(np.argmax(cand))
        if not np.isfinite(cand[e]) or cand[e] < 2 * min_branch * height:
            break
        d_e = _dijkstra(g, e)
        if d_tips:
            branch = min(0.5 * float(dt[e] + d_root[e] - d_root[t]) for t, dt in zip(tips, d_tips))
        else:
            branch = float(d_root[e])
        covered |= (d_e + d_root - d_root[e]) < cover
        if branch < min_branch * height:
            # a bump (a heel, an elbow next to the hip): cover it and look further
            covered |= d_e < max(cover, branch)
            continue
        tips.append(e)
        d_tips.append(d_e)
        if len(tips) == 5:
            break
    return tips, d_root, pred, d_tips


def _path(pred: np.ndarray, tip: int) -> np.ndarray:
    """Node indices from ``tip`` back to the Dijkstra source."""
    out = [tip]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return np.asarray(out, dtype=np.int64)


def _along(points: np.ndarray, dist: float) -> np.ndarray:
    """The point at arc length ``dist`` along a polyline (clamped to its ends)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    if dist >= s[-1]:
        return points[-1].copy()
    return np.array([np.interp(dist, s, points[:, d]) for d in range(3)])


# ============================================================================ the fit

@njit(cache=True)
def _normal_equations(J, r):
    """``(J^T J, J^T r)`` for ``J`` (n, m), ``r`` (n,): a single-threaded kernel that skips the
    Jacobian's many zeros (a point depends only on the DOFs above its segment). Multi-threaded
    BLAS took 260 ms for 12000 x 43 on the busy 2-core machine; this takes 10."""
    n, m = J.shape
    A = np.zeros((m, m))
    g = np.zeros(m)
    for k in range(n):
        rk = r[k]
        for i in range(m):
            a = J[k, i]
            if a == 0.0:
                continue
            g[i] += a * rk
            for j in range(i, m):
                A[i, j] += a * J[k, j]
    for i in range(m):
        for j in range(i):
            A[i, j] = A[j, i]
    return A, g


def _normal_equations_numpy(J, r):
    """Plain numpy twin of :func:`_normal_equations` (the reference in tests)."""
    return J.T @ J, J.T @ r


class _Field:
    """Distance (m) to the hull from outside, trilinear on the coarse grid, with its gradient."""

    def __init__(self, occ: np.ndarray, origin: np.ndarray, vs: float, pad: int = 20):
        big = np.pad(occ, pad)
        d = ndi.distance_transform_edt(~big) * vs
        self.d = np.maximum(d - 0.5 * vs, 0.0)
        self.g = np.stack(np.gradient(self.d, vs))
        self.origin = origin - pad * vs
        self.vs = vs
        self.hi = np.array(big.shape) - 1.0

    def __call__(self, y: np.ndarray):
        u = (y - self.origin) / self.vs - 0.5
        uc = np.clip(u, 0.0, self.hi)
        # beyond the padded box: add the straight-line excess (a loose but monotone bound)
        extra = np.linalg.norm((u - uc) * self.vs, axis=1)
        val = ndi.map_coordinates(self.d, uc.T, order=1, mode="nearest") + extra
        grad = np.stack([ndi.map_coordinates(self.g[k], uc.T, order=1, mode="nearest")
                         for k in range(3)], axis=1)
        out = extra > 0
        if out.any():
            grad[out] = (u - uc)[out] * self.vs / extra[out, None]
        return val, grad


class _Model:
    """The default skeleton and its volumetric sample, posed by rigid segments, with a scale.

    Parameters ``q`` (43,): ``chi`` with ``chi[:3]`` the translation, then the scale ``s``:
    ``y = s (T(θ) p - c) + c + t`` with ``T(θ)`` the segment transforms of the pose with zero
    translation and ``c`` the rest pelvis (the root's pivot).
    """

    def __init__(self, skel, pts: np.ndarray, lab: np.ndarray):
        self.skel = skel
        self.p = np.c_[pts, np.ones(len(pts))]
        self.lab = lab
        self.c = skel.joint_centres[skel.root].copy()
        self.rot = np.arange(3, skel.n_dofs)
        self.groups = [(s, np.flatnonzero(lab == s)) for s in range(len(skel.segment_names))]

    def _chi(self, q):
        chi = q[:42].copy()
        chi[:3] = 0.0
        return chi

    def pose(self, q):
        T, _ = self.skel.fk(self._chi(q))
        y0 = np.einsum("nij,nj->ni", T[self.lab, :3, :], self.p)
        return q[42] * (y0 - self.c) + self.c + q[:3], y0

    def points(self, q):
        P0 = self.skel.points(self._chi(q))
        return q[42] * (P0 - self.c) + self.c + q[:3]

    def jacobian(self, q, y0, cols: np.ndarray, eps: float = 1e-6):
        """(M, 3, len(cols)) d y / d q[cols] (finite differences of the segment transforms,
        which are cheap: one batched FK, then one small matrix product per segment)."""
        chi = self._chi(q)
        rot = cols[(cols >= 3) & (cols < 42)]
        batch = np.repeat(chi[None], len(rot) + 1, axis=0)
        batch[np.arange(1, len(rot) + 1), rot] += eps
        T, _ = self.skel.fk(batch)
        dT = (T[1:, :, :3, :] - T[0][None, :, :3, :]) * (q[42] / eps)  # (R, 15, 3, 4)
        J = np.zeros((len(self.p), 3, 43))
        if len(rot):
            for s, idx in self.groups:
                if len(idx):
                    m = dT[:, s].reshape(-1, 4)  # (R * 3, 4)
                    # einsum, not matmul: a 4-wide product gains nothing from threaded BLAS
                    J[np.ix_(idx, np.arange(3), rot)] = np.einsum("nb,kb->nk", self.p[idx], m).reshape(
                        len(idx), len(rot), 3).transpose(0, 2, 1)
        J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
        J[:, :, 42] = y0 - self.c
        return J[:, :, cols]

    def points_jacobian(self, q):
        """Named points (20, 3) and their Jacobian (20, 3, 43)."""
        P0, Jc = self.skel.jacobian(self._chi(q))
        J = np.zeros((len(P0), 3, 43))
        J[:, :, 3:42] = q[42] * Jc[:, :, 3:42]
        J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
        J[:, :, 42] = P0 - self.c
        return q[42] * (P0 - self.c) + self.c + q[:3], J


def _refine(model: _Model, q0: np.ndarray, field: _Field, hull_pts: np.ndarray, *,
            targets=None, w_target: float = 0.2, iters: int = 25, cap: float = 0.12,
            prior: float = 0.02, free: np.ndarray | None = None):
    """Damped Gauss–Newton (Levenberg–Marquardt, bounds by projection) on

    ``mean_i D(y_i)^2 + mean_j min(|x_j - y_c(j)|, cap)^2 + w_target^2 sum_k w_k |P_k - X_k|^2
    + prior^2 |θ - θ0|^2``: model points ``y`` outside the hull, hull points ``x`` far from
    their nearest model point, named points ``P`` far from their targets ``(idx, X, w)``.
    ``free``: (43,) bool, the parameters to move (default all). Returns ``(q, cost)``.
    """
    # scipy's tree on one thread: these trees are small and rebuilt every step, where
    # pykdtree's OpenMP threads cost more than they give on a busy machine (measured 2.7 against
    # 7.8 ms for 2500 model / 4000 hull points)
    from scipy.spatial import cKDTree

    skel = model.skel
    lo = np.r_[skel.lower, 0.7]
    hi = np.r_[skel.upper, 1.3]
    na, nb = len(model.p), len(hull_pts)
    wa, wb = np.sqrt(1.0 / na), np.sqrt(1.0 / nb)
    x = np.ascontiguousarray(hull_pts)
    cols = np.flatnonzero(np.ones(43, bool) if free is None else free)
    if targets is not None:
        t_idx, t_X, t_w = targets
        t_sw = w_target * np.sqrt(np.asarray(t_w, float))[:, None]

    def cost_of(q):
        y, y0 = model.pose(q)
        da, ga = field(y)
        dist, nn = cKDTree(y).query(x, k=1, workers=1)
        dist = np.minimum(dist, cap)
        pr = prior * (q[3:42] - q0[3:42])
        c = wa ** 2 * float(da @ da) + wb ** 2 * float(dist @ dist) + float(pr @ pr)
        if targets is not None:
            rt = (model.points(q)[t_idx] - t_X) * t_sw
            c += float(np.sum(rt * rt))
        return c, (y, y0, da, ga, nn.astype(np.int64))

    q = np.clip(q0.copy(), lo, hi)
    cost, st = cost_of(q)
    mu = 1e-3
    n = len(cols)
    for _ in range(iters):
        y, y0, da, ga, nn = st
        J = model.jacobian(q, y0, cols)
        Ja = np.einsum("nk,nkq->nq", ga, J) * wa
        ra = da * wa
        res_b = y[nn] - x
        keep = np.linalg.norm(res_b, axis=1) < cap
        Jb = (J[nn[keep]] * wb).reshape(-1, n)
        rb = (res_b[keep] * wb).reshape(-1)
        A, g = _normal_equations(np.ascontiguousarray(np.vstack([Ja, Jb])), np.r_[ra, rb])
        rot = (cols >= 3) & (cols < 42)
        A[rot, rot] += prior ** 2
        g[rot] += prior ** 2 * (q[cols[rot]] - q0[cols[rot]])
        if targets is not None:
            Pq, JP = model.points_jacobian(q)
            Jt = (JP[t_idx][:, :, cols] * t_sw[:, :, None]).reshape(-1, n)
            rt = ((Pq[t_idx] - t_X) * t_sw).reshape(-1)
            At, gt = _normal_equations(np.ascontiguousarray(Jt), rt)
            A += At
            g += gt
        improved = False
        for _ in range(6):
            H = A + mu * (np.diag(np.diag(A)) + 1e-9 * np.eye(n))
            step = -np.linalg.solve(H, g)
            qn = q.copy()
            qn[cols] += step
            qn = np.clip(qn, lo, hi)
            cn, stn = cost_of(qn)
            if cn < cost:
                q, cost, st = qn, cn, stn
                mu = max(mu / 3.0, 1e-6)
                improved = True
                break
            mu *= 4.0
        if not improved or np.max(np.abs(step)) < 1e-5:
            break
    return q, cost


def _data_cost(model, q, field, hull_pts) -> float:
    return _refine(model, q, field, hull_pts, iters=0, prior=0.0)[1]


def _arm_restarts(model: _Model, q: np.ndarray, field: _Field, hull_pts: np.ndarray,
                  rng: np.random.Generator, targets_for, arm_tip: dict, n_starts: int):
    """Arms fall into local minima most (a hand on the body leaves no tip; a forearm in front
    of the chest gives a short path): per arm, refit its DOFs from the other reading of its tip
    (hand <-> elbow) and from ``n_starts`` random in-limit starts, keep the lowest data cost,
    then polish everything."""
    skel = model.skel
    best_cost = _data_cost(model, q, field, hull_pts)
    for side in ("left", "right"):
        segs = [skel.segment_index[f"{side}_{n}"] for n in ("upper_arm", "forearm", "hand")]
        cols = np.concatenate([skel.segment_dofs(sg) for sg in segs])
        free = np.zeros(43, bool)
        free[cols] = True
        cands = []
        t = arm_tip.get(side)
        if t is not None:
            idx, X, w, _ = targets_for(frozenset([t]))
            sel = np.isin(idx, [skel.point_index[f"{side}_{n}"] for n in ("elbow", "wrist", "hand_end")])
            if sel.any():
                qa, _ = _refine(model, q, field, hull_pts, targets=(idx[sel], X[sel], w[sel]),
                                free=free, iters=15)
                cands.append(qa)
        lo = np.maximum(skel.lower[cols], np.radians(-100.0))
        hi = np.minimum(skel.upper[cols], np.radians(100.0))
        for _ in range(n_starts):
            qr = q.copy()
            qr[cols] = rng.uniform(lo, hi)
            cands.append(qr)
        for qc in cands:
            qc, _ = _refine(model, qc, field, hull_pts, free=free, iters=15, prior=0.0)
            c = _data_cost(model, qc, field, hull_pts)
            if c < best_cost:
                q, best_cost = qc, c
    return _refine(model, q, field, hull_pts)


def fit_skeleton_to_hull(hull, *, height: float | None = None, rng: np.random.Generator,
                         w_target: float = 0.2, n_starts: int = 6, return_info: bool = False):
    """The default skeleton fitted to a frame-0 visual hull (see the module docstring).

    hull: a :class:`hullcap.carve.Hull` of a subject standing roughly upright (z up);
    height: the subject's standing height in m if known (default: the hull's height);
    rng: drives the model and hull samples. Returns ``points (20, 3)`` m in the skeleton spec's
    point order, or ``(points, info)`` with ``return_info`` (heading, height, scale, tips found,
    fit cost).
    """
    from .skeleton import Skeleton
    from .skeleton_spec import load_spec, point_names

    if not isinstance(rng, np.random.Generator):
        raise HullcapError("fit_skeleton_to_hull: rng must be a numpy Generator")
    names = point_names()
    P = {n: i for i, n in enumerate(names)}
    occ, origin, vs = coarse_volume(hull)
    g, ijk = _graph(occ, vs)
    centers = origin + (ijk + 0.5) * vs
    zmin = float(origin[2] + ijk[:, 2].min() * vs)
    zmax = float(origin[2] + (ijk[:, 2].max() + 1) * vs)
    H_hull = zmax - zmin
    if H_hull < 0.5:
        raise HullcapError(f"autofit: the hull is {H_hull:.2f} m tall; expected a standing person")
    H = float(height) if height is not None else H_hull
    if not 0.5 < H < 3.0:
        raise HullcapError(f"autofit: height {H} m is not a person's")

    # --- root: the deepest voxel in the torso band
    edt = ndi.distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1]
    depth = edt[tuple(ijk.T)]
    zrel = (centers[:, 2] - zmin) / H_hull
    band = (zrel > 0.40) & (zrel < 0.75)
    if not band.any():
        band = np.ones(len(ijk), bool)
    root = int(np.flatnonzero(band)[np.argmax(depth[band])])
    tips, d_root, pred, d_tips = find_extremities(g, centers, root, H)
    d_tip = dict(zip(tips, d_tips))

    # --- classify the tips
    paths = {t: centers[_path(pred, t)][::-1] for t in tips}  # root -> tip
    info: dict = {"height": H, "hull_height": H_hull, "tips": len(tips)}
    down, up = [], []
    for t in tips:
        p = _along(paths[t], 0.2 * H)
        (down if p[2] < centers[root, 2] - 0.02 * H else up).append(t)
    head = None
    if up:
        # the head: the upward branch that is thickest near its tip (the largest inscribed ball
        # within 12 cm of the tip: about 7 cm for a head, 2-4 cm for a hand)
        def thickness(t):
            return float(depth[d_tip[t] < 0.07 * H].max()) * vs
        thick = {t: thickness(t) for t in up}
        head = max(up, key=lambda t: thick[t])
        info["thickness"] = [[*np.round(centers[t], 3).tolist(), round(v, 3)] for t, v in thick.items()]
    arms = [t for t in up if t != head][:2]
    legs = sorted(down, key=lambda t: centers[t, 2])[:2]

    # --- default body and bone lengths
    P0, mpts, mlab = _model_sample(H, rng)

    def L(a: str, b: str) -> float:
        return float(np.linalg.norm(P0[P[a]] - P0[P[b]]))

    L_hand, L_fore = L("left_hand_end", "left_wrist"), L("left_wrist", "left_elbow")
    L_foot, L_shank = L("left_toe_end", "left_ankle"), L("left_ankle", "left_knee")
    L_head = L("head_top", "neck")
    L_thigh = L("left_knee", "left_hip")
    # an arm tip much closer to the root than a hand can be is an elbow (the hand rests on
    # the body, where the hull has no tip for it); the threshold: from the root's height in
    # the default body to the shoulder, the upper arm and half the forearm. A wrong call is
    # caught by the arm restarts, which also try the other reading.
    c_root = np.r_[P0[P["pelvis"], :2], (centers[root, 2] - zmin) * H / H_hull]
    elbow_reach = float(np.linalg.norm(P0[P["left_shoulder"]] - c_root)) + \
        L("left_shoulder", "left_elbow") + 0.5 * L_fore
    elbow_tips = {t for t in arms if d_root[t] < elbow_reach}
    info["elbow_tips"] = len(elbow_tips)
    info["arm_reach"] = ([float(d_root[t]) for t in arms], elbow_reach)

    # --- heading
    # forward from the feet: ankle -> toe, each foot weighted by how level it is (a foot
    # pushing off points down, and its horizontal part says little)
    dirs, bends, lows = [], [], []
    for t in legs:
        path = paths[t][::-1]  # tip -> root
        ankle = _along(path, L_foot)
        knee = _along(path, L_foot + L_shank)
        hip = _along(path, L_foot + L_shank + L_thigh)
        v = path[0] - ankle
        if np.linalg.norm(v) > 1e-6:
            dirs.append(v[:2] / np.linalg.norm(v))
            lows.append(ankle[2])
        # a knee bends only one way: it sits ahead of the hip-ankle line
        b = (knee - 0.5 * (hip + ankle))[:2]
        if np.linalg.norm(b) > 0.03 * H:
            bends.append(b / np.linalg.norm(b))
    level = [d for d in dirs if np.linalg.norm(d) > 0.6]
    if dirs and np.linalg.norm(dirs[int(np.argmin(lows))]) > 0.6:
        fwd = dirs[int(np.argmin(lows))]  # the planted foot: the lowest ankle, foot level
    else:
        fwd = np.sum(level, axis=0) if level else np.zeros(2)
    sure = bool(level) and np.linalg.norm(fwd) > 0.6
    knee_vote = np.sum(bends, axis=0) if bends else np.zeros(2)
    torso = band & (np.abs(zrel - 0.62) < 0.06) & \
        (np.linalg.norm(centers[:, :2] - centers[root, :2], axis=1) < 0.12 * H)
    xy = centers[torso, :2] - centers[torso, :2].mean(0)
    evals, evecs = np.linalg.eigh(xy.T @ xy) if len(xy) > 3 else (np.ones(2), np.eye(2))
    normal = evecs[:, 0]  # the torso's thin direction: front/back
    flat = evals[1] > 1.6 * evals[0]
    if sure:
        fwd = fwd / np.linalg.norm(fwd)
        # feet turn out by some degrees each way: the torso's normal is the finer estimate
        if flat and abs(normal @ fwd) > np.cos(np.radians(30.0)):
            fwd = normal * np.sign(normal @ fwd)
    elif flat:
        fwd = normal
    elif np.linalg.norm(knee_vote) > 0:
        fwd = knee_vote
    else:
        fwd = np.array([0.0, 1.0])
    fwd = fwd / np.linalg.norm(fwd)
    info["heading_from_feet"] = sure
    if not sure and abs(knee_vote @ fwd) > 0.5:
        fwd = fwd * np.sign(knee_vote @ fwd)
        sure = True  # the knees settle the sign: one heading to refine
    info["heading_sure"] = sure

    # --- initial targets
    def side_of(t, at):
        p = _along(paths[t], at)
        f3 = np.r_[fwd, 0.0]
        right = np.cross(f3, [0.0, 0.0, 1.0])
        return float((p - centers[root]) @ right)

    def centred(p, r):
        m = np.linalg.norm(centers - p, axis=1) < r
        return centers[m].mean(0) if m.sum() >= 3 else p

    def targets_for(fwd2, flip=frozenset()):
        f3 = np.r_[fwd2, 0.0]
        right = np.cross(f3, [0.0, 0.0, 1.0])
        R = np.stack([right, f3, [0.0, 0.0, 1.0]], axis=1)  # body frame -> world
        idx, X, w = [], [], []

        def add(name, x, weight):
            idx.append(P[name])
            X.append(x)
            w.append(weight)

        arm_tip.clear()
        pel = P0[P["pelvis"]]
        # the default torso turned to the heading, its pelvis over the root at the default
        # pelvis height (the fit moves it; the limbs' targets decide)
        pel_t = np.r_[centers[root, :2], zmin + pel[2] * (H_hull / H)]
        for n in ("pelvis", "waist", "left_hip", "right_hip", "left_shoulder", "right_shoulder", "neck"):
            add(n, pel_t + R @ (P0[P[n]] - pel), 0.3)
        order_l = sorted(legs, key=lambda t: side_of(t, 0.15 * H))
        order_a = sorted(arms, key=lambda t: side_of(t, 0.3 * H))
        if len(legs) == 1:
            order_l = [None, legs[0]] if side_of(legs[0], 0.15 * H) > 0 else [legs[0], None]
        if len(arms) == 1:
            order_a = [None, arms[0]] if side_of(arms[0], 0.3 * H) > 0 else [arms[0], None]
        for side, t in zip(("left", "right"), order_l + [None] * (2 - len(order_l))):
            if t is None:
                continue
            path = paths[t][::-1]
            add(f"{side}_toe_end", path[0], 1.0)
            add(f"{side}_ankle", centred(_along(path, L_foot), 0.04), 1.0)
            add(f"{side}_knee", centred(_along(path, L_foot + L_shank), 0.06), 1.0)
        for side, t in zip(("left", "right"), order_a + [None] * (2 - len(order_a))):
            arm_tip[side] = t
            if t is None:
                continue
            path = paths[t][::-1]
            if (t in elbow_tips) != (t in flip):
                add(f"{side}_elbow", centred(path[0], 0.06), 0.5)
                continue
            add(f"{side}_hand_end", path[0], 1.0)
            add(f"{side}_wrist", centred(_along(path, L_hand), 0.04), 1.0)
            add(f"{side}_elbow", centred(_along(path, L_hand + L_fore), 0.05), 1.0)
        if head is not None:
            path = paths[head][::-1]
            add("head_top", path[0], 1.0)
            add("neck", centred(_along(path, L_head), 0.05), 0.5)
        return np.array(idx), np.array(X), np.array(w), R

    arm_tip: dict = {}
    skel = Skeleton.from_points(P0, load_spec())
    model = _Model(skel, mpts, mlab)
    field = _Field(occ, origin, vs)
    nh = min(len(centers), 4000)
    hull_pts = centers[rng.choice(len(centers), size=nh, replace=False)]

    headings = [fwd] if sure else [fwd, -fwd]
    best = None
    for fw in headings:
        idx, X, w, R = targets_for(fw)
        chi0 = np.zeros(skel.n_dofs)
        ang = skel.joint_angles(skel.root, R)
        rot_cols = [c for c in skel.segment_dofs(skel.root) if c >= 3]
        if ang is not None:
            chi0[rot_cols] = ang
        pel = P0[P["pelvis"]]
        chi0[:3] = X[0] - pel
        chi = skel.fit_points(X, idx, chi0=chi0, weights=w, rng=rng, n_random=6, max_iter=60)
        q0 = np.r_[chi, 1.0]
        q, cost = _refine(model, q0, field, hull_pts, targets=(idx, X, w), w_target=w_target)
        # the targets only guide: the polish trusts the volumes
        q, cost = _refine(model, q, field, hull_pts)
        q, cost = _arm_restarts(model, q, field, hull_pts, rng,
                                lambda flip, fw=fw: targets_for(fw, flip), dict(arm_tip), n_starts)
        if best is None or cost < best[1]:
            best = (q, cost, fw, model.points(q0), (idx, X))
    q, cost, fw, init_pts, tg = best
    info.update(init_points=init_pts, targets=tg,
                tip_points={"head": None if head is None else centers[head].tolist(),
                            "arms": [centers[t].tolist() for t in arms],
                            "legs": [centers[t].tolist() for t in legs]})
    pts = model.points(q)
    info.update(cost=float(cost), scale=float(q[42]), forward=np.r_[fw, 0.0].tolist(),
                chi=q[:42].tolist())
    return (pts, info) if return_info else pts
