"""The tracked template as a skinned, animated glTF 2.0 binary (``animation.glb``).

What the file holds (one scene, one mesh, one skin, one animation):

- axes: glTF's own, +Y up and +Z forward (the subject's front), +X the subject's left, metres.
  Every position, normal, joint centre and transform in the file is hullcap's world turned by
  :data:`Y_UP_ROTATION` ``C``: a hullcap point ``(x, y, z)`` (z up, the body's rest facing +y) is
  written ``(−x, z, y)``, a rotation ``R`` as ``C R C``. The vertex positions themselves are in
  that frame, so a loader that ignores the skin (trimesh) shows the body standing, and the
  BVH export (:mod:`hullcap.export_bvh`) writes the same ``C``: Blender's default importers,
  each turning its file's +Y up into Blender's +Z (glTF: ``(x, y, z) → (x, −z, y)``; BVH:
  ``axis_forward='-Z', axis_up='Y'``, the same matrix), put both files' bones at the same place,
  hullcap's ``(−x, −y, z)``: the capture turned half round about the vertical.
- node 0 ``hullcap_world``: the skeleton's root node (no transform: the file is already in glTF
  axes).
- nodes 1…15: one joint per segment of the skeleton spec, in spec order, named after the
  segment, parented as in the spec's tree (``lower_torso`` under ``hullcap_world``). A joint
  node sits at its segment's proximal joint centre with the file's axes at rest (translation
  ``c_j − c_parent``, identity rotation; ``c`` the centres in the file's axes), so its inverse
  bind matrix is ``translate(−c_j)``.
- the mesh node (at the scene root, no transform, as glTF requires of skinned meshes): the
  rest template (``POSITION`` in the file's axes, metres), ``NORMAL``, ``COLOR_0``
  (the segment colours of :data:`SEGMENT_COLORS`, linear), ``JOINTS_0``/``WEIGHTS_0``: the 4
  largest skin weights per vertex, renormalized (float32 rows summing to 1).
- the animation ``motion``: per joint node a ``translation`` and a ``rotation`` channel,
  ``LINEAR`` (slerp for rotations), one key per frame at ``t = (frame − frame₀) / fps`` s.

Segment transforms ``T`` (rest world → posed world, as :meth:`hullcap.skeleton.Skeleton.fk`
gives, taken into the file's axes as ``C T C``) become node transforms as follows: the joint's posed global frame is
``G_j = T_j · translate(c_j)``, its local transform ``G_parent⁻¹ G_j``; the skinning matrix
``G_j · IBM_j`` is then ``T_j`` itself, so a viewer skinning the file computes exactly hullcap's
LBS ``Σ_j w_vj T_j v`` (with the written top-4 weights), turned by ``C``.

Per-frame surfaces (``surfaces`` (F, V, 3), e.g. the silhouette-deformed meshes) are stored as
morph targets, one per frame, with a ``weights`` animation that switches frame k's target on at
key k (linear blends in between). Morph targets act before skinning, so target k holds the
rest-space displacement ``A_k⁻¹ (s_k − b_k) − v`` with ``[A_k | b_k] = Σ_j w_vj T_j`` the
vertex's blended skinning matrix: skinning then lands exactly on ``s_k``. Size limit: targets
cost 12 bytes per vertex per frame (plus F² weight keys), and viewers slow down with hundreds
of targets, so one file holds them only when ``F × V ≤ max_morph_values``
(:data:`DEFAULT_MAX_MORPH_VALUES`). :func:`write_animation_glb` given more skips them with a
HullcapWarning and a note; :func:`hullcap.export.gltf_run.write_run_glb` instead splits a longer take into consecutive
parts of at most ``max_morph_values // V`` frames, each a self-contained file of its own
(``animation.glb``, ``animation_part2.glb``, …; its frame range in ``asset.extras.hullcap.part``
and the scene's name), so every frame keeps its surface. A take within the budget is one file,
exactly as without parts.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..bvh import up_rotation
from ..errors import HullcapError, HullcapWarning
from ..io_utils import atomic_path

__all__ = [
    "DEFAULT_MAX_MORPH_VALUES",
    "SEGMENT_COLORS",
    "Y_UP_ROTATION",
    "rigid_weights",
    "top_weights",
    "write_animation_glb",
]

#: sRGB 0..1 colour per segment (spec order): torso/head neutral, left limbs cool, right warm.
SEGMENT_COLORS = np.array([
    [0.55, 0.55, 0.60],  # lower_torso
    [0.75, 0.72, 0.62],  # upper_torso
    [0.95, 0.85, 0.35],  # head
    [0.20, 0.45, 0.85],  # left_upper_arm
    [0.30, 0.70, 0.95],  # left_forearm
    [0.55, 0.90, 0.95],  # left_hand
    [0.85, 0.25, 0.20],  # right_upper_arm
    [0.95, 0.55, 0.25],  # right_forearm
    [0.98, 0.78, 0.55],  # right_hand
    [0.25, 0.60, 0.30],  # left_thigh
    [0.45, 0.80, 0.40],  # left_shank
    [0.70, 0.95, 0.60],  # left_foot
    [0.60, 0.25, 0.65],  # right_thigh
    [0.80, 0.45, 0.80],  # right_shank
    [0.95, 0.70, 0.90],  # right_foot
])

#: (3, 3) hullcap world (z up, the body's rest facing +y) → glTF (+Y up, +Z forward):
#: ``(x, y, z) → (−x, z, y)``, a half turn about (0, 1, 1)/√2, its own inverse; the BVH export's
#: ``hullcap.bvh.up_rotation("y")``, so ``motion.bvh`` and ``animation.glb`` share one frame.
Y_UP_ROTATION = up_rotation("y")

DEFAULT_MAX_MORPH_VALUES = 2_000_000

# glTF component types
_UBYTE, _USHORT, _UINT, _FLOAT = 5121, 5123, 5125, 5126
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def rigid_weights(labels: np.ndarray, n_segments: int = 15) -> np.ndarray:
    """(V, S) one-hot skin weights: each vertex follows its segment label rigidly."""
    lab = np.asarray(labels, dtype=np.int64).reshape(-1)
    if len(lab) and (lab.min() < 0 or lab.max() >= n_segments):
        raise HullcapError(f"vertex labels must lie in [0, {n_segments}), got {lab.min()}..{lab.max()}")
    W = np.zeros((len(lab), n_segments))
    W[np.arange(len(lab)), lab] = 1.0
    return W


def top_weights(W: np.ndarray, k: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest skin weights per vertex, renormalized: ``(joints (V, k) uint8,
    weights (V, k) float32)``, largest first. Unused slots get joint 0 and weight 0.

    The float32 rows sum to 1 to float32 rounding (the remainder of the renormalization is put on
    the largest weight), which is what glTF validators check.
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] > 256:
        raise HullcapError(f"skin weights of shape {W.shape}: expected (V, joints ≤ 256)")
    if np.any(~np.isfinite(W)) or np.any(W < 0):
        raise HullcapError("skin weights must be finite and non-negative")
    V, J = W.shape
    kk = min(k, J)
    idx = np.argsort(-W, axis=1, kind="stable")[:, :kk]
    w = np.take_along_axis(W, idx, axis=1)
    s = w.sum(axis=1, keepdims=True)
    if np.any(s <= 0):
        bad = int(np.flatnonzero(s[:, 0] <= 0)[0])
        raise HullcapError(f"skin weights: vertex {bad} has no weight")
    w = w / s
    joints = np.zeros((V, k), dtype=np.uint8)
    weights = np.zeros((V, k), dtype=np.float32)
    joints[:, :kk] = idx
    weights[:, :kk] = w
    joints[weights == 0] = 0
    # put the float32 rounding remainder on the largest weight
    rem = 1.0 - weights.astype(np.float64).sum(axis=1)
    weights[:, 0] = (weights[:, 0].astype(np.float64) + rem).astype(np.float32)
    return joints, weights


def _vertex_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for c in range(3):
        np.add.at(n, faces[:, c], fn)
    ln = np.linalg.norm(n, axis=1)
    good = ln > 1e-20
    n[good] /= ln[good, None]
    n[~good] = (0.0, 0.0, 1.0)  # isolated or degenerate vertices: any unit vector
    return n


class _Writer:
    """Accumulates buffer views and accessors of one binary buffer (4-byte aligned)."""

    def __init__(self):
        import pygltflib

        self.g = pygltflib
        self.gltf = pygltflib.GLTF2()
        self.blob = bytearray()

    def view(self, data: bytes, target: int | None = None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        self.gltf.bufferViews.append(self.g.BufferView(buffer=0, byteOffset=len(self.blob),
                                                       byteLength=len(data), target=target))
        self.blob.extend(data)
        return len(self.gltf.bufferViews) - 1

    def accessor(self, array: np.ndarray, ctype: int, atype: str, *, target: int | None = None,
                 bounds: bool = False, name: str | None = None) -> int:
        dtype = {_UBYTE: np.uint8, _USHORT: np.uint16, _UINT: np.uint32, _FLOAT: np.float32}[ctype]
        a = np.ascontiguousarray(np.asarray(array).astype(dtype, copy=False))
        ncomp = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[atype]
        flat = a.reshape(-1, ncomp)
        bv = self.view(flat.tobytes(), target)
        acc = self.g.Accessor(bufferView=bv, byteOffset=0, componentType=ctype, count=len(flat),
                              type=atype, name=name)
        if bounds:
            # exact float32 values, so the declared bounds match the data bit for bit
            acc.min = [float(x) for x in flat.min(axis=0)]
            acc.max = [float(x) for x in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _to_gltf_axes(p: np.ndarray) -> np.ndarray:
    """(..., 3) hullcap world points or vectors in the file's axes: ``C p`` (:data:`Y_UP_ROTATION`)."""
    return np.asarray(p, dtype=np.float64) @ Y_UP_ROTATION.T


def _to_gltf_transforms(T: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms of hullcap's world in the file's axes: ``C T C`` (C its own inverse)."""
    C4 = np.eye(4)
    C4[:3, :3] = Y_UP_ROTATION
    return C4 @ np.asarray(T, dtype=np.float64) @ C4.T


def _joint_centres(rest_points: np.ndarray, spec: dict) -> np.ndarray:
    rp = np.asarray(rest_points, dtype=np.float64)
    segs = spec["segments"]
    if rp.shape == (len(segs), 3):
        return rp.copy()
    names = list(spec["points"])
    if rp.shape != (len(names), 3):
        raise HullcapError(f"skeleton rest points of shape {rp.shape}: expected ({len(names)}, 3) named "
                           f"points or ({len(segs)}, 3) joint centres")
    return rp[[names.index(s["joint"]) for s in segs]].copy()


def _local_transforms(T: np.ndarray, centres: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint-node local (translation (F, S, 3), rotation (F, S, 3, 3)) from segment transforms."""
    F, S = T.shape[:2]
    G = T.copy()
    G[..., :3, 3] = np.einsum("fsij,sj->fsi", T[..., :3, :3], centres) + T[..., :3, 3]  # T · translate(c)
    R = np.empty((F, S, 3, 3))
    t = np.empty((F, S, 3))
    for s in range(S):
        p = parents[s]
        if p < 0:
            R[:, s], t[:, s] = G[:, s, :3, :3], G[:, s, :3, 3]
        else:
            Rp_t = np.swapaxes(G[:, p, :3, :3], -1, -2)
            R[:, s] = Rp_t @ G[:, s, :3, :3]
            t[:, s] = np.einsum("fij,fj->fi", Rp_t, G[:, s, :3, 3] - G[:, p, :3, 3])
    return t, R


def _continuous_quats(R: np.ndarray) -> np.ndarray:
    """(F, 4) xyzw unit quaternions of rotations (F, 3, 3), signs chosen frame to frame so
    consecutive keys are on the same hemisphere (interpolation takes the short way)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    if len(q) > 1:
        s = np.sign(np.einsum("fi,fi->f", q[1:], q[:-1]))
        s[s == 0] = 1.0
        q[1:] *= np.cumprod(s)[:, None]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _morph_displacements(v32: np.ndarray, joints: np.ndarray, weights: np.ndarray, T: np.ndarray,
                         surfaces: np.ndarray) -> np.ndarray:
    """(F, V, 3) rest-space displacements that skinning carries onto ``surfaces`` exactly."""
    F, S = T.shape[:2]
    V = len(v32)
    Wd = np.zeros((V, S))
    np.add.at(Wd, (np.repeat(np.arange(V), joints.shape[1]), joints.ravel()),
              weights.astype(np.float64).ravel())
    v = v32.astype(np.float64)
    out = np.empty((F, V, 3))
    for k in range(F):
        M = (Wd @ T[k, :, :3, :].reshape(S, 12)).reshape(V, 3, 4)
        rhs = surfaces[k] - M[:, :, 3]
        out[k] = np.linalg.solve(M[:, :, :3], rhs[..., None])[..., 0] - v
    return out


def _checked_inputs(where: str, vertices, faces, vertex_labels, transforms, fps: float, frames, S: int):
    """The GLB's inputs as float64/int64 arrays ``(v, f, lab, T, fr)``; HullcapError naming
    ``where`` when a shape, a value or the rigidity of the transforms is wrong."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lab = np.asarray(vertex_labels, dtype=np.int64).reshape(-1)
    T = np.asarray(transforms, dtype=np.float64)
    if T.ndim == 3:
        T = T[None]
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise HullcapError(f"{where}: vertices of shape {v.shape}, expected (V, 3)")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise HullcapError(f"{where}: faces of shape {f.shape} must index the {len(v)} vertices")
    if lab.shape != (len(v),):
        raise HullcapError(f"{where}: {lab.shape[0]} vertex labels for {len(v)} vertices")
    if T.ndim != 4 or T.shape[1:] != (S, 4, 4) or len(T) == 0:
        raise HullcapError(f"{where}: transforms of shape {np.shape(transforms)}, expected (frames, {S}, 4, 4)")
    if not np.all(np.isfinite(T)) or not np.all(np.isfinite(v)):
        raise HullcapError(f"{where}: non-finite vertices or transforms")
    Rt = T[..., :3, :3]
    orth = np.abs(Rt @ np.swapaxes(Rt, -1, -2) - np.eye(3)).max()
    if orth > 1e-6 or np.linalg.det(Rt).min() < 0:
        raise HullcapError(f"{where}: segment transforms are not rigid (|R Rᵀ − I| = {orth:.2g})")
    if not fps > 0:
        raise HullcapError(f"{where}: fps must be positive, got {fps}")
    nF = len(T)
    fr = np.arange(nF) if frames is None else np.asarray(frames, dtype=np.float64).reshape(-1)
    if len(fr) != nF or np.any(np.diff(fr) <= 0):
        raise HullcapError(f"{where}: frames must be {nF} increasing numbers")
    return v, f, lab, T, fr


def _top4_skin(where: str, v: np.ndarray, lab: np.ndarray, weights, T: np.ndarray, S: int, notes: list[str]):
    """``(joints4, weights4, max error m, mean error m)``: the 4 largest weights per vertex
    (rigid by label when ``weights`` is None) and how far the truncation moves the skinned
    surface over frames (reported in ``notes``, not corrected)."""
    from ..skinning import lbs

    if weights is None:
        Wfull = rigid_weights(lab, S)
    else:
        Wfull = np.asarray(weights.toarray() if hasattr(weights, "toarray") else weights, dtype=np.float64)
        if Wfull.shape != (len(v), S):
            raise HullcapError(f"{where}: skin weights of shape {Wfull.shape}, expected ({len(v)}, {S})")
    joints4, weights4 = top_weights(Wfull, 4)
    W4 = np.zeros_like(Wfull)
    np.add.at(W4, (np.repeat(np.arange(len(v)), 4), joints4.ravel()), weights4.astype(np.float64).ravel())
    top4_err = top4_mean = 0.0
    if np.abs(W4 - Wfull).max() > 1e-6:
        step = max(1, len(T) // 20)
        d = np.linalg.norm(lbs(v, Wfull, T[::step]) - lbs(v, W4, T[::step]), axis=2)
        top4_err, top4_mean = float(d.max()), float(d.mean())
        notes.append(f"skin weights cut to the 4 largest per vertex: {top4_mean * 1000:.2f} mm on average, "
                     f"up to {top4_err * 1000:.2f} mm from LBS with all weights")
    return joints4, weights4, top4_err, top4_mean


def _add_skinned_mesh(w: _Writer, v, f, lab, joints4, weights4, centres, parents, seg_names, name: str):
    """The scene of the file into ``w``: the rest mesh's accessors, the world node, one joint
    node per segment, the mesh node, skin and material. Returns the mesh's (primitive, mesh)."""
    g = w.g
    gl = w.gltf
    S = len(seg_names)
    v32 = v.astype(np.float32)
    pos_acc = w.accessor(v32, _FLOAT, "VEC3", target=_ARRAY_BUFFER, bounds=True, name="rest_positions")
    nrm_acc = w.accessor(_vertex_normals(v, f), _FLOAT, "VEC3", target=_ARRAY_BUFFER, name="normals")
    col = _srgb_to_linear(SEGMENT_COLORS[np.clip(lab, 0, len(SEGMENT_COLORS) - 1)]) if S <= len(SEGMENT_COLORS) \
        else np.full((len(v), 3), 0.7)
    col_acc = w.accessor(col, _FLOAT, "VEC3", target=_ARRAY_BUFFER, name="segment_colors")
    jnt_acc = w.accessor(joints4, _UBYTE, "VEC4", target=_ARRAY_BUFFER, name="joints")
    wgt_acc = w.accessor(weights4, _FLOAT, "VEC4", target=_ARRAY_BUFFER, name="weights")
    itype = _USHORT if len(v) <= 65535 else _UINT
    idx_acc = w.accessor(f.reshape(-1), itype, "SCALAR", target=_ELEMENT_ARRAY_BUFFER, name="indices")

    ibm = np.tile(np.eye(4), (S, 1, 1))
    ibm[:, :3, 3] = -centres
    ibm_acc = w.accessor(np.swapaxes(ibm, 1, 2), _FLOAT, "MAT4", name="inverse_bind_matrices")  # column-major

    # nodes: 0 world, 1..S joints, S+1 mesh
    world = g.Node(name="hullcap_world", children=[])
    joint_nodes = []
    for s in range(S):
        p = parents[s]
        tr = centres[s] - (centres[p] if p >= 0 else 0.0)
        joint_nodes.append(g.Node(name=seg_names[s], translation=[float(x) for x in tr],
                                  rotation=[0.0, 0.0, 0.0, 1.0], children=[]))
    for s in range(S):
        p = parents[s]
        (world if p < 0 else joint_nodes[p]).children.append(1 + s)
    mesh_node = g.Node(name=f"{name}_template", mesh=0, skin=0)
    gl.nodes = [world] + joint_nodes + [mesh_node]
    gl.scenes = [g.Scene(name=name, nodes=[0, S + 1])]
    gl.scene = 0
    gl.skins = [g.Skin(name=f"{name}_skeleton", inverseBindMatrices=ibm_acc, skeleton=0,
                       joints=list(range(1, S + 1)))]
    gl.materials = [g.Material(name="segments", pbrMetallicRoughness=g.PbrMetallicRoughness(
        baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=0.8))]
    prim = g.Primitive(attributes=g.Attributes(POSITION=pos_acc, NORMAL=nrm_acc, COLOR_0=col_acc,
                                               JOINTS_0=jnt_acc, WEIGHTS_0=wgt_acc),
                       indices=idx_acc, material=0, mode=4)
    mesh = g.Mesh(name=f"{name}_template", primitives=[prim])
    gl.meshes = [mesh]
    return prim, mesh


def _add_joint_animation(w: _Writer, T, centres, parents, seg_names, times):
    """The animation ``motion``: a translation and a rotation channel per joint node, one key per
    frame. Returns (animation, its time accessor)."""
    g = w.g
    trans, rot = _local_transforms(T, centres, parents)
    time_acc = w.accessor(times, _FLOAT, "SCALAR", bounds=True, name="times")
    anim = g.Animation(name="motion")
    for s in range(len(seg_names)):
        ta = w.accessor(trans[:, s], _FLOAT, "VEC3", name=f"{seg_names[s]}_translation")
        ra = w.accessor(_continuous_quats(rot[:, s]), _FLOAT, "VEC4", name=f"{seg_names[s]}_rotation")
        for acc, what in ((ta, "translation"), (ra, "rotation")):
            anim.samplers.append(g.AnimationSampler(input=time_acc, output=acc, interpolation="LINEAR"))
            anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                                    target=g.AnimationChannelTarget(node=1 + s, path=what)))
    return anim, time_acc


def _add_morph_targets(w: _Writer, where: str, prim, mesh, anim, time_acc, v, joints4, weights4, T, fr,
                       surfaces, max_morph_values: int, notes: list[str]) -> int:
    """Per-frame ``surfaces`` (F, V, 3) as morph targets switched on frame by frame, when
    ``F × V ≤ max_morph_values`` (else a note); returns the number of targets written."""
    g = w.g
    nF, S = len(T), len(T[0])
    sf = np.asarray(surfaces, dtype=np.float64)
    if sf.shape != (nF, len(v), 3):
        raise HullcapError(f"{where}: surfaces of shape {sf.shape}, expected ({nF}, {len(v)}, 3)")
    if nF * len(v) > max_morph_values:
        msg = (f"per-frame surfaces not written: {nF} frames x {len(v)} vertices exceeds "
               f"max_morph_values={max_morph_values} (morph targets would take "
               f"{nF * len(v) * 12 / 2**20:.0f} MB)")
        notes.append(msg)
        warnings.warn(f"{where}: {msg}; write_run_glb splits such a take into several files",
                      HullcapWarning, stacklevel=3)
        return 0
    disp = _morph_displacements(v.astype(np.float32), joints4, weights4, T, sf)
    prim.targets = [g.Attributes(POSITION=w.accessor(disp[k], _FLOAT, "VEC3", target=_ARRAY_BUFFER,
                                                     bounds=True, name=f"surface_{k}"))
                    for k in range(nF)]
    mesh.weights = [0.0] * nF
    mesh.extras = {"targetNames": [f"frame_{int(x)}" for x in fr]}
    wa = w.accessor(np.eye(nF), _FLOAT, "SCALAR", name="surface_weights")
    anim.samplers.append(g.AnimationSampler(input=time_acc, output=wa, interpolation="LINEAR"))
    anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                            target=g.AnimationChannelTarget(node=S + 1, path="weights")))
    return nF


def write_animation_glb(path, vertices: np.ndarray, faces: np.ndarray, vertex_labels: np.ndarray,
                        rest_points: np.ndarray, transforms: np.ndarray, weights: np.ndarray | None = None,
                        fps: float = 30.0, surfaces: np.ndarray | None = None, *, frames=None,
                        max_morph_values: int = DEFAULT_MAX_MORPH_VALUES, spec: dict | None = None,
                        name: str = "hullcap", part: dict | None = None) -> dict:
    """Write a skinned, animated GLB (see the module docstring for the layout and conventions).

    Parameters
    ----------
    path : str or Path
        The ``.glb`` file (written atomically).
    vertices : ndarray
        (V, 3) rest template, metres, hullcap world (z up).
    faces : ndarray
        (T, 3) vertex indices, counter-clockwise from outside.
    vertex_labels : ndarray
        (V,) segment per vertex (0…14).
    rest_points : ndarray
        (20, 3) the skeleton's named points or (15, 3) its joint centres, rest configuration.
    transforms : ndarray
        (N, 15, 4, 4) rigid segment transforms per frame, rest world → posed world
        (``Skeleton.fk(chi)[0]``).
    weights : ndarray, optional
        (V, 15) skin weights (None: rigid by label), reduced to the 4 largest per vertex.
    fps : float
        Frames per second.
    surfaces : ndarray, optional
        (N, V, 3) per-frame meshes of the same topology (metres), written as morph targets when
        ``N × V ≤ max_morph_values``.
    frames : array_like, optional
        (N,) take frame numbers (key times are ``(frame − frame₀) / fps``; None: 0 … N−1).
    spec : dict, optional
        Skeleton spec (None: packaged).
    part : dict, optional
        This file's place in a take split into parts (``index`` from 1, ``of``, ``frames``
        [first, last], ``time_offset_s``): stored as ``asset.extras.hullcap.part`` and in the
        scene's name (None: a whole take, nothing added).

    Returns
    -------
    dict
        ``path``, ``bytes``, ``frames``, ``joints``, ``vertices``, ``morph_targets`` (count
        written), ``max_top4_error_m`` / ``mean_top4_error_m`` (largest / mean vertex distance
        over frames between LBS with the full weights and with the written top-4 weights; 0 when
        no vertex has more than 4) and ``notes``.

    References
    ----------
    The skinning is the paper's LBS (eq. 10), ``Σ_j w_vj T_j v``.
    """
    from ..skeleton_spec import load_spec

    path = Path(path)
    spec = load_spec() if spec is None else spec
    seg_names = [s["name"] for s in spec["segments"]]
    S = len(seg_names)
    sidx = {n: i for i, n in enumerate(seg_names)}
    parents = np.array([-1 if s.get("parent") is None else sidx[s["parent"]] for s in spec["segments"]])
    where = str(path)
    v, f, lab, T, fr = _checked_inputs(where, vertices, faces, vertex_labels, transforms, fps, frames, S)
    nF = len(T)
    times = (fr - fr[0]) / float(fps)
    centres = _joint_centres(rest_points, spec)
    notes: list[str] = []
    joints4, weights4, top4_err, top4_mean = _top4_skin(where, v, lab, weights, T, S, notes)
    v, centres, T = _to_gltf_axes(v), _to_gltf_axes(centres), _to_gltf_transforms(T)
    if surfaces is not None:
        surfaces = _to_gltf_axes(np.asarray(surfaces, dtype=np.float64))

    w = _Writer()
    g = w.g
    gl = w.gltf
    prim, mesh = _add_skinned_mesh(w, v, f, lab, joints4, weights4, centres, parents, seg_names, name)
    anim, time_acc = _add_joint_animation(w, T, centres, parents, seg_names, times)
    n_targets = 0
    if surfaces is not None:
        n_targets = _add_morph_targets(w, where, prim, mesh, anim, time_acc, v, joints4, weights4, T, fr,
                                       surfaces, max_morph_values, notes)
    gl.animations = [anim]

    from .. import __version__

    gl.asset = g.Asset(version="2.0", generator=f"hullcap {__version__}")
    gl.asset.extras = {"hullcap": {
        "units": "m", "axes": "glTF +Y up, +Z the subject's front; a hullcap world point (x, y, z) "
                              "(z up) is written (-x, z, y), as motion.bvh writes it",
        "fps": float(fps), "frames": [int(x) if float(x).is_integer() else float(x) for x in fr],
        "segments": seg_names, "morph_targets": n_targets, "notes": notes}}
    if part is not None:
        gl.asset.extras["hullcap"]["part"] = dict(part)
        gl.scenes[0].name = (f"{name} frames {part['frames'][0]}-{part['frames'][1]} "
                             f"(part {part['index']} of {part['of']})")
    gl.buffers = [g.Buffer(byteLength=len(w.blob))]
    gl.set_binary_blob(bytes(w.blob))
    with atomic_path(path) as tmp:
        gl.save_binary(str(tmp))
    return {"path": str(path), "bytes": path.stat().st_size, "frames": nF, "joints": S, "vertices": len(v),
            "morph_targets": n_targets, "max_top4_error_m": top4_err, "mean_top4_error_m": top4_mean,
            "notes": notes}
