"""Label-free recovery of a lost limb (a frame the confidence check flags).

Once a forearm has left its data the likelihood cannot bring it back by itself: the target is
labelled by the model, so the voxels near the wrong forearm become "forearm" and the real
forearm's voxels take the torso's label (measured on the synthetic 09_11 run: the right arm left
at frame ~6 and stayed away; :mod:`hullcap.track.confidence` sees it). The search here uses the
hull alone, per limb ``L`` (an arm: upper arm, forearm, hand; a leg: thigh, shank, foot):

- the **core points** of ``L``: its template voxels within ``core_factor`` × the segment's
  radius of its own bone at the template pose, so that voxels the template segmentation gave a
  limb from the body it touched (a forearm resting on the hip) do not vote;
- ``U``: the hull voxels (a subsample) more than ``UNEXPLAINED_M`` from every posed template
  voxel of the *other* segments, the data no other part of the model accounts for;
- the **score** of a pose: the mean distance (capped at ``cap``) by which the posed core points
  lie outside the hull (averaged per segment, so that the hand or foot weighs as much as the
  upper arm or thigh), plus the mean distance (capped) from each point of ``U`` to the nearest
  posed core point: a limb in the right place is inside the hull and covers ``U``.

A limb is tried when its segments' worst outside fraction is above ``trigger_outside`` or the
frame's unexplained fraction is above ``trigger_unexplained``; its DOFs alone are searched by an
annealed particle filter (:func:`hullcap.track.apf.annealed_search`, plain APF, the other DOFs
held) on the score, with the self-intersection test; the result is kept when it lowers the
score to at most ``accept_ratio`` of the current pose's. The tracker then polishes a recovered
pose with a labelled pass (:meth:`hullcap.track.tracker.Tracker.step`).

The triggers and ``skip_below`` were chosen on synthetic takes (MPJPE and speed with and
without recovery: docs/design-notes/geometry.md). At the true pose the score's terms are a few
centimetres, and the trigger fires on the template's own segmentation errors too; the
acceptance rules keep those frames as they were.

:func:`score_reference` is the plain numpy twin of the numba score kernel (tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from ..errors import HullcapError
from ..spatial.grid import GridPack
from ..spatial.lookup import pack_lookup
from ..spatial.records import inverse_scales
from .confidence import UNEXPLAINED_M

__all__ = ["LIMBS", "LimbRecovery", "RecoveryOptions", "score_reference"]

#: The chains searched as one limb, proximal first.
LIMBS = (("left_arm", ("left_upper_arm", "left_forearm", "left_hand")),
         ("right_arm", ("right_upper_arm", "right_forearm", "right_hand")),
         ("left_leg", ("left_thigh", "left_shank", "left_foot")),
         ("right_leg", ("right_thigh", "right_shank", "right_foot")))


@dataclass
class RecoveryOptions:
    """Settings of :class:`LimbRecovery` (metres, radians). ``enabled``: try recovery at all;
    trigger_outside / trigger_unexplained: see the module docstring; core_factor: the core
    radius in segment radii; n_core: core points kept per limb; n_hull: hull points examined;
    cap: the distances' cap; n_layers, n_particles: the limb search; grid_spacing: the node
    spacing of the core points' candidate grids (the coverage term's nearest points); std_joint: its layer-0
    diffusion of the limb's joint angles; accept_ratio: the score ratio a recovery must reach;
    skip_below: a triggered limb whose score (m) is already this low is not searched (at the
    true pose the score is 0.02-0.035 m, a lost limb's 0.04-0.17: tests/test_recover.py and a
    scratch comparison of tracked and true poses on the walk and run floors)."""

    enabled: bool = True
    trigger_outside: float = 0.10
    trigger_unexplained: float = 0.01
    core_factor: float = 1.2
    n_core: int = 400
    n_hull: int = 5000
    cap: float = 0.10
    n_layers: int = 8
    n_particles: int = 100
    grid_spacing: float = 0.02
    std_joint: float = 0.5
    accept_ratio: float = 0.7
    skip_below: float = 0.03

    def validate(self) -> None:
        if not (self.core_factor > 0 and self.cap > 0 and self.grid_spacing > 0 and self.n_core >= 10
                and self.n_hull >= 100
                and self.n_layers >= 1 and self.n_particles >= 4 and self.std_joint > 0
                and 0 < self.accept_ratio <= 1):
            raise HullcapError(f"track: invalid recovery settings {self}")


@njit(cache=True)
def _field_at(field, origin, vs, x, y, z, cap):
    nx, ny, nz = field.shape
    i = int(np.floor((x - origin[0]) / vs))
    j = int(np.floor((y - origin[1]) / vs))
    k = int(np.floor((z - origin[2]) / vs))
    if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
        return cap
    return min(field[i, j, k], cap)


@njit(parallel=True, cache=True)
def _score_kernel(T, seg, P, field, origin, vs, U, cap, segs, rec, off, shape, g_origin, g_h, out):
    """out[n] = mean over the limb's segments s of mean_{i: seg[i] = s} min(outside(T[n, s] P[i]), cap)
    + mean_u min(min_{s in segs} |T[n, s]⁻¹ u − nearest core point of s|, cap), the second term's
    nearest points from the core points' rest-frame candidate grids (rec, off, shape, g_origin,
    g_h: one per segment, indexed by segment; fine or lattice records, :func:`pack_lookup`)."""
    N = T.shape[0]
    m = P.shape[0]
    nu = U.shape[0]
    S = T.shape[1]
    iq = inverse_scales(shape)
    for n in prange(N):
        osum = np.zeros(S)
        ocnt = np.zeros(S)
        for i in range(m):
            s = seg[i]
            x = T[n, s, 0, 0] * P[i, 0] + T[n, s, 0, 1] * P[i, 1] + T[n, s, 0, 2] * P[i, 2] + T[n, s, 0, 3]
            y = T[n, s, 1, 0] * P[i, 0] + T[n, s, 1, 1] * P[i, 1] + T[n, s, 1, 2] * P[i, 2] + T[n, s, 1, 3]
            z = T[n, s, 2, 0] * P[i, 0] + T[n, s, 2, 1] * P[i, 1] + T[n, s, 2, 2] * P[i, 2] + T[n, s, 2, 3]
            osum[s] += _field_at(field, origin, vs, x, y, z, cap)
            ocnt[s] += 1.0
        o = 0.0
        k = 0
        for s in range(S):
            if ocnt[s] > 0:
                o += osum[s] / ocnt[s]
                k += 1
        c = 0.0
        for u in range(nu):
            best = cap
            for e in range(segs.shape[0]):
                s = segs[e]
                # u in s's rest frame: Rᵀ (u − t)
                ax, ay, az = U[u, 0] - T[n, s, 0, 3], U[u, 1] - T[n, s, 1, 3], U[u, 2] - T[n, s, 2, 3]
                x = T[n, s, 0, 0] * ax + T[n, s, 1, 0] * ay + T[n, s, 2, 0] * az
                y = T[n, s, 0, 1] * ax + T[n, s, 1, 1] * ay + T[n, s, 2, 1] * az
                z = T[n, s, 0, 2] * ax + T[n, s, 1, 2] * ay + T[n, s, 2, 2] * az
                best = min(best, pack_lookup(rec, off[s], shape[s, 0], shape[s, 1], shape[s, 2], g_origin[s, 0],
                                              g_origin[s, 1], g_origin[s, 2], g_h[s], iq[s], x, y, z)[3])
            c += best
        out[n] = o / k + (c / nu if nu > 0 else 0.0)


def score_reference(T, seg, P, field, origin, vs, U, cap, grids=None) -> np.ndarray:
    """Plain numpy twin of the score kernel: T (N, S, 4, 4), seg (m,) segment of each core point
    P (m, 3) (rest frame), field (X, Y, Z) outside distance m on voxels of size ``vs`` from
    ``origin``, U (u, 3) hull points; returns (N,) metres. ``grids``: {segment: KnnGrid of its
    core points} for the coverage term as the kernel computes it; None: exact nearest points."""
    T = np.asarray(T, dtype=np.float64)
    Ts = T[:, seg]
    X = np.einsum("nmij,mj->nmi", Ts[:, :, :3, :3], P) + Ts[:, :, :3, 3]
    idx = np.floor((X - origin) / vs).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < np.array(field.shape)), axis=2)
    o = np.full(X.shape[:2], cap)
    ii = idx[inside]
    o[inside] = np.minimum(field[ii[:, 0], ii[:, 1], ii[:, 2]], cap)
    out = np.mean([o[:, seg == s].mean(axis=1) for s in np.unique(seg)], axis=0)
    if len(U):
        if grids is None:
            d = np.sqrt(((X[:, None, :, :] - U[None, :, None, :]) ** 2).sum(-1)).min(axis=2)
        else:
            d = np.full((len(T), len(U)), np.inf)
            for s, g in grids.items():
                R, t = T[:, s, :3, :3], T[:, s, :3, 3]
                rest = np.einsum("nji,nuj->nui", R, U[None] - t[:, None, :])
                d = np.minimum(d, g.query(rest.reshape(-1, 3)).reshape(len(T), len(U)))
        out = out + np.minimum(d, cap).mean(axis=1)
    return out


class _Scorer:
    """The search's likelihood: ``T (N, S, 4, 4) -> (score (N,), score broadcast (N, S))``;
    ``pack``: the limb's core-point grids (:class:`hullcap.track.likelihood._GridPack`)."""

    def __init__(self, seg, P, field, origin, vs, U, cap, n_segments, pack):
        self.seg, self.P, self.field, self.origin = seg, P, field, origin
        self.vs, self.U, self.cap, self.S = float(vs), U, float(cap), n_segments
        self.pack = pack
        self.segs = np.array([s for s, g in enumerate(pack.grids) if g is not None], np.int64)

    def __call__(self, T):
        T = np.ascontiguousarray(T, dtype=np.float64)
        out = np.empty(len(T))
        pk = self.pack
        _score_kernel(T, self.seg, self.P, self.field, self.origin, self.vs, self.U, self.cap, self.segs,
                      pk.records, pk.offset, pk.shape, pk.origin, pk.spacing, out)
        return out, np.repeat(out[:, None], self.S, axis=1)


class LimbRecovery:
    """Per-take recovery state built from a :class:`hullcap.template.Template` and the tracker's
    skeleton ``sk``, labeller (:class:`hullcap.track.labels.GridLabeller`) and
    self-intersection test; :meth:`recover` runs on one frame."""

    def __init__(self, template, sk, labeller, collision=None, options: RecoveryOptions | None = None,
                 seed: int = 0):
        from ..mesh.segment import segment_geometry

        self.options = RecoveryOptions() if options is None else options
        self.options.validate()
        self.sk, self.labeller, self.collision = sk, labeller, collision
        names = list(sk.segment_names)
        centres, labels = template.voxel_centers, template.voxel_labels
        geo = segment_geometry(template.points)
        radius = (template.info.get("segmentation", {}) or {}).get("radius") or {}
        rng = np.random.default_rng([int(seed) % 2**32, 2])
        self.limbs = []
        for limb, chain in LIMBS:
            segs = [names.index(n) for n in chain]
            P, seg = [], []
            for s in segs:
                own = centres[labels == s]
                if not len(own):
                    continue
                d = geo.bone_distance(own)[:, s]
                r = float(radius.get(names[s], np.median(d)))
                core = own[d <= self.options.core_factor * r]
                if len(core) < 5:
                    core = own[np.argsort(d)[:max(5, len(own) // 4)]]
                P.append(core)
                seg.append(np.full(len(core), s))
            P, seg = np.concatenate(P), np.concatenate(seg)
            if len(P) > self.options.n_core:
                keep = np.sort(rng.choice(len(P), self.options.n_core, replace=False))
                P, seg = P[keep], seg[keep]
            dofs = np.concatenate([sk.segment_dofs(s) for s in segs])
            # the coverage term's nearest core points: rest-frame candidate grids reaching the cap
            # (beyond it every distance is capped anyway), in place of |U| x |P| distances
            pack = GridPack([(P[seg == s], self.options.grid_spacing, self.options.cap)
                              if np.any(seg == s) else None for s in range(len(names))])
            self.limbs.append({"name": limb, "segments": np.array(segs), "dofs": dofs,
                               "P": np.ascontiguousarray(P, dtype=np.float64), "seg": seg.astype(np.int64),
                               "grids": pack})

    def _field(self, hull):
        from ..distance import distance_transform

        vs = hull.grid.voxel_size
        pad = int(np.ceil(self.options.cap / vs)) + 1  # room for distances up to the cap
        occ, lo = hull.occupancy_box()
        field = distance_transform(np.pad(occ, pad)) * vs
        return field, hull.grid.origin + (lo - pad) * vs, vs

    def triggered(self, outside, unexplained) -> list[int]:
        """Indices into :data:`LIMBS` of the limbs to try for a frame's agreement."""
        o = self.options
        if unexplained > o.trigger_unexplained:
            return list(range(len(self.limbs)))
        return [k for k, lb in enumerate(self.limbs) if np.max(outside[lb["segments"]]) > o.trigger_outside]

    def recover(self, hull, chi, outside, unexplained, rng, views=None, evidence=None) -> tuple[np.ndarray, dict]:
        """The pose (42,) after trying the triggered limbs of a frame (its hull, pose ``chi``,
        agreement ``outside`` (S,) and ``unexplained``) and ``{limb: [score before, after, kept]}``.

        With ``views`` (:class:`hullcap.track.views.ViewCoverage`) and ``evidence(T, segments)``
        (the mask cells the model posed by ``T`` without ``segments`` leaves uncovered, (C, h, w)),
        ``U`` keeps only the voxels on such cells in some camera: phantom volume, which every
        camera shows covered by the body, does not draw a limb into it."""
        from .apf import APFConfig, annealed_search

        o = self.options
        todo = self.triggered(outside, unexplained)
        info = {}
        if not todo:
            return chi, info
        field, origin, vs = self._field(hull)
        H = hull.centers[::max(1, len(hull.centers) // o.n_hull)]
        chi = np.array(chi, dtype=np.float64)
        for k in todo:
            lb = self.limbs[k]
            T0 = self.sk.fk(chi)[0]
            T = T0.copy()
            T[lb["segments"], :3, 3] += 1e3  # the limb out of the way: what the rest explains
            U = H[self.labeller.label(H, T)[1] > UNEXPLAINED_M]
            if views is not None and evidence is not None and len(U):
                U = U[views.uncovered(U, evidence(T0, lb["segments"]))]
            U = np.ascontiguousarray(U)
            scorer = _Scorer(lb["seg"], lb["P"], field, origin, vs, U, o.cap, len(self.sk.segment_names), lb["grids"])
            before = float(scorer(T0[None])[0][0])
            if before <= o.skip_below:
                info[lb["name"]] = [round(before, 5), round(before, 5), False]
                continue
            scale = np.zeros(self.sk.n_dofs)
            scale[lb["dofs"]] = 1.0
            cfg = APFConfig(n_layers=o.n_layers, n_particles=o.n_particles, method="apf", output="better",
                            std_joint=o.std_joint, std_translation=0.0, std_root_rotation=0.0,
                            std_scale=scale, seed=None)
            res = annealed_search(chi, self.sk, scorer, cfg, rng, chi_pred=chi, collision=self.collision)
            after = float(res.D)
            kept = bool(after <= o.accept_ratio * before)
            if kept:
                chi = np.asarray(res.chi, dtype=np.float64)
            info[lb["name"]] = [round(before, 5), round(after, 5), kept]
        return chi, info
