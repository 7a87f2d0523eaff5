"""The articulated skeleton: 15 segments, 14 joints, 42 DOF, product-of-exponentials kinematics.

The structure (segments, their proximal joint points, DOF axes and limits, named points) comes
from the spec file ``data/skeleton.json``; the geometry (where the joints are) comes from 20 named
points of a rest configuration, e.g. a user's joints file at frame 0 or the body model's rig.

Pose vector ``chi`` (42,) = ``(tx, ty, tz, θ1 … θ39)``: the global translation (metres) and then
the rotation angles (radians) of the joints in the order of the spec's ``dofs`` table, the root
joint (``pelvis``, the global rotation) first. :attr:`Skeleton.dof_names` spells it out
(``tx, ty, tz, pelvis_rz, pelvis_ry, pelvis_rx, waist_rz, …``).

Kinematics (paper eqs. 1–3): every rotational DOF is a revolute twist with unit axis
``ω = R_b @ axis`` through its joint centre ``J`` in the rest configuration, where ``R_b`` is the
body frame of the rest points (columns: subject right, forward, up). Its exponential is
``[[exp(ω̂θ), (I − exp(ω̂θ)) J], [0, 1]]``. A segment's transform is the product of the
exponentials of all DOFs from the root down to its own joint, in order (a joint's DOFs in their
listed order, the first outermost), and then the global translation is added. ``chi = 0`` is the
rest configuration: every transform is the identity. Transforms map rest-configuration world
coordinates of a segment to posed world coordinates.

A joint point moves with the segment it is the proximal joint of (the same as moving with its
parent, since the joint's own rotations fix it); an end point (``head_top``, hand and toe ends)
with the segment that names it as ``end``.

:meth:`Skeleton.fk` is a numba kernel (the tracker's hot path); :meth:`Skeleton.fk_numpy` is the
plain numpy twin the tests compare with. :meth:`Skeleton.fit_points` solves for the pose whose
named points best match given ones (initialization from joints, the tracker's articulated
combination, ground truth of synthetic takes) with a numba Levenberg–Marquardt kernel; scipy's
``least_squares`` is the reference solver (``solver="scipy"``), about 50x slower here because of
its SVD per iteration.

Limits (degrees in the spec, radians here) are relative to the rest configuration, so they mean
what they say when the rest pose is near the body model's (standing, arms down), except for the
DOFs the spec gives a ``neutral``: their limits are anatomical, from where the bone points at 0
(``"parent"``: along its parent's bone, the knees' and elbows' flexion; ``"down"``: down the
trunk, the hips' flexion and abduction), and the angle the rest points already have there
(:attr:`Skeleton.rest_angle`) is taken off them. The rest configuration is usually a take's
first frame, which may crouch, lunge or bend the arms: with limits relative to it, a start with
a knee bent by 66° and a hip flexed by 113° (the CMU cartwheel 49_08) could never straighten
that leg (the ground-truth joints of that take fitted to 19.7 mm mean, 17.5 mm with the knees
and elbows anatomical, 6.9 mm with the hips too; the 07_01 walk, whose right knee starts bent
by 30°, 5.8 -> 3.2 mm). Signs follow the right-hand
rule about the body-frame axes: with x the subject's right, hip and elbow flexion and ankle
dorsiflexion are positive, knee flexion and forward bending negative.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit
from scipy.optimize import least_squares

from .errors import HullcapError
from .skeleton_spec import _validate_spec, load_spec

__all__ = ["Skeleton", "SegmentPoints", "load_spec", "body_frame"]

_AXIS_LETTERS = "xyz"
#: Segments whose joint is a hinge: :meth:`Skeleton.untwist`'s default.
HINGE_SEGMENTS = ("left_forearm", "right_forearm")


def body_frame(points: np.ndarray, names: list[str]) -> np.ndarray:
    """The body frame ``R_b`` (3, 3) of named points: columns subject-right, forward, up.

    Up is pelvis → neck; right is the mean of the left→right hip and shoulder directions made
    orthogonal to up; forward = up × right. Raises :class:`HullcapError` for degenerate points.
    """
    idx = {n: i for i, n in enumerate(names)}
    try:
        pelvis, neck = points[idx["pelvis"]], points[idx["neck"]]
        lh, rh = points[idx["left_hip"]], points[idx["right_hip"]]
        ls, rs = points[idx["left_shoulder"]], points[idx["right_shoulder"]]
    except KeyError as exc:
        raise HullcapError(f"skeleton points: the body frame needs point {exc}") from exc
    z = neck - pelvis
    nz = np.linalg.norm(z)
    if nz < 1e-6:
        raise HullcapError("skeleton points: pelvis and neck coincide; no body frame")
    z = z / nz
    x = np.zeros(3)
    for a, b in ((lh, rh), (ls, rs)):
        v = b - a
        nv = np.linalg.norm(v)
        if nv > 1e-6:
            x += v / nv
    x -= (x @ z) * z
    nx = np.linalg.norm(x)
    if nx < 1e-6:
        raise HullcapError("skeleton points: left→right hip/shoulder directions are parallel to "
                           "pelvis→neck (or zero); no body frame")
    x /= nx
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


@dataclass(frozen=True)
class SegmentPoints:
    """A segment's rest geometry: its proximal joint and distal point(s).

    Distal points are the children's joints, or the segment's end point for a leaf
    (``distal_index`` (K,), ``distal`` (K, 3) metres, rest world coordinates).
    """

    name: str
    proximal_index: int
    distal_index: np.ndarray
    proximal: np.ndarray
    distal: np.ndarray


class Skeleton:
    """A skeleton spec bound to a rest configuration; batched forward kinematics and fitting.

    Attributes (all numpy, float64 geometry in metres, angles in radians):

    - ``segment_names`` (15 str), ``parents`` (15,) int (-1 for the root), ``order`` (15,) a
      topological order (parents first), ``segment_joint`` (15,) point index of each proximal joint;
    - ``point_names`` (20 str), ``point_segment`` (20,) the segment each point moves with,
      ``rest_points`` (20, 3), ``joint_centres`` (15, 3) (``rest_points[segment_joint]``);
    - ``R_body`` (3, 3) the body frame of the rest points (columns right, forward, up);
    - ``dof_names`` (42 str), ``lower``/``upper`` (42,) limits (translation ±inf), ``rest_angle``
      (42,) the angle the rest points give each DOF with a ``neutral`` in the spec, measured
      from its anatomical 0 and taken off its limits (0 for the others), ``dof_segment``
      (42,) the segment whose joint owns each DOF (translation and global rotation: the root),
      ``axes`` (42, 3) world unit axes of the rotational DOFs (zero rows for translation),
      ``axes_canonical`` (42, 3) the same in the body frame (the spec's), ``periodic`` (42,)
      bool full-turn DOFs (wrapped, not clipped), ``n_dofs`` = 42;
    - ``point_index``/``segment_index`` name → index dicts, ``ancestors`` (15, 15) bool
      (``ancestors[s, a]``: a is s or above it);
    - ``marker_rest`` (15, 3): one marker per segment, :attr:`MARKER_OFFSET` off its bone at
      rest; it moves with its segment (:meth:`markers`) and fixes the segment's twist about the
      bone in fits (:meth:`fit_points`), which the joints alone leave free;
    - ``segment_point_index`` (15 int arrays): per segment its proximal joint, then its distal
      points (the points its transform places, :meth:`segment_points_rest`).
    """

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
        not its projection: an elbow bends in whatever plane the arm turned it to (measured: a
        walk of another subject, CMU 08_02, its right elbow bent by 45° at rest, tracked at seeds
        0-2 to 18.2 mm with 7 frames over 80 mm against 18.7 mm and 12 with the projected angle).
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

    def __init__(self, spec: dict, rest_points: np.ndarray):
        _validate_spec(spec, spec.get("name", "<dict>"))
        self.spec = spec
        self.point_names: list[str] = list(spec["points"])
        pidx = {n: i for i, n in enumerate(self.point_names)}
        self.point_index = pidx
        segs = spec["segments"]
        self.segment_names: list[str] = [s["name"] for s in segs]
        sidx = {n: i for i, n in enumerate(self.segment_names)}
        self.segment_index = sidx
        S = len(segs)
        self.parents = np.array([-1 if s.get("parent") is None else sidx[s["parent"]] for s in segs],
                                dtype=np.int64)
        self.root = sidx[spec["root"]]
        self.segment_joint = np.array([pidx[s["joint"]] for s in segs], dtype=np.int64)
        joint_seg = {s["joint"]: i for i, s in enumerate(segs)}
        point_segment = np.empty(len(self.point_names), dtype=np.int64)
        for i, n in enumerate(self.point_names):
            if n in joint_seg:
                point_segment[i] = joint_seg[n]
        for i, s in enumerate(segs):
            if s.get("end") is not None:
                point_segment[pidx[s["end"]]] = i
        self.point_segment = point_segment

        # topological order: parents first, stable in spec order
        order, placed = [], set()
        while len(order) < S:
            for i in range(S):
                if i not in placed and (self.parents[i] < 0 or self.parents[i] in placed):
                    order.append(i)
                    placed.add(i)
        self.order = np.array(order, dtype=np.int64)
        # ancestor-or-self matrix: anc[s, a] is True when a is s or above s
        anc = np.zeros((S, S), dtype=bool)
        for s in range(S):
            a = s
            while a >= 0:
                anc[s, a] = True
                a = self.parents[a]
        self.ancestors = anc

        rest = np.asarray(rest_points, dtype=np.float64)
        if rest.shape != (len(self.point_names), 3):
            raise HullcapError(f"skeleton points: expected shape ({len(self.point_names)}, 3), "
                               f"got {rest.shape}")
        if not np.all(np.isfinite(rest)):
            bad = [self.point_names[i] for i in np.where(~np.all(np.isfinite(rest), axis=1))[0]]
            raise HullcapError(f"skeleton points: non-finite coordinates for {bad}")
        self.rest_points = rest.copy()
        self.rest_points.setflags(write=False)
        self.joint_centres = rest[self.segment_joint].copy()
        self.R_body = body_frame(rest, self.point_names)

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

        # kernel tables: rotational DOFs grouped by segment, in chain order
        rot_cols, starts, counts = [], np.zeros(S, np.int64), np.zeros(S, np.int64)
        for s in range(S):
            cols = [c for c in range(3, self.n_dofs) if self.dof_segment[c] == s]
            starts[s] = len(rot_cols)
            counts[s] = len(cols)
            rot_cols.extend(cols)
        self._rot_col = np.array(rot_cols, dtype=np.int64)
        self._seg_start = starts
        self._seg_count = counts
        self._k_axes = np.ascontiguousarray(self.axes[self._rot_col])
        self._k_pivot = np.ascontiguousarray(self.joint_centres[self.dof_segment[self._rot_col]])
        # point p depends on rotational DOF k when k's segment is p's segment or above it
        self._point_dof_mask = anc[self.point_segment][:, self.dof_segment[self._rot_col]]
        # points that move with the root alone: the root's joint/end and its children's joints
        rigid = [p for p in range(len(self.point_names))
                 if self.point_segment[p] == self.root or self.parents[self.point_segment[p]] == self.root]
        self._root_rigid = np.array(rigid, dtype=np.int64)
        # the segment whose transform places each point: a joint is fixed by its parent
        pos_seg = self.point_segment.copy()
        for s in range(S):
            if self.parents[s] >= 0:
                pos_seg[self.segment_joint[s]] = self.parents[s]
        self._pos_segment = pos_seg
        self._distal = [sp.distal_index for sp in self.segment_points_rest()]
        self.segment_point_index = [np.concatenate([[self.segment_joint[s]], d]).astype(np.int64)
                                     for s, d in enumerate(self._distal)]
        # fitting groups: the root, then chains (a segment joins its parent's group when the
        # parent is not the root and has no other child); each with the points it places
        nkids = np.bincount(self.parents[self.parents >= 0], minlength=S)
        group_of = np.full(S, -1)
        groups: list[list[int]] = []
        for s in self.order:
            p = self.parents[s]
            if p >= 0 and p != self.root and nkids[p] == 1:
                group_of[s] = group_of[p]
                groups[group_of[s]].append(int(s))
            else:
                group_of[s] = len(groups)
                groups.append([int(s)])
        self._groups = [
            (np.array(g, dtype=np.int64),
             np.flatnonzero(np.isin(self.dof_segment, g)),
             np.flatnonzero(np.isin(pos_seg, g)))
            for g in groups]
        # markers: one point per segment off its bone, for fits to segment transforms (the
        # twist about a bone moves none of its joints: fitted to joints alone it is left where
        # the solver happens to put it)
        self.marker_rest = self._marker_positions()
        self.marker_rest.setflags(write=False)
        self._aug_point_segment = np.concatenate([self.point_segment, np.arange(S)])
        self._aug_rest = np.ascontiguousarray(np.concatenate([self.rest_points, self.marker_rest]))
        self._aug_dof_mask = np.ascontiguousarray(np.concatenate(
            [self._point_dof_mask, anc[np.arange(S)][:, self.dof_segment[self._rot_col]]]))

    #: Distance (metres) of a segment's marker from its bone.
    MARKER_OFFSET = 0.10
    #: A marker's weight in :meth:`fit_points` when no weights are given (a named point's is 1):
    #: any weight fixes the twists, a small one leaves the joints to the joint targets (07_01
    #: walk, seeds 0-4: 18.0 mm at 0.25 against 18.5 at 1, 3 and 4 frames with a joint over 80
    #: mm; 09_11 run, seeds 0-5: 21.4 against 24.6 mm, 15 and 29 such frames).
    MARKER_WEIGHT = 0.25

    def bone_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Each segment's bone at rest: ``(ends (S, 3), axes (S, 3))``, the mean of its distal
        points (the body's up from the proximal joint for a segment without one) and the unit
        direction from the proximal joint to it (the body's up where they coincide)."""
        S = len(self.segment_names)
        ends, axes = np.empty((S, 3)), np.empty((S, 3))
        for s, sp in enumerate(self.segment_points_rest()):
            a = sp.proximal
            ends[s] = sp.distal.mean(axis=0) if len(sp.distal) else a + self.R_body[:, 2]
            n = np.linalg.norm(ends[s] - a)
            axes[s] = (ends[s] - a) / n if n > 1e-9 else self.R_body[:, 2]
        return ends, axes

    def _marker_positions(self) -> np.ndarray:
        """(S, 3) rest positions: each segment's marker, at its bone's midpoint moved
        :attr:`MARKER_OFFSET` along the body axis most perpendicular to the bone."""
        out = np.empty((len(self.segment_names), 3))
        ends, axes = self.bone_axes()
        for s, sp in enumerate(self.segment_points_rest()):
            a, b, u = sp.proximal, ends[s], axes[s]
            cand = self.R_body.T  # rows: the body's x, y, z axes in world coordinates
            e = cand[int(np.argmin(np.abs(cand @ u)))]
            e = e - (e @ u) * u
            out[s] = 0.5 * (a + b) + self.MARKER_OFFSET * e / np.linalg.norm(e)
        return out

    @property
    def n_points_with_markers(self) -> int:
        """Named points plus one marker per segment: the index range of :meth:`fit_points`'s
        ``point_idx`` in its quick path (the marker of segment ``s``: ``len(point_names) + s``)."""
        return len(self.point_names) + len(self.segment_names)

    def markers(self, T: np.ndarray) -> np.ndarray:
        """Marker positions (..., S, 3) metres of segment transforms T (..., S, 4, 4)."""
        T = np.asarray(T, dtype=np.float64)
        return np.einsum("...sij,sj->...si", T[..., :3, :3], self.marker_rest) + T[..., :3, 3]

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_points(cls, points, spec: dict | str | Path | None = None) -> "Skeleton":
        """The skeleton whose rest configuration (``chi = 0``) is the given points.

        points: (20, 3) world coordinates in the spec's point order, or a mapping
        name → (3,) with every point name. spec: a spec dict, a path, or None (packaged).
        """
        if spec is None or isinstance(spec, (str, Path)):
            spec = load_spec(spec)
        else:
            spec = copy.deepcopy(spec)
        names = list(spec["points"])
        if isinstance(points, Mapping):
            missing = [n for n in names if n not in points]
            if missing:
                raise HullcapError(f"skeleton points: missing {missing}")
            points = np.array([np.asarray(points[n], dtype=np.float64) for n in names])
        return cls(spec, np.asarray(points, dtype=np.float64))

    # ------------------------------------------------------------------ helpers
    def clip(self, chi: np.ndarray) -> np.ndarray:
        """``chi`` (…, 42) clipped to the limits (a new array).

        Full-turn DOFs (:attr:`periodic`: the global rotation, shoulders' ±180° axes) outside
        their range are wrapped into [-π, π) instead: the same rotation, no artificial wall.
        """
        chi = np.asarray(chi, dtype=np.float64)
        if chi.ndim == 0 or chi.shape[-1] != self.n_dofs:
            return self.clip_numpy(chi)  # numpy's error for a wrong shape
        flat = np.ascontiguousarray(chi.reshape(-1, self.n_dofs))
        out = np.empty_like(flat)
        # compiled: the tracker clips about 100 times a frame (one pose 7 -> 4 µs, 100 poses 115 -> 51)
        _clip_kernel(flat, self.periodic, self.lower, self.upper, out)
        return out.reshape(chi.shape)

    def clip_numpy(self, chi: np.ndarray) -> np.ndarray:
        """Plain numpy :meth:`clip` (the reference its kernel is tested against)."""
        chi = np.asarray(chi, dtype=np.float64)
        wrapped = np.where(self.periodic & ((chi < self.lower) | (chi > self.upper)),
                           (chi + np.pi) % (2 * np.pi) - np.pi, chi)
        return np.clip(wrapped, self.lower, self.upper)

    def within_limits(self, chi: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(…,) bool: every DOF of ``chi`` (…, 42) inside its limits (up to ``tol`` rad)."""
        chi = np.asarray(chi)
        return np.all((chi >= self.lower - tol) & (chi <= self.upper + tol), axis=-1)

    def segment_dofs(self, segment: int | str) -> np.ndarray:
        """Column indices of ``chi`` owned by a segment's joint (the root owns translation too)."""
        s = self.segment_index[segment] if isinstance(segment, str) else int(segment)
        return np.flatnonzero(self.dof_segment == s)

    def segment_points_rest(self) -> list[SegmentPoints]:
        """Per segment (spec order): its proximal joint and distal points at rest."""
        out = []
        for s, name in enumerate(self.segment_names):
            kids = np.flatnonzero(self.parents == s)
            if len(kids):
                distal = self.segment_joint[kids]
            else:
                distal = np.flatnonzero((self.point_segment == s)
                                        & (np.arange(len(self.point_names)) != self.segment_joint[s]))
            distal = np.asarray(distal, dtype=np.int64)
            pj = int(self.segment_joint[s])
            out.append(SegmentPoints(name, pj, distal, self.rest_points[pj].copy(),
                                     self.rest_points[distal].copy()))
        return out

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
        """
        chi, single = self._as_batch(chi)
        N = chi.shape[0]
        T = np.empty((N, len(self.segment_names), 4, 4))
        P = np.empty((N, len(self.point_names), 3))
        _fk_kernel(chi, self._rot_col, self._k_axes, self._k_pivot, self.order, self.parents,
                   self._seg_start, self._seg_count, self.point_segment, self.rest_points, T, P)
        return (T[0], P[0]) if single else (T, P)

    def points(self, chi: np.ndarray) -> np.ndarray:
        """Posed named points only: (N, 20, 3) for chi (N, 42), (20, 3) for (42,)."""
        return self.fk(chi)[1]

    def fk_numpy(self, chi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
                Rd = _rodrigues(self.axes[c], chi[:, c])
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
        _fk_axes_kernel(chi, self._rot_col, self._k_axes, self._k_pivot, self.order, self.parents,
                        self._seg_start, self._seg_count, self.point_segment, self.rest_points,
                        P, W, Q)
        Jac = np.zeros((nP, 3, self.n_dofs))
        Jac[:, 0, 0] = Jac[:, 1, 1] = Jac[:, 2, 2] = 1.0
        cr = np.cross(W[None, :, :], P[:, None, :] - Q[None, :, :])  # (20, 39, 3)
        cr *= self._point_dof_mask[:, :, None]
        Jac[:, :, self._rot_col] = cr.transpose(0, 2, 1)
        return P, Jac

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
        return _tait_bryan(R_local, seq)[: len(letters)] * np.array(signs)

    def joint_rotations(self, chi: np.ndarray, segment: int) -> np.ndarray:
        """Rotations (N, 3, 3) of a segment's joint (rest world coordinates, about the joint
        centre: the product of its DOFs' exponentials, first outermost) for poses chi (N, 42)."""
        chi = np.atleast_2d(np.asarray(chi, dtype=np.float64))
        R = np.broadcast_to(np.eye(3), (len(chi), 3, 3)).copy()
        for c in self.segment_dofs(segment):
            if c >= 3:
                R = R @ _rodrigues(self.axes[c], chi[:, c])
        return R

    def untwist(self, chi: np.ndarray, segments=HINGE_SEGMENTS) -> np.ndarray:
        """``chi`` (…, 42) with each named segment's rotation about its parent's bone moved from
        its joint into the parent's joint (a new array).

        A hinge (the elbow) does not turn about the bone above it; the rotation of the whole limb
        about that bone belongs to the joint above (the shoulder). The model's 3-DOF elbows can
        carry it all the same, and the hull barely tells the two apart: turning the upper arm
        about its own bone moves none of the joints, only the cylinder's surface about its axis.
        So a fit or a search leaves it where it happens to go: on the 07_01 walk the tracked
        right elbow's ``rz`` ran 36 ± 34° (seed 0) and 41 ± 41° (seed 2) against a truth of
        2.4 ± 2.5° (poses fitted to the ground-truth joints and to markers placed by the
        ground-truth mesh's segment rotations), the shoulder's ``rz`` turning the other way;
        11 ± 26° and −4 ± 24° with this applied after every tracking pass.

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
            tau = _twist_angle(Rs, b)
            Rt = _rodrigues(b, tau)
            new_s = self._angles(np.swapaxes(Rt, 1, 2) @ Rs, seq_s, out[:, cs])
            new_p = self._angles(Rp @ Rt, seq_p, out[:, cp])
            cand = out.copy()
            cand[:, cs], cand[:, cp] = new_s, new_p
            cand = np.where(self.periodic, _wrap(cand), cand)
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
        t = np.array([_tait_bryan(R, letters) for R in R_local]).reshape(-1, 3)
        # a Tait-Bryan triple's other solution: (a + π, π − b, c + π)
        alt = np.stack([t[:, 0] + np.pi, np.pi - t[:, 1], t[:, 2] + np.pi], -1)
        a, alt = _wrap(t * signs), _wrap(alt * signs)
        use_alt = np.abs(_wrap(alt - near)).sum(1) < np.abs(_wrap(a - near)).sum(1)
        return near + _wrap(np.where(use_alt[:, None], alt, a) - near)

    def ik_init(self, target_points: np.ndarray, point_idx: np.ndarray,
                chi0: np.ndarray | None = None) -> np.ndarray:
        """A closed-form starting pose for :meth:`fit_points` (42,).

        The global rotation and translation from a rigid (Kabsch) alignment of the root's rigid
        points (pelvis, waist, hips; all given points when fewer than three of those are), then
        down the tree each joint's rotation from its segment's distal points (minimal swing for
        one, Procrustes for several), decomposed into the joint's DOFs. DOFs without targets
        keep ``chi0``'s values.
        """
        tgt = _targets_by_point(target_points, point_idx)
        chi = self.clip(np.zeros(self.n_dofs) if chi0 is None else np.array(chi0, dtype=np.float64))
        chi = self._ik_root(chi, tgt)
        return self._ik_segments(chi, tgt, [s for s in self.order if s != self.root])

    def _ik_root(self, chi: np.ndarray, tgt: dict) -> np.ndarray:
        """chi with its global DOFs from a Kabsch alignment (unchanged if the targets can't fix it)."""
        chi = chi.copy()
        root_cols = self.segment_dofs(self.root)
        c0 = chi.copy()
        c0[root_cols] = 0.0
        P0 = self.points(c0)
        cand = [int(p) for p in self._root_rigid if int(p) in tgt]
        if not _spans_plane(np.array([tgt[p] for p in cand]).reshape(-1, 3)):
            cand = list(tgt)
        if not _spans_plane(np.array([tgt[p] for p in cand]).reshape(-1, 3)):
            return chi
        Rg, d = _kabsch(P0[cand], np.array([tgt[p] for p in cand]))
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
            R = _swing(a[0], b[0]) if len(have) == 1 else _procrustes(a, b)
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
        per iteration makes it ~50x slower here). Returns (chi (42,), cost = ½‖r‖², evaluations).
        """
        cols = np.asarray(cols, dtype=np.int64)
        if solver == "lm":
            free = np.zeros(self.n_dofs, dtype=np.bool_)
            free[cols] = True
            out = self.clip(chi)
            cost, nev = _lm_kernel(out, free, np.ascontiguousarray(idx, dtype=np.int64),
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
        alternated with the groups for up to three rounds: best effort (about 94 % of random
        moderate poses recovered to 0.5 mm, the rest to about 1 cm).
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
            rng = np.random.default_rng(0) if rng is None else rng  # made only when used: 13 µs
            tgt = _targets_by_point(X, idx)
            chi = self._ik_root(chi_start, tgt)
            root_ok = _spans_plane(np.array([tgt[int(p)] for p in self._root_rigid if int(p) in tgt]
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


# ---------------------------------------------------------------------------- small geometry
def _wrap(a):
    """Angles (radians) wrapped into [-π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _twist_angle(R: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Twist angles (N,) radians of rotations R (N, 3, 3) about the unit axis b (3,): with q =
    (w, v) R's quaternion, ``2 atan2(v · b, w)``, here from the matrix (``4 w v = axial(R − Rᵀ)``,
    ``4 w² = 1 + tr R``)."""
    ax = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], -1)
    return 2.0 * np.arctan2(ax @ b, 1.0 + np.trace(R, axis1=1, axis2=2))


def _rodrigues(axis: np.ndarray, theta) -> np.ndarray:
    """Rotations (N, 3, 3) by angles theta (N,) about the unit ``axis`` (3,)."""
    th = np.atleast_1d(np.asarray(theta, dtype=np.float64))[:, None, None]
    w = np.asarray(axis, dtype=np.float64)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)


def _tait_bryan(R: np.ndarray, seq) -> np.ndarray:
    """Angles (3,) with ``R = R_{e_i}(a) R_{e_j}(b) R_{e_k}(c)`` for distinct axes seq = (i, j, k).

    Relabelling the axes by the permutation P maps the problem to the XYZ order (angles change
    sign with an odd permutation: ``P R_u(θ) Pᵀ = R_{Pu}(det P · θ)``). At gimbal lock c = 0.
    """
    P = np.eye(3)[list(seq)]
    sigma = round(np.linalg.det(P))
    M = P @ R @ P.T
    b = np.arcsin(np.clip(M[0, 2], -1.0, 1.0))
    if abs(M[0, 2]) < 1.0 - 1e-12:
        a = np.arctan2(-M[1, 2], M[2, 2])
        c = np.arctan2(-M[0, 1], M[0, 0])
    else:
        a = np.arctan2(M[2, 1], M[1, 1])
        c = 0.0
    return sigma * np.array([a, b, c])


def _spans_plane(P: np.ndarray) -> bool:
    """Whether points (K, 3) fix a rotation: at least 3 and not (nearly) collinear."""
    if len(P) < 3:
        return False
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    return bool(s[1] > 1e-3 * max(s[0], 1e-12))


def _kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (3, 3) and translation d (3,) minimizing ``Σ ||R a + d − b||²``."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    R = _procrustes(A - ca, B - cb)
    return R, cb - R @ ca


def _procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation R (3, 3) minimizing ``Σ ||R a_i − b_i||²`` (vectors (K, 3), no translation)."""
    H = a.T @ b
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ D @ U.T


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking direction a to direction b."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na < 1e-12 or nb < 1e-12:
        return np.eye(3)
    a, b = a / na, b / nb
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-9:  # opposite: half turn about any perpendicular
        p = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(a, [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


# ---------------------------------------------------------------------------- numba kernels
@njit(cache=True)
def _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               R, t, W, Q, want_axes):
    """One pose: segment rotations R (S, 3, 3) and translations t (S, 3); with want_axes, each
    rotational DOF's world axis W (K, 3) and pivot Q (K, 3) after the transforms before it.
    The running transform lives in scalars (registers), not arrays: 3x faster."""
    for oi in range(order.shape[0]):
        s = order[oi]
        p = parents[s]
        # start from the parent's transform (the root: the global translation)
        if p < 0:
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
            b0, b1, b2 = chi[0], chi[1], chi[2]
        else:
            a00, a01, a02 = R[p, 0, 0], R[p, 0, 1], R[p, 0, 2]
            a10, a11, a12 = R[p, 1, 0], R[p, 1, 1], R[p, 1, 2]
            a20, a21, a22 = R[p, 2, 0], R[p, 2, 1], R[p, 2, 2]
            b0, b1, b2 = t[p, 0], t[p, 1], t[p, 2]
        for k in range(seg_start[s], seg_start[s] + seg_count[s]):
            w0 = k_axes[k, 0]
            w1 = k_axes[k, 1]
            w2 = k_axes[k, 2]
            J0 = k_pivot[k, 0]
            J1 = k_pivot[k, 1]
            J2 = k_pivot[k, 2]
            if want_axes:
                W[k, 0] = a00 * w0 + a01 * w1 + a02 * w2
                W[k, 1] = a10 * w0 + a11 * w1 + a12 * w2
                W[k, 2] = a20 * w0 + a21 * w1 + a22 * w2
                Q[k, 0] = a00 * J0 + a01 * J1 + a02 * J2 + b0
                Q[k, 1] = a10 * J0 + a11 * J1 + a12 * J2 + b1
                Q[k, 2] = a20 * J0 + a21 * J1 + a22 * J2 + b2
            th = chi[rot_col[k]]
            c = np.cos(th)
            sn = np.sin(th)
            v = 1.0 - c
            # Rodrigues: exp(w^ th) = c I + sn w^ + v w w^T
            d00 = c + w0 * w0 * v
            d01 = w0 * w1 * v - w2 * sn
            d02 = w0 * w2 * v + w1 * sn
            d10 = w1 * w0 * v + w2 * sn
            d11 = c + w1 * w1 * v
            d12 = w1 * w2 * v - w0 * sn
            d20 = w2 * w0 * v - w1 * sn
            d21 = w2 * w1 * v + w0 * sn
            d22 = c + w2 * w2 * v
            # twist translation (I - D) J, composed: b <- A (J - D J) + b; A <- A D
            e0 = J0 - (d00 * J0 + d01 * J1 + d02 * J2)
            e1 = J1 - (d10 * J0 + d11 * J1 + d12 * J2)
            e2 = J2 - (d20 * J0 + d21 * J1 + d22 * J2)
            b0 += a00 * e0 + a01 * e1 + a02 * e2
            b1 += a10 * e0 + a11 * e1 + a12 * e2
            b2 += a20 * e0 + a21 * e1 + a22 * e2
            n00 = a00 * d00 + a01 * d10 + a02 * d20
            n01 = a00 * d01 + a01 * d11 + a02 * d21
            n02 = a00 * d02 + a01 * d12 + a02 * d22
            n10 = a10 * d00 + a11 * d10 + a12 * d20
            n11 = a10 * d01 + a11 * d11 + a12 * d21
            n12 = a10 * d02 + a11 * d12 + a12 * d22
            n20 = a20 * d00 + a21 * d10 + a22 * d20
            n21 = a20 * d01 + a21 * d11 + a22 * d21
            n22 = a20 * d02 + a21 * d12 + a22 * d22
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
        R[s, 0, 0], R[s, 0, 1], R[s, 0, 2] = a00, a01, a02
        R[s, 1, 0], R[s, 1, 1], R[s, 1, 2] = a10, a11, a12
        R[s, 2, 0], R[s, 2, 1], R[s, 2, 2] = a20, a21, a22
        t[s, 0], t[s, 1], t[s, 2] = b0, b1, b2


@njit(cache=True)
def _clip_kernel(chi, periodic, lower, upper, out):
    """:meth:`Skeleton.clip_numpy` of chi (N, D): the same float operations, so the same bits."""
    for n in range(chi.shape[0]):
        for c in range(chi.shape[1]):
            v = chi[n, c]
            lo, hi = lower[c], upper[c]
            if periodic[c] and (v < lo or v > hi):
                v = (v + np.pi) % (2 * np.pi) - np.pi
            if v < lo:  # np.clip: NaN stays NaN
                v = lo
            elif v > hi:
                v = hi
            out[n, c] = v


@njit(cache=True)
def _fk_kernel(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, T, P):
    N = chi.shape[0]
    S = parents.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    W = np.empty((1, 3))
    for n in range(N):
        _chain_one(chi[n], rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                   R, t, W, W, False)
        for s in range(S):
            for i in range(3):
                for j in range(3):
                    T[n, s, i, j] = R[s, i, j]
                T[n, s, i, 3] = t[s, i]
                T[n, s, 3, i] = 0.0
            T[n, s, 3, 3] = 1.0
        for q in range(point_segment.shape[0]):
            s = point_segment[q]
            x = rest_points[q, 0]
            y = rest_points[q, 1]
            z = rest_points[q, 2]
            for i in range(3):
                P[n, q, i] = R[s, i, 0] * x + R[s, i, 1] * y + R[s, i, 2] * z + t[s, i]


@njit(cache=True)
def _fk_axes_kernel(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                    point_segment, rest_points, P, W, Q):
    S = parents.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count, R, t, W, Q, True)
    for q in range(point_segment.shape[0]):
        s = point_segment[q]
        x = rest_points[q, 0]
        y = rest_points[q, 1]
        z = rest_points[q, 2]
        for i in range(3):
            P[q, i] = R[s, i, 0] * x + R[s, i, 1] * y + R[s, i, 2] * z + t[s, i]


@njit(cache=True)
def _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, point_dof_mask, r, Jac, want_jac):
    """Weighted residuals r (3P,) of chi's points idx against X; with want_jac, Jac (3P, 42)."""
    S = parents.shape[0]
    K = rot_col.shape[0]
    R = np.empty((S, 3, 3))
    t = np.empty((S, 3))
    W = np.empty((K, 3))
    Q = np.empty((K, 3))
    _chain_one(chi, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               R, t, W, Q, want_jac)
    for i in range(idx.shape[0]):
        q = idx[i]
        s = point_segment[q]
        x = rest_points[q, 0]
        y = rest_points[q, 1]
        z = rest_points[q, 2]
        p0 = R[s, 0, 0] * x + R[s, 0, 1] * y + R[s, 0, 2] * z + t[s, 0]
        p1 = R[s, 1, 0] * x + R[s, 1, 1] * y + R[s, 1, 2] * z + t[s, 1]
        p2 = R[s, 2, 0] * x + R[s, 2, 1] * y + R[s, 2, 2] * z + t[s, 2]
        w = sw[i]
        r[3 * i] = w * (p0 - X[i, 0])
        r[3 * i + 1] = w * (p1 - X[i, 1])
        r[3 * i + 2] = w * (p2 - X[i, 2])
        if want_jac:
            for c in range(Jac.shape[1]):
                Jac[3 * i, c] = 0.0
                Jac[3 * i + 1, c] = 0.0
                Jac[3 * i + 2, c] = 0.0
            Jac[3 * i, 0] = w
            Jac[3 * i + 1, 1] = w
            Jac[3 * i + 2, 2] = w
            for k in range(K):
                if point_dof_mask[q, k]:
                    c = rot_col[k]
                    v0 = p0 - Q[k, 0]
                    v1 = p1 - Q[k, 1]
                    v2 = p2 - Q[k, 2]
                    Jac[3 * i, c] = w * (W[k, 1] * v2 - W[k, 2] * v1)
                    Jac[3 * i + 1, c] = w * (W[k, 2] * v0 - W[k, 0] * v2)
                    Jac[3 * i + 2, c] = w * (W[k, 0] * v1 - W[k, 1] * v0)


@njit(cache=True)
def _lm_kernel(chi, free, idx, X, sw, lower, upper, max_iter, rot_col, k_axes, k_pivot, order,
               parents, seg_start, seg_count, point_segment, rest_points, point_dof_mask):
    """Projected Levenberg–Marquardt over the free columns of chi (updated in place).

    Columns at a bound whose gradient pushes outward are held (an active set, refreshed every
    iteration); trial steps are clipped to the box. Marquardt damping λ·diag(JᵀJ) (plus a tiny
    absolute term for columns no target depends on). Returns (cost ½‖r‖², evaluations).
    """
    m = chi.shape[0]
    n = 3 * idx.shape[0]
    r = np.empty(n)
    r2 = np.empty(n)
    Jac = np.empty((n, m))
    cand = chi.copy()
    _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
               point_segment, rest_points, point_dof_mask, r, Jac, True)
    nev = 1
    cost = 0.5 * np.dot(r, r)
    lam = 1e-3
    act = np.empty(m, dtype=np.int64)
    for it in range(max_iter):
        if cost < 1e-24:
            break
        g = Jac.T @ r
        na = 0
        for c in range(m):
            if not free[c]:
                continue
            if chi[c] <= lower[c] and g[c] > 0.0:
                continue
            if chi[c] >= upper[c] and g[c] < 0.0:
                continue
            act[na] = c
            na += 1
        if na == 0:
            break
        Ja = np.empty((n, na))
        ga = np.empty(na)
        gmax = 0.0
        for j in range(na):
            ga[j] = g[act[j]]
            gmax = max(gmax, abs(ga[j]))
            for i in range(n):
                Ja[i, j] = Jac[i, act[j]]
        if gmax < 1e-14:
            break
        H = Ja.T @ Ja
        accepted = False
        while lam < 1e12:
            A = H.copy()
            for j in range(na):
                A[j, j] += lam * H[j, j] + 1e-12
            d = np.linalg.solve(A, -ga)
            step = 0.0
            for c in range(m):
                cand[c] = chi[c]
            for j in range(na):
                c = act[j]
                v = chi[c] + d[j]
                if v < lower[c]:
                    v = lower[c]
                elif v > upper[c]:
                    v = upper[c]
                step = max(step, abs(v - chi[c]))
                cand[c] = v
            _residuals(cand, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start,
                       seg_count, point_segment, rest_points, point_dof_mask, r2, Jac, False)
            nev += 1
            c2 = 0.5 * np.dot(r2, r2)
            if c2 < cost:
                accepted = True
                break
            if step < 1e-13:
                break
            lam *= 4.0
        if not accepted:
            break
        gain = cost - c2
        for c in range(m):
            chi[c] = cand[c]
        cost = c2
        lam = max(lam / 3.0, 1e-12)
        _residuals(chi, idx, X, sw, rot_col, k_axes, k_pivot, order, parents, seg_start, seg_count,
                   point_segment, rest_points, point_dof_mask, r, Jac, True)
        if gain <= 1e-12 * cost or step < 1e-12:
            break
    return cost, nev
