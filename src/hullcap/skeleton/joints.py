"""Joint angles of :class:`hullcap.skeleton.Skeleton`: rotations to a joint's DOFs (Euler
decompositions), a joint's rotation from its DOFs, and moving a hinge's twist to the joint above.
"""

from __future__ import annotations

import numpy as np

from ..rigid import twist_angle, wrap_angle
from .geometry import rodrigues, tait_bryan

__all__ = ["HINGE_SEGMENTS", "JointAnglesMixin"]

#: Segments whose joint is a hinge: :meth:`Skeleton.untwist`'s default.
HINGE_SEGMENTS = ("left_forearm", "right_forearm")


class JointAnglesMixin:
    """:class:`~hullcap.skeleton.Skeleton`'s joint-angle methods."""

    # ------------------------------------------------------------------ inverse kinematics
    def joint_angles(self, segment: int, R_world: np.ndarray) -> np.ndarray | None:
        """Angles of a joint's DOFs whose product best matches rotation ``R_world`` (3, 3).

        ``R_world`` is the joint rotation in rest world coordinates (about the joint centre).
        Exact for three distinct canonical axes (an Euler decomposition); for two, the third
        axis is appended and dropped (a starting guess). None for non-canonical axes.
        """
        cols = [c for c in self.segment_dofs(segment) if c >= 3]
        parsed = self._axis_letters(cols)
        if parsed is None:
            return None
        letters, signs = parsed
        R_local = self.R_body.T @ R_world @ self.R_body
        if len(letters) == 1:
            a = np.zeros(3)
            a[letters[0]] = 1.0
            v = np.array([R_local[2, 1] - R_local[1, 2], R_local[0, 2] - R_local[2, 0],
                          R_local[1, 0] - R_local[0, 1]])
            # the angle about a whose rotation is closest (Frobenius) to R_local
            ang = np.arctan2(a @ v, np.trace(R_local) - a @ R_local @ a)
            return np.array([signs[0] * ang])
        seq = list(letters)
        if len(seq) == 2:
            seq.append(({0, 1, 2} - set(seq)).pop())
        return tait_bryan(R_local, seq)[: len(letters)] * np.array(signs)

    def joint_rotations(self, chi: np.ndarray, segment: int) -> np.ndarray:
        """Rotations (N, 3, 3) of a segment's joint (rest world coordinates, about the joint
        centre: the product of its DOFs' exponentials, first outermost) for poses chi (N, 42)."""
        chi = np.atleast_2d(np.asarray(chi, dtype=np.float64))
        R = np.broadcast_to(np.eye(3), (len(chi), 3, 3)).copy()
        for c in self.segment_dofs(segment):
            if c >= 3:
                R = R @ rodrigues(self.axes[c], chi[:, c])
        return R

    def untwist(self, chi: np.ndarray, segments=HINGE_SEGMENTS) -> np.ndarray:
        """``chi`` (…, 42) with each named segment's rotation about its parent's bone moved from
        its joint into the parent's joint (a new array).

        A hinge (the elbow) does not turn about the bone above it; the rotation of the whole limb
        about that bone belongs to the joint above (the shoulder). The model's 3-DOF elbows can
        carry it all the same, and the hull barely tells the two apart: turning the upper arm
        about its own bone moves none of the joints, only the cylinder's surface about its axis.
        So a fit or a search leaves it where it happens to go (measured on the 07_01 walk, with
        and without this: docs/design-notes/geometry.md).

        With ``b`` the parent bone's direction (parent joint to this joint, rest) and τ the
        twist about ``b`` of the joint's rotation (swing-twist split), the joint's rotation
        becomes ``Rot(b, −τ) R`` and the parent's ``R_p Rot(b, τ)``: every point, joint and
        segment transform below the parent's joint is unchanged (the parent's own bone lies on
        ``b``); only the parent segment turns about its bone. A pose whose new angles leave the
        limits keeps its old ones. Segments whose joint or parent joint lacks three distinct
        canonical axes are left alone.
        """
        chi = np.asarray(chi, dtype=np.float64)
        out = np.array(chi, dtype=np.float64, ndmin=2)
        for name in segments:
            s = self.segment_index[name]
            p = int(self.parents[s])
            if p < 0:
                continue
            cs, cp = [c for c in self.segment_dofs(s) if c >= 3], [c for c in self.segment_dofs(p) if c >= 3]
            seq_s, seq_p = self._euler_sequence(cs), self._euler_sequence(cp)
            if seq_s is None or seq_p is None:
                continue
            b = self.joint_centres[s] - self.joint_centres[p]
            b = b / np.linalg.norm(b)
            Rs, Rp = self.joint_rotations(out, s), self.joint_rotations(out, p)
            tau = twist_angle(Rs, b)
            Rt = rodrigues(b, tau)
            new_s = self._angles(np.swapaxes(Rt, 1, 2) @ Rs, seq_s, out[:, cs])
            new_p = self._angles(Rp @ Rt, seq_p, out[:, cp])
            cand = out.copy()
            cand[:, cs], cand[:, cp] = new_s, new_p
            cand = np.where(self.periodic, wrap_angle(cand), cand)
            ok = self.within_limits(cand) & np.all(np.isfinite(cand), axis=1)
            out[ok] = cand[ok]
        return out.reshape(chi.shape)

    def _axis_letters(self, cols):
        """``(letters, signs)`` of DOFs ``cols`` when each turns about a distinct canonical axis
        (letters 0, 1, 2 for x, y, z; signs ±1 (k,)), else None."""
        letters, signs = [], []
        for a in self.axes_canonical[cols]:
            nz = np.flatnonzero(np.abs(a) > 1e-12)
            if len(nz) != 1:
                return None
            letters.append(int(nz[0]))
            signs.append(float(np.sign(a[nz[0]])))
        return (letters, np.array(signs)) if len(set(letters)) == len(letters) else None

    def _euler_sequence(self, cols):
        """:meth:`_axis_letters` of a joint with three DOFs, else None."""
        return self._axis_letters(cols) if len(cols) == 3 else None

    def _angles(self, R_world: np.ndarray, seq, near: np.ndarray) -> np.ndarray:
        """Angles (N, 3) of a 3-DOF joint (``seq`` from :meth:`_euler_sequence`) for rotations
        R_world (N, 3, 3): of the two Euler solutions, the one closer to ``near`` (N, 3)."""
        letters, signs = seq
        R_local = self.R_body.T @ R_world @ self.R_body
        t = np.array([tait_bryan(R, letters) for R in R_local]).reshape(-1, 3)
        # a Tait-Bryan triple's other solution: (a + π, π − b, c + π)
        alt = np.stack([t[:, 0] + np.pi, np.pi - t[:, 1], t[:, 2] + np.pi], -1)
        a, alt = wrap_angle(t * signs), wrap_angle(alt * signs)
        use_alt = np.abs(wrap_angle(alt - near)).sum(1) < np.abs(wrap_angle(a - near)).sum(1)
        return near + wrap_angle(np.where(use_alt[:, None], alt, a) - near)

