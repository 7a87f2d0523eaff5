"""Exports: joints/metrics CSV tables and the skinned, animated glTF.

The glTF is checked by an independent reader written here (accessors, node hierarchy, LINEAR
sampling with slerp, skinning with the file's joints/weights/inverse bind matrices, morph
targets): sampled at a key, it must land on hullcap's LBS with the written weights (or on the
per-frame surfaces) within 0.1 mm, after undoing the file's axes (glTF +Y up, +Z forward:
hullcap ``(x, y, z)`` written ``(−x, z, y)``).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hullcap.errors import HullcapError
from hullcap.export import (
    read_csv_table,
    write_joints_csv,
    write_metrics_csv,
    write_run_tables,
)
from hullcap.export.gltf import top_weights, write_animation_glb
from hullcap.export.gltf_run import write_run_glb
from hullcap.skeleton_spec import load_spec, point_names, segment_names

REPO = Path(__file__).resolve().parents[1]
FPS = 30.0


# =============================================================================== fixtures
@pytest.fixture(scope="module")
def motion(shared_data, tmp_path_factory):
    """A synthetic take's ground truth: rest mesh (frame 0), labels, poses fitted to the true
    joints, their segment transforms, bone-heat weights, and the true meshes as surfaces."""
    from hullcap.skeleton import Skeleton
    from hullcap.surface.weights import skeleton_bones, skin_weights
    from hullcap.synth import synthesize

    take = tmp_path_factory.mktemp("export") / "take"
    synthesize(shared_data / "motion/cmu/07_01.bvh", take, frames=(1, 41), fps=FPS, rig="ring8")
    with np.load(take / "groundtruth/joints.npz") as z:
        P = z["positions"]
    with np.load(take / "groundtruth/meshes.npz") as z:
        meshes, faces, labels = z["vertices"].astype(np.float64), z["faces"].astype(np.int64), z["labels"].astype(np.int64)
    sk = Skeleton.from_points(P[0])
    chi, chis = np.zeros(42), []
    for k in range(len(P)):
        chi = sk.fit_points(P[k], chi0=chi, robust=False)
        chis.append(chi)
    chis = np.array(chis)
    T, _ = sk.fk(chis)
    W = skin_weights(meshes[0], faces, labels, skeleton_bones(sk))
    return {"take": take, "points0": P[0], "rest": meshes[0], "faces": faces, "labels": labels, "chi": chis,
            "T": T, "W": W, "surfaces": meshes, "skeleton": sk}


# =============================================================================== a glTF reader
_DT = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_NC = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class Glb:
    def __init__(self, path):
        import pygltflib

        self.g = pygltflib.GLTF2().load_binary(str(path))
        self.blob = self.g.binary_blob()

    def acc(self, i) -> np.ndarray:
        a = self.g.accessors[i]
        bv = self.g.bufferViews[a.bufferView]
        assert bv.byteStride in (None, 0)
        n = _NC[a.type]
        return np.frombuffer(self.blob, _DT[a.componentType], count=a.count * n,
                             offset=bv.byteOffset + (a.byteOffset or 0)).reshape(a.count, n)

    def sample(self, t: float) -> tuple[dict, np.ndarray | None]:
        """Node TRS overrides {node: {path: value}} and mesh morph weights at time t (LINEAR)."""
        out: dict = {}
        mw = None
        for ch in self.g.animations[0].channels:
            s = self.g.animations[0].samplers[ch.sampler]
            assert s.interpolation == "LINEAR"
            times = self.acc(s.input)[:, 0].astype(np.float64)
            vals = self.acc(s.output).astype(np.float64)
            if ch.target.path == "weights":
                vals = vals.reshape(len(times), -1)
            i = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1))
            j = min(i + 1, len(times) - 1)
            a = 0.0 if j == i else float(np.clip((t - times[i]) / (times[j] - times[i]), 0, 1))
            if ch.target.path == "rotation":
                q0, q1 = vals[i], vals[j]
                d = float(q0 @ q1)
                if d < 0:
                    q1, d = -q1, -d
                th = np.arccos(min(d, 1.0))
                v = q0 if th < 1e-9 else (np.sin((1 - a) * th) * q0 + np.sin(a * th) * q1) / np.sin(th)
            else:
                v = (1 - a) * vals[i] + a * vals[j]
            if ch.target.path == "weights":
                mw = v
            else:
                out.setdefault(ch.target.node, {})[ch.target.path] = v
        return out, mw

    @staticmethod
    def trs(t, q, s=None) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat(q).as_matrix() * (1.0 if s is None else np.asarray(s))
        M[:3, 3] = t
        return M

    def skinned(self, t: float) -> np.ndarray:
        """(V, 3) vertex positions of the skinned mesh at time t, glTF world coordinates."""
        g = self.g
        over, mw = self.sample(t)
        glob = {}

        def visit(n, parent):
            node = g.nodes[n]
            o = over.get(n, {})
            if node.matrix:
                L = np.array(node.matrix, float).reshape(4, 4).T
            else:
                L = self.trs(o.get("translation", node.translation or [0, 0, 0]),
                             o.get("rotation", node.rotation or [0, 0, 0, 1]), node.scale)
            glob[n] = parent @ L
            for c in node.children or []:
                visit(c, glob[n])

        for n in g.scenes[g.scene].nodes:
            visit(n, np.eye(4))
        mesh_node = next(i for i, n in enumerate(g.nodes) if n.mesh is not None)
        skin = g.skins[g.nodes[mesh_node].skin]
        ibm = self.acc(skin.inverseBindMatrices).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
        J = np.stack([glob[j] @ ibm[k] for k, j in enumerate(skin.joints)])
        prim = g.meshes[g.nodes[mesh_node].mesh].primitives[0]
        v = self.acc(prim.attributes.POSITION).astype(np.float64)
        if prim.targets:
            w = mw if mw is not None else np.asarray(g.meshes[0].weights, float)
            for k, tg in enumerate(prim.targets):
                if w[k] != 0:
                    v = v + w[k] * self.acc(_target(tg)).astype(np.float64)
        jo = self.acc(prim.attributes.JOINTS_0).astype(np.int64)
        we = self.acc(prim.attributes.WEIGHTS_0).astype(np.float64)
        M = np.einsum("vk,vkij->vij", we, J[jo])
        return np.einsum("vij,vj->vi", M[:, :3, :3], v) + M[:, :3, 3]


def _target(t) -> int:
    """A morph target's POSITION accessor (pygltflib reads targets back as plain dicts)."""
    return t["POSITION"] if isinstance(t, dict) else t.POSITION


def _to_hullcap(p_gltf: np.ndarray) -> np.ndarray:
    """glTF (X, Y, Z) = hullcap (−x, z, y), so hullcap = (−X, Z, Y)."""
    return np.stack([-p_gltf[:, 0], p_gltf[:, 2], p_gltf[:, 1]], axis=1)


def _written_weights(glb: Glb, S: int = 15) -> np.ndarray:
    prim = glb.g.meshes[0].primitives[0]
    jo = glb.acc(prim.attributes.JOINTS_0).astype(np.int64)
    we = glb.acc(prim.attributes.WEIGHTS_0).astype(np.float64)
    W = np.zeros((len(jo), S))
    np.add.at(W, (np.repeat(np.arange(len(jo)), jo.shape[1]), jo.ravel()), we.ravel())
    return W


# =============================================================================== glTF
def test_glb_structure_counts_and_bounds(motion, tmp_path):
    m = motion
    path = tmp_path / "a.glb"
    info = write_animation_glb(path, m["rest"], m["faces"], m["labels"], m["points0"], m["T"], m["W"], FPS,
                               m["surfaces"])
    nF, V = len(m["T"]), len(m["rest"])
    assert info["frames"] == nF and info["morph_targets"] == nF and path.stat().st_size == info["bytes"]
    glb = Glb(path)
    g = glb.g
    spec = load_spec()
    segs = segment_names()
    # one joint node per segment, the spec's tree under the y-up root
    skin = g.skins[0]
    assert [g.nodes[j].name for j in skin.joints] == segs
    parent_of = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}
    for s, seg in enumerate(spec["segments"]):
        par = parent_of[skin.joints[s]]
        want = seg["parent"]
        assert (g.nodes[par].name == "hullcap_world") if want is None else (g.nodes[par].name == want)
    assert g.nodes[0].rotation is None and g.nodes[0].matrix is None  # the file is in glTF axes itself
    prim = g.meshes[0].primitives[0]
    pos_acc = g.accessors[prim.attributes.POSITION]
    assert pos_acc.count == V
    rest = m["rest"]
    v32 = np.stack([-rest[:, 0], rest[:, 2], rest[:, 1]], axis=1).astype(np.float32)  # glTF axes
    assert pos_acc.min == [float(x) for x in v32.min(0)] and pos_acc.max == [float(x) for x in v32.max(0)]
    assert np.array_equal(glb.acc(prim.attributes.POSITION), v32)
    assert g.accessors[prim.indices].count == 3 * len(m["faces"])
    assert np.array_equal(glb.acc(prim.indices).reshape(-1, 3), m["faces"])
    jo, we = glb.acc(prim.attributes.JOINTS_0), glb.acc(prim.attributes.WEIGHTS_0)
    assert jo.shape == (V, 4) and jo.dtype == np.uint8 and jo.max() < 15
    assert we.min() >= 0 and np.abs(we.astype(np.float64).sum(1) - 1).max() < 1e-6
    n = glb.acc(prim.attributes.NORMAL).astype(np.float64)
    assert np.abs(np.linalg.norm(n, axis=1) - 1).max() < 1e-6
    assert g.accessors[skin.inverseBindMatrices].count == 15
    anim = g.animations[0]
    assert len(anim.channels) == 2 * 15 + 1
    t_acc = g.accessors[anim.samplers[0].input]
    assert t_acc.count == nF and t_acc.min == [0.0] and abs(t_acc.max[0] - (nF - 1) / FPS) < 1e-6
    for s in anim.samplers:
        assert g.accessors[s.output].count in (nF, nF * nF)
    assert len(prim.targets) == nF and all(g.accessors[_target(t)].count == V for t in prim.targets)
    assert json.loads(json.dumps(g.asset.extras))["hullcap"]["units"] == "m"


def test_glb_animation_reproduces_lbs(motion, tmp_path):
    from hullcap.skinning import lbs

    m = motion
    path = tmp_path / "b.glb"
    info = write_animation_glb(path, m["rest"], m["faces"], m["labels"], m["points0"], m["T"], m["W"], FPS)
    glb = Glb(path)
    W4 = _written_weights(glb)
    # the written weights are the top-4 of W, renormalized
    j4, w4 = top_weights(m["W"])
    assert np.abs(W4[np.arange(len(W4)), j4[:, 0]] - w4[:, 0]).max() < 1e-7
    want = lbs(m["rest"], W4, m["T"])
    errs = []
    for k in range(len(m["T"])):
        got = _to_hullcap(glb.skinned(k / FPS))
        errs.append(np.linalg.norm(got - want[k], axis=1).max())
    assert max(errs) < 1e-4, errs
    # the y-up root: glTF +y is hullcap's up
    g_up = glb.skinned(0.0)
    assert np.argmax(g_up[:, 1]) == np.argmax(m["rest"][:, 2])
    # the truncation to 4 weights is measured and reported
    full = lbs(m["rest"], m["W"], m["T"])
    trunc = np.linalg.norm(full - want, axis=2).max()
    assert (m["W"] > 0).sum(1).max() > 4
    assert 0 < info["max_top4_error_m"] <= trunc + 1e-12 and trunc < 0.03
    # between keys the pose moves continuously (no flips): each vertex stays near its neighbours' keys
    mid = _to_hullcap(glb.skinned(4.5 / FPS))
    step = np.linalg.norm(want[5] - want[4], axis=1).max()
    assert np.linalg.norm(mid - 0.5 * (want[4] + want[5]), axis=1).max() < 0.25 * step + 1e-3


def test_glb_surfaces_as_morph_targets(motion, tmp_path):
    m = motion
    path = tmp_path / "c.glb"
    write_animation_glb(path, m["rest"], m["faces"], m["labels"], m["points0"], m["T"], m["W"], FPS, m["surfaces"])
    glb = Glb(path)
    errs = [np.linalg.norm(_to_hullcap(glb.skinned(k / FPS)) - m["surfaces"][k], axis=1).max()
            for k in range(len(m["T"]))]
    assert max(errs) < 1e-4, errs
    # the surfaces really differ from the skinned template, so the targets carry information
    from hullcap.skinning import lbs

    assert np.linalg.norm(lbs(m["rest"], _written_weights(glb), m["T"][5]) - m["surfaces"][5], axis=1).max() > 0.005


def test_glb_rigid_weights_limits_and_errors(motion, tmp_path):
    m = motion
    path = tmp_path / "d.glb"
    info = write_animation_glb(path, m["rest"], m["faces"], m["labels"], m["points0"], m["T"], None, FPS,
                               m["surfaces"], frames=np.arange(10, 10 + 2 * len(m["T"]), 2),
                               max_morph_values=1000)
    assert info["morph_targets"] == 0 and any("not written" in n for n in info["notes"])
    glb = Glb(path)
    prim = glb.g.meshes[0].primitives[0]
    assert not prim.targets
    jo, we = glb.acc(prim.attributes.JOINTS_0), glb.acc(prim.attributes.WEIGHTS_0)
    assert np.array_equal(jo[:, 0], m["labels"]) and np.all(we[:, 0] == 1) and np.all(we[:, 1:] == 0)
    times = glb.acc(glb.g.animations[0].samplers[0].input)[:, 0]
    assert np.allclose(times, np.arange(len(m["T"])) * 2 / FPS, atol=1e-6)
    assert "notes" in glb.g.asset.extras["hullcap"]
    # (15, 3) joint centres are accepted too
    sk = m["skeleton"]
    write_animation_glb(tmp_path / "e.glb", m["rest"], m["faces"], m["labels"], sk.joint_centres, m["T"][:2])
    bad = m["T"].copy()
    bad[3, 4, :3, :3] *= 1.1
    with pytest.raises(HullcapError, match="rigid"):
        write_animation_glb(tmp_path / "f.glb", m["rest"], m["faces"], m["labels"], m["points0"], bad)
    with pytest.raises(HullcapError, match="labels"):
        write_animation_glb(tmp_path / "f.glb", m["rest"], m["faces"], m["labels"][:-1], m["points0"], m["T"])
    with pytest.raises(HullcapError, match="surfaces"):
        write_animation_glb(tmp_path / "f.glb", m["rest"], m["faces"], m["labels"], m["points0"], m["T"],
                            surfaces=m["surfaces"][:3])
    assert not (tmp_path / "f.glb").exists() and not list(tmp_path.glob(".*tmp*"))


def _run_validator(paths) -> subprocess.CompletedProcess:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node/npm not installed: the Khronos glTF validator cannot run (CI has them)")
    res = subprocess.run([str(REPO / ".ci" / "validate_gltf.sh"), *map(str, paths)], capture_output=True,
                         text=True, timeout=300, check=False)
    if res.returncode == 2 and not (os.environ.get("CI") or os.environ.get("HULLCAP_REQUIRE_DATA")):
        pytest.skip(f"gltf-validator could not be installed: {res.stderr.strip()[-300:]}")
    return res


def test_glb_passes_khronos_validator(motion, tmp_path):
    m = motion
    a, b = tmp_path / "smooth_morph.glb", tmp_path / "rigid.glb"
    write_animation_glb(a, m["rest"], m["faces"], m["labels"], m["points0"], m["T"], m["W"], FPS, m["surfaces"])
    write_animation_glb(b, m["rest"], m["faces"], m["labels"], m["points0"], m["T"][:1], None, FPS)
    res = _run_validator([a, b])
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count(": 0 errors, 0 warnings") == 2, res.stdout


def test_write_run_glb_from_run_folder(motion, tmp_path):
    """The run-folder entry point: template/ + poses.npz (+ surfaces/) as the pipeline writes them."""
    from hullcap.io_utils import save_npz, write_json
    from hullcap.skinning import lbs
    from hullcap.template import Template

    m = motion
    run = tmp_path / "run"
    Template(vertices=m["rest"], faces=m["faces"], vertex_labels=m["labels"], points=m["points0"],
             voxel_ijk=np.zeros((0, 3)), voxel_labels=np.zeros(0), sample=np.zeros(0), voxel_size=0.01,
             grid_origin=np.zeros(3)).save(run / "template")
    frames = np.arange(len(m["chi"]))
    save_npz(run / "poses.npz", chi=m["chi"], frames=frames)
    write_json(run / "run.json", {"take": str(m["take"]), "fps": 0.7})  # run.json's fps: tracking speed
    info = write_run_glb(run)
    assert (run / "animation.glb").is_file() and info["morph_targets"] == 0
    glb = Glb(run / "animation.glb")
    W4 = _written_weights(glb)
    assert np.abs(W4 - _written_weights_of(m["W"])).max() < 1e-6  # bone heat, as the surface stage
    k = 6
    assert np.linalg.norm(_to_hullcap(glb.skinned(k / FPS)) - lbs(m["rest"], W4, m["T"][k]), axis=1).max() < 1e-4
    save_npz(run / "surfaces" / "surfaces.npz", vertices=m["surfaces"], faces=m["faces"], frames=frames)
    info = write_run_glb(run, weights="rigid")
    assert info["morph_targets"] == len(frames)
    with pytest.raises(HullcapError, match="poses.npz"):
        (run / "poses.npz").unlink()
        write_run_glb(run)


def _written_weights_of(W):
    j, w = top_weights(W)
    out = np.zeros_like(W)
    np.add.at(out, (np.repeat(np.arange(len(W)), 4), j.ravel()), w.astype(np.float64).ravel())
    return out


# =============================================================================== tables
def test_joints_csv_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    names = point_names()
    pos = rng.normal(0, 1, (7, 20, 3))
    pos[2, 5, 1] = np.nan
    frames = np.arange(100, 107)
    path = write_joints_csv(tmp_path / "joints.csv", names, pos, frames)
    header, vals = read_csv_table(path)
    assert header[:4] == ["frame", "pelvis_x", "pelvis_y", "pelvis_z"] and len(header) == 61
    assert header[-1] == "right_toe_end_z"
    assert np.array_equal(vals[:, 0], frames)
    got = vals[:, 1:].reshape(7, 20, 3)
    assert np.isnan(got[2, 5, 1]) and np.nanmax(np.abs(got - pos)) <= 5e-7
    with open(path) as fh:
        assert len(list(csv.reader(fh))) == 8
    with pytest.raises(HullcapError, match="frame numbers"):
        write_joints_csv(tmp_path / "j2.csv", names, pos, frames[:3])
    with pytest.raises(HullcapError, match="positions"):
        write_joints_csv(tmp_path / "j2.csv", names[:5], pos)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["joints.csv"]  # nothing half-written


def test_metrics_csv_columns(tmp_path):
    metrics = {"frames": 4, "mpjpe_mm": 12.0, "per_frame_mpjpe_mm": [1.0, 2.0, 3.0, 4.5],
               "per_frame_max_joint_mm": np.array([2.0, 3.0, 4.0, 5.0]), "per_joint_mm": {"pelvis": 3.0},
               "segment_distance_m": {"head": [0.01, 0.02, 0.03, 0.04]}, "run": "/x",
               "grid": np.arange(8.0).reshape(4, 2), "other_list": [1, 2]}
    header = write_metrics_csv(tmp_path / "metrics.csv", metrics, frames=[10, 11, 12, 13])
    assert header == ["frame", "per_frame_mpjpe_mm", "per_frame_max_joint_mm", "segment_distance_m.head",
                      "grid.0", "grid.1"]
    h2, vals = read_csv_table(tmp_path / "metrics.csv")
    assert h2 == header
    assert np.array_equal(vals[:, 0], [10, 11, 12, 13])
    assert np.allclose(vals[:, 1], [1, 2, 3, 4.5]) and np.allclose(vals[:, 3], [0.01, 0.02, 0.03, 0.04])
    assert np.allclose(vals[:, 5], [1, 3, 5, 7])


def test_write_run_tables(motion, tmp_path):
    from hullcap.io_utils import save_npz, write_json

    m = motion
    run = tmp_path / "run"
    pts = m["skeleton"].points(m["chi"])
    frames = np.arange(3, 3 + len(pts))
    save_npz(run / "joints.npz", names=np.array(point_names()), positions=pts)
    save_npz(run / "poses.npz", chi=m["chi"], frames=frames)
    sd = np.linspace(0, 0.02, len(pts) * 15).reshape(len(pts), 15)
    save_npz(run / "tracking.npz", segment_distance=sd, D=sd.sum(1), frames=frames)
    write_json(run / "metrics.json", {"frames": len(pts), "mpjpe_mm": 3.0,
                                      "per_frame_mpjpe_mm": list(np.arange(len(pts)) * 0.5)})
    written = write_run_tables(run)
    assert {p.name for p in written} == {"joints.csv", "metrics.csv"}
    h, v = read_csv_table(run / "joints.csv")
    assert np.array_equal(v[:, 0], frames) and np.abs(v[:, 1:].reshape(pts.shape) - pts).max() <= 5e-7
    h, v = read_csv_table(run / "metrics.csv")
    assert "per_frame_mpjpe_mm" in h and "D" in h and "segment_distance_m.left_thigh" in h
    assert np.allclose(v[:, h.index("segment_distance_m.left_thigh")], sd[:, segment_names().index("left_thigh")],
                       rtol=1e-5)
