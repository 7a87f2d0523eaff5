"""The per-frame pose search: annealed particle filter with local memorization (paper section 5).

:func:`annealed_search` runs Deutscher & Reid's annealed particle filter (APF) over the 42-DOF
pose ``chi`` for one frame:

1. Layer 0's particles are the prediction (``chi_pred``, e.g. constant velocity, else
   ``chi_prev``) diffused with per-DOF Gaussian noise of std ``σ_0`` (:meth:`APFConfig.dof_std`:
   ``std_translation`` m for tx, ty, tz, ``std_root_rotation`` rad for the global rotation,
   ``std_joint`` rad for every joint angle, each times ``std_scale[k]`` when given), then clipped
   to the limits (full-turn DOFs wrapped). The undiffused prediction is particle 0.
2. Every layer ``m = 0 … M−1``: all particles are evaluated in one batch (``skeleton.fk`` → the
   likelihood ``(D, Dst)``, eqs. 5–7; self-intersecting ones, :mod:`hullcap.track.collision`,
   get ``D = inf``); ``β_m`` is set by bisection so that the effective particle count
   ``(Σw)² / Σw²`` of ``w = exp(−β_m D)`` is ``survival`` × the valid particles (Deutscher's
   particle survival rate α, 0.5 by default); the layer's particles are resampled by ``w``
   (systematic resampling) and diffused with std ``σ_{m+1} = σ_0 · shrink^{m+1}`` (``shrink``
   defaults to ``√survival``: Deutscher's covariance ``P_m = α P_{m−1}``), then clipped.
3. The output is the final layer's weighted mean (the default, evaluated once more so that
   ``D`` and ``Dst`` describe it), the best particle seen (lowest ``D`` over all layers), or
   whichever of the two has the lower ``D`` (``output``: "mean", "best", "better"). The mean is
   the default: near the optimum the likelihood is flat along a few DOFs (head and hand
   twists), and averaging over the final layer beats its luckiest sample there (measured:
   docs/design-notes/track.md).

Local memorization (``method="apf-lm"``, the default): across layers, per segment ``s``, the
particle with the lowest ``Dst_s`` seen so far is remembered (with its posed joints). After each
layer's evaluation up to two *combination particles* are built from that memory; they join the
next layer (evaluated with its diffused particles in one likelihood call and weighted with them;
the last layer's are evaluated after it, where they can still be the best particle):

- the **mean combination**: for each segment its own DOFs (``skeleton.segment_dofs``; the root
  owns the translation and global rotation) taken from that segment's best particle;
- the **articulated combination**: every named point taken from the best particle of the
  segment whose transform places it (a joint is placed by its parent segment, an end point by
  its own segment, the root's points by the root), and each segment's marker
  (:meth:`hullcap.skeleton.Skeleton.markers`, a point off its bone) from that segment's best
  particle, and the pose fitted to those points by ``skeleton.fit_points(..., robust=False)``
  starting from the best particle so far. Without the markers a segment's twist about its bone
  (a forearm's, a hand's) moves none of the points, and the fit left it wherever the start had
  it, for the constant-velocity prediction to extrapolate (docs/design-notes/track.md).

The budget stays that of plain APF: with ``K`` combination particles, ``N − K`` particles are
diffused per layer, so both methods evaluate ``M · N`` poses (plus one for a "better"/"mean"
output). Resampling draws from the whole layer, combinations included, so a combination that
fits well seeds the next layer; one that fits badly gets no weight, which is the same as
having replaced the layer's worst particle. Evaluating the combinations with the next layer
rather than with their own halves the likelihood calls per search (the small two-particle
batches were mostly overhead), and it tracked better (docs/design-notes/track.md).

:func:`annealed_search` reads as its steps: :func:`_start_pose`, :func:`_anneal` (the layers)
and :func:`_output`, over one :class:`_Search` (evaluations and the best particle).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from ..errors import HullcapError

__all__ = ["APFConfig", "METHODS", "OUTPUTS", "SearchResult", "SegmentMemory", "annealed_search", "beta_reference", "effective_fraction",
           "place_segment", "predict_constant_velocity", "solve_beta", "systematic_resample"]

#: the search methods: the plain annealed particle filter, and with local memorization
METHODS = ("apf", "apf-lm")
#: what a search returns: its best particle, the weighted mean, or the better of the two
OUTPUTS = ("best", "mean", "better")


@dataclass
class APFConfig:
    """Settings of :func:`annealed_search` (units: metres and radians).

    n_layers (M), n_particles (N, evaluations per layer), survival (α: the effective fraction of
    particles each layer keeps; sets β_m). Diffusion: ``std_translation`` (m, per axis),
    ``std_root_rotation`` (rad, the 3 global rotation DOFs), ``std_joint`` (rad, the 36 joint
    angles), ``std_scale`` optional (42,) per-DOF multipliers, ``shrink`` the per-layer std
    factor (None: √survival). ``method``: "apf" or "apf-lm" (local memorization);
    ``n_combinations``: combination particles per layer in apf-lm (1: articulated only,
    2: articulated and mean); ``fit_iterations``: LM iterations of the articulated fit.
    ``output``: "mean" (the final layer's weighted mean; the best particle if the mean
    self-intersects), "best" or "better" (the lower D of the two). ``collision_threshold``:
    reject a particle whose self-intersection score exceeds it (only when a detector is
    passed; ``inf`` disables). ``keep_prediction``: the undiffused prediction is a layer-0
    particle. ``seed``: used when no generator is passed to :func:`annealed_search`.
    """

    n_layers: int = 10
    n_particles: int = 100
    survival: float = 0.5
    std_translation: float = 0.04
    std_root_rotation: float = 0.08
    std_joint: float = 0.15
    std_scale: np.ndarray | None = None
    shrink: float | None = None
    method: str = "apf-lm"
    n_combinations: int = 2
    fit_iterations: int = 30
    output: str = "mean"
    collision_threshold: float = 0.2
    keep_prediction: bool = True
    seed: int | None = 0

    def validate(self, n_dofs: int = 42) -> None:
        """Raise :class:`HullcapError` for settings that cannot run."""
        if self.n_layers < 1:
            raise HullcapError(f"APF: n_layers must be ≥ 1, got {self.n_layers}")
        if self.method not in METHODS:
            raise HullcapError(f"APF: method {self.method!r} is not one of {METHODS}")
        if self.output not in OUTPUTS:
            raise HullcapError(f"APF: output {self.output!r} is not one of {OUTPUTS}")
        if not 0.0 < self.survival < 1.0:
            raise HullcapError(f"APF: survival must be in (0, 1), got {self.survival}")
        if not 0 <= self.n_combinations <= 2:
            raise HullcapError(f"APF: n_combinations must be 0, 1 or 2, got {self.n_combinations}")
        k = self.n_combinations if self.method == "apf-lm" else 0
        if self.n_particles - k < 2:
            raise HullcapError(f"APF: n_particles {self.n_particles} leaves fewer than 2 diffused "
                               f"particles beside {k} combinations")
        for name in ("std_translation", "std_root_rotation", "std_joint"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise HullcapError(f"APF: {name} must be finite and ≥ 0, got {v}")
        if self.std_scale is not None:
            s = np.asarray(self.std_scale, dtype=np.float64)
            if s.shape != (n_dofs,) or not np.all(np.isfinite(s)) or np.any(s < 0):
                raise HullcapError(f"APF: std_scale must be ({n_dofs},) finite and ≥ 0")
        if self.shrink is not None and not 0.0 < self.shrink <= 1.0:
            raise HullcapError(f"APF: shrink must be in (0, 1], got {self.shrink}")

    def dof_std(self, skeleton) -> np.ndarray:
        """Layer-0 diffusion std (42,) per DOF: metres for translation, radians for angles."""
        std = np.full(skeleton.n_dofs, float(self.std_joint))
        std[:3] = self.std_translation
        root_rot = [c for c in skeleton.segment_dofs(skeleton.root) if c >= 3]
        std[root_rot] = self.std_root_rotation
        if self.std_scale is not None:
            std = std * np.asarray(self.std_scale, dtype=np.float64)
        return std

    @property
    def layer_shrink(self) -> float:
        """The per-layer std factor (``shrink``, default √survival)."""
        return float(np.sqrt(self.survival)) if self.shrink is None else float(self.shrink)


@dataclass
class SearchResult:
    """What :func:`annealed_search` found (metres, radians).

    chi (42,) the output pose, D its distance (eq. 7) and Dst (15,) its per-segment distances
    (eq. 5); output: which estimate it is ("best" or "mean"). chi_best/D_best: the lowest-D
    particle seen; chi_mean: the final layer's weighted mean (D_mean: its D when it was
    evaluated, inf when it self-intersects, else nan). particles (N, 42), particle_D (N,) (inf
    for rejected particles) and weights (N,) (normalized): the final layer. betas (M,),
    survival (M,) the effective fraction each β_m achieved, layer_best_D (M,) the lowest D of
    each layer, combination_D (M, K) the D of the combination particles built from the memory
    after each layer (apf-lm, in the order articulated, mean; K = 0 for apf; inf when
    rejected): they are evaluated with the next layer's particles and take part in its
    weighting, the last layer's after it. n_evaluations: poses
    evaluated; n_rejected: particles rejected by the self-intersection test;
    n_collision_suspended: layers in which every particle collided (test suspended there).
    """

    chi: np.ndarray
    D: float
    Dst: np.ndarray
    output: str
    chi_best: np.ndarray
    D_best: float
    chi_mean: np.ndarray
    D_mean: float
    particles: np.ndarray
    particle_D: np.ndarray
    weights: np.ndarray
    betas: np.ndarray
    survival: np.ndarray
    layer_best_D: np.ndarray
    combination_D: np.ndarray
    n_evaluations: int
    n_rejected: int
    n_collision_suspended: int = 0
    config: APFConfig = field(default_factory=APFConfig)


# --------------------------------------------------------------------------- annealing helpers

def effective_fraction(D: np.ndarray, beta: float) -> float:
    """Effective particle fraction ``(Σw)² / (n Σw²)`` of ``w = exp(−β D)`` over the n finite D."""
    d = np.asarray(D, dtype=np.float64)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return 0.0
    w = np.exp(-beta * (d - d.min()))
    return float(w.sum() ** 2 / (len(d) * (w * w).sum()))


@njit(cache=True)
def _beta_kernel(d, target, iterations):
    """:func:`beta_reference`'s bisection on d ≥ 0 (min 0, spread > 0) in one compiled loop."""
    n = len(d)
    mean = d.mean()
    spread = np.sqrt(((d - mean) ** 2).mean())

    def frac(b):
        s = 0.0
        s2 = 0.0
        for i in range(n):
            w = np.exp(-b * d[i])
            s += w
            s2 += w * w
        return s * s / (n * s2)

    lo, hi = 1e-3 / spread, 1.0 / spread
    while frac(hi) > target and hi < 1e12:
        hi *= 4.0
    if frac(lo) < target:
        return lo
    llo, lhi = np.log(lo), np.log(hi)
    for _ in range(iterations):
        mid = 0.5 * (llo + lhi)
        if frac(np.exp(mid)) > target:
            llo = mid
        else:
            lhi = mid
    return np.exp(0.5 * (llo + lhi))


def solve_beta(D: np.ndarray, survival: float, *, iterations: int = 60) -> float:
    """The β ≥ 0 whose weights ``exp(−β D)`` keep an effective fraction ``survival`` of the
    finite ``D`` (N,) (metres): bisection on log β (the fraction falls monotonically with β,
    from 1 at β = 0 to 1/n as β → ∞). Returns 0 when all D are equal (every β gives 1).
    Compiled (:func:`_beta_kernel`; :func:`beta_reference` is the plain twin: timings in
    docs/design-notes/track.md)."""
    d = np.asarray(D, dtype=np.float64)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return 0.0
    d = d - d.min()
    if not float(d.std()) > 0.0:
        return 0.0
    return float(_beta_kernel(np.ascontiguousarray(d), max(float(survival), 1.0 / len(d) + 1e-12), int(iterations)))


def beta_reference(D: np.ndarray, survival: float, *, iterations: int = 60) -> float:
    """Plain numpy :func:`solve_beta` (the reference :func:`_beta_kernel` is tested against)."""
    d = np.asarray(D, dtype=np.float64)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return 0.0
    d = d - d.min()
    spread = float(d.std())
    if spread <= 0.0:
        return 0.0
    target = max(float(survival), 1.0 / len(d) + 1e-12)

    def frac(b):
        w = np.exp(-b * d)
        return w.sum() ** 2 / (len(d) * (w * w).sum())

    lo, hi = 1e-3 / spread, 1.0 / spread
    while frac(hi) > target and hi < 1e12:
        hi *= 4.0
    if frac(lo) < target:
        return lo
    llo, lhi = np.log(lo), np.log(hi)
    for _ in range(iterations):
        mid = 0.5 * (llo + lhi)
        if frac(np.exp(mid)) > target:
            llo = mid
        else:
            lhi = mid
    return float(np.exp(0.5 * (llo + lhi)))


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (n,) drawn by systematic (low-variance) resampling of normalized ``weights``."""
    w = np.asarray(weights, dtype=np.float64)
    c = np.cumsum(w)
    c /= c[-1]
    pos = (rng.random() + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, pos, side="right"), len(w) - 1)


# --------------------------------------------------------------------------- the search

class SegmentMemory:
    """Local memorization: per segment, the lowest ``Dst_s`` seen and the particle that had it.

    ``D`` (S,) metres (inf until a valid particle was seen), ``chi`` (S, 42) those particles,
    ``points`` (S, 20, 3) their posed named points. :meth:`update` with each evaluated batch;
    :meth:`mean_combination` and :meth:`articulated_combination` build the combination particles.
    """

    def __init__(self, skeleton):
        self.skeleton = skeleton
        S, nP = len(skeleton.segment_names), len(skeleton.point_names)
        self.D = np.full(S, np.inf)
        self.chi = np.zeros((S, skeleton.n_dofs))
        self.points = np.zeros((S, nP, 3))
        self.place = place_segment(skeleton)

    def update(self, X, Dst, points=None, valid=None) -> None:
        """Remember, per segment, the best of particles ``X`` (N, 42) by ``Dst`` (N, S) metres;
        ``points`` (N, 20, 3) their posed named points (None: computed), ``valid`` (N,) bool
        (None: all; rejected particles are never remembered)."""
        X = np.asarray(X, dtype=np.float64)
        Dst = np.asarray(Dst, dtype=np.float64)
        valid = np.ones(len(X), bool) if valid is None else np.asarray(valid, bool)
        Dv = np.where(valid[:, None] & np.isfinite(Dst), Dst, np.inf)
        if len(X) == 0 or not np.isfinite(Dv).any():
            return
        k = np.argmin(Dv, axis=0)
        better = np.flatnonzero(Dv[k, np.arange(Dv.shape[1])] < self.D)
        if len(better) == 0:
            return
        P = self.skeleton.points(X) if points is None else np.asarray(points, dtype=np.float64)
        for s in better:
            self.D[s] = Dv[k[s], s]
            self.chi[s] = X[k[s]]
            self.points[s] = P[k[s]]

    def _filled(self, chi_fallback):
        chi, pts = self.chi.copy(), self.points.copy()
        missing = ~np.isfinite(self.D)
        if missing.any():  # no valid particle yet for these segments: they take the fallback pose
            if chi_fallback is None:
                raise HullcapError("segment memory: segments without a remembered particle "
                                   "and no fallback pose")
            chi[missing] = chi_fallback
            pts[missing] = self.skeleton.points(np.asarray(chi_fallback, dtype=np.float64))
        return chi, pts

    def mean_combination(self, chi_fallback=None) -> np.ndarray:
        """(42,): each segment's own DOFs from its best particle (the root's: translation and
        global rotation), in limits. Segments not seen yet take ``chi_fallback``'s DOFs."""
        chi, _ = self._filled(chi_fallback)
        sk = self.skeleton
        # column c is segment dof_segment[c]'s (every column is some segment's)
        return sk.clip(chi[sk.dof_segment, np.arange(sk.n_dofs)])

    def joint_targets(self, chi_fallback=None) -> np.ndarray:
        """(20, 3): each named point from the best particle of the segment that places it."""
        _, pts = self._filled(chi_fallback)
        return pts[self.place, np.arange(len(self.place))]

    def articulated_combination(self, chi0, max_iter: int = 30) -> np.ndarray:
        """(42,): the in-limit pose whose named points best match :meth:`joint_targets` and
        whose segment markers match those of each segment's best particle, by
        ``skeleton.fit_points(..., robust=False)`` (one Levenberg–Marquardt polish from ``chi0``,
        which also fills segments not seen yet)."""
        chi0 = np.asarray(chi0, dtype=np.float64)
        tgt = self.joint_targets(chi0)
        sk = self.skeleton
        # and each segment's marker from its best particle: its twist, which no joint shows
        chi, _ = self._filled(chi0)
        S = len(sk.segment_names)
        mk = sk.markers(sk.fk(chi)[0][np.arange(S), np.arange(S)][None])[0]
        idx = np.concatenate([np.arange(len(sk.point_names)), len(sk.point_names) + np.arange(S)])
        return sk.fit_points(np.concatenate([tgt, mk]), idx, chi0=chi0, robust=False, max_iter=max_iter)


def place_segment(skeleton) -> np.ndarray:
    """(20,) the segment whose transform places each named point: a segment's proximal joint is
    placed by its parent (the joint's own rotations leave it fixed), an end point by its own
    segment, the root's joint by the root."""
    pos = np.array(skeleton.point_segment, dtype=np.int64)
    for s in range(len(skeleton.segment_names)):
        if skeleton.parents[s] >= 0:
            pos[skeleton.segment_joint[s]] = skeleton.parents[s]
    return pos


def _wrap_towards(X: np.ndarray, ref: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """X (…, 42) with periodic columns shifted by whole turns to lie within π of ref (42,)."""
    X = np.array(X, dtype=np.float64)
    d = X[..., periodic] - ref[periodic]
    X[..., periodic] = ref[periodic] + (d + np.pi) % (2 * np.pi) - np.pi
    return X


def annealed_search(chi_prev, skeleton, likelihood, config: APFConfig | None = None,
                    rng: np.random.Generator | None = None, *, chi_pred=None,
                    collision=None) -> SearchResult:
    """One frame's pose search by annealed particle filtering (with local memorization).

    When every particle of a layer intersects (a target that itself self-touches, a template
    whose cylinders are too fat) the test is suspended for that layer rather than leaving no
    particle (counted in ``n_collision_suspended``).

    Parameters
    ----------
    chi_prev : ndarray, shape (42,)
        The previous frame's pose.
    skeleton : hullcap.skeleton.Skeleton
        The skeleton.
    likelihood : callable
        ``T (N, 15, 4, 4) -> (D (N,), Dst (N, 15))`` in metres, e.g. a
        :class:`hullcap.track.likelihood.Likelihood` after ``set_target``.
    config : APFConfig, optional
        The settings (default :class:`APFConfig`).
    rng : numpy.random.Generator, optional
        The generator (None: ``default_rng(config.seed)``).
    chi_pred : ndarray, shape (42,), optional
        The prediction to search around (e.g. ``chi_prev + (chi_prev − chi_prev2)``, clipped
        here), default chi_prev.
    collision : hullcap.track.collision.SelfIntersection, optional
        Rejects self-intersecting particles (None: no test).

    Returns
    -------
    SearchResult

    References
    ----------
    Paper section 5 (APF with local memorization); eqs. 1-3 (poses to segment transforms,
    :meth:`hullcap.skeleton.Skeleton.fk`), eq. 4 (self-intersection,
    :class:`hullcap.track.collision.SelfIntersection`), eqs. 5-7 (D,
    :class:`hullcap.track.likelihood.Likelihood`), eq. 8 (the weights,
    :func:`hullcap.track.likelihood.weights`).
    """
    cfg = APFConfig() if config is None else config
    cfg.validate(skeleton.n_dofs)
    if rng is None:
        rng = np.random.default_rng(cfg.seed)
    pred = _start_pose(chi_prev, chi_pred, skeleton)
    search = _Search(skeleton, likelihood, cfg, collision, pred)
    layers = _anneal(search, pred, rng)
    return _output(search, layers)


def _start_pose(chi_prev, chi_pred, skeleton) -> np.ndarray:
    """The prediction (42,) the search starts around (``chi_pred``, else ``chi_prev``), checked
    and clipped to the limits."""
    n_dofs = skeleton.n_dofs
    chi_prev = np.asarray(chi_prev, dtype=np.float64)
    if chi_prev.shape != (n_dofs,) or not np.all(np.isfinite(chi_prev)):
        raise HullcapError(f"APF: chi_prev must be a finite ({n_dofs},) vector, got shape {chi_prev.shape}")
    pred = chi_prev if chi_pred is None else np.asarray(chi_pred, dtype=np.float64)
    if pred.shape != (n_dofs,) or not np.all(np.isfinite(pred)):
        raise HullcapError(f"APF: chi_pred must be a finite ({n_dofs},) vector, got shape {pred.shape}")
    return skeleton.clip(pred)


class _Search:
    """One search's evaluations (counts of evaluated, rejected particles and suspended layers)
    and the best particle seen (``best``: ``D``, ``chi``, ``Dst``)."""

    def __init__(self, skeleton, likelihood, cfg: APFConfig, collision, pred: np.ndarray):
        self.skeleton, self.likelihood, self.cfg, self.collision = skeleton, likelihood, cfg, collision
        self.stats = {"evals": 0, "rejected": 0, "suspended": 0}
        self.best = {"D": np.inf, "chi": pred.copy(), "Dst": np.full(len(skeleton.segment_names), np.inf)}

    def evaluate(self, X):
        """``(D (N,), Dst (N, S), points (N, 20, 3), ok (N,))`` of particles X (N, 42); ``ok``:
        finite and not self-intersecting."""
        T, P = self.skeleton.fk(X)
        D, Dst = self.likelihood(T)
        D = np.array(D, dtype=np.float64)
        Dst = np.array(Dst, dtype=np.float64)
        self.stats["evals"] += len(X)
        ok = np.isfinite(D)
        if self.collision is not None and np.isfinite(self.cfg.collision_threshold):
            w, _ = self.collision.scores(T)
            ok &= ~(w > self.cfg.collision_threshold)
        return D, Dst, P, ok

    def track_best(self, X, D, Dst, ok) -> None:
        best = self.best
        if ok.any():
            i = int(np.argmin(np.where(ok, D, np.inf)))
            if D[i] < best["D"]:
                best.update(D=float(D[i]), chi=X[i].copy(), Dst=Dst[i].copy())


def _anneal(search: _Search, pred: np.ndarray, rng: np.random.Generator) -> dict:
    """The layers: evaluate, remember (apf-lm), weight by ``β_m``, resample and diffuse; the
    final layer's particles ``X``, ``Dv``, weights ``w`` and the per-layer records."""
    skeleton, cfg, stats = search.skeleton, search.cfg, search.stats
    n_dofs = skeleton.n_dofs
    lm = cfg.method == "apf-lm"
    K = cfg.n_combinations if lm else 0
    n_diff = cfg.n_particles - K
    std0 = cfg.dof_std(skeleton)
    shrink = cfg.layer_shrink
    memory = SegmentMemory(skeleton) if lm else None

    X = pred + std0 * rng.standard_normal((n_diff, n_dofs))
    if cfg.keep_prediction:
        X[0] = pred
    X = skeleton.clip(X)

    M = cfg.n_layers
    betas, surv, layer_best = np.zeros(M), np.zeros(M), np.full(M, np.inf)
    comb_D = np.full((M, K), np.inf)
    # the combination particles built from the memory after layer m join layer m + 1's batch (one
    # likelihood call per layer instead of two); the last layer's are evaluated after it
    pending = np.zeros((0, n_dofs))
    for m in range(M):
        Xb = np.concatenate([X, pending]) if len(pending) else X
        D, Dst, P, ok = search.evaluate(Xb)
        n_rej = int((~ok & np.isfinite(D)).sum())
        suspended = not ok.any()
        if suspended:
            stats["suspended"] += 1
            ok = np.isfinite(D)
        search.track_best(Xb, D, Dst, ok)
        if lm:
            memory.update(Xb, Dst, P, ok)
            if len(pending):
                comb_D[m - 1] = np.where(ok[len(X):], D[len(X):], np.inf)
            pending = _combinations(memory, search.best["chi"], K, cfg.fit_iterations)
        X = Xb
        stats["rejected"] += n_rej
        if not ok.any():
            raise HullcapError("APF: no particle could be evaluated (all distances non-finite)")
        Dv = np.where(ok, D, np.inf)
        layer_best[m] = Dv.min()
        betas[m] = solve_beta(Dv, cfg.survival)
        surv[m] = effective_fraction(Dv, betas[m])
        w = np.zeros(len(D))
        w[ok] = np.exp(-betas[m] * (Dv[ok] - Dv[ok].min()))
        w /= w.sum()
        if m == M - 1:
            break
        idx = systematic_resample(w, n_diff, rng)
        std = std0 * shrink ** (m + 1)
        X = skeleton.clip(X[idx] + std * rng.standard_normal((n_diff, n_dofs)))
    if lm and len(pending):
        Dc, Dstc, _, okc = search.evaluate(pending)
        if not okc.any() and stats["suspended"]:
            okc = np.isfinite(Dc)
        stats["rejected"] += int((~okc & np.isfinite(Dc)).sum())
        search.track_best(pending, Dc, Dstc, okc)
        comb_D[M - 1] = np.where(okc, Dc, np.inf)
    return {"X": X, "Dv": Dv, "w": w, "betas": betas, "survival": surv, "layer_best": layer_best,
            "comb_D": comb_D}


def _output(search: _Search, layers: dict) -> SearchResult:
    """The search's answer: the final layer's weighted mean (evaluated once more) or the best
    particle (``cfg.output``), with every record of the layers."""
    skeleton, cfg, best, stats = search.skeleton, search.cfg, search.best, search.stats
    X, w = layers["X"], layers["w"]
    periodic = np.asarray(skeleton.periodic, dtype=bool)
    ref = best["chi"]
    chi_mean = skeleton.clip(np.einsum("n,nk->k", w, _wrap_towards(X, ref, periodic)))
    D_mean, Dst_mean = np.nan, None
    if cfg.output in ("mean", "better"):
        Dm, Dstm, _, okm = search.evaluate(chi_mean[None])
        D_mean = float(Dm[0]) if okm[0] else np.inf
        Dst_mean = Dstm[0]
    # a mean that self-intersects (or falls off the likelihood) is never the answer
    use_mean = bool(np.isfinite(D_mean) and (cfg.output == "mean" or D_mean < best["D"]))
    return SearchResult(
        chi=chi_mean if use_mean else best["chi"].copy(),
        D=D_mean if use_mean else best["D"],
        Dst=Dst_mean if use_mean else best["Dst"],
        output="mean" if use_mean else "best",
        chi_best=best["chi"].copy(), D_best=best["D"], chi_mean=chi_mean, D_mean=D_mean,
        particles=X, particle_D=layers["Dv"], weights=w, betas=layers["betas"], survival=layers["survival"],
        layer_best_D=layers["layer_best"], combination_D=layers["comb_D"], n_evaluations=stats["evals"],
        n_rejected=stats["rejected"], n_collision_suspended=stats["suspended"],
        config=replace(cfg))


def _combinations(memory: SegmentMemory, chi_best, K, fit_iterations):
    """(K, 42) combination particles from the per-segment memory: [articulated, mean]."""
    out = []
    if K >= 1:
        out.append(memory.articulated_combination(chi_best, fit_iterations))
    if K >= 2:
        out.append(memory.mean_combination(chi_best))
    return np.array(out).reshape(K, -1)


def predict_constant_velocity(chi_prev, chi_prev2, skeleton, damping: float = 1.0) -> np.ndarray:
    """A constant-velocity prediction ``chi_prev + damping (chi_prev − chi_prev2)`` (42,), in
    limits; full-turn DOFs take the short way round (a step across ±π is not a full turn)."""
    a = np.asarray(chi_prev, dtype=np.float64)
    b = _wrap_towards(np.asarray(chi_prev2, dtype=np.float64), a, np.asarray(skeleton.periodic, bool))
    return skeleton.clip(a + float(damping) * (a - b))
