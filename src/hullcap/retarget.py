"""Retargeting BVH motion onto the body rig by rest-pose alignment.

The clip's skeleton (e.g. CMU's 31 joints, or a 22-joint ``Neo_`` rig) and the body rig
(:class:`hullcap.body.Rig`, 31 CMU-named bones in the MakeHuman A-pose, soles on z = 0) differ
in proportions and rest pose. For each rig bone ``b`` driven by a clip joint ``j``:

- ``D_j(t) = R_j(t) @ R_j(rest)^T`` is the clip joint's world rotation relative to the clip's
  rest pose (all channels zero: a T-pose for the files we meet);
- ``A_b`` is a fixed world rotation chosen per bone (:func:`default_alignment`):
  "direction" (limbs and feet, :data:`LIMB_BONES`): the shortest rotation taking the rig bone's
  rest direction (head -> tail) onto the clip bone's rest direction (joint -> child joint);
  "parent" (toes, hands, fingers): the parent's ``A``, so they keep their rest pose relative to
  the aligned parent; "world" (pelvis, spine, neck, head, hip and clavicle bones): identity,
  since both skeletons rest upright and those directions differ only by joint placement;
- the rig bone's posed world frame is ``Q_b(t) @ rest_frame_b`` (rotation part) with
  ``Q_b(t) = D_j(t) @ A_b``.

So a "direction" bone points exactly where the clip's bone points in every frame, its twist
following the clip's; rig bones without a mapped joint keep their rest pose relative to their
parent (``Q_b = Q_parent``). Bone lengths are the rig's: each head is carried by its parent's
posed transform.

A clip whose joints stand at the rig's own points (hullcap's ``motion.bvh`` on the body: each
joint a named point of the skeleton spec, which the body's bones carry) is retargeted with
``alignment="points"`` (:mod:`hullcap.retarget_points`): every driven rig bone, with the
undriven bones it carries (the links between two clip joints, e.g. LowerBack under Hips), is
turned at rest onto the clip's: the links bent so each point is as far from the bone's head as
the clip's, ``A_b`` the rotation best taking the rig's rest vectors from b's head to the points
matching the clip joint's children (their heads) and End Site (``end_points``) onto the clip's
(Procrustes; the shortest rotation for one vector), the links then aimed at their clip joints.
The clip's segments are rigid, so the rig's points follow the clip's; with
``placement="clip"`` the root stays where the clip puts it, so the round trip keeps absolute
positions.

Root placement (see :func:`retarget`): the leg-length ratio k scales the clip's path; the rig's
hip centre starts over its rest position (the first frame's horizontal clip position is
subtracted, so the subject starts near the world origin) and keeps the clip's heading;
vertically the lower foot is put at k times the clip's lower foot height, so feet on the clip's
floor (z = 0) stand on the rig's floor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .bvh import Motion, fk, rest_fk
from .errors import MotionError

__all__ = [
    "RetargetResult",
    "shortest_rotation",
    "retarget",
    "resolve_name_map",
    "CMU_NAME_MAP",
    "NEO_NAME_MAP",
    "LIMB_BONES",
    "PARENT_ALIGNED_BONES",
    "default_alignment",
    "bone_targets",
]

# CMU MotionBuilder joints are the rig's names, except the index finger's.
CMU_NAME_MAP: dict[str, str] = {
    n: n
    for n in (
        "Hips LHipJoint LeftUpLeg LeftLeg LeftFoot LeftToeBase RHipJoint RightUpLeg RightLeg "
        "RightFoot RightToeBase LowerBack Spine Spine1 Neck Neck1 Head LeftShoulder LeftArm "
        "LeftForeArm LeftHand LeftFingerBase LThumb RightShoulder RightArm RightForeArm RightHand "
        "RightFingerBase RThumb"
    ).split()
}
CMU_NAME_MAP.update({"LeftHandIndex1": "LeftHandFinger1", "RightHandIndex1": "RightHandFinger1"})

# Mixamo-style names (the Neo_ skeleton uses them): three spine joints from the hips up, as the
# rig's LowerBack / Spine / Spine1 (heads about 5, 21 and 36 cm above the pelvis in the rig,
# 10, 27 and 41 cm in the Neo_ skeleton). The rig's LHipJoint/RHipJoint and Neck1 have no
# counterpart and inherit their parents' rotations.
_MIXAMO_STYLE: dict[str, str] = {
    "Hips": "Hips",
    "Spine": "LowerBack",
    "Spine1": "Spine",
    "Spine2": "Spine1",
    "Neck": "Neck",
    "Head": "Head",
    "LeftShoulder": "LeftShoulder",
    "LeftArm": "LeftArm",
    "LeftForeArm": "LeftForeArm",
    "LeftHand": "LeftHand",
    "RightShoulder": "RightShoulder",
    "RightArm": "RightArm",
    "RightForeArm": "RightForeArm",
    "RightHand": "RightHand",
    "LeftUpLeg": "LeftUpLeg",
    "LeftLeg": "LeftLeg",
    "LeftFoot": "LeftFoot",
    "LeftToeBase": "LeftToeBase",
    "RightUpLeg": "RightUpLeg",
    "RightLeg": "RightLeg",
    "RightFoot": "RightFoot",
    "RightToeBase": "RightToeBase",
    "LeftHandThumb1": "LThumb",
    "RightHandThumb1": "RThumb",
    "LeftHandIndex1": "LeftFingerBase",
    "RightHandIndex1": "RightFingerBase",
}
NEO_NAME_MAP: dict[str, str] = {f"Neo_{k}": v for k, v in _MIXAMO_STYLE.items()}
_BUILTIN_MAPS = {
    "cmu": CMU_NAME_MAP,
    "neo": NEO_NAME_MAP,
    "mixamo": {f"mixamorig:{k}": v for k, v in _MIXAMO_STYLE.items()},
}

#: Rig bones whose rest direction is aligned onto the clip's: the limbs, whose rests differ by
#: pose (A- vs T-pose arms, straight or splayed legs), and the feet (ankle -> toe joint), whose
#: pitch at rest is a convention (CMU's zero-rest foot is 10 degrees flatter than its feet on
#: the floor), so that a foot on the floor in the clip is on the floor on the rig.
LIMB_BONES: tuple[str, ...] = tuple(
    f"{side}{b}" for side in ("Left", "Right") for b in ("UpLeg", "Leg", "Foot", "Arm", "ForeArm")
)
#: Rig bones that keep their rest pose relative to their (aligned) parent at the clip's rest:
#: toes, hands and fingers (their direction is a joint-placement convention: aligning them
#: would bend wrists and toes).
PARENT_ALIGNED_BONES: tuple[str, ...] = tuple(
    f"{side}{b}" for side in ("Left", "Right") for b in ("ToeBase", "Hand", "FingerBase", "HandFinger1")
) + ("LThumb", "RThumb")


def default_alignment(rig) -> dict[str, str]:
    """The alignment policy per rig bone: "direction", "parent" or "world" (see :func:`retarget`).

    Limbs and feet (:data:`LIMB_BONES`) "direction"; toes, hands and fingers
    (:data:`PARENT_ALIGNED_BONES`) "parent"; everything else "world": pelvis, spine, neck, head,
    hip and clavicle bones, whose rest directions differ by where each skeleton puts its joints
    (CMU's hip bone runs from the pelvis centre 40 degrees down to the hip joint, the rig's
    sideways) while both rest upright, so they take the clip's world rotation relative to its
    rest as it is.
    """
    out = {n: "world" for n in rig.names}
    out.update({n: "direction" for n in LIMB_BONES if n in out})
    out.update({n: "parent" for n in PARENT_ALIGNED_BONES if n in out})
    return out


@dataclass
class RetargetResult:
    """Posed rig bone frames for every frame of a clip.

    frames: (F, J, 4, 4) posed world bone frames (same convention as ``Rig.rest_frames``:
    origin at the bone head, rotation columns the bone's axes), metres, z up.
    skinning: (F, J, 4, 4) skinning matrices ``frames @ inv(rest_frames)`` for
    :func:`hullcap.skinning.lbs`.
    source: per rig bone the clip joint driving it (None: inherits its parent's rotation).
    aligned: (J,) bool, bones whose rest direction was aligned onto the clip's.
    alignment: (J, 3, 3) the rest alignment rotations ``A_b`` (world).
    root_scale: k, the ratio of rig to clip hip heights applied to the root translation.
    scale: metres per clip unit used for the clip's FK. frame_time: seconds per frame.
    """

    frames: np.ndarray
    skinning: np.ndarray
    source: list[str | None]
    aligned: np.ndarray
    alignment: np.ndarray
    root_scale: float
    scale: float
    frame_time: float

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def heads(self) -> np.ndarray:
        """(F, J, 3) posed bone heads."""
        return self.frames[..., :3, 3]

    def tails(self, rig) -> np.ndarray:
        """(F, J, 3) posed bone tails of ``rig`` (the rig this result was computed for)."""
        return np.einsum("fjab,jb->fja", self.skinning[..., :3, :3], rig.tails) + self.skinning[..., :3, 3]


def resolve_name_map(motion: Motion, rig, name_map: Mapping[str, str] | str | None = None) -> dict[str, str]:
    """The clip-joint -> rig-bone map to use.

    name_map: a dict (clip joint name -> rig bone name; every entry must exist in both), the name
    of a built-in map ("cmu", "neo", "mixamo"), or None: the built-in map matching most of the
    clip's joints (CMU names also match themselves). Built-in entries whose joints are absent
    from the clip or rig are dropped. Raises MotionError for a bad map or one that leaves the
    rig's root unmapped.
    """
    joints = set(motion.names)
    bones = set(rig.names)
    if name_map is None or isinstance(name_map, str):
        if isinstance(name_map, str):
            if name_map not in _BUILTIN_MAPS:
                raise MotionError(f"unknown name map {name_map!r} (built-in: {', '.join(_BUILTIN_MAPS)})")
            candidates = [_BUILTIN_MAPS[name_map]]
        else:
            identity = {n: n for n in motion.names if n in bones}
            candidates = list(_BUILTIN_MAPS.values()) + [identity]
        best = max(candidates, key=lambda m: sum(1 for k, v in m.items() if k in joints and v in bones))
        out = {k: v for k, v in best.items() if k in joints and v in bones}
    else:
        out = {}
        for k, v in dict(name_map).items():
            if k not in joints:
                raise MotionError(f"{motion.source}: name map lists clip joint {k!r}, not in the clip")
            if v not in bones:
                raise MotionError(f"{motion.source}: name map sends {k!r} to {v!r}, not a rig bone")
            out[str(k)] = str(v)
    targets = list(out.values())
    dup = sorted({v for v in targets if targets.count(v) > 1})
    if dup:
        raise MotionError(f"{motion.source}: name map drives rig bones {dup} from more than one joint")
    roots = [rig.names[j] for j in np.flatnonzero(np.asarray(rig.parents) < 0)]
    for r in roots:
        if r not in targets:
            raise MotionError(
                f"{motion.source}: no clip joint maps to the rig root {r!r} (clip joints: {', '.join(motion.names[:8])}, ...)"
            )
    return out


def shortest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of least angle taking unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite: half turn about any axis perpendicular to a
        p = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(p) < 1e-6:
            p = np.cross(a, [0.0, 1.0, 0.0])
        p /= np.linalg.norm(p)
        return 2.0 * np.outer(p, p) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def bone_targets(motion: Motion, rig, name_map: Mapping[str, str]) -> dict[int, tuple[int, tuple[str, int]]]:
    """For each mapped rig bone, the clip points spanning the matching clip bone.

    Returns {rig bone index: (clip joint j, ("joint", child index) or ("end", j))}. The tail is
    the clip joint of the mapped rig child whose head is nearest the rig bone's tail, if it is
    a direct child of j; else, for a rig bone without mapped children, j's only child or its
    end site. Only direct children count (a grandchild's position also depends on the joint
    between), and zero-length links (CMU's Hips -> LowerBack, LeftHand -> LeftFingerBase)
    leave the bone out: it has no clip direction.
    """
    inv = {v: k for k, v in name_map.items()}
    r = rest_fk(motion, scale=1.0)
    pos0, ends0 = r.positions[0], r.end_sites[0]
    eps = 1e-6 * max(1.0, float(np.ptp(pos0, axis=0).max()))
    out = {}
    parents = np.asarray(rig.parents)
    for b, name in enumerate(rig.names):
        if name not in inv:
            continue
        j = motion.names.index(inv[name])
        kids = [c for c in np.flatnonzero(parents == b) if rig.names[c] in inv]
        kids.sort(key=lambda c: float(np.linalg.norm(rig.heads[c] - rig.tails[b])))
        tail = None
        if kids:
            k = motion.names.index(inv[rig.names[kids[0]]])
            if motion.parents[k] == j:
                tail = ("joint", k)
        else:
            ch = motion.children(j)
            if len(ch) == 1:
                tail = ("joint", ch[0])
            elif not ch and motion.end_sites[j] is not None:
                tail = ("end", j)
        if tail is not None:
            p = pos0[tail[1]] if tail[0] == "joint" else ends0[j]
            if np.linalg.norm(p - pos0[j]) > eps:
                out[b] = (j, tail)
    return out


def _leg_chains(rig, nmap: Mapping[str, str]) -> list[tuple[list[int], list[str]]]:
    """[(rig bone indices, clip joint names)] of UpLeg -> Leg -> Foot for each fully mapped leg."""
    inv = {v: k for k, v in nmap.items()}
    out = []
    for side in ("Left", "Right"):
        names = [f"{side}UpLeg", f"{side}Leg", f"{side}Foot"]
        if all(n in inv and n in rig.names for n in names):
            out.append(([rig.names.index(n) for n in names], [inv[n] for n in names]))
    return out


def _apply(S: np.ndarray, b: int, point: np.ndarray) -> np.ndarray:
    """(F, 3) rest ``point`` moved by bone b's skinning matrices S (F, J, 4, 4)."""
    return np.einsum("fab,b->fa", S[:, b, :3, :3], point) + S[:, b, :3, 3]


def _leg_root_shift(motion, rig, legs, targets, S, res, p0, e0):
    """(F, 3) translation putting the provisionally posed rig (S) on the clip's path, and k.

    k = rig / clip (thigh + shin) length. Horizontally the rig's hip centre follows the clip's
    scaled by k from the first frame. Vertically each foot's contact point (the foot bone's
    tail, i.e. the toe joint, when the foot is direction-aligned, else the ankle) is measured
    above its rest height over the floor (rig: z = 0 under the soles; clip: the lowest rest
    point of the foot's subtree); the lower foot of the rig is put at k times the lower foot of
    the clip, so clip feet on the floor give rig feet on the floor.
    """
    heads, tails = rig.heads, rig.tails
    clip_len, rig_len = [], []
    for bones, joints in legs:
        ci = [motion.names.index(n) for n in joints]
        clip_len.append(np.linalg.norm(p0[ci[1]] - p0[ci[0]]) + np.linalg.norm(p0[ci[2]] - p0[ci[1]]))
        rig_len.append(np.linalg.norm(heads[bones[1]] - heads[bones[0]]) + np.linalg.norm(heads[bones[2]] - heads[bones[1]]))
    k = float(np.mean(rig_len) / np.mean(clip_len))

    thigh = [legs[0][0][0], legs[1][0][0]]
    c_rig = 0.5 * (_apply(S, thigh[0], heads[thigh[0]]) + _apply(S, thigh[1], heads[thigh[1]]))
    c_clip = 0.5 * (res.positions[:, motion.names.index(legs[0][1][0])] + res.positions[:, motion.names.index(legs[1][1][0])])
    c_rest = heads[thigh].mean(axis=0)
    F = S.shape[0]
    shift = np.zeros((F, 3))
    shift[:, :2] = c_rest[:2] + k * (c_clip[:, :2] - c_clip[0, :2]) - c_rig[:, :2]

    rig_rel, clip_rel = [], []
    for bones, joints in legs:
        foot_b = bones[2]
        foot_j = motion.names.index(joints[2])
        sub = _subtree(motion.parents, foot_j)
        pts = np.concatenate([p0[sub], e0[sub]])
        low = float(pts[np.all(np.isfinite(pts), axis=1), 2].min())
        if foot_b in targets:
            kind, i = targets[foot_b][1]
            clip_z = res.positions[:, i, 2] if kind == "joint" else res.end_sites[:, i, 2]
            clip_ref = (p0[i, 2] if kind == "joint" else e0[i, 2]) - low
            rig_pt = tails[foot_b]
        else:
            clip_z = res.positions[:, foot_j, 2]
            clip_ref = p0[foot_j, 2] - low
            rig_pt = heads[foot_b]
        clip_rel.append(clip_z - clip_ref)
        rig_rel.append(_apply(S, foot_b, rig_pt)[:, 2] - rig_pt[2])
    shift[:, 2] = k * np.min(clip_rel, axis=0) - np.min(rig_rel, axis=0)
    return shift, k


def _subtree(parents: np.ndarray, j: int) -> list[int]:
    out = [j]
    for i in range(j + 1, len(parents)):
        if parents[i] in out:
            out.append(i)
    return out


def _alignment_policy(rig, alignment) -> dict[str, str]:
    """Per rig bone "direction", "parent" or "world": :func:`default_alignment` with ``alignment``'s entries."""
    policy = default_alignment(rig)
    for name, mode in dict(alignment or {}).items():
        if name not in policy:
            raise MotionError(f"alignment names bone {name!r}, which the rig does not have")
        if mode not in ("direction", "parent", "world"):
            raise MotionError(f"alignment of {name!r} is {mode!r}; expected direction, parent or world")
        policy[name] = mode
    return policy


def _rest_alignment(rig, policy, targets, p0, e0) -> tuple[np.ndarray, np.ndarray]:
    """Rest alignment rotations (J, 3, 3) of the rig's bones onto the clip's, and which are aligned (J,)."""
    J = len(rig.names)
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    tails = np.asarray(rig.tails, dtype=np.float64)
    A = np.broadcast_to(np.eye(3), (J, 3, 3)).copy()
    aligned = np.zeros(J, dtype=bool)
    for b in range(J):
        mode = policy[rig.names[b]]
        if mode == "direction" and b in targets:
            j, (kind, i) = targets[b]
            clip_dir = (p0[i] if kind == "joint" else e0[i]) - p0[j]
            rig_dir = tails[b] - heads[b]
            A[b] = shortest_rotation(rig_dir / np.linalg.norm(rig_dir), clip_dir / np.linalg.norm(clip_dir))
            aligned[b] = True
        elif mode in ("direction", "parent") and parents[b] >= 0:
            A[b] = A[parents[b]]
            aligned[b] = aligned[parents[b]]
    return A, aligned


def _bone_rotations(D, A, src, parents, F) -> np.ndarray:
    """World rotations (F, J, 3, 3) relative to the rig's rest, parents first (the Rig guarantees the order).

    Driven bone b: ``D_j A_b``; undriven: ``Q_parent A_parent^T A_b``.
    """
    J = len(parents)
    Q = np.empty((F, J, 3, 3))
    for b in range(J):
        if src[b] >= 0:
            Q[:, b] = D[:, src[b]] @ A[b]
        elif parents[b] >= 0:  # undriven: the parent's rotation, and its own rest alignment relative to it
            p = parents[b]
            Q[:, b] = Q[:, p] if np.array_equal(A[b], A[p]) else Q[:, p] @ (A[p].T @ A[b])
        else:  # pragma: no cover - resolve_name_map requires a mapped root
            Q[:, b] = np.eye(3)
    return Q


def _chain_heads(Q, heads, parents) -> np.ndarray:
    """Skinning transforms (F, J, 4, 4): the heads chained with the root at its rest position."""
    F, J = Q.shape[:2]
    S = np.zeros((F, J, 4, 4))
    S[..., 3, 3] = 1.0
    S[..., :3, :3] = Q
    for b in range(J):
        p = parents[b]
        head = heads[b] if p < 0 else np.einsum("fab,b->fa", S[:, p, :3, :3], heads[b]) + S[:, p, :3, 3]
        S[:, b, :3, 3] = head - np.einsum("fab,b->fa", Q[:, b], heads[b])
    return S


def _hip_root_shift(motion, rig, src, res, p0, e0) -> tuple[np.ndarray, float]:
    """Root shift (F, 3) metres and scale k without mapped legs: the clip root scaled by the ratio of rest hip heights."""
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    tails = np.asarray(rig.tails, dtype=np.float64)
    F = motion.n_frames
    r = int(np.flatnonzero(parents < 0)[0])
    root_c = src[r]
    clip_pts = np.concatenate([p0, e0[np.all(np.isfinite(e0), axis=1)]])
    h_clip = float(p0[root_c, 2] - clip_pts[:, 2].min())
    h_rig = float(heads[r, 2] - min(heads[:, 2].min(), tails[:, 2].min()))
    if not (h_clip > 0 and h_rig > 0):
        raise MotionError(f"{motion.source}: cannot measure the hip height of the clip or rig rest pose")
    k = h_rig / h_clip
    P = res.positions[:, root_c]
    target = np.empty((F, 3))
    target[:, :2] = heads[r, :2] + k * (P[:, :2] - P[0, :2])
    target[:, 2] = heads[r, 2] + k * (P[:, 2] - h_clip)
    shift = target - heads[r]
    return shift, k


def retarget(
    motion: Motion,
    rig,
    *,
    name_map: Mapping[str, str] | str | None = None,
    scale: float | None = None,
    up: str = "y",
    alignment: Mapping[str, str] | str | None = None,
    end_points: Mapping[str, tuple[str, np.ndarray]] | None = None,
    placement: str = "start",
) -> RetargetResult:
    """Pose ``rig`` (a :class:`hullcap.body.Rig`, soles at z = 0) with every frame of ``motion``.

    name_map: see :func:`resolve_name_map`. scale: metres per clip unit (None: guessed; the
    result does not depend on it, only ``RetargetResult.scale`` reports it). up: the clip's up
    axis. alignment: per rig bone "direction" (rest direction aligned onto the clip bone's by
    the shortest rotation), "parent" (the parent's alignment) or "world" (none); entries
    override :func:`default_alignment`. A "direction" bone without a clip direction (see
    :func:`bone_targets`) falls back to "parent". ``alignment="points"``: every driven bone
    turned as a rigid piece onto the clip's points (module docstring; for a clip whose joints
    stand at the rig's points), with ``end_points`` (rig bone name -> (the rig bone carrying it,
    (3,) rest point, metres))
    the rig points the End Sites of the clip joints driving those bones stand for.
    placement: "start" (the root placement below) or "clip" (the rig's root head where the
    clip's root joint is, in metres: the clip is already in the rig's world and size).

    Root placement (both legs mapped, see :func:`_leg_root_shift`): ``k = (thigh + shin)_rig /
    (thigh + shin)_clip``; the rig's hip centre (mean of the thigh heads) goes to
    ``rest_xy + k (c_xy(t) - c_xy(0))``, c the clip's hip centre; vertically the rig's lower foot
    contact point (toe joint) is put k times as high above its rest height as the clip's lower
    one is above its own (over the lowest rest point of the clip's foot). Without mapped legs the
    root follows the clip root scaled by the ratio of rest hip heights. Returns a
    :class:`RetargetResult` over all F frames of ``motion``.
    """
    if motion.n_frames == 0:
        raise MotionError(f"{motion.source}: no frames to retarget")
    nmap = resolve_name_map(motion, rig, name_map)
    J = len(rig.names)
    parents = np.asarray(rig.parents, dtype=np.int64)
    heads = np.asarray(rig.heads, dtype=np.float64)
    src = np.full(J, -1, dtype=np.int64)
    for k_, v in nmap.items():
        src[rig.names.index(v)] = motion.names.index(k_)

    res = fk(motion, scale=scale, up=up)
    rest = rest_fk(motion, scale=res.scale, up=up)
    Rg = res.frames[..., :3, :3]  # (F, Jc, 3, 3)
    p0 = rest.positions[0]
    e0 = rest.end_sites[0]
    D = Rg @ np.swapaxes(rest.frames[0, :, :3, :3], -1, -2)[None]

    if placement not in ("start", "clip"):
        raise MotionError(f"placement {placement!r}: expected 'start' or 'clip'")
    targets = bone_targets(motion, rig, nmap)
    if isinstance(alignment, str):
        if alignment != "points":
            raise MotionError(f"alignment {alignment!r}: expected 'points' or a per-bone mapping")
        from .retarget_points import points_alignment

        A, aligned = points_alignment(motion, rig, src, p0, e0, end_points)
    else:
        A, aligned = _rest_alignment(rig, _alignment_policy(rig, alignment), targets, p0, e0)
    F = motion.n_frames
    Q = _bone_rotations(D, A, src, parents, F)
    S = _chain_heads(Q, heads, parents)

    legs = _leg_chains(rig, nmap)
    if placement == "clip":
        r = int(np.flatnonzero(parents < 0)[0])
        shift, k = res.positions[:, src[r]] - heads[r], 1.0
    elif len(legs) == 2:
        shift, k = _leg_root_shift(motion, rig, legs, targets, S, res, p0, e0)
    else:
        shift, k = _hip_root_shift(motion, rig, src, res, p0, e0)
    S[..., :3, 3] += shift[:, None, :]

    frames = S @ rig.rest_frames()[None]
    return RetargetResult(
        frames=frames,
        skinning=S,
        source=[motion.names[s] if s >= 0 else None for s in src],
        aligned=aligned,
        alignment=A,
        root_scale=k,
        scale=res.scale,
        frame_time=motion.frame_time,
    )
