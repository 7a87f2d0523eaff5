"""The tracked skeleton as a BVH file (what Blender, MotionBuilder and most BVH readers load).

Hierarchy: one BVH joint per segment of the skeleton spec, named after the segment
(``lower_torso`` the ROOT, ``upper_torso``, ``head``, ``left_upper_arm``, …), in spec order (a
parent always precedes its children there). A joint sits at its segment's proximal joint point
(``lower_torso`` at ``pelvis``, ``left_thigh`` at ``left_hip``, …), so the bone Blender draws
from it runs along the segment. Leaf segments (head, hands, feet) get an ``End Site`` at their end
point (``head_top``, ``left_hand_end``, …). The 15 joints and 5 end sites are the skeleton's 20
named points.

Offsets are the rest points (the skeleton's ``chi = 0`` configuration, i.e. the subject at the
frame the skeleton was built from): a joint's OFFSET is its point minus its parent's, the root's
OFFSET is zero and its position channels carry the pelvis's absolute position. Every joint has
three rotation channels (degrees, ``R`` the product in file order): ``Zrotation Yrotation
Xrotation`` (the CMU order: the twist about the bone, ``y`` at rest for arms and legs, in the
middle, where a limb seldom reaches the 90° of gimbal lock), and the root ``Xposition Yposition
Zposition Yrotation Xrotation Zrotation`` (the turn about the vertical outermost: a subject
turning round would sweep ``ZYX``'s middle angle through its gimbal lock at ±90°).

Axes and units (the inverse of :func:`hullcap.bvh.fk`'s conversion): BVH tools expect y up, so a
world point ``(x, y, z)`` (metres, z up, the subject's rest facing +y) is written as
``C @ (x, y, z) / unit`` with ``C = hullcap.bvh.up_rotation("y")`` (``(−x, z, y)``: a proper
rotation and its own inverse), and a world rotation ``R`` as ``C R C``. ``unit`` is metres per
file unit (default 1: metres, Blender's unit; 0.01 writes centimetres; both are units that
:func:`hullcap.bvh.guess_scale` recognizes from a person's height). So
``hullcap.bvh.fk(read_bvh(path), scale=unit)`` gives back the tracked points: joint ``j``'s
position is the proximal joint of segment ``j`` and its end site the segment's end point.

Why this is exact: the spec's rotations leave every segment rigid, with ``T_s`` (rest world →
posed world) its transform. A BVH joint's global frame is its parent's times
``translate(offset) · R_local``; with rest axes aligned to the file's axes and
``R_local = R_parent⁻¹ R_s`` (both converted), the global rotation of joint ``s`` is ``R_s`` and
its position ``R_p (J_s − J_p) + T_p J_p = T_p J_s = T_s J_s`` (a joint's own rotations keep it
fixed), so every rest point ``x`` of the segment lands at ``R_s (x − J_s) + T_s J_s = T_s x``.
Euler angles are chosen frame to frame as the equivalent triple nearest the previous frame's,
so curves stay continuous (no ±180° flips) for readers that interpolate channels.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .bvh import Motion, nearest_euler as _nearest_euler, up_rotation, write_bvh
from .errors import HullcapError

__all__ = ["BVH_ROTATION_ORDER", "ROOT_ROTATION_ORDER", "export_bvh", "skeleton_motion"]

#: Rotation channels of every non-root joint, in file order (R = Rz @ Ry @ Rx).
BVH_ROTATION_ORDER = ("Zrotation", "Yrotation", "Xrotation")
#: Rotation channels of the root, after its position channels (R = Ry @ Rx @ Rz).
ROOT_ROTATION_ORDER = ("Yrotation", "Xrotation", "Zrotation")


def skeleton_motion(skeleton, chi: np.ndarray, fps: float, *, unit: float = 1.0) -> Motion:
    """The BVH :class:`hullcap.bvh.Motion` of poses ``chi`` (F, 42) of ``skeleton``.

    skeleton: a :class:`hullcap.skeleton.Skeleton`; fps: frames per second (> 0); unit: metres
    per file unit (1: metres; 0.01: centimetres). See the module docstring for hierarchy, axes and channels.
    """
    chi = np.asarray(chi, dtype=np.float64)
    if chi.ndim == 1:
        chi = chi[None]
    if chi.ndim != 2 or chi.shape[1] != skeleton.n_dofs:
        raise HullcapError(f"BVH export: poses must have shape (frames, {skeleton.n_dofs}), got {chi.shape}")
    if len(chi) == 0:
        raise HullcapError("BVH export: no frames to write")
    if not np.all(np.isfinite(chi)):
        raise HullcapError("BVH export: poses are not all finite")
    if not (np.isfinite(fps) and fps > 0):
        raise HullcapError(f"BVH export: fps must be positive, got {fps}")
    if not (np.isfinite(unit) and unit > 0):
        raise HullcapError(f"BVH export: unit must be positive metres, got {unit}")
    S = len(skeleton.segment_names)
    parents = np.asarray(skeleton.parents)
    if any(parents[s] >= s for s in range(S) if parents[s] >= 0) or parents[0] != -1:
        # BVH is depth-first: a parent must come before its children. The packaged spec is.
        raise HullcapError("BVH export: the skeleton spec must list the root first and parents "
                           "before their children")
    C = up_rotation("y")
    rest = skeleton.rest_points
    J = rest[skeleton.segment_joint]  # (S, 3) rest world joint positions
    offsets = np.zeros((S, 3))
    for s in range(S):
        if parents[s] >= 0:
            offsets[s] = C @ (J[s] - J[parents[s]]) / unit
    ends = []
    for s in range(S):
        kids = np.flatnonzero(parents == s)
        own = [p for p in range(len(skeleton.point_names))
               if skeleton.point_segment[p] == s and p != skeleton.segment_joint[s]]
        if len(kids) == 0 and own:
            ends.append(C @ (rest[own[0]] - J[s]) / unit)
        else:
            ends.append(None)
    channels = [("Xposition", "Yposition", "Zposition") + ROOT_ROTATION_ORDER] + \
        [BVH_ROTATION_ORDER] * (S - 1)

    T, P = skeleton.fk(chi)  # (F, S, 4, 4), (F, 20, 3)
    F = len(chi)
    Rw = T[:, :, :3, :3]
    Rb = np.einsum("ij,fsjk,kl->fsil", C, Rw, C)  # world rotations in the file's axes
    values = np.zeros((F, 6 + 3 * (S - 1)))
    values[:, 0:3] = P[:, skeleton.segment_joint[0]] @ C.T / unit
    col = 3
    for s in range(S):
        # intrinsic sequences ("ZYX", "YXZ"), as bvh.py reads the channels
        seq = "".join(c[0] for c in (ROOT_ROTATION_ORDER if s == 0 else BVH_ROTATION_ORDER))
        Rl = Rb[:, s] if parents[s] < 0 else np.einsum("fji,fjk->fik", Rb[:, parents[s]], Rb[:, s])
        rot = Rotation.from_matrix(Rl)
        ang = np.empty((F, 3))
        ref = np.zeros((1, 3))
        for f in range(F):  # nearest to the previous frame: continuous curves
            ang[f] = _nearest_euler(rot[f:f + 1], seq, ref)[0]
            ref = ang[f:f + 1]
        values[:, col:col + 3] = np.rad2deg(ang)
        col += 3
    return Motion(names=list(skeleton.segment_names), parents=parents.copy(), offsets=offsets,
                  channels=channels, end_sites=ends, frame_time=1.0 / float(fps), values=values,
                  source="hullcap track")


def export_bvh(path, skeleton, chi: np.ndarray, fps: float, *, unit: float = 1.0) -> Motion:
    """Write poses ``chi`` (F, 42) of ``skeleton`` to the BVH file ``path`` (atomically).

    Returns the written :class:`hullcap.bvh.Motion`; ``hullcap.bvh.fk(motion, scale=unit)``
    reproduces the skeleton's named points (see the module docstring).
    """
    motion = skeleton_motion(skeleton, chi, fps, unit=unit)
    write_bvh(path, motion)
    return motion
