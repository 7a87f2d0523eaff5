"""One facing convention across ``motion.bvh`` and ``animation.glb`` (issue 26).

Both files of one run are imported the way Blender's default importers do, their axis
conversions written out here:

- BVH, Blender's ``io_anim_bvh`` add-on (blender/blender-addons, ``io_anim_bvh/__init__.py``):
  ``ImportBVH`` is declared ``@orientation_helper(axis_forward='-Z', axis_up='Y')``, and its
  ``execute`` builds ``global_matrix = axis_conversion(from_forward=self.axis_forward,
  from_up=self.axis_up).to_4x4()``; ``import_bvh.py`` then sets ``arm_ob.matrix_world =
  global_matrix`` and applies the rotation to the armature. ``bpy_extras.io_utils.axis_conversion``
  takes the ``from_forward`` axis onto Blender's forward +Y and ``from_up`` onto its up +Z, a
  proper rotation: its rows are (forward × up, forward, up) of the file (:func:`axis_conversion`).
  With the defaults and ``global_scale=1`` a file point ``(x, y, z)`` lands at ``(x, -z, y)``.
- glTF, the Khronos ``io_scene_gltf2`` add-on (KhronosGroup/glTF-Blender-IO,
  ``addons/io_scene_gltf2/blender/imp/gltf2_blender_gltf.py``, ``set_convert_functions``): "glTF
  Y-Up space --> Blender Z-up space, X,Y,Z --> X,-Z,Y", ``convert_loc(x) = u * Vector([x[0],
  -x[2], x[1]])`` with ``u`` 1 for a metre scene (:data:`GLTF_TO_BLENDER`).

The bone heads Blender would show, at every frame, agree to 0.01 mm; the body faces +Z in the
glTF's frame (so Blender's -Y: towards its front view) and stands on its vertex positions alone
(trimesh, which ignores the skin).
"""

from __future__ import annotations

import numpy as np
import pytest
from bvh import Bvh
from test_bvh_interop import independent_fk
from test_export import Glb, _run_validator

from hullcap.export_bvh import BVH_JOINT_NAMES

#: glTF -> Blender (io_scene_gltf2's convert_loc): (x, y, z) -> (x, -z, y)
GLTF_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: millimetres the two imports' bone heads may differ (issue 26's floor)
HEAD_TOL_MM = 0.01


def _axis(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["XYZ".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return v


def axis_conversion(from_forward: str = "Y", from_up: str = "Z") -> np.ndarray:
    """(3, 3) ``bpy_extras.io_utils.axis_conversion(from_forward, from_up)`` to Blender's Y forward, Z up.

    The rotation M with ``M f = +Y``, ``M u = +Z`` (f, u the file's forward and up), hence
    ``M (f × u) = +X``: M's rows are ``f × u``, ``f``, ``u``.
    """
    f, u = _axis(from_forward), _axis(from_up)
    if abs(f @ u) > 0:
        raise ValueError("forward and up on the same axis")
    return np.vstack([np.cross(f, u), f, u])


def _gltf_joint_heads(glb: Glb, t: float) -> dict[str, np.ndarray]:
    """{joint node name: (3,) its global position} at time t, glTF world."""
    g = glb.g
    over, _ = glb.sample(t)
    out: dict[str, np.ndarray] = {}

    def visit(n, parent):
        node = g.nodes[n]
        o = over.get(n, {})
        L = glb.trs(o.get("translation", node.translation or [0, 0, 0]), o.get("rotation", node.rotation or [0, 0, 0, 1]),
                    node.scale)
        M = parent @ L
        out[node.name] = M[:3, 3]
        for c in node.children or []:
            visit(c, M)

    for n in g.scenes[g.scene].nodes:
        visit(n, np.eye(4))
    return out


@pytest.fixture(scope="module")
def exports(demo_run):
    run = demo_run
    mocap = Bvh((run / "motion.bvh").read_text())
    glb = Glb(run / "animation.glb")
    return run, mocap, glb


def test_blender_defaults_put_both_files_bones_in_the_same_place(exports):
    run, mocap, glb = exports
    M_bvh = axis_conversion("-Z", "Y")  # the BVH importer's defaults
    assert np.array_equal(M_bvh, GLTF_TO_BLENDER)  # both importers turn the file's +Y up the same way
    names, pos, _ = independent_fk(mocap)  # file units (metres) and axes
    bvh_heads = pos @ M_bvh.T  # (F, J, 3) Blender world
    fps = 1.0 / float(mocap.frame_time)
    frames = glb.g.asset.extras["hullcap"]["frames"]
    assert len(frames) == mocap.nframes
    seg_of = {v: k for k, v in BVH_JOINT_NAMES.items()}
    worst = 0.0
    for f in range(mocap.nframes):
        heads = _gltf_joint_heads(glb, (frames[f] - frames[0]) / fps)
        for j, n in enumerate(names):
            b = heads[seg_of[n]] @ GLTF_TO_BLENDER.T
            worst = max(worst, float(np.linalg.norm(b - bvh_heads[f, j])))
    assert worst * 1000 <= HEAD_TOL_MM, f"bone heads differ by {worst * 1000:.4f} mm"
    # and both are the run's joints in hullcap's world turned half round about the vertical:
    # Blender (X, Y, Z) = hullcap (-x, -y, z)
    with np.load(run / "joints.npz") as z:
        jn, P = [str(n) for n in z["names"]], z["positions"]
    pelvis = P[:, jn.index("pelvis")]
    assert np.abs(bvh_heads[:, names.index("Hips")] - pelvis * [-1.0, -1.0, 1.0]).max() < 1e-5


def test_body_faces_plus_z_in_the_gltf_and_stands_on_its_vertices(exports):
    import trimesh

    run, _, glb = exports
    heads = _gltf_joint_heads(glb, 0.0)
    with np.load(run / "joints.npz") as z:
        jn, P0 = [str(n) for n in z["names"]], z["positions"][0]
    C = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])  # the documented hullcap -> glTF
    for seg, point in (("lower_torso", "pelvis"), ("left_thigh", "left_hip"), ("head", "neck")):
        assert np.abs(heads[seg] - C @ P0[jn.index(point)]).max() < 1e-5
    G = P0 @ C.T
    forward = G[jn.index("left_toe_end")] - G[jn.index("left_ankle")]
    assert forward[2] > 0.1 and abs(forward[0]) < forward[2]  # feet point along +Z
    left = G[jn.index("left_hip")] - G[jn.index("right_hip")]
    assert left[0] > 0.1  # facing +Z with +Y up, the subject's left is +X
    # trimesh ignores the skin: the rest vertices alone stand upright along +Y
    scene = trimesh.load(run / "animation.glb", force="scene")
    v = np.concatenate([g.vertices for g in scene.dump()])
    with np.load(run / "template" / "template.npz") as z:
        rest = np.asarray(z["vertices"], dtype=np.float64)
    assert v.shape == rest.shape
    assert np.abs(v - rest @ C.T).max() < 1e-5
    ext = np.ptp(v, axis=0)
    assert ext[1] > 1.4 and ext[1] > 1.5 * max(ext[0], ext[2])  # tall along Y (mid-stride: long in Z)
    assert abs(v[:, 1].min()) < 0.05  # on the floor, Y = 0


def test_run_glb_passes_the_khronos_validator_without_warnings(exports):
    run, _, _ = exports
    res = _run_validator([run / "animation.glb"])
    assert res.returncode == 0, res.stdout + res.stderr
    assert ": 0 errors, 0 warnings" in res.stdout, res.stdout
