"""The tracked skeleton as a BVH file (what Blender, MotionBuilder and most BVH readers load).

Hierarchy: one BVH joint per segment of the skeleton spec, named as CMU / MotionBuilder files
name them (:data:`BVH_JOINT_NAMES`: ``Hips`` the ROOT, ``Spine``, ``Neck``, ``LeftArm``, …; the
names :data:`hullcap.retarget.CMU_NAME_MAP` maps onto the body rig), in spec order (a parent
always precedes its children there). A joint sits at its segment's proximal joint point
(``Hips`` at ``pelvis``, ``LeftUpLeg`` at ``left_hip``, …), so the bone Blender draws from it
runs along the segment. Leaf segments (head, hands, feet) get an ``End Site`` at their end point
(``head_top``, ``left_hand_end``, …). The 15 joints and 5 end sites are the skeleton's 20 named
points.

Rest: a T-pose (:data:`TPOSE`) with the skeleton's rest bone lengths: each segment turned rigidly
by ``B_s`` (:func:`tpose_rotations`, T-pose -> the skeleton's rest, world), so a rest point ``x``
of segment ``s`` sits at ``t_s + B_s^T (x - J_s)`` in the T-pose (``t_s`` its joint there). A
joint's OFFSET is ``B_p^T (J_s - J_p)`` (``p`` the parent), the root's OFFSET is zero and its
position channels carry the pelvis's absolute position. Every joint has
three rotation channels (degrees, ``R`` the product in file order): ``Zrotation Yrotation
Xrotation`` (the CMU order: the twist about the bone, ``y`` at rest for arms and legs, in the
middle, where a limb seldom reaches the 90° of gimbal lock), and the root ``Xposition Yposition
Zposition Yrotation Xrotation Zrotation`` (the turn about the vertical outermost: a subject
turning round would sweep ``ZYX``'s middle angle through its gimbal lock at ±90°).

Axes and units (the inverse of :func:`hullcap.bvh.fk`'s conversion): BVH tools expect y up, so a
world point ``(x, y, z)`` (metres, z up, the subject's rest facing +y) is written as
``C @ (x, y, z) / unit`` with ``C = hullcap.bvh.up_rotation("y")`` (``(−x, z, y)``: a proper
rotation and its own inverse), and a world rotation ``R`` as ``C R C``: the body faces +z, y up,
the frame :mod:`hullcap.export.gltf` writes ``animation.glb`` in (``Y_UP_ROTATION`` is this
``C``), so Blender's default BVH import (``axis_forward='-Z', axis_up='Y'``) and its glTF import
put the two files' bones at the same place (docs/outputs.md, "Export axes and facing"). ``unit`` is metres per
file unit (default 1: metres, Blender's unit; 0.01 writes centimetres; both are units that
:func:`hullcap.bvh.guess_scale` recognizes from a person's height). So
``hullcap.bvh.fk(read_bvh(path), scale=unit)`` gives back the tracked points: joint ``j``'s
position is the proximal joint of segment ``j`` and its end site the segment's end point.

Why this is exact: the spec's rotations leave every segment rigid, with ``T_s = (R_s, ·)`` (rest
world -> posed world) its transform. A BVH joint's global frame is its parent's times
``translate(offset) · R_local``; with the T-pose's axes the file's and ``G_s = R_s B_s`` each
joint's global rotation (``R_local = G_p⁻¹ G_s``, both converted), joint ``s`` lands at
``pos_p + G_p B_p^T (J_s − J_p) = T_p J_p + R_p (J_s − J_p) = T_p J_s = T_s J_s`` (a joint's own
rotations keep it fixed), and an end point ``E`` at ``T_s J_s + R_s B_s B_s^T (E − J_s) = T_s E``.
Euler angles are chosen frame to frame as the equivalent triple nearest the previous frame's,
so curves stay continuous (no ±180° flips) for readers that interpolate channels.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .bvh import Motion, nearest_euler as _nearest_euler, up_rotation, write_bvh
from .errors import HullcapError

__all__ = ["BVH_JOINT_NAMES", "BVH_ROTATION_ORDER", "ROOT_ROTATION_ORDER", "TPOSE", "export_bvh",
           "is_skeleton_bvh", "skeleton_end_points", "skeleton_motion", "tpose_rotations"]

#: Rotation channels of every non-root joint, in file order (R = Rz @ Ry @ Rx).
BVH_ROTATION_ORDER = ("Zrotation", "Yrotation", "Xrotation")
#: Rotation channels of the root, after its position channels (R = Ry @ Rx @ Rz).
ROOT_ROTATION_ORDER = ("Yrotation", "Xrotation", "Zrotation")


#: BVH joint name of each segment of the packaged skeleton: the CMU / MotionBuilder names that
#: :data:`hullcap.retarget.CMU_NAME_MAP` knows, each the rig bone whose head is the segment's
#: proximal joint (``head`` sits at the neck, hence ``Neck``). Segments of another spec keep their names.
BVH_JOINT_NAMES: dict[str, str] = {
    "lower_torso": "Hips", "upper_torso": "Spine", "head": "Neck",
    **{f"{side}_{seg}": f"{Side}{name}" for side, Side in (("left", "Left"), ("right", "Right"))
       for seg, name in (("upper_arm", "Arm"), ("forearm", "ForeArm"), ("hand", "Hand"),
                         ("thigh", "UpLeg"), ("shank", "Leg"), ("foot", "Foot"))},
}

#: T-pose of the rest: per segment either the body-frame direction (x the subject's right, y
#: forward, z up) its bone (joint -> only child's joint, or -> end point) points along, or
#: ("frame", up child, left child, right child): a torso segment turned upright (up child's
#: joint straight above its joint) and square (right minus left child's joint along +x).
TPOSE: dict[str, tuple] = {
    "lower_torso": ("frame", "upper_torso", "left_thigh", "right_thigh"),
    "upper_torso": ("frame", "head", "left_upper_arm", "right_upper_arm"),
    "head": (0.0, 0.0, 1.0),
    **{f"{side}_{seg}": (sx, 0.0, 0.0) for side, sx in (("left", -1.0), ("right", 1.0))
       for seg in ("upper_arm", "forearm", "hand")},
    **{f"{side}_{seg}": d for side in ("left", "right")
       for seg, d in (("thigh", (0.0, 0.0, -1.0)), ("shank", (0.0, 0.0, -1.0)), ("foot", (0.0, 1.0, 0.0)))},
}


def _upright_frame(up: np.ndarray, lateral: np.ndarray) -> np.ndarray | None:
    """(3, 3) rotation with columns (right, forward, up) from an up vector and a left -> right vector; None if degenerate."""
    nu = np.linalg.norm(up)
    if nu < 1e-9:
        return None
    z = up / nu
    x = lateral - np.dot(lateral, z) * z
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        return None
    x = x / nx
    return np.column_stack([x, np.cross(z, x), z])


def _segment_end(skeleton, s: int, J: np.ndarray, parents: np.ndarray) -> np.ndarray | None:
    """(3,) the rest point segment s's bone points to: its only child's joint, else its end point; None otherwise."""
    kids = np.flatnonzero(parents == s)
    if len(kids) == 1:
        return J[kids[0]]
    if len(kids) == 0:
        own = [p for p in range(len(skeleton.point_names))
               if skeleton.point_segment[p] == s and p != skeleton.segment_joint[s]]
        if own:
            return skeleton.rest_points[own[0]]
    return None


def tpose_rotations(skeleton) -> np.ndarray:
    """(S, 3, 3) world rotations ``B_s`` taking each segment from the T-pose onto its rest pose.

    The T-pose point of a rest point ``x`` of segment s is ``t_s + B_s^T (x - J_s)`` (``t_s`` its
    joint's T-pose point): rigid
    segments, the rest bone lengths. ``B_s`` for a ("frame", ...) segment of :data:`TPOSE` is
    its upright frame; for a direction ``d`` the least rotation, relative to the parent's
    ``B_p``, taking ``B_p d`` onto the rest bone; a segment without an entry (or a degenerate
    one) keeps its parent's ``B_p`` (the root: identity), i.e. its rest shape relative to it.
    """
    from .retarget import shortest_rotation

    names = list(skeleton.segment_names)
    parents = np.asarray(skeleton.parents)
    J = skeleton.rest_points[skeleton.segment_joint]
    B = np.empty((len(names), 3, 3))
    for s, name in enumerate(names):
        Bp = B[parents[s]] if parents[s] >= 0 else np.eye(3)
        B[s] = Bp
        entry = TPOSE.get(name)
        if entry is None:
            continue
        if entry[0] == "frame":
            idx = [names.index(n) if n in names else -1 for n in entry[1:]]
            if min(idx) < 0 or any(parents[i] != s for i in idx):
                continue
            M = _upright_frame(J[idx[0]] - J[s], J[idx[2]] - J[idx[1]])
            if M is not None:
                B[s] = M
            continue
        end = _segment_end(skeleton, s, J, parents)
        if end is None or np.linalg.norm(end - J[s]) < 1e-9:
            continue
        d = Bp @ np.asarray(entry, dtype=np.float64)
        r = (end - J[s]) / np.linalg.norm(end - J[s])
        B[s] = shortest_rotation(d, r) @ Bp
    return B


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
    B = tpose_rotations(skeleton)  # (S, 3, 3) T-pose -> rest, world
    offsets = np.zeros((S, 3))
    for s in range(S):
        if parents[s] >= 0:
            offsets[s] = C @ B[parents[s]].T @ (J[s] - J[parents[s]]) / unit
    ends = []
    for s in range(S):
        kids = np.flatnonzero(parents == s)
        own = [p for p in range(len(skeleton.point_names))
               if skeleton.point_segment[p] == s and p != skeleton.segment_joint[s]]
        if len(kids) == 0 and own:
            ends.append(C @ B[s].T @ (rest[own[0]] - J[s]) / unit)
        else:
            ends.append(None)
    channels = [("Xposition", "Yposition", "Zposition") + ROOT_ROTATION_ORDER] + \
        [BVH_ROTATION_ORDER] * (S - 1)

    T, P = skeleton.fk(chi)  # (F, S, 4, 4), (F, 20, 3)
    F = len(chi)
    Rw = T[:, :, :3, :3] @ B[None]  # (F, S, 3, 3) T-pose -> posed, world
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
    names = [BVH_JOINT_NAMES.get(n, n) for n in skeleton.segment_names]
    return Motion(names=names, parents=parents.copy(), offsets=offsets,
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


def is_skeleton_bvh(motion: Motion, spec: dict | None = None) -> bool:
    """Whether ``motion`` has this module's hierarchy for ``spec`` (None: the packaged skeleton spec).

    True when its joints are the spec's segments under :data:`BVH_JOINT_NAMES`, in spec order
    with the spec's parents, and End Sites exactly on the segments with an ``end`` point: then
    every joint stands at its segment's proximal joint point and every End Site at its end
    point, the points the body's bones carry (so :func:`hullcap.retarget.retarget` may align
    the body onto it with ``alignment="points"``, exactly).
    """
    from .skeleton_spec import load_spec

    spec = load_spec() if spec is None else spec
    segs = spec["segments"]
    names = [BVH_JOINT_NAMES.get(g["name"], g["name"]) for g in segs]
    parents = [-1 if g.get("parent") is None else [x["name"] for x in segs].index(g["parent"]) for g in segs]
    return (list(motion.names) == names and [int(p) for p in motion.parents] == parents
            and [e is not None for e in motion.end_sites] == [g.get("end") is not None for g in segs])


def skeleton_end_points(body, spec: dict | None = None) -> dict[str, tuple[str, np.ndarray]]:
    """{BVH joint name: (rig bone carrying it, (3,) rest point of ``body``)} for the spec's end points.

    The point an End Site of :func:`export_bvh`'s file stands for (``head_top``, ``left_hand_end``,
    …), keyed by the joint it hangs from, which is also the body rig's bone of that name, with
    the bone that carries it (``retarget(..., end_points=)``).
    """
    from .skeleton_spec import load_spec

    spec = load_spec() if spec is None else spec
    out = {}
    for g in spec["segments"]:
        if g.get("end") is not None:
            i = body.point_names.index(g["end"])
            out[BVH_JOINT_NAMES.get(g["name"], g["name"])] = (body.rig.names[body.point_bones[i]], body.point(g["end"]))
    return out
