"""One frame of articulated tracking (paper sections 2.2-5): :class:`Tracker`.

The tracker holds the take's state (skeleton, likelihood, self-intersection test, ICP, labeller),
built from the segmented template whose rest configuration is the template frame's pose
(``chi = 0``, :meth:`Tracker.first`). :meth:`Tracker.step` tracks a frame ``t`` from its visual
hull and the poses of ``t−1`` and ``t−2``, as its passes in the paper's order:

1. **label pose** (:meth:`Tracker._choose_label_pose`): the pose that labels the hull,
   ``label_pose="best"``: whichever of ``χ_{t−1}``, the damped constant-velocity prediction and
   the undamped one the hull fits best by a label-free chamfer distance (:meth:`Tracker.hull_fit`);
2. **a labelled pass** (:meth:`Tracker._labelled_pass`): **label** the hull's voxels by the
   template posed there (each takes the label of the nearest moved template voxel, section 2.2,
   :class:`~hullcap.track.labels.GridLabeller`; ``labels_from="vertices"``: the nearest mesh
   vertex; optionally the extremity repair), **sample** them (octree sample, section 3),
   **target** the likelihood (eqs. 5-7), **search** by the annealed particle filter with local
   memorization from the damped constant-velocity prediction, rejecting self-intersecting
   particles (sections 4.2 and 5, :mod:`hullcap.track.apf`), then **icp**: ICP of each
   segment's template voxels against its labelled voxels and a joint fit
   (:mod:`hullcap.track.icp`), kept when ``D`` improves, and (``untwist``) each elbow's twist
   about its upper arm moved to the shoulder;
3. **relabel** (:meth:`Tracker._relabel_pass`): a second labelled pass with labels from this
   frame's own estimate, a shorter annealing with less diffusion, kept when its ``D`` is lower
   than the first estimate's under the same labels;
4. **confidence** (:meth:`Tracker.agreement`, :mod:`hullcap.track.confidence`): the pose
   against the hull without labels;
5. **recover** (:meth:`Tracker._recover_pass`): a limb far outside the hull, or much of the
   hull unexplained: that limb's DOFs searched against the hull alone
   (:mod:`hullcap.track.recover`), polished by a labelled pass, kept when the confidence rises;
6. **rescue** (:meth:`Tracker._rescue_pass`): when ``D`` jumps over ``rescue_jump`` × the
   recent median, a second label hypothesis labelled by ``χ_{t−1}``, kept when its ``D`` under
   its own labels is lower and the hull agrees no worse.

With the frame's cameras and masks (``views``, :mod:`hullcap.track.views`) the passes use
per-camera evidence, which a sparse rig's phantom volume cannot fake: the template's phantom voxels
are left out of the model, the agreement counts only hull voxels some camera shows uncovered,
the label pose, the recovery and the rescue are judged by the share of mask cells the
pose leaves uncovered (:meth:`Tracker.silhouette_miss`), (``phantom``) the target leaves out
the voxels every camera shows covered, and (``silhouette`` > 0, off by default) every pass
ranks poses by ``D + λ m``, ``m`` the share of mask cells the posed sample leaves uncovered
(:mod:`hullcap.track.silhouette`): a body yawed or a limb laid into the phantom volume fits the
hull as well as the true pose but leaves silhouette uncovered.

:meth:`Tracker.feed_back` is the paper's loop (section 6): the surface stage's refined pose
replaces the tracked one where the hull agrees no worse. Every pass draws from the frame's
generator in this order, so a frame is reproducible from its seed. Why each pass (measured):
docs/design-notes/track.md.
"""

from __future__ import annotations

import time

import numpy as np

from ..rigid import pose_points
from .apf import APFConfig, annealed_search, predict_constant_velocity
from .confidence import confidence
from .frame import STAGES, FrameResult, FrameWork, diffusion_scaled
from .labels import GridLabeller
from .options import TrackOptions
from .silhouette import SilhouetteLikelihood, SilhouetteTerm, sample_spacing

__all__ = ["STAGES", "FrameResult", "Tracker", "diffusion_scaled"]

#: The unexplained hull fraction above which :meth:`Tracker.agreement` asks the cameras.
VIEWS_ABOVE = 0.005

class Tracker:
    """The per-take tracking state, built from a :class:`hullcap.template.Template`;
    :meth:`step` tracks one frame.

    Parameters
    ----------
    template : hullcap.template.Template
        The segmented template of the first tracked frame.
    config : APFConfig, optional
        The search settings (default :class:`~hullcap.track.apf.APFConfig`).
    options : TrackOptions, optional
        The per-frame choices (default :class:`~hullcap.track.options.TrackOptions`).
    seed : int
        The run's seed (the collision sample's generator is seeded by ``(seed, 0)``).
    views : hullcap.track.views.ViewCoverage, optional
        The template frame's: with ``options.views``, where ``options.views_min_phantom`` of the
        template is phantom (:func:`~hullcap.track.views.template_phantom`), that is dropped and ``use_views`` set.
    """

    def __init__(self, template, config: APFConfig | None = None, options: TrackOptions | None = None,
                 seed: int = 0, views=None):
        from ..sampling import octree_sample
        from .collision import SelfIntersection
        from .icp import SegmentICP
        from .likelihood import Likelihood

        self.config = APFConfig() if config is None else config
        self.options = TrackOptions() if options is None else options
        self.options.validate()
        self.use_views = False  # per-camera evidence: on a rig whose hull holds phantom volume
        self._sample_spacing = None  # metres, the silhouette term's cell (on first use)
        if views is not None and self.options.views:
            from .views import template_phantom, without_phantom
            ph = template_phantom(template, views)
            if ph.mean() >= self.options.views_min_phantom:
                template, self.use_views = without_phantom(template, ph), True
        self.template = template
        self.sk = template.skeleton()
        self.config.validate(self.sk.n_dofs)
        self.n_segments = len(self.sk.segment_names)
        centres, labels = template.voxel_centers, template.voxel_labels
        self.centres, self.labels = centres, labels
        # the template's properties compute their arrays on each access
        self.sample = (template.sample_centers, template.sample_labels)
        self.likelihood = Likelihood(*self.sample,
                                     tpl_dense=(centres, labels))
        rng = np.random.default_rng([int(seed) % 2**32, 0])
        pick = octree_sample(template.voxel_ijk, labels, rng, rate=self.options.collision_rate,
                             n_segments=self.n_segments)
        self.collision = SelfIntersection(self.sk, centres[pick], labels[pick])
        self.icp = SegmentICP(centres, labels, n_segments=self.n_segments)
        self.labeller = GridLabeller(self.likelihood.template_grids, centres, labels)
        self.expected_counts = np.bincount(labels, minlength=self.n_segments)
        self.recovery = None
        if self.options.recover:
            from .recover import LimbRecovery, RecoveryOptions

            ropt = RecoveryOptions(trigger_outside=self.options.recover_outside,
                                   trigger_unexplained=self.options.recover_unexplained,
                                   skip_below=self.options.recover_skip_below)
            self.recovery = LimbRecovery(template, self.sk, self.labeller, self.collision, ropt, seed=seed)

    # -- labelling
    def label(self, centres: np.ndarray, chi: np.ndarray) -> np.ndarray:
        """Labels (N,) of hull voxel centres (N, 3) by the template posed at ``chi`` (42,)."""
        from scipy.spatial import cKDTree

        from ..labelling import repair_extremities

        T, P = self.sk.fk(chi)
        self._last_distance = None  # this labelling's distances (not_phantom reuses them)
        if self.options.labels_from == "voxels":
            lab, self._last_distance = self.labeller.label(centres, T)[:2]
        else:
            src, src_lab = self.template.vertices, self.template.vertex_labels
            posed = pose_points(T, src_lab, src)
            # scipy's single-threaded tree: pykdtree's OpenMP pool stalls right after numba's
            # parallel kernels on a small machine (docs/design-notes/track.md)
            lab = src_lab[cKDTree(posed).query(centres, k=1)[1]]
        if self.options.repair:
            lab = repair_extremities(centres, lab, P, spec=self.sk.spec, expected_counts=self.expected_counts)
        return np.asarray(lab, dtype=np.int64)

    def set_target(self, hull, labels: np.ndarray, rng: np.random.Generator) -> None:
        from ..sampling import octree_sample

        pick = octree_sample(hull.ijk, labels, rng, rate=self.options.sample_rate, n_segments=self.n_segments)
        centres = hull.centers
        self.likelihood.set_target(centres[pick], labels[pick], (centres, labels))

    def evaluate(self, chi: np.ndarray) -> tuple[float, np.ndarray]:
        """``(D, Dst (15,))`` of ``chi`` (42,) against the current target, metres (eqs. 7, 5)."""
        D, Dst = self.likelihood(self.sk.fk(chi)[0][None])
        return float(D[0]), Dst[0]

    def agreement(self, hull, chi: np.ndarray, n_hull: int = 6000, views=None) -> tuple[np.ndarray, float]:
        """Label-free agreement of pose ``chi`` (42,) with the hull
        (:mod:`hullcap.track.confidence`): ``(outside (S,), unexplained)``, the fraction of each
        segment's template sample more than 2 cm outside the hull and of (up to ``n_hull``)
        hull voxels more than 4 cm from every posed template voxel; with ``views``
        (:class:`~hullcap.track.views.ViewCoverage`) only those that fall on mask pixels the
        posed model leaves uncovered in some camera count (phantom volume is not unexplained)."""
        from ..distance import capped_distance
        from .confidence import OUTSIDE_M, UNEXPLAINED_M

        ijk = hull.ijk
        occ, lo = hull.occupancy_box()
        vs = hull.grid.voxel_size
        T = self.sk.fk(chi)[0]
        tp, tl = self.sample
        posed = pose_points(T, tl, tp)
        idx = np.floor((posed - hull.grid.origin) / vs).astype(np.int64) - lo
        r = int(np.ceil(OUTSIDE_M / vs)) + 1
        out_pt = capped_distance(occ, idx, r) * vs > OUTSIDE_M + 1e-9
        S = self.n_segments
        n = np.bincount(tl, minlength=S)
        outside = np.bincount(tl, weights=out_pt, minlength=S) / np.maximum(n, 1)
        step = max(1, len(ijk) // n_hull)
        hp = hull.centers[::step]
        far = self.labeller.label(hp, T)[1] > UNEXPLAINED_M
        # below VIEWS_ABOVE the filter could move the confidence by at most 0.05: not worth a frame's
        # splatting on a dense rig, where that is all the phantom volume there is
        if views is not None and views.n_cameras and far.mean() > VIEWS_ABOVE:
            far[far] = views.uncovered(hp[far], self.view_evidence(views, T))
        return outside, float(far.mean())

    def silhouette_miss(self, views, chi: np.ndarray) -> float:
        """The share of the frame's mask cells (all cameras) that the template posed at ``chi``
        (42,) leaves uncovered (:meth:`view_evidence`): 0 for a pose explaining every silhouette."""
        ev = self.view_evidence(views, self.sk.fk(chi)[0])
        return float(ev.sum() / max(1, int(views.masks.sum())))

    def better(self, fr: FrameWork, cand, ref) -> bool:
        """Whether hypothesis ``cand = (chi, outside (S,), unexplained)`` agrees with the frame
        better than ``ref``: with the frame's views, it leaves fewer mask cells uncovered
        (:meth:`silhouette_miss`, by over 1e-4) and its mean outside share is at most 0.02 higher
        (the mean: one bad template segment misleads the worst); else a higher confidence."""
        if fr.views is not None and fr.views.n_cameras:
            return bool(self.silhouette_miss(fr.views, cand[0]) < self.silhouette_miss(fr.views, ref[0]) - 1e-4
                        and np.mean(cand[1]) <= np.mean(ref[1]) + 0.02)
        return bool(confidence(cand[1], cand[2])[0] > confidence(ref[1], ref[2])[0] + 1e-9)

    def view_evidence(self, views, T: np.ndarray, without=()) -> np.ndarray:
        """The mask cells (C, h, w) the template posed by segment transforms ``T`` (S, 4, 4)
        leaves uncovered in each camera (:meth:`~hullcap.track.views.ViewCoverage.evidence`),
        the segments ``without`` left out of the model."""
        key = (T.tobytes(), tuple(without))
        if key not in views.cache:  # a frame asks again for the same pose (relabel, agreement)
            keep = ~np.isin(self.labels, np.asarray(without, dtype=np.int64))
            views.cache[key] = views.evidence_posed(T, self.labels[keep], self.centres[keep])
        return views.cache[key]

    def hull_fit(self, hull, chis: np.ndarray, cap: float = 0.05, n_hull: int = 3000) -> np.ndarray:
        """Label-free distance (K,) metres between the template posed by each pose ``chis`` (K, 42)
        and the hull: the mean over (up to ``n_hull``) hull voxels of the distance to the nearest
        posed template voxel, plus the mean over the template sample of the posed points'
        distance outside the hull, each distance capped at ``cap`` (a chamfer distance)."""
        from ..distance import capped_distance

        ijk = hull.ijk
        occ, lo = hull.occupancy_box()
        vs = hull.grid.voxel_size
        r = int(np.ceil(cap / vs))
        step = max(1, len(ijk) // n_hull)
        hp = hull.centers[::step]
        tp, tl = self.sample
        out = np.empty(len(chis))
        for k, chi in enumerate(np.atleast_2d(chis)):
            T = self.sk.fk(chi)[0]
            cov = np.minimum(self.labeller.label(hp, T)[1], cap).mean()
            posed = pose_points(T, tl, tp)
            idx = np.floor((posed - hull.grid.origin) / vs).astype(np.int64) - lo
            d = np.minimum(capped_distance(occ, idx, r) * vs, cap)
            out[k] = cov + d.mean()
        return out

    def first(self, hull, rng: np.random.Generator, views=None) -> FrameResult:
        """The template frame: ``chi = 0`` by construction; its D against the frame's target."""
        t0 = time.perf_counter()
        chi = np.zeros(self.sk.n_dofs)
        lab = self.label(hull.centers, chi)
        t1 = time.perf_counter()
        self.set_target(hull, lab, rng)
        t2 = time.perf_counter()
        D, Dst = self.evaluate(chi)
        sec = {"carve": 0.0, "label": t1 - t0, "sample": 0.0, "target": t2 - t1, "search": 0.0, "icp": 0.0}
        outside, unexplained = self.agreement(hull, chi, views=views if self.use_views else None)
        return FrameResult(chi, self.sk.points(chi), D, Dst, sec,
                           {"template_frame": True, "outside": outside, "unexplained": unexplained})


    def step(self, hull, chi_prev: np.ndarray, chi_prev2: np.ndarray, rng: np.random.Generator,
             D_recent=None, views=None) -> FrameResult:
        """Track one frame from its hull and the two previous poses, pass by pass (module docstring).

        Parameters
        ----------
        hull : hullcap.carve.Hull
            The frame's visual hull.
        chi_prev, chi_prev2 : ndarray, shape (42,)
            The poses of t−1 and t−2.
        rng : numpy.random.Generator
            The frame's generator (every random step of every pass).
        D_recent : array_like, optional
            The tracked frames' ``D`` so far (metres, oldest first), for the rescue's jump test
            (None: no rescue).
        views : hullcap.track.views.ViewCoverage, optional
            The frame's cameras and masks: the agreement counts only the hull voxels some camera
            shows uncovered, (``options.phantom``) the labelled target leaves out the hull
            voxels far from the label pose that every camera shows covered (phantom volume),
            and (``options.silhouette`` > 0) every pass ranks poses by ``D + λ m``
            (:meth:`silhouette_term`).

        Returns
        -------
        FrameResult
            ``D`` and ``Dst`` are eq. 7's and eq. 5's (without the silhouette term; its share
            ``m`` in ``info["silhouette_miss"]``); ``seconds["carve"]`` is left 0 (the caller carves).

        References
        ----------
        Paper sections 2.2 (labels), 3 (sampling), 4.1 (eqs. 1-3, the poses'
        :meth:`~hullcap.skeleton.Skeleton.fk`), 4.2 (eq. 4, self-intersection), 5 (APF with local
        memorization, :func:`~hullcap.track.apf.annealed_search`; eqs. 5-7 the distance, eq. 8
        the weights), each pass: :meth:`_choose_label_pose`, :meth:`_labelled_pass`,
        :meth:`_relabel_pass`, :meth:`_recover_pass`, :meth:`_rescue_pass`.
        """
        fr = FrameWork(hull, rng, views if self.use_views else None)
        base, term = self.likelihood, self.silhouette_term(fr)
        if term is not None:  # every pass of this frame ranks poses by D + λ m (module docstring)
            self.likelihood = SilhouetteLikelihood(base, term, self.options.silhouette)
        try:
            self._passes(fr, chi_prev, chi_prev2, D_recent)
        finally:
            self.likelihood = base
        D, Dst = float(fr.D), np.asarray(fr.Dst, dtype=np.float64)
        if term is not None:  # the run's D stays eq. 7's
            miss = float(term(self.sk.fk(fr.chi)[0][None])[0])
            fr.info["silhouette_miss"] = miss
            D, Dst = D - self.options.silhouette * miss, Dst - self.options.silhouette * miss
        return FrameResult(fr.chi, self.sk.points(fr.chi), D, Dst, fr.seconds, fr.info)

    def silhouette_term(self, fr: FrameWork):
        """The frame's :class:`~hullcap.track.silhouette.SilhouetteTerm` where ``views`` apply and
        ``options.silhouette`` > 0 (None elsewhere): its cells about the sample's spacing."""
        if not (self.options.silhouette > 0 and fr.views is not None and fr.views.n_cameras
                and len(fr.hull.centers)):
            return None
        if self._sample_spacing is None:
            self._sample_spacing = sample_spacing(self.sample[0])
        return SilhouetteTerm(fr.views.cams, fr.views.raw_masks, *self.sample, self._sample_spacing,
                              fr.hull.centers.mean(axis=0))

    def _hull_D(self, fr: FrameWork) -> float:
        """Eq. 7's D of the frame's estimate, without the silhouette term the passes rank by."""
        if not isinstance(self.likelihood, SilhouetteLikelihood):
            return float(fr.D)
        return float(fr.D) - self.likelihood.weight * float(self.likelihood.term(self.sk.fk(fr.chi)[0][None])[0])

    def _passes(self, fr: FrameWork, chi_prev: np.ndarray, chi_prev2: np.ndarray, D_recent) -> None:
        """The passes of :meth:`step` on ``fr``, in order; its estimate and info updated in place."""
        o, hull = self.options, fr.hull
        pred = predict_constant_velocity(chi_prev, chi_prev2, self.sk, o.prediction_damping)
        label_at = self._choose_label_pose(fr, chi_prev, chi_prev2, pred)
        fr.estimate(*self._labelled_pass(fr, label_at, chi_prev, pred, self.config, ""))
        # the relabel pass and the polish of a recovered pose: shorter, half the diffusion
        cfg2 = diffusion_scaled(self.config, o.relabel_std, n_layers=o.relabel_layers)
        if o.relabel:
            self._relabel_pass(fr, cfg2)
        fr.outside, fr.unexplained = self.agreement(hull, fr.chi, views=fr.views)
        fr.lap("icp")
        if self.recovery is not None and self.recovery.triggered(fr.outside, fr.unexplained):
            self._recover_pass(fr, cfg2)
        if (o.rescue_jump > 0 and D_recent is not None and len(D_recent) >= 3
                and self._hull_D(fr) > o.rescue_jump * float(np.median(D_recent[-o.rescue_window:]))):
            self._rescue_pass(fr, chi_prev, cfg2)
        fr.info["outside"], fr.info["unexplained"] = fr.outside, fr.unexplained

    def _choose_label_pose(self, fr: FrameWork, chi_prev, chi_prev2, pred) -> np.ndarray:
        """The pose that labels the hull (``options.label_pose``).

        Parameters
        ----------
        fr : FrameWork
            The frame's work (``info["label_candidate"]``: the index of the chosen candidate).
        chi_prev, chi_prev2 : (42,) ndarray
            The poses of t−1 and t−2.
        pred : (42,) ndarray
            The damped constant-velocity prediction.

        Returns
        -------
        (42,) ndarray
            ``"previous"``: ``chi_prev``; ``"prediction"``: the prediction damped by
            ``label_damping``; ``"best"``: of ``chi_prev``, ``pred`` and the undamped prediction
            the one with the lowest :meth:`hull_fit` (label-free).
        """
        o = self.options
        if o.label_pose == "previous":
            return chi_prev
        if o.label_pose == "prediction":
            return predict_constant_velocity(chi_prev, chi_prev2, self.sk, o.label_damping)
        # the candidate that the hull itself supports best (label-free score): a wrong
        # velocity extrapolates the last frame's error, no velocity lags behind the motion
        cands = np.array([chi_prev, pred, predict_constant_velocity(chi_prev, chi_prev2, self.sk, 1.0)])
        scores = self.hull_fit(fr.hull, cands)
        if fr.views is not None and fr.views.n_cameras:
            # a metre per unit of uncovered mask: the hull's phantom volume fits a wrong limb as well
            scores = scores + np.array([self.silhouette_miss(fr.views, c) for c in cands])
        fr.info["label_candidate"] = int(np.argmin(scores))
        return cands[int(np.argmin(scores))]

    def _labelled_pass(self, fr: FrameWork, label_pose, start, prediction, config: APFConfig, tag: str):
        """Label, sample, target, search and refine once.

        Parameters
        ----------
        fr : FrameWork
            The frame's work (its hull, generator, ``info`` and clock).
        label_pose : (42,) ndarray
            The pose whose posed template labels the hull (section 2.2).
        start, prediction : (42,) ndarray
            The search's start and the pose it searches around.
        config : APFConfig
            The search settings.
        tag : str
            Names the pass in ``info`` (``D_search<tag>``, ``rejected<tag>``, ``icp_accepted<tag>``).

        Returns
        -------
        chi : (42,) ndarray
        D : float
            Eq. 7 against this pass's labels, metres.
        Dst : (15,) ndarray
            Eq. 5 per segment, metres.

        References
        ----------
        Paper sections 2.2 (labels), 3 (the octree sample), 5 (the search:
        :func:`~hullcap.track.apf.annealed_search`, eqs. 4-8).
        """
        from ..sampling import octree_sample
        from .icp import refine_pose

        o, hull, info = self.options, fr.hull, fr.info
        centres, ijk = hull.centers, hull.ijk
        lab = self.label(centres, label_pose)
        if o.phantom and fr.views is not None and fr.views.n_cameras:
            keep = self.not_phantom(centres, label_pose, fr.views, dist=self._last_distance)
            info[f"phantom{tag}"] = float(1.0 - keep.mean())
            if keep.sum() >= 0.5 * len(keep):  # a pose that far off: the hull as it is
                centres, ijk, lab = centres[keep], ijk[keep], lab[keep]
        fr.lap("label")
        pick = octree_sample(ijk, lab, fr.rng, rate=o.sample_rate, n_segments=self.n_segments)
        fr.lap("sample")
        self.likelihood.set_target(centres[pick], lab[pick], (centres, lab))
        fr.lap("target")
        res = annealed_search(start, self.sk, self.likelihood, config, fr.rng, chi_pred=prediction,
                              collision=self.collision)
        fr.lap("search")
        chi, D, Dst = res.chi, float(res.D), np.asarray(res.Dst)
        info[f"D_search{tag}"] = D
        info[f"rejected{tag}"] = int(res.n_rejected)
        if o.icp != "none":
            chi, D, Dst, ri = refine_pose(self.sk, chi, self.icp, self.likelihood, centres, lab,
                                          method=o.icp, D0=D, rounds=o.icp_rounds)
            info[f"icp_accepted{tag}"] = bool(ri["accepted"])
        if o.untwist:
            chi_u = self.sk.untwist(chi)
            if not np.array_equal(chi_u, chi):
                chi = chi_u
                D, Dst = self.evaluate(chi)
        fr.lap("icp")
        return chi, D, Dst

    def not_phantom(self, centres: np.ndarray, chi: np.ndarray, views, dist=None) -> np.ndarray:
        """bool (N,): the hull voxels (centres (N, 3)) kept in the labelled target of pose ``chi``:
        within ``options.phantom_m`` of the posed template, or beyond it and on mask pixels the
        posed model leaves uncovered in some camera (:class:`~hullcap.track.views.ViewCoverage`);
        the others are taken for phantom volume, which the silhouettes explain without them
        (``dist``: the centres' distances to the posed template voxels, when already known)."""
        T = self.sk.fk(chi)[0]
        far = (self.labeller.label(centres, T)[1] if dist is None else dist) > self.options.phantom_m
        keep = ~far
        if far.any():
            keep[far] = views.uncovered(centres[far], self.view_evidence(views, T))
        return keep

    def _relabel_pass(self, fr: FrameWork, cfg2: APFConfig) -> None:
        """A second pass labelled by this frame's own estimate, kept when its ``D`` is no higher
        than the first estimate's under the new labels (``info["relabel_kept"]``).
        Parameters
        ----------
        fr : FrameWork
            The frame's work; its estimate is updated in place.
        cfg2 : APFConfig
            The shorter search with less diffusion.
        """
        # labels from this frame's own estimate: the first pass's labels lag behind the motion
        # by the prediction's error, and the pose found for them inherits part of it
        chi1 = fr.chi
        chi2, D2, Dst2 = self._labelled_pass(fr, chi1, chi1, chi1, cfg2, "_relabel")
        D1, Dst1 = self.evaluate(chi1)  # the first pose against the new labels
        fr.lap("icp")
        if D2 <= D1:
            fr.estimate(chi2, D2, Dst2)
        else:
            fr.estimate(chi1, D1, Dst1)
        fr.info["relabel_kept"] = bool(D2 <= D1)

    def _recover_pass(self, fr: FrameWork, cfg2: APFConfig) -> None:
        """A limb away from its data: searched against the hull alone
        (:class:`~hullcap.track.recover.LimbRecovery`), the recovered pose polished by a pass
        labelled by it; kept only when the hull agrees better (``info["recover"]``,
        ``info["recovered"]``).

        Parameters
        ----------
        fr : FrameWork
            The frame's work; its estimate and agreement are updated in place.
        cfg2 : APFConfig
            The polishing pass's search settings.
        """
        hull, info = fr.hull, fr.info
        evidence = None
        if fr.views is not None and fr.views.n_cameras:
            evidence = lambda T, segs: self.view_evidence(fr.views, T, without=segs)
        chi_r, rinfo = self.recovery.recover(hull, fr.chi, fr.outside, fr.unexplained, fr.rng,
                                             views=fr.views, evidence=evidence)
        info["recover"] = rinfo
        if any(v[2] for v in rinfo.values()):
            chi3, D3, Dst3 = self._labelled_pass(fr, chi_r, chi_r, chi_r, cfg2, "_recover")
            best = (fr.chi, fr.outside, fr.unexplained)
            for cand in (chi3, chi_r):
                hyp = (cand, *self.agreement(hull, cand, views=fr.views))
                if self.better(fr, hyp, best):
                    best = hyp
            info["recovered"] = best[0] is not fr.chi
            if info["recovered"]:
                chi, fr.outside, fr.unexplained = best
                if chi is chi3:
                    fr.estimate(chi, D3, Dst3)
                else:
                    fr.estimate(chi, *self.evaluate(chi))
        fr.lap("search")

    def _rescue_pass(self, fr: FrameWork, chi_prev, cfg2: APFConfig) -> None:
        """``D`` jumped: a second label hypothesis, the hull labelled by ``chi_prev``, a full
        search from it with ``rescue_std`` × the diffusion and a relabel pass from its estimate;
        kept when its ``D`` is lower and the hull agrees no worse (``info["rescue"]``,
        ``info["rescued"]``).

        Parameters
        ----------
        fr : FrameWork
            The frame's work; its estimate and agreement are updated in place.
        chi_prev : (42,) ndarray
            The pose of t−1, which labels the hull here.
        cfg2 : APFConfig
            The relabel pass's search settings.
        """
        cfg3 = diffusion_scaled(self.config, self.options.rescue_std)
        chi_a, _, _ = self._labelled_pass(fr, chi_prev, chi_prev, chi_prev, cfg3, "_rescue")
        chi_b, D_b, Dst_b = self._labelled_pass(fr, chi_a, chi_a, chi_a, cfg2, "_rescue2")
        fr.info["rescue"] = [float(fr.D), float(D_b)]
        if D_b < fr.D:
            # and the hull agrees no worse: under its own labels a lost arm can hide in the
            # torso's voxels and still score well
            o_b, u_b = self.agreement(fr.hull, chi_b, views=fr.views)
            if not self.better(fr, (fr.chi, fr.outside, fr.unexplained), (chi_b, o_b, u_b)):
                fr.estimate(chi_b, D_b, Dst_b)
                fr.outside, fr.unexplained = o_b, u_b
                fr.info["rescued"] = True
        fr.lap("search")

    def feed_back(self, r: FrameResult, hull, chi_refined: np.ndarray, views=None) -> FrameResult:
        """Frame result ``r`` with the surface stage's refined pose in place of its own when the
        hull agrees with that pose no worse (confidence, :mod:`.confidence`) and D against the
        frame's labels grows by no more than 10 %; ``info["feedback"]`` says which was kept.

        Parameters
        ----------
        r : FrameResult
            The tracked frame.
        hull : hullcap.carve.Hull
            Its visual hull.
        chi_refined : (42,) ndarray
            The surface stage's refined pose (:func:`hullcap.pipeline.surface_refiner`).

        Returns
        -------
        FrameResult

        References
        ----------
        Paper section 6.2: the refined pose starts the next frame (eqs. 10-12).
        """
        o, u = self.agreement(hull, chi_refined, views=views if self.use_views else None)
        c_new = confidence(o[None], [u])[0]
        c_old = confidence(np.asarray(r.info["outside"])[None], [r.info["unexplained"]])[0]
        D, Dst = self.evaluate(chi_refined)
        keep = bool(c_new >= c_old - 1e-9 and D <= 1.1 * r.D)
        r.info["feedback"] = keep
        if not keep:
            return r
        info = {**r.info, "outside": o, "unexplained": u}
        return FrameResult(np.asarray(chi_refined, dtype=np.float64), self.sk.points(chi_refined), float(D),
                           np.asarray(Dst, dtype=np.float64), r.seconds, info)

