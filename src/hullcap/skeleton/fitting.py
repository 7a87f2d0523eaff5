"""Fitting a pose of :class:`hullcap.skeleton.Skeleton` to named points: closed-form starts
(Kabsch for the root, swings and Procrustes down the tree), the hierarchical pass and the bounded
least-squares solves (numba Levenberg–Marquardt, scipy's ``trf`` as the reference).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from ..errors import HullcapError
from ..rigid import procrustes
from .geometry import spans_plane, swing
from .kernels import lm_kernel

__all__ = ["FittingMixin"]


class FittingMixin:
    """:class:`~hullcap.skeleton.Skeleton`'s fitting methods."""

    def _ik_root(self, chi: np.ndarray, tgt: dict) -> np.ndarray:
        """chi with its global DOFs from a Kabsch alignment (unchanged if the targets can't fix it)."""
        chi = chi.copy()
        root_cols = self.segment_dofs(self.root)
        c0 = chi.copy()
        c0[root_cols] = 0.0
        P0 = self.points(c0)
        cand = [int(p) for p in self._root_rigid if int(p) in tgt]
        if not spans_plane(np.array([tgt[p] for p in cand]).reshape(-1, 3)):
            cand = list(tgt)
        if not spans_plane(np.array([tgt[p] for p in cand]).reshape(-1, 3)):
            return chi
        # Kabsch with centroids by mean (rigid.kabsch's weighted sums round differently)
        A, B = P0[cand], np.array([tgt[p] for p in cand])
        ca, cb = A.mean(axis=0), B.mean(axis=0)
        Rg = procrustes(A - ca, B - cb)
        d = cb - Rg @ ca
        ang = self.joint_angles(self.root, Rg)
        if ang is None:
            return chi
        Jp = self.joint_centres[self.root]
        chi[[c for c in root_cols if c >= 3]] = ang
        chi[:3] = d - Jp + Rg @ Jp  # Rg (p − Jp) + Jp + t = Rg p + d
        return self.clip(chi)

    def _ik_segments(self, chi: np.ndarray, tgt: dict, segments) -> np.ndarray:
        """chi with the given (non-root) segments' joints set, in order, so that each segment's
        distal points point at their targets (a swing for one point, Procrustes for several)."""
        chi = chi.copy()
        for s in segments:
            distal = self._distal[s]
            have = [int(q) for q in distal if int(q) in tgt]
            if not have:
                continue
            T, _ = self.fk(chi)
            Tp = T[self.parents[s]]
            J = self.joint_centres[s]
            a = self.rest_points[have] - J
            b = (np.array([tgt[q] for q in have]) - Tp[:3, 3]) @ Tp[:3, :3] - J  # parent's rest frame
            R = swing(a[0], b[0]) if len(have) == 1 else procrustes(a, b)
            ang = self.joint_angles(s, R)
            if ang is None:
                continue
            cols = [c for c in self.segment_dofs(s) if c >= 3]
            chi[cols] = np.clip(ang, self.lower[cols], self.upper[cols])
        return chi

    def _solve(self, X, idx, sw, chi, cols, max_iter, solver="lm"):
        """Bounded least squares over the columns ``cols`` of chi (others fixed).

        ``solver="lm"``: the numba projected Levenberg–Marquardt kernel; ``"scipy"``: scipy's
        ``least_squares(method="trf")`` with the same analytic Jacobian (the reference; its SVD
        per iteration makes it much slower here). Returns (chi (42,), cost = ½‖r‖², evaluations).
        """
        cols = np.asarray(cols, dtype=np.int64)
        if solver == "lm":
            free = np.zeros(self.n_dofs, dtype=np.bool_)
            free[cols] = True
            out = self.clip(chi)
            cost, nev = lm_kernel(out, free, np.ascontiguousarray(idx, dtype=np.int64),
                                   np.ascontiguousarray(X), np.ascontiguousarray(sw),
                                   self._solve_lower, self._solve_upper, int(max_iter),
                                   *self._kernel_tables())
            return self.clip(out), float(cost), int(nev)
        if solver != "scipy":
            raise ValueError(f"solver must be 'lm' or 'scipy', got {solver!r}")
        sw3 = np.repeat(sw, 3)
        lo, hi = self._solve_lower[cols], self._solve_upper[cols]
        base = chi.copy()

        def full(c):
            x = base.copy()
            x[cols] = c
            return x

        def fun(c):
            return ((self.points(full(c))[idx] - X) * sw[:, None]).ravel()

        def jac(c):
            _, Jc = self.jacobian(full(c))
            return Jc[idx][:, :, cols].reshape(-1, len(cols)) * sw3[:, None]

        # scipy wants a start strictly inside finite bounds
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        c0 = np.clip(chi[cols], lo + 1e-9 * span, hi - 1e-9 * span)
        res = least_squares(fun, c0, jac=jac, bounds=(lo, hi), method="trf", max_nfev=max_iter,
                            xtol=1e-10, ftol=1e-12, gtol=1e-10)
        return self.clip(full(res.x)), float(res.cost), int(res.nfev)

    def _kernel_tables(self):
        # the named points and then the markers (point indices past the named points)
        return (self._rot_col, self._k_axes, self._k_pivot, self.order, self.parents,
                self._seg_start, self._seg_count, self._aug_point_segment, self._aug_rest,
                self._aug_dof_mask)

    def _hierarchical_pass(self, chi, X, idx, sw, w, tgt, root_ok, n_random, rng, max_iter, solver):
        """One pass down the fitting groups (see :meth:`fit_points`); returns (chi, evaluations)."""
        nfev = 0
        for segs, cols, pts in self._groups:
            is_root = self.root in segs
            # the root fixed by its own points, or (no torso points) by all of them
            sel = np.arange(len(idx)) if (is_root and not root_ok) else np.flatnonzero(np.isin(idx, pts))
            if len(sel) == 0:
                continue
            rot = cols[cols >= 3]
            starts = [chi]
            if is_root:
                if not root_ok:  # global rotation not fixed by the torso: try yaws too
                    for yaw in np.deg2rad([90.0, 180.0, -90.0]):
                        c = chi.copy()
                        c[rot[0]] += yaw
                        starts.append(self.clip(c))
            else:
                starts.append(self._ik_segments(chi, tgt, segs))
                first = np.flatnonzero(self.dof_segment[rot] == segs[0])
                lo = np.maximum(self.lower[rot], -np.pi)
                hi = np.minimum(self.upper[rot], np.pi)
                for r in range(n_random):
                    # random, made lazily: alternately every DOF of the chain, or only its
                    # first joint with the rest of the chain swung onto the targets
                    starts.append((r, first, lo, hi))
            gbest = None
            ggood = 0.5 * max(float(w[sel].sum()), 1e-12) * (1e-5) ** 2
            for c in starts:
                if isinstance(c, tuple):
                    r, first, lo, hi = c
                    c = chi.copy()
                    v = rng.uniform(lo, hi)
                    if r % 2 == 0 and len(segs) > 1:
                        c[rot[first]] = v[first]
                        c = self._ik_segments(c, tgt, segs[1:])
                    else:
                        c[rot] = v
                cg, costg, n = self._solve(X[sel], idx[sel], sw[sel], c, cols, max_iter, solver)
                nfev += n
                if gbest is None or costg < gbest[1]:
                    gbest = (cg, costg)
                if gbest[1] < ggood:  # exact: nothing left to gain
                    break
            chi = gbest[0]
        return chi, nfev

    def fit_points(self, target_points: np.ndarray, point_idx: np.ndarray | None = None,
                   chi0: np.ndarray | None = None, weights: np.ndarray | None = None, *,
                   robust: bool = True, n_random: int = 12, rng: np.random.Generator | None = None,
                   max_iter: int = 100, solver: str = "lm", return_info: bool = False):
        """The in-limit pose whose named points come closest to ``target_points`` (least squares).

        target_points: (P, 3) metres; point_idx: (P,) indices into :attr:`point_names` (None:
        all 20 in order); chi0: (42,) starting pose (None: rest); weights: (P,) ≥ 0 per point.

        Bounded least squares with the analytic Jacobian and the limits as bounds: a numba
        projected Levenberg–Marquardt (``solver="lm"``) or scipy's ``trf`` (``"scipy"``, the
        slower reference); ``max_iter`` per solve.
        With ``robust`` (the default) a hierarchical pass comes first: the global motion from a
        Kabsch alignment of the torso points, then group by group down the tree (upper torso,
        head, each limb chain) a small fit of that group's DOFs to the points it places, from
        the current values, a closed-form swing guess and ``n_random`` random in-limit starts
        (``rng``; default a fixed seed, so results are reproducible), keeping the best; then all
        42 DOFs are polished together, and the result is compared with a polish from ``chi0``.
        ``robust=False`` is the quick path for a good ``chi0`` (one polish from it); there
        ``point_idx`` may also name segment markers (:attr:`n_points_with_markers`,
        :meth:`markers`), which fix a segment's twist about its bone as well (weighted
        :attr:`MARKER_WEIGHT` unless ``weights`` are given).
        Without torso targets (pelvis, waist, hips) the global pose is fitted to all points and
        alternated with the groups for up to three rounds: best effort (most random moderate
        poses recovered exactly, the rest roughly: docs/design-notes/geometry.md).
        Full-turn DOFs run unbounded and are wrapped back (no wall at ±180°).

        Returns chi (42,), or ``(chi, info)`` with ``info = {"rms": m, "max": m, "nfev": int,
        "start": str}`` when ``return_info``.
        """
        X = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
        idx = (np.arange(len(self.point_names)) if point_idx is None
               else np.asarray(point_idx, dtype=np.int64).reshape(-1))
        if len(idx) != len(X):
            raise ValueError(f"{len(X)} target points but {len(idx)} point indices")
        n_idx = self.n_points_with_markers if not robust and solver == "lm" else len(self.point_names)
        if np.any((idx < 0) | (idx >= n_idx)):
            hint = " (segment markers only with robust=False and the lm solver)" if n_idx == len(self.point_names) else ""
            raise ValueError(f"point indices must be in [0, {n_idx}){hint}")
        if not np.all(np.isfinite(X)):
            raise HullcapError("fit_points: non-finite target points")
        if weights is None:
            w = np.where(idx >= len(self.point_names), self.MARKER_WEIGHT, 1.0)
        else:
            w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (len(X),) or np.any(~np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights must be (P,) finite and >= 0")
        sw = np.sqrt(w)
        wsum = max(float(w.sum()), 1e-12)
        good = 0.5 * wsum * (1e-5) ** 2  # cost of a 10 µm rms: nothing left to gain
        all_cols = np.arange(self.n_dofs)
        chi_start = self.clip(np.zeros(self.n_dofs) if chi0 is None else np.asarray(chi0, float))

        nfev = 0
        results = []
        if chi0 is not None or not robust:
            chi_q, cost_q, n = self._solve(X, idx, sw, chi_start, all_cols, max_iter, solver)
            nfev += n
            results.append(("chi0", chi_q, cost_q))

        if robust and (not results or results[0][2] > good):
            rng = np.random.default_rng(0) if rng is None else rng  # made only when used
            tgt = _targets_by_point(X, idx)
            chi = self._ik_root(chi_start, tgt)
            root_ok = spans_plane(np.array([tgt[int(p)] for p in self._root_rigid if int(p) in tgt]
                                            ).reshape(-1, 3))
            # without torso points the global pose and the limbs depend on each other:
            # alternate (global pose on all points, then the groups) a few rounds
            for _ in range(1 if root_ok else 3):
                chi, n = self._hierarchical_pass(chi, X, idx, sw, w, tgt, root_ok, n_random, rng,
                                                 max_iter, solver)
                nfev += n
                chi_h, cost_h, n = self._solve(X, idx, sw, chi, all_cols, max_iter, solver)
                nfev += n
                results.append(("hierarchical", chi_h, cost_h))
                if cost_h < good:
                    break
                chi = chi_h

        name, chi, _ = min(results, key=lambda r: r[2])
        if not return_info:
            return chi
        P = self.points(chi)
        if np.any(idx >= len(self.point_names)):
            P = np.concatenate([P, self.markers(self.fk(chi)[0])])
        err = np.linalg.norm(P[idx] - X, axis=1)
        info = {"rms": float(np.sqrt(np.sum(w * err**2) / wsum)), "max": float(err.max()),
                "nfev": int(nfev), "start": name}
        return chi, info


def _targets_by_point(target_points, point_idx) -> dict:
    """{point index: mean target (3,)} (a point given twice counts once, at the mean)."""
    acc: dict[int, list] = {}
    for p, x in zip(np.asarray(point_idx, int).reshape(-1),
                    np.asarray(target_points, float).reshape(-1, 3)):
        acc.setdefault(int(p), []).append(x)
    return {p: np.mean(v, axis=0) for p, v in acc.items()}

