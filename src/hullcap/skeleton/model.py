"""The :class:`Skeleton` class: a spec bound to a rest configuration (structure, markers, points)."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import HullcapError
from ..skeleton_spec import load_spec, validate_spec
from .fitting import FittingMixin
from .geometry import body_frame
from .joints import JointAnglesMixin
from .kinematics import KinematicsMixin
from .limits import LimitsMixin

__all__ = ["SegmentPoints", "Skeleton"]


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



class Skeleton(LimitsMixin, KinematicsMixin, JointAnglesMixin, FittingMixin):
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

    def __init__(self, spec: dict, rest_points: np.ndarray):
        validate_spec(spec, spec.get("name", "<dict>"))
        self.spec = spec
        segs, joint_seg, anc = self._init_structure(spec)
        rest = self._init_rest(rest_points)
        self._init_dofs(spec, segs, rest, joint_seg)
        self._init_tables(len(segs), anc)

    def _init_structure(self, spec: dict) -> tuple[list, dict, np.ndarray]:
        """Names, indices, parents, topological order, ancestors; returns ``(segments, joint →
        segment, ancestors)``."""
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
        return segs, joint_seg, anc

    def _init_rest(self, rest_points) -> np.ndarray:
        """The checked rest points, joint centres and body frame; returns the rest points."""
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
        return rest

    def _init_tables(self, S: int, anc: np.ndarray) -> None:
        """The kernels' tables, the fitting groups and the markers."""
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
    #: any weight fixes the twists, a small one leaves the joints to the joint targets
    #: (docs/design-notes/geometry.md).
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

