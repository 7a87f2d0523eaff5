"""Forward kinematics of :class:`hullcap.skeleton.Skeleton` (paper eqs. 1–3): the numba path, its
numpy reference and the analytic Jacobian of the named points.
"""

from __future__ import annotations

import numpy as np

from .geometry import rodrigues
from .kernels import fk_axes_kernel, fk_kernel

__all__ = ["KinematicsMixin"]


class KinematicsMixin:
    """:class:`~hullcap.skeleton.Skeleton`'s kinematics methods (uses its kernel tables)."""

    def _as_batch(self, chi):
        chi = np.asarray(chi, dtype=np.float64)
        single = chi.ndim == 1
        chi = np.ascontiguousarray(np.atleast_2d(chi))
        if chi.shape[1] != self.n_dofs:
            raise ValueError(f"chi must have {self.n_dofs} columns, got shape {chi.shape}")
        return chi, single

    # ------------------------------------------------------------------ kinematics
    def fk(self, chi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics (numba), batched over particles.

        chi: (N, 42) or (42,). Returns ``T`` (N, 15, 4, 4) segment transforms (rest world →
        posed world) and ``points`` (N, 20, 3) posed named points (without the N axis for a
        single pose).

        References
        ----------
        Paper section 4.1, eqs. 1-3 (the state χ, joint rotations, segment transforms).
        """
        chi, single = self._as_batch(chi)
        N = chi.shape[0]
        T = np.empty((N, len(self.segment_names), 4, 4))
        P = np.empty((N, len(self.point_names), 3))
        fk_kernel(chi, self._rot_col, self._k_axes, self._k_pivot, self.order, self.parents,
                   self._seg_start, self._seg_count, self.point_segment, self.rest_points, T, P)
        return (T[0], P[0]) if single else (T, P)

    def points(self, chi: np.ndarray) -> np.ndarray:
        """Posed named points only: (N, 20, 3) for chi (N, 42), (20, 3) for (42,)."""
        return self.fk(chi)[1]

    def fk_reference(self, chi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plain numpy twin of :meth:`fk` (same inputs and outputs): the reference in tests."""
        chi, single = self._as_batch(chi)
        N, S = chi.shape[0], len(self.segment_names)
        R = np.empty((N, S, 3, 3))
        t = np.empty((N, S, 3))
        eye = np.eye(3)
        for s in self.order:
            Rm = np.broadcast_to(eye, (N, 3, 3)).copy()
            tm = np.zeros((N, 3))
            J = self.joint_centres[s]
            for c in np.flatnonzero(self.dof_segment == s):
                if c < 3:
                    continue
                Rd = rodrigues(self.axes[c], chi[:, c])
                td = J - Rd @ J
                tm = np.einsum("nij,nj->ni", Rm, td) + tm
                Rm = Rm @ Rd
            p = self.parents[s]
            if p < 0:
                R[:, s], t[:, s] = Rm, tm + chi[:, :3]
            else:
                R[:, s] = R[:, p] @ Rm
                t[:, s] = np.einsum("nij,nj->ni", R[:, p], tm) + t[:, p]
        T = np.zeros((N, S, 4, 4))
        T[:, :, :3, :3] = R
        T[:, :, :3, 3] = t
        T[:, :, 3, 3] = 1.0
        ps = self.point_segment
        P = np.einsum("npij,pj->npi", R[:, ps], self.rest_points) + t[:, ps]
        return (T[0], P[0]) if single else (T, P)

    def jacobian(self, chi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posed points (20, 3) and their analytic Jacobian (20, 3, 42) for one pose ``chi`` (42,).

        ``d p / d θ_k = ω'_k × (p − q'_k)`` with ``ω'_k, q'_k`` DOF k's axis and pivot carried by
        the transforms before it in the chain; ``d p / d t = I``.
        """
        chi = np.ascontiguousarray(np.asarray(chi, dtype=np.float64).reshape(self.n_dofs))
        nP = len(self.point_names)
        P = np.empty((nP, 3))
        W = np.empty((len(self._rot_col), 3))
        Q = np.empty((len(self._rot_col), 3))
        fk_axes_kernel(chi, self._rot_col, self._k_axes, self._k_pivot, self.order, self.parents,
                        self._seg_start, self._seg_count, self.point_segment, self.rest_points,
                        P, W, Q)
        Jac = np.zeros((nP, 3, self.n_dofs))
        Jac[:, 0, 0] = Jac[:, 1, 1] = Jac[:, 2, 2] = 1.0
        cr = np.cross(W[None, :, :], P[:, None, :] - Q[None, :, :])  # (20, 39, 3)
        cr *= self._point_dof_mask[:, :, None]
        Jac[:, :, self._rot_col] = cr.transpose(0, 2, 1)
        return P, Jac

