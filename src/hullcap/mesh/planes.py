"""Bones and cutting planes of the 15 segments for one set of skeleton points (:class:`SegmentGeometry`).

Each segment's bone runs from its proximal joint to its distal point; its cutting plane passes
through the proximal joint (see :mod:`hullcap.mesh.segment` for how the segmentations use them).
:data:`BOUNDARY_ADJUST` moves and tilts the planes onto where the rig's part boundaries lie.
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError

__all__ = [
    "BOUNDARY_ADJUST",
    "SegmentGeometry",
]


#: Where the rig's part boundaries lie relative to the cutting planes, by segment-name suffix:
#: ``(offset, tilt)``, the plane moved along its normal (towards the segment) by ``offset``
#: times the segment's bone length and turned by ``tilt`` degrees about the joint's hinge axis
#: (:meth:`SegmentGeometry.hinge_axis`). Measured on hull templates of synthetic takes
#: (docs/design-notes/mesh.md).
BOUNDARY_ADJUST: dict[str, tuple[float, float]] = {
    "thigh": (0.05, 0.0),
    "shank": (0.055, -15.0),
    "foot": (-0.10, -25.0),
}


class SegmentGeometry:
    """Bones and cutting planes of the 15 segments for one set of skeleton points.

    Attributes (S = number of segments): ``names`` list[str]; ``parent`` (S,) int (-1 root);
    ``children`` list of lists; ``proximal`` (S, 3) joint positions m; ``distal`` (S, 3);
    ``normal`` (S, 3) unit cutting-plane normals (pointing to the near side); ``lateral``
    (S,) int: -1/+1 for the left/right members of mirrored pairs, 0 otherwise; ``side_axis``
    (3,) unit vector from the left to the right half; ``mid_point`` (3,) a point on the
    mid-sagittal plane; ``leaf_end`` (S, 3) end points of leaves (NaN elsewhere).
    """

    def __init__(self, spec: dict, points: np.ndarray, plane_blend: float = 0.5):
        segs = spec["segments"]
        names = [s["name"] for s in segs]
        pnames = list(spec["points"])
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape != (len(pnames), 3):
            raise HullcapError(f"skeleton points must have shape ({len(pnames)}, 3), "
                               f"got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise HullcapError("skeleton points contain non-finite values")
        P = {n: pts[i] for i, n in enumerate(pnames)}
        idx = {n: i for i, n in enumerate(names)}
        S = len(segs)
        self.names = names
        self.parent = np.array([idx[s["parent"]] if s["parent"] else -1 for s in segs])
        self.children = [[j for j in range(S) if self.parent[j] == i] for i in range(S)]
        self.lateral = np.zeros(S, dtype=np.int64)
        for i, n in enumerate(names):
            if n.startswith("left_") and "right_" + n[5:] in idx:
                self.lateral[i] = -1
            elif n.startswith("right_") and "left_" + n[6:] in idx:
                self.lateral[i] = 1
        self.proximal = np.array([P[s["joint"]] for s in segs])
        self.leaf_end = np.full((S, 3), np.nan)
        distal = np.zeros((S, 3))
        for i, s in enumerate(segs):
            ch = self.children[i]
            if "end" in s:
                distal[i] = P[s["end"]]
                self.leaf_end[i] = P[s["end"]]
            elif len(ch) == 1:
                distal[i] = self.proximal[ch[0]]
            elif ch:
                central = [c for c in ch if self.lateral[c] == 0]
                pick = central if central else ch
                far = max(pick, key=lambda c: np.linalg.norm(self.proximal[c] - self.proximal[i]))
                distal[i] = self.proximal[far]
            else:
                raise HullcapError(f"segment {s['name']!r} has neither children nor an end point")
        self.distal = distal
        bone = distal - self.proximal
        blen = np.linalg.norm(bone, axis=1)
        if np.any(blen < 1e-6):
            bad = [names[i] for i in np.flatnonzero(blen < 1e-6)]
            raise HullcapError(f"zero-length bones for segments {bad}")
        self.bone_length = blen
        axis = bone / blen[:, None]

        # Left-to-right axis from the mirrored limb roots (shoulders, hips): the joints further
        # down the limbs (knees, ankles in a walk) point anywhere.
        side = np.zeros(3)
        for i in np.flatnonzero(self.lateral == 1):
            p = self.parent[i]
            if p >= 0 and self.lateral[p] == 0:
                j = idx["left_" + names[i][6:]]
                side += self.proximal[i] - self.proximal[j]
        if np.linalg.norm(side) < 1e-9:
            side = np.array([1.0, 0.0, 0.0])
        self.side_axis = side / np.linalg.norm(side)
        root = int(np.flatnonzero(self.parent < 0)[0])
        self.root = root
        self.mid_point = self.proximal[root].copy()

        # Cutting planes: normal between the incoming direction (parent joint -> this joint)
        # and the bone, weighted by plane_blend (0: along the bone, 1: along the incoming).
        normal = axis.copy()
        for i in range(S):
            p = self.parent[i]
            if plane_blend > 0 and p >= 0:
                inc = self.proximal[i] - self.proximal[p]
                if np.linalg.norm(inc) > 1e-9:
                    n = (1.0 - plane_blend) * axis[i] + plane_blend * inc / np.linalg.norm(inc)
                    if np.linalg.norm(n) > 1e-9:
                        normal[i] = n / np.linalg.norm(n)
        self.normal = normal
        self.axis = axis

    def near_side(self, vertices: np.ndarray, s: int) -> np.ndarray:
        """(V,) signed distance (m) of each vertex to segment ``s``'s plane; >= 0 near side."""
        return (vertices - self.proximal[s]) @ self.normal[s]

    def wrong_half(self, vertices: np.ndarray, s: int) -> np.ndarray:
        """(V,) bool: vertex lies in the other body half than limb-root segment ``s``.

        Only limb roots (a lateral segment with a central parent: upper arms, thighs) use the
        mid-sagittal plane, and only along the upper half of their bone, where a geodesic band
        leaks across the crotch or the armpit: knees and feet come to the midline in a walk and
        cross it in a dance, and a hand may well cross it.
        """
        p = self.parent[s]
        if self.lateral[s] == 0 or p < 0 or self.lateral[p] != 0:
            return np.zeros(len(vertices), dtype=bool)
        ab = self.distal[s] - self.proximal[s]
        upper = (vertices - self.proximal[s]) @ ab < 0.5 * (ab @ ab)
        return upper & (((vertices - self.mid_point) @ self.side_axis) * self.lateral[s] < 0)

    def hinge_axis(self, s: int) -> np.ndarray:
        """(3,) unit axis of the joint at segment ``s``'s proximal end, signed along the side axis.

        The normal of the plane of the parent's and this segment's bones (a knee's or an
        ankle's flexion axis); the side axis where the two bones are within about 12 degrees of
        parallel (a straight knee) or for the root.
        """
        p = self.parent[s]
        if p < 0:
            return self.side_axis.copy()
        h = np.cross(self.axis[p], self.axis[s])
        n = np.linalg.norm(h)
        if n < 0.2:
            return self.side_axis.copy()
        h = h / n
        return -h if h @ self.side_axis < 0 else h

    def cutting_planes(self, adjust: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(S, 3)`` m and unit normals ``(S, 3)`` of the cutting planes.

        Without ``adjust`` the planes through the proximal joints with :attr:`normal`; with it
        (segment-name suffix -> ``(offset, tilt_deg)``, e.g. :data:`BOUNDARY_ADJUST`) each
        matching plane is turned by ``tilt_deg`` about :meth:`hinge_axis` and moved along its
        new normal by ``offset`` times the bone length.
        """
        pts = self.proximal.copy()
        nrm = self.normal.copy()
        for s, name in enumerate(self.names):
            for suffix, (offset, tilt) in (adjust or {}).items():
                if not name.endswith(suffix):
                    continue
                if tilt:
                    nrm[s] = _rotate(nrm[s], self.hinge_axis(s), np.radians(tilt))
                pts[s] = self.proximal[s] + offset * self.bone_length[s] * nrm[s]
        return pts, nrm

    def bone_distance(self, vertices: np.ndarray) -> np.ndarray:
        """(V, S) Euclidean distance (m) from each vertex to each bone segment."""
        a, b = self.proximal, self.distal
        ab = b - a
        t = np.einsum("vsk,sk->vs", vertices[:, None, :] - a[None], ab) / np.sum(ab * ab, 1)
        t = np.clip(t, 0.0, 1.0)
        closest = a[None] + t[..., None] * ab[None]
        return np.linalg.norm(vertices[:, None, :] - closest, axis=2)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``v (3,)`` turned by ``angle`` radians about the unit ``axis`` (Rodrigues)."""
    a = axis / np.linalg.norm(axis)
    return (v * np.cos(angle) + np.cross(a, v) * np.sin(angle)
            + a * (a @ v) * (1.0 - np.cos(angle)))
