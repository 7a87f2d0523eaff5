"""The fit's steps for one hull: heights, root and tips, heading, initial targets, refinement per heading.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from ..errors import HullcapError
from .body import BodyModel, model_sample
from .hull import (
    HullField,
    along_path,
    coarse_volume,
    find_extremities,
    tree_path,
    voxel_graph,
)
from .refine import SCALE_RANGE, arm_restarts, chain_restarts, data_cost, refine

#: With the subject's height given, the body's global scale stays within this fraction of 1 (the
#: hull is a little taller than its subject: hair, shoes, the voxels).
GIVEN_HEIGHT_SCALE = 0.05
#: A hand higher than the head tip by this fraction of the hull's height is a raised arm: the
#: standing height is then the head's (:func:`_standing_height`).
RAISED_ABOVE = 0.05
#: A model point farther than this outside the hull (m, two coarse voxels) counts as outside in
#: ``info["outside"]``: a fitted body lies inside its hull, which holds the subject.
OUTSIDE_BY = 0.04
#: The last polish (:func:`fit_skeleton_to_hull`): the hull side of the chamfer weighted by this
#: (against 1 in the search), its correspondences capped at :data:`POLISH_CAP` m, no prior, up to
#: :data:`POLISH_ITERS` steps. Why: the hull holds phantom volume around the body (the cones'
#: intersection is larger than the body), and a full-weight pull of every hull voxel onto the
#: model biases the optimum (a larger scale, limbs and ends dragged into the phantom volume);
#: the model-inside-hull side has no such bias. The full weight stays for the search, whose
#: wider basin finds the pose; the polish then settles it near the lower-bias optimum, to
#: convergence (the search's prior and step cap stop it early).
POLISH_HULL_WEIGHT = 0.25
POLISH_CAP = 0.05
POLISH_ITERS = 60
#: The fitted scale's distance from 1 beyond which the body is rebuilt at the fitted stature
#: (:func:`fit_skeleton_to_hull`).
RESTATURE = 0.05
#: Random restarts per trunk/head chain after the polish (:func:`~.refine.chain_restarts`).
CHAIN_STARTS = 3


def _hull_frame(hull, height):
    """The coarse volume and its graph, and the heights: (occ, origin, vs, g, ijk, centers, zmin,
    H_hull, H); HullcapError when the hull or ``height`` is not a standing person's."""
    occ, origin, vs = coarse_volume(hull)
    g, ijk = voxel_graph(occ, vs)
    centers = origin + (ijk + 0.5) * vs
    zmin = float(origin[2] + ijk[:, 2].min() * vs)
    zmax = float(origin[2] + (ijk[:, 2].max() + 1) * vs)
    H_hull = zmax - zmin
    if H_hull < 0.5:
        raise HullcapError(f"autofit: the hull is {H_hull:.2f} m tall; expected a standing person")
    H = float(height) if height is not None else H_hull
    if not 0.5 < H < 3.0:
        raise HullcapError(f"autofit: height {H} m is not a person's")
    return occ, origin, vs, g, ijk, centers, zmin, H_hull, H


def _classify_tips(tips, paths, centers, root, depth, d_tip, H, vs, info):
    """Step 3's reading of the tips: (head or None, up to two arms, up to two legs)."""
    down, up = [], []
    for t in tips:
        p = along_path(paths[t], 0.2 * H)
        (down if p[2] < centers[root, 2] - 0.02 * H else up).append(t)
    head = None
    if up:
        # the head: the upward branch that is thickest near its tip (the largest inscribed ball
        # near the tip is larger for a head than for a hand)
        def thickness(t):
            return float(depth[d_tip[t] < 0.07 * H].max()) * vs
        thick = {t: thickness(t) for t in up}
        head = max(up, key=lambda t: thick[t])
        info["thickness"] = [[*np.round(centers[t], 3).tolist(), round(v, 3)] for t, v in thick.items()]
    arms = [t for t in up if t != head][:2]
    legs = sorted(down, key=lambda t: centers[t, 2])[:2]
    return head, arms, legs


def _standing_height(centers, head, arms, zmin: float, vs: float, H: float) -> float:
    """The subject's standing height read from the hull (m): its vertical extent ``H``, or, when
    a hand reaches above the head (an arm raised), the head tip's top. Why: the body is built at
    this height, and a raised hand would make it a taller subject's, every bone too long."""
    if head is None or not arms:
        return H
    top = float(centers[head, 2]) + 0.5 * vs - zmin
    return top if max(float(centers[t, 2]) for t in arms) > centers[head, 2] + RAISED_ABOVE * H else H


def _heading(legs, paths, lengths, band, zrel, centers, root, H, info):
    """Step 4: (forward (2,) unit, sure): from the feet, the torso's normal and the knees."""
    L_foot, L_shank, L_thigh = lengths["foot"], lengths["shank"], lengths["thigh"]
    # forward from the feet: ankle -> toe, each foot weighted by how level it is (a foot
    # pushing off points down, and its horizontal part says little)
    dirs, bends, lows = [], [], []
    for t in legs:
        path = paths[t][::-1]  # tip -> root
        ankle = along_path(path, L_foot)
        knee = along_path(path, L_foot + L_shank)
        hip = along_path(path, L_foot + L_shank + L_thigh)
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
    return fwd, sure


class _Targets:
    """Step 5: target points for :meth:`Skeleton.fit_points` along the tips' shortest paths.

    ``fwd`` is the heading that decides each limb's side; :meth:`for_heading` turns the default
    torso to the heading it is given. ``arm_tip`` records, per side, the arm tip the last call used.
    """

    def __init__(self, *, P, P0, paths, centers, root, zmin, H, H_hull, head, arms, legs,
                 elbow_tips, lengths, fwd):
        self.P, self.P0, self.paths, self.centers, self.root = P, P0, paths, centers, root
        self.zmin, self.H, self.H_hull = zmin, H, H_hull
        self.head, self.arms, self.legs, self.elbow_tips = head, arms, legs, elbow_tips
        self.lengths, self.fwd = lengths, fwd
        self.arm_tip: dict = {}
        self.swap_legs = False  # the legs' sides the other way round (see _legs_other_way)

    def side_of(self, t, at):
        p = along_path(self.paths[t], at)
        f3 = np.r_[self.fwd, 0.0]
        right = np.cross(f3, [0.0, 0.0, 1.0])
        return float((p - self.centers[self.root]) @ right)

    def centred(self, p, r):
        centers = self.centers
        m = np.linalg.norm(centers - p, axis=1) < r
        return centers[m].mean(0) if m.sum() >= 3 else p

    def for_heading(self, fwd2, flip=frozenset()):
        """(point indices, targets (n, 3) m, weights (n,), body frame -> world (3, 3)); arms in
        ``flip`` get the other reading of their tip (hand <-> elbow)."""
        P, P0, paths, centers, root, H = self.P, self.P0, self.paths, self.centers, self.root, self.H
        legs, arms, head, elbow_tips = self.legs, self.arms, self.head, self.elbow_tips
        L_hand, L_fore = self.lengths["hand"], self.lengths["fore"]
        L_foot, L_shank, L_head = self.lengths["foot"], self.lengths["shank"], self.lengths["head"]
        side_of, centred, arm_tip = self.side_of, self.centred, self.arm_tip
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
        pel_t = np.r_[centers[root, :2], self.zmin + pel[2] * (self.H_hull / H)]
        for n in ("pelvis", "waist", "left_hip", "right_hip", "left_shoulder", "right_shoulder", "neck"):
            add(n, pel_t + R @ (P0[P[n]] - pel), 0.3)
        order_l = sorted(legs, key=lambda t: side_of(t, 0.15 * H))
        order_a = sorted(arms, key=lambda t: side_of(t, 0.3 * H))
        if len(legs) == 1:
            order_l = [None, legs[0]] if side_of(legs[0], 0.15 * H) > 0 else [legs[0], None]
        elif self.swap_legs:
            order_l = order_l[::-1]
        if len(arms) == 1:
            order_a = [None, arms[0]] if side_of(arms[0], 0.3 * H) > 0 else [arms[0], None]
        for side, t in zip(("left", "right"), order_l + [None] * (2 - len(order_l))):
            if t is None:
                continue
            path = paths[t][::-1]
            add(f"{side}_toe_end", path[0], 1.0)
            add(f"{side}_ankle", centred(along_path(path, L_foot), 0.04), 1.0)
            add(f"{side}_knee", centred(along_path(path, L_foot + L_shank), 0.06), 1.0)
        for side, t in zip(("left", "right"), order_a + [None] * (2 - len(order_a))):
            arm_tip[side] = t
            if t is None:
                continue
            path = paths[t][::-1]
            if (t in elbow_tips) != (t in flip):
                add(f"{side}_elbow", centred(path[0], 0.06), 0.5)
                continue
            add(f"{side}_hand_end", path[0], 1.0)
            add(f"{side}_wrist", centred(along_path(path, L_hand), 0.04), 1.0)
            add(f"{side}_elbow", centred(along_path(path, L_hand + L_fore), 0.05), 1.0)
        if head is not None:
            path = paths[head][::-1]
            add("head_top", path[0], 1.0)
            add("neck", centred(along_path(path, L_head), 0.05), 0.5)
        return np.array(idx), np.array(X), np.array(w), R


def _legs_other_way(fw, targets: _Targets, skel, model, field, hull_pts, rng, chi0, w_target, scale, q, cost):
    """The fit with the legs' sides swapped, kept when its data cost is lower: ``(q, cost)``.
    Why: in a long stride the legs leave the root front and back, not left and right, so their
    side near the root says little; the model with crossed thighs does not fit the hull. Its
    randomness is a generator spawned from ``rng``, whose own stream it leaves as it was."""
    targets.swap_legs = True
    idx, X, w, _ = targets.for_heading(fw)
    chi = skel.fit_points(X, idx, chi0=chi0, weights=w, rng=rng.spawn(1)[0], n_random=6, max_iter=60)
    q2, _ = refine(model, np.r_[chi, 1.0], field, hull_pts, targets=(idx, X, w), w_target=w_target, scale=scale)
    q2, c2 = refine(model, q2, field, hull_pts, scale=scale)
    if data_cost(model, q2, field, hull_pts, scale) < data_cost(model, q, field, hull_pts, scale):
        return q2, c2
    targets.swap_legs = False
    return q, cost


def _fit_heading(fw, targets: _Targets, skel, model, field, hull_pts, rng, P, P0, w_target, n_starts, scale,
                 try_legs: bool):
    """Step 6 for one heading: initial pose from the targets, refinement, arm restarts, polish
    (``scale``: the global scale's bounds; ``try_legs``: also the legs the other way round, for a
    sure heading only: with two headings the other one reads the legs the other way already, and
    a torso turned round fits a hull about as well).

    Returns (q (43,), cost, fw, initial points (20, 3) m, (point indices, targets))."""
    targets.swap_legs = False  # each heading reads the legs' sides afresh
    idx, X, w, R = targets.for_heading(fw)
    chi0 = np.zeros(skel.n_dofs)
    ang = skel.joint_angles(skel.root, R)
    rot_cols = [c for c in skel.segment_dofs(skel.root) if c >= 3]
    if ang is not None:
        chi0[rot_cols] = ang
    pel = P0[P["pelvis"]]
    chi0[:3] = X[0] - pel
    chi = skel.fit_points(X, idx, chi0=chi0, weights=w, rng=rng, n_random=6, max_iter=60)
    q0 = np.r_[chi, 1.0]
    q, cost = refine(model, q0, field, hull_pts, targets=(idx, X, w), w_target=w_target, scale=scale)
    # the targets only guide: the polish trusts the volumes
    q, cost = refine(model, q, field, hull_pts, scale=scale)
    if len(targets.legs) == 2 and try_legs:
        q, cost = _legs_other_way(fw, targets, skel, model, field, hull_pts, rng, chi0, w_target, scale, q, cost)
    q, cost = arm_restarts(model, q, field, hull_pts, rng,
                            lambda flip, fw=fw: targets.for_heading(fw, flip), dict(targets.arm_tip), n_starts,
                            scale=scale)
    return q, cost, fw, model.points(q0), (idx, X)


def _polish(q, fw, targets: _Targets, model, field, hull_pts, rng, n_starts: int, scale):
    """The last stage (after the best heading's fit): the polish under the lower-bias chamfer
    (:data:`POLISH_HULL_WEIGHT`, :data:`POLISH_CAP`, no prior, to convergence), the arms'
    restarts once more under it (its minima are not the search's: an arm folded the wrong way
    shows only there), a second polish, then the trunk's and head's restarts
    (:func:`~.refine.chain_restarts`). Returns ``(q (43,), cost)``."""
    chamfer = {"w_hull": POLISH_HULL_WEIGHT, "cap": POLISH_CAP}
    q, _ = refine(model, q, field, hull_pts, scale=scale, prior=0.0, iters=POLISH_ITERS, **chamfer)
    targets.for_heading(fw)  # the arm tips of this heading
    q, _ = arm_restarts(model, q, field, hull_pts, rng, lambda flip: targets.for_heading(fw, flip),
                        dict(targets.arm_tip), n_starts, scale=scale, **chamfer)
    q, _ = refine(model, q, field, hull_pts, scale=scale, prior=0.0, iters=POLISH_ITERS, **chamfer)
    return chain_restarts(model, q, field, hull_pts, rng, CHAIN_STARTS, scale=scale, **chamfer)


def _agreement(model, q, field, hull_volume: float, body_volume: float) -> dict:
    """The fitted body against its hull: ``outside``, the fraction of its sample farther than
    :data:`OUTSIDE_BY` outside the hull, and ``volume_ratio``, how many bodies of the fitted size
    the hull's volume (m^3) would hold (above 1 by phantom volume; far above: a chair, furniture)."""
    d_out, _ = field(model.pose(q)[0])
    return {"outside": float(np.mean(d_out > OUTSIDE_BY)),
            "volume_ratio": hull_volume / (body_volume * float(q[42]) ** 3)}


def fit_skeleton_to_hull(hull, *, height: float | None = None, rng: np.random.Generator,
                         w_target: float = 0.2, n_starts: int = 6, return_info: bool = False):
    """The default skeleton fitted to a frame-0 visual hull (see the module docstring).

    With the height read from the hull and the fitted scale more than :data:`RESTATURE` from 1,
    the fit is done again with the body built at the stature it found (height x scale, as a given
    height). Why: the default body's proportions are those of its height (a short MakeHuman
    body's legs are shorter for its height), and the hull's extent is not the stature of a
    subject who does not stand upright, which the scale corrects only as a whole.

    Parameters
    ----------
    hull : hullcap.carve.Hull
        Visual hull of a subject standing roughly upright (z up).
    height : float, optional
        The subject's standing height in m if known (default: the hull's height, which assumes
        the subject stands upright). Given, it also bounds the body's global scale to
        1 +- :data:`GIVEN_HEIGHT_SCALE` (else :data:`~hullcap.autofit.refine.SCALE_RANGE`).
    rng : numpy.random.Generator
        Drives the model and hull samples.
    w_target, n_starts : float, int
        Weight of the initial targets in the first refinement; random in-limit starts per arm.
    return_info : bool
        Also return a dict of diagnostics.

    Returns
    -------
    points : (20, 3) float
        Metres, in the skeleton spec's point order.
    info : dict
        Only with ``return_info``: heading, height (read from the hull or given), scale, tips
        found, fit cost; after a second fit at the fitted stature also ``stature`` (m) and
        ``first_scale``.
    """
    if not isinstance(rng, np.random.Generator):
        raise HullcapError("fit_skeleton_to_hull: rng must be a numpy Generator")
    pts, info = _fit(hull, height, rng, w_target, n_starts)
    if height is None and abs(info["scale"] - 1.0) > RESTATURE:
        read, first_scale = info["height"], info["scale"]
        pts, info = _fit(hull, read * first_scale, rng, w_target, n_starts)
        # the height stays the one read from the hull: the plausibility check compares the
        # bones with an adult of that height, as without the second fit
        info.update(stature=info["height"] * info["scale"], first_scale=first_scale, height=read)
    return (pts, info) if return_info else pts


def _fit(hull, height, rng, w_target: float, n_starts: int):
    """:func:`fit_skeleton_to_hull` once: ``(points (20, 3), info)``."""
    from ..skeleton import Skeleton
    from ..skeleton_spec import load_spec, point_names

    names = point_names()
    P = {n: i for i, n in enumerate(names)}
    occ, origin, vs, g, ijk, centers, zmin, H_hull, H = _hull_frame(hull, height)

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
    paths = {t: centers[tree_path(pred, t)][::-1] for t in tips}  # root -> tip
    info: dict = {"height": H, "hull_height": H_hull, "tips": len(tips)}
    head, arms, legs = _classify_tips(tips, paths, centers, root, depth, d_tip, H, vs, info)
    if height is None:
        H_hull = H = info["height"] = _standing_height(centers, head, arms, zmin, vs, H)

    # --- default body and bone lengths
    P0, mpts, mlab, body_volume = model_sample(H, rng)

    def L(a: str, b: str) -> float:
        return float(np.linalg.norm(P0[P[a]] - P0[P[b]]))

    L_fore = L("left_wrist", "left_elbow")
    lengths = {"hand": L("left_hand_end", "left_wrist"), "fore": L_fore,
               "foot": L("left_toe_end", "left_ankle"), "shank": L("left_ankle", "left_knee"),
               "head": L("head_top", "neck"), "thigh": L("left_knee", "left_hip")}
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

    fwd, sure = _heading(legs, paths, lengths, band, zrel, centers, root, H, info)
    targets = _Targets(P=P, P0=P0, paths=paths, centers=centers, root=root, zmin=zmin, H=H, H_hull=H_hull,
                       head=head, arms=arms, legs=legs, elbow_tips=elbow_tips, lengths=lengths, fwd=fwd)
    skel = Skeleton.from_points(P0, load_spec())
    model = BodyModel(skel, mpts, mlab)
    field = HullField(occ, origin, vs)
    hull_pts = centers[rng.choice(len(centers), size=min(len(centers), 4000), replace=False)]

    headings = [fwd] if sure else [fwd, -fwd]
    scale = SCALE_RANGE if height is None else (1.0 - GIVEN_HEIGHT_SCALE, 1.0 + GIVEN_HEIGHT_SCALE)
    best = None
    for fw in headings:
        res = _fit_heading(fw, targets, skel, model, field, hull_pts, rng, P, P0, w_target, n_starts, scale, sure)
        if best is None or res[1] < best[1]:
            best = res
    q, cost, fw, init_pts, tg = best
    q, cost = _polish(q, fw, targets, model, field, hull_pts, rng, n_starts, scale)
    info.update(init_points=init_pts, targets=tg,
                tip_points={"head": None if head is None else centers[head].tolist(),
                            "arms": [centers[t].tolist() for t in arms],
                            "legs": [centers[t].tolist() for t in legs]})
    pts = model.points(q)
    info.update(_agreement(model, q, field, float(occ.sum()) * vs ** 3, body_volume))
    info.update(cost=float(cost), scale=float(q[42]), forward=np.r_[fw, 0.0].tolist(),
                chi=q[:42].tolist())
    return pts, info
