"""Limits of :class:`hullcap.skeleton.Skeleton`: the DOF table (names, axes, limits), the rest
angles taken off anatomical limits, and clipping to the limits.

Limits (degrees in the spec, radians here) are relative to the rest configuration, except for
the DOFs the spec gives a ``neutral``: their limits are anatomical, from where the bone points at
0 (``"parent"``: along its parent's bone, the knees' and elbows' flexion; ``"down"``: down the
trunk, the hips' flexion and abduction), and the angle the rest points already have there
(:attr:`Skeleton.rest_angle`) is taken off them, so that a first frame that crouches or bends
an arm can still straighten it (figures: docs/design-notes/geometry.md).
"""

from __future__ import annotations

import numpy as np

from .kernels import clip_kernel

__all__ = ["LimitsMixin"]

_AXIS_LETTERS = "xyz"


class LimitsMixin:
    """:class:`~hullcap.skeleton.Skeleton`'s limit methods and the construction of its DOF table."""

    def _rest_bone(self, seg: int, segs: list, rest: np.ndarray) -> np.ndarray | None:
        """Segment ``seg``'s bone in the rest points (3,): its joint -> its first child's joint
        (spec order), or its end point; None for a segment with neither."""
        kids = np.flatnonzero(self.parents == seg)
        end = segs[seg].get("end")
        if len(kids) == 0 and end is None:
            return None
        distal = self.segment_joint[kids[0]] if len(kids) else self.point_index[end]
        return rest[distal] - rest[self.segment_joint[seg]]

    def _rest_angle(self, seg: int, axis: np.ndarray, segs: list, rest: np.ndarray) -> float:
        """The angle (radians) that the rest points already give the DOF of world unit ``axis``
        at segment ``seg``'s joint, measured from a straight limb: the angle between the parent's
        bone (parent joint -> joint) and the segment's bone (:meth:`_rest_bone`), with the sign
        of the rotation about the axis that takes the one onto the other, both projected on the
        plane normal to the axis (a hyperextended rest is negative flexion). The whole angle,
        not its projection: an elbow bends in whatever plane the arm turned it to (measured:
        docs/design-notes/geometry.md).
        0 where either projection is under a fifth of its bone (a bone about the axis, as a
        forearm of a T-pose about the elbow's flexion axis: no sign to read there)."""
        bone = self._rest_bone(seg, segs, rest)
        if bone is None or self.parents[seg] < 0:
            return 0.0
        ref = rest[self.segment_joint[seg]] - rest[self.segment_joint[self.parents[seg]]]
        a = axis / np.linalg.norm(axis)
        u, v = ref - (ref @ a) * a, bone - (bone @ a) * a
        if not (np.linalg.norm(u) > 0.2 * np.linalg.norm(ref) and np.linalg.norm(v) > 0.2 * np.linalg.norm(bone)):
            return 0.0
        full = np.arccos(np.clip(ref @ bone / (np.linalg.norm(ref) * np.linalg.norm(bone)), -1.0, 1.0))
        return float(np.sign(a @ np.cross(u, v)) * full)

    def _hanging_angles(self, seg: int, segs: list, rest: np.ndarray, lim_x, lim_y) -> tuple[float, float]:
        """``(θx, θy)`` radians that the rest points already give a ball joint whose bone hangs
        down the trunk at 0 (a hip: flexion about the body's x, abduction about its y):
        ``Ry(θy) Rx(θx) (−z)`` is the segment's bone direction (:meth:`_rest_bone`) in the body
        frame, the joint's DOF order with no twist (a direction shows none). Of the two
        solutions the one inside the spec's limits ``lim_x``, ``lim_y`` (degrees), else the one
        with the smaller |θy|: a thigh flexed by 113° (the cartwheel's first frame) is not one
        flexed by 67° and abducted by 180°. (0, 0) for a degenerate bone."""
        bone = self._rest_bone(seg, segs, rest)
        if bone is None:
            return 0.0, 0.0
        d = self.R_body.T @ bone
        n = np.linalg.norm(d)
        if not n > 1e-9:
            return 0.0, 0.0
        d = d / n
        ax = float(np.arcsin(np.clip(d[1], -1.0, 1.0)))
        sols = [(ax, float(np.arctan2(-d[0], -d[2]))),
                (np.pi - ax if ax >= 0 else -np.pi - ax, float(np.arctan2(d[0], d[2])))]
        lx, ly = np.deg2rad(lim_x), np.deg2rad(lim_y)
        inside = [t for t in sols if lx[0] <= t[0] <= lx[1] and ly[0] <= t[1] <= ly[1]]
        return min(inside or sols, key=lambda t: abs(t[1]))

    def _init_dofs(self, spec: dict, segs: list, rest: np.ndarray, joint_seg: dict) -> None:
        """The DOF table: names, limits, rest angles, owning segments and axes (see the class)."""
        # DOF table: root joint first, then the spec's dofs order
        root_joint = segs[self.root]["joint"]
        joint_order = [root_joint] + [j for j in spec["dofs"] if j != root_joint]
        names = ["tx", "ty", "tz"]
        lower = [-np.inf] * 3
        upper = [np.inf] * 3
        dof_seg = [self.root] * 3
        axes_canon = [np.zeros(3)] * 3
        rest_angle = [0.0] * 3
        for j in joint_order:
            hanging = None  # the hip's (θx, θy), once per joint
            if any(d.get("neutral") == "down" for d in spec["dofs"][j]):
                lim = {tuple(e["axis"]): e["limits"] for e in spec["dofs"][j]}
                hanging = self._hanging_angles(joint_seg[j], segs, rest, lim[(1, 0, 0)], lim[(0, 1, 0)])
            for k, d in enumerate(spec["dofs"][j]):
                ax = np.asarray(d["axis"], dtype=np.float64)
                ax = ax / np.linalg.norm(ax)
                nz = np.flatnonzero(np.abs(ax) > 1e-12)
                if len(nz) == 1 and ax[nz[0]] > 0:
                    nm = f"{j}_r{_AXIS_LETTERS[nz[0]]}"
                else:
                    nm = f"{j}_r{k}"
                if nm in names:
                    nm = f"{nm}{k}"
                names.append(nm)
                lo, hi = np.deg2rad(np.asarray(d["limits"], dtype=np.float64))
                th = 0.0
                # anatomical limits made relative to the rest pose, which may already bend the
                # joint (a first frame in a crouch or a lunge, a run's bent elbows)
                if d.get("neutral") == "parent":
                    th = self._rest_angle(joint_seg[j], self.R_body @ ax, segs, rest)
                elif d.get("neutral") == "down":
                    th = hanging[0] if list(d["axis"]) == [1, 0, 0] else hanging[1]
                rest_angle.append(th)
                lower.append(lo - th)
                upper.append(hi - th)
                dof_seg.append(joint_seg[j])
                axes_canon.append(ax)
        self.dof_names: list[str] = names
        self.n_dofs = len(names)
        self.lower = np.array(lower)
        self.upper = np.array(upper)
        self.rest_angle = np.array(rest_angle)
        # full-turn DOFs (range >= 360° covering [-180°, 180°]): their bounds are no barrier,
        # the optimizer runs them free and angles outside the range wrap into [-π, π)
        self.periodic = (self.upper - self.lower >= 2 * np.pi - 1e-9) & (self.lower <= -np.pi + 1e-9) \
            & (self.upper >= np.pi - 1e-9) & np.isfinite(self.lower)
        self._solve_lower = np.where(self.periodic, -np.inf, self.lower)
        self._solve_upper = np.where(self.periodic, np.inf, self.upper)
        self.dof_segment = np.array(dof_seg, dtype=np.int64)
        self.axes_canonical = np.array(axes_canon)
        self.axes = self.axes_canonical @ self.R_body.T

    def clip(self, chi: np.ndarray) -> np.ndarray:
        """``chi`` (…, 42) clipped to the limits (a new array).

        Full-turn DOFs (:attr:`periodic`: the global rotation, shoulders' ±180° axes) outside
        their range are wrapped into [-π, π) instead: the same rotation, no artificial wall.
        """
        chi = np.asarray(chi, dtype=np.float64)
        if chi.ndim == 0 or chi.shape[-1] != self.n_dofs:
            return self.clip_reference(chi)  # numpy's error for a wrong shape
        flat = np.ascontiguousarray(chi.reshape(-1, self.n_dofs))
        out = np.empty_like(flat)
        # compiled: the tracker clips about 100 times a frame
        clip_kernel(flat, self.periodic, self.lower, self.upper, out)
        return out.reshape(chi.shape)

    def clip_reference(self, chi: np.ndarray) -> np.ndarray:
        """Plain numpy :meth:`clip` (the reference its kernel is tested against)."""
        chi = np.asarray(chi, dtype=np.float64)
        wrapped = np.where(self.periodic & ((chi < self.lower) | (chi > self.upper)),
                           (chi + np.pi) % (2 * np.pi) - np.pi, chi)
        return np.clip(wrapped, self.lower, self.upper)

    def within_limits(self, chi: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(…,) bool: every DOF of ``chi`` (…, 42) inside its limits (up to ``tol`` rad)."""
        chi = np.asarray(chi)
        return np.all((chi >= self.lower - tol) & (chi <= self.upper + tol), axis=-1)

