"""The MakeHuman body: closed skin mesh, 31-bone CMU-named rig, skin weights, shape sliders.

The data come from ``data/makehuman_body.npz`` (built by ``tools/build_body_asset.py`` from the
MakeHuman / MPFB2 assets; CC0, credit in ``data/MAKEHUMAN-CREDIT.md``). Nothing else is read.

Frame (the body frame of ``data/skeleton.json``): metres, z up, the subject **faces +y**, x is
the subject's **right** (so the left hand is on the -x side). :func:`load_body` centres every
shape with the pelvis joint (head of ``Hips``) over the origin (x = y = 0) and the soles on
z = 0. The rest pose is MakeHuman's: arms down at about 45°, elbows slightly bent, hands ahead
of the hips.

Bone rest frames follow Blender (and MPFB, which built this rig in Blender): origin at the head,
local +y along head -> tail, and the bone's x/z axes given by Blender's ``vec_roll_to_mat3``
of the bone direction and the rig's roll, computed in Blender's axes (z up, subject facing -y)
and carried into ours by the 180° turn about z that maps Blender's frame onto hullcap's. So a
rotation expressed in a bone's local Blender axes (e.g. ``t-pose.cmu_mb.json``) means the same
thing in :meth:`Rig.rest_frames`.

Named points: ``rig_points`` of data/skeleton.json gives each of the 20 points as
``["head" | "tail", bone]`` (that end of the bone) or ``["cube", bone, cube]`` (the centroid of
one of MakeHuman's ``joint-*`` helper cubes, e.g. the middle fingertip ``joint-l-finger-3-4``,
which no rig bone reaches), carried by ``bone`` when posed.

Data fixes made when the asset is built (tools/build_body_asset.py): the knee cubes follow their
skin under the height targets (MakeHuman's own offsets lag the skin by 6-7 cm), and 11 stray
opposite-side skin weights are removed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources

import numpy as np

from .errors import HullcapError
from .skeleton_spec import load_spec

__all__ = ["Rig", "Body", "load_body", "macro_target_weights", "blender_bone_matrix"]

# Blender (z up, facing -y, left +x) -> hullcap (z up, facing +y, right +x): 180° about z.
BLENDER_TO_WORLD = np.diag([-1.0, -1.0, 1.0])


def blender_bone_matrix(direction: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Blender's ``vec_roll_to_mat3``: bone axes from direction and roll, in the same axes.

    direction: (..., 3) head -> tail (any length > 0); roll: (...,) radians.
    Returns (..., 3, 3) rotation matrices whose columns are the bone's x, y, z axes; column y is
    the unit direction. Roll 0 is the frame of least rotation taking +y onto the direction
    (Blender's special branch within ~6° of -y included, then re-orthonormalized).
    """
    d = np.asarray(direction, dtype=np.float64)
    n = d / np.linalg.norm(d, axis=-1, keepdims=True)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    theta = 1.0 + y
    theta_alt = x * x + z * z
    b = np.zeros(n.shape[:-1] + (3, 3))
    safe = theta > 6.1e-3
    near = ~safe & (theta_alt > 2.5e-4**2)
    # general case; the two others only occur for directions within ~6° of -y
    th = np.where(safe, theta, 1.0)
    b[..., 0, 0] = 1 - x * x / th
    b[..., 2, 2] = 1 - z * z / th
    b[..., 0, 2] = b[..., 2, 0] = -x * z / th
    ta = np.where(near, theta_alt, 1.0)
    b[..., 0, 0] = np.where(near, (x + z) * (x - z) / -ta, b[..., 0, 0])
    b[..., 2, 2] = np.where(near, (x + z) * (x - z) / ta, b[..., 2, 2])
    b[..., 0, 2] = b[..., 2, 0] = np.where(near, 2 * x * z / ta, b[..., 0, 2])
    # row/column layout: b[..., row, col]; column 1 is the direction
    b[..., 1, 0] = -x
    b[..., 0, 1] = x
    b[..., 1, 1] = y
    b[..., 2, 1] = z
    b[..., 1, 2] = -z
    singular = ~safe & ~near
    if singular.any():
        b[singular] = np.diag([-1.0, -1.0, 1.0])
    # Blender's near -y branch is only orthogonal to ~1e-3: re-orthonormalize keeping y exact
    bx = b[..., :, 0] - np.sum(b[..., :, 0] * n, axis=-1, keepdims=True) * n
    bx /= np.linalg.norm(bx, axis=-1, keepdims=True)
    b = np.stack([bx, n, np.cross(bx, n)], axis=-1)
    r = _axis_angle(n, np.asarray(roll, dtype=np.float64))
    return r @ b


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices (..., 3, 3) about unit ``axis`` (..., 3) by ``angle`` (...,)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    t = 1 - c
    return np.stack([
        np.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s], -1),
        np.stack([x * y * t + z * s, c + y * y * t, y * z * t - x * s], -1),
        np.stack([x * z * t - y * s, y * z * t + x * s, c + z * z * t], -1),
    ], -2)


@dataclass
class Rig:
    """A rest-pose rig in world metres.

    names: J bone names (CMU MotionBuilder names); parents: (J,) int, -1 for the root, every
    parent listed before its children; heads, tails: (J, 3) rest positions; rolls: (J,) Blender
    bone rolls in radians (zeros when not given).
    """

    names: list[str]
    parents: np.ndarray
    heads: np.ndarray
    tails: np.ndarray
    rolls: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.heads = np.asarray(self.heads, dtype=np.float64)
        self.tails = np.asarray(self.tails, dtype=np.float64)
        j = len(self.names)
        self.rolls = np.zeros(j) if self.rolls is None else np.asarray(self.rolls, dtype=np.float64)
        if self.parents.shape != (j,) or self.heads.shape != (j, 3) or self.tails.shape != (j, 3) or self.rolls.shape != (j,):
            raise HullcapError(f"rig: inconsistent shapes for {j} bones")
        if any(p >= i for i, p in enumerate(self.parents)):
            raise HullcapError("rig: every bone's parent must come before it")

    def index(self, name: str) -> int:
        """Index of bone ``name``; HullcapError naming it when the rig has no such bone."""
        try:
            return self.names.index(name)
        except ValueError:
            raise HullcapError(f"rig has no bone {name!r} (bones: {', '.join(self.names)})") from None

    @property
    def lengths(self) -> np.ndarray:
        """(J,) head -> tail lengths in metres."""
        return np.linalg.norm(self.tails - self.heads, axis=1)

    def rest_frames(self) -> np.ndarray:
        """(J, 4, 4) rigid bone frames: origin at the head, y along head -> tail, Blender roll.

        The rotation part's columns are the bone's x, y, z axes in world coordinates (see the
        module docstring for the roll convention).
        """
        rb = blender_bone_matrix((self.tails - self.heads) @ BLENDER_TO_WORLD.T, self.rolls)
        out = np.zeros((len(self.names), 4, 4))
        out[:, :3, :3] = BLENDER_TO_WORLD @ rb
        out[:, :3, 3] = self.heads
        out[:, 3, 3] = 1.0
        return out

    def copy(self) -> "Rig":
        return Rig(list(self.names), self.parents.copy(), self.heads.copy(), self.tails.copy(), self.rolls.copy())


@dataclass
class Body:
    """A shaped MakeHuman body in its rest pose.

    vertices: (V, 3) metres; faces: (F, 3) int32, counter-clockwise seen from outside (a closed
    surface); rig: the 31-bone rig; weights: (V, J) float64 skin weights, rows sum to 1;
    labels: (V,) int, index into ``segment_names`` (the 15 segments of data/skeleton.json) of the
    segment whose ``rig_bones`` carry most of the vertex's weight.
    point_names / point_bones / point_rest: the 20 named points of the skeleton spec, the bone
    that carries each, and their rest positions (20, 3); shape: the slider values used.
    """

    vertices: np.ndarray
    faces: np.ndarray
    rig: Rig
    weights: np.ndarray
    labels: np.ndarray
    segment_names: list[str]
    point_names: list[str] = field(default_factory=list)
    point_bones: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    point_rest: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    shape: dict = field(default_factory=dict)

    @property
    def height(self) -> float:
        """Standing height in metres (top of the head minus the soles) of the rest mesh."""
        return float(self.vertices[:, 2].max() - self.vertices[:, 2].min())

    def points(self, transforms: np.ndarray | None = None) -> np.ndarray:
        """The named points of the skeleton spec, at rest or posed.

        transforms: None, (J, 4, 4) or (F, J, 4, 4) per-bone skinning matrices (posed bone world
        frame @ inverse rest frame, as for :func:`hullcap.skinning.lbs`); each point moves
        rigidly with the bone that carries it. Returns (20, 3), (20, 3) or (F, 20, 3) metres.
        """
        if transforms is None:
            return self.point_rest.copy()
        t = np.asarray(transforms, dtype=np.float64)
        if t.shape[-3:] != (len(self.rig.names), 4, 4):
            raise HullcapError(f"points: transforms of shape {t.shape}, expected (..., {len(self.rig.names)}, 4, 4)")
        m = t[..., self.point_bones, :, :]
        return np.einsum("...pij,pj->...pi", m[..., :3, :3], self.point_rest) + m[..., :3, 3]

    def point(self, name: str) -> np.ndarray:
        """Rest position (3,) of one named point."""
        if name not in self.point_names:
            raise HullcapError(f"body has no point {name!r} (points: {', '.join(self.point_names)})")
        return self.point_rest[self.point_names.index(name)].copy()

    def segment_weights(self) -> np.ndarray:
        """(V, S) skin weight per vertex summed over each segment's rig bones (rows sum to 1)."""
        return self.weights @ _segment_matrix(self.rig.names, self.segment_names)


def _segment_matrix(bone_names: list[str], segment_names: list[str]) -> np.ndarray:
    """(J, S) 0/1 matrix: bone j belongs to segment s (from the spec's ``rig_bones``)."""
    spec = load_spec()
    seg = {s["name"]: s for s in spec["segments"]}
    m = np.zeros((len(bone_names), len(segment_names)))
    for s, name in enumerate(segment_names):
        for b in seg[name].get("rig_bones", []):
            if b not in bone_names:
                raise HullcapError(f"skeleton.json: segment {name} lists rig bone {b!r}, not in the body rig")
            m[bone_names.index(b), s] = 1.0
    missing = [bone_names[j] for j in np.nonzero(m.sum(1) == 0)[0]]
    if missing:
        raise HullcapError(f"skeleton.json: rig bones {missing} belong to no segment")
    if (m.sum(1) > 1).any():
        raise HullcapError("skeleton.json: a rig bone belongs to two segments")
    return m


@lru_cache(maxsize=1)
def _asset() -> dict:
    """The packaged npz as a dict of read-only arrays (loaded once)."""
    ref = resources.files("hullcap.data").joinpath("makehuman_body.npz")
    try:
        with resources.as_file(ref) as path, np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise HullcapError(f"body asset missing: {ref} (run tools/build_body_asset.py)") from None
    for a in data.values():
        a.setflags(write=False)
    data["_names"] = [str(n) for n in data["target_names"]]
    return data


def macro_target_weights(gender: float = 0.5, muscle: float = 0.5, weight: float = 0.5,
                         height: float = 0.5) -> dict[str, float]:
    """MakeHuman's macro blend: weight of each target name for 0..1 sliders (age fixed at young).

    As MakeHuman's ``human.py`` does: female = 1 - gender, male = gender; muscle and weight
    split at 0.5 into min = max(0, 1 - 2v), max = max(0, 2v - 1), average = 1 - min - max;
    height has no average target: minheight = max(0, 1 - 2h), maxheight = max(0, 2h - 1).
    ``universal-{g}-young-{m}-{w}`` gets g * m * w; ``{g}-young-{m}-{w}-{h}height`` gets
    g * m * w * h. Only the non-zero weights are returned.
    """
    for name, v in (("gender", gender), ("muscle", muscle), ("weight", weight), ("height", height)):
        if not (0.0 <= float(v) <= 1.0) or not np.isfinite(v):
            raise HullcapError(f"body slider {name}={v!r} is outside 0..1")

    def split(v: float, what: str) -> dict[str, float]:
        lo, hi = max(0.0, 1 - 2 * v), max(0.0, 2 * v - 1)
        return {f"min{what}": lo, f"average{what}": 1 - lo - hi, f"max{what}": hi}

    g = {"female": 1 - gender, "male": gender}
    m, w = split(muscle, "muscle"), split(weight, "weight")
    h = {"minheight": max(0.0, 1 - 2 * height), "maxheight": max(0.0, 2 * height - 1)}
    out: dict[str, float] = {}
    for gk, gv in g.items():
        for mk, mv in m.items():
            for wk, wv in w.items():
                base = gv * mv * wv
                if base <= 0:
                    continue
                out[f"universal-{gk}-young-{mk}-{wk}"] = base
                for hk, hv in h.items():
                    if hv > 0:
                        out[f"{gk}-young-{mk}-{wk}-{hk}"] = base * hv
    return out


def load_body(*, gender: float = 0.5, muscle: float = 0.5, weight: float = 0.5, height: float = 0.5) -> Body:
    """The MakeHuman body shaped by four 0..1 sliders (0.5 each: the base mesh, 1.67 m).

    Targets are blended as MakeHuman does (:func:`macro_target_weights`); the helper joint cubes
    carry the same targets, so the rig's joints are recomputed from the shaped cubes and follow
    the shape. In this data set height 0 gives about 1.30 m and 1 about 2.39 m; the gender
    slider alone does nothing at muscle = weight = 0.5 (MakeHuman's average targets are empty).
    The body is centred (pelvis over the origin, soles at z = 0) after shaping.
    """
    a = _asset()
    shape = {"gender": float(gender), "muscle": float(muscle), "weight": float(weight), "height": float(height)}
    tw = macro_target_weights(**shape)
    names = a["_names"]
    verts = np.array(a["vertices"], dtype=np.float64)
    for tname, wt in tw.items():
        if tname not in names:
            raise HullcapError(f"body asset has no target {tname!r}")
        slot = int(a["target_slot"][names.index(tname)])
        if slot >= 0:
            verts += wt * a["target_deltas"][slot].astype(np.float64)

    off = a["bone_end_offsets"]
    rows = a["bone_end_rows"]
    ends = np.stack([verts[rows[off[k]:off[k + 1]]].mean(0) for k in range(len(off) - 1)])
    bone_names = [str(n) for n in a["bone_names"]]
    heads, tails = ends[0::2].copy(), ends[1::2].copy()
    nb = int(a["n_body"])
    pelvis = heads[bone_names.index("Hips")]
    shift = np.array([-pelvis[0], -pelvis[1], -verts[:nb, 2].min()])
    verts += shift
    heads += shift
    tails += shift
    rig = Rig(bone_names, a["bone_parents"].astype(np.int64), heads, tails, np.array(a["bone_rolls"], dtype=np.float64))

    weights = np.zeros((nb, len(bone_names)))
    weights[a["weight_rows"], a["weight_bones"]] = a["weight_values"]
    spec = load_spec()
    segment_names = [s["name"] for s in spec["segments"]]
    labels = np.argmax(weights @ _segment_matrix(bone_names, segment_names), axis=1)

    cube_names = [str(n) for n in a["cube_names"]]
    point_names = list(spec["points"])
    pb, pr = [], []
    for p in point_names:
        entry = spec["rig_points"].get(p)
        if entry is None:
            raise HullcapError(f"skeleton.json: point {p!r} has no rig_points entry")
        kind, bone = entry[0], entry[1]
        j = rig.index(bone)
        if kind == "head":
            pos = heads[j]
        elif kind == "tail":
            pos = tails[j]
        elif kind == "cube" and len(entry) == 3 and entry[2] in cube_names:
            c = cube_names.index(entry[2])
            pos = verts[a["cube_rows"][a["cube_offsets"][c]:a["cube_offsets"][c + 1]]].mean(0)
        else:
            raise HullcapError(f"skeleton.json: rig_points[{p!r}] = {entry!r}: expected "
                               "['head'|'tail', bone] or ['cube', bone, joint cube name]")
        pb.append(j)
        pr.append(pos)

    return Body(
        vertices=verts[:nb].copy(),
        faces=np.array(a["faces"], dtype=np.int32),
        rig=rig,
        weights=weights,
        labels=labels.astype(np.int64),
        segment_names=segment_names,
        point_names=point_names,
        point_bones=np.asarray(pb, dtype=np.int64),
        point_rest=np.asarray(pr, dtype=np.float64),
        shape=shape,
    )
