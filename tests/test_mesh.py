"""Template surfaces: marching cubes of voxel shapes, manifold checks and repair, smoothing, IO."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hullcap.errors import HullcapError
from hullcap.mesh import (
    decimate,
    is_closed_manifold,
    load_mesh,
    manifold_report,
    mesh_from_occupancy,
    mesh_volume,
    repair_mesh,
    save_mesh,
    taubin_smooth,
    vertex_areas,
    voxelize_mesh,
)

VS = 0.01


def _grid(shape, origin):
    idx = np.indices(shape).reshape(3, -1).T
    return origin + (idx + 0.5) * VS


def _sphere_occ(radius, centre, margin=3):
    n = int(np.ceil(2 * radius / VS)) + 2 * margin
    origin = np.asarray(centre) - n * VS / 2
    c = _grid((n, n, n), origin)
    occ = (np.linalg.norm(c - centre, axis=1) <= radius).reshape(n, n, n)
    return occ, origin


def _torus_occ(R, r, centre, margin=3):
    nx = int(np.ceil(2 * (R + r) / VS)) + 2 * margin
    nz = int(np.ceil(2 * r / VS)) + 2 * margin
    origin = np.asarray(centre) - np.array([nx, nx, nz]) * VS / 2
    c = _grid((nx, nx, nz), origin) - centre
    q = np.hypot(c[:, 0], c[:, 1]) - R
    occ = (q * q + c[:, 2] ** 2 <= r * r).reshape(nx, nx, nz)
    return occ, origin


@pytest.fixture(scope="module")
def sphere():
    centre = np.array([0.31, -0.27, 1.13])
    occ, origin = _sphere_occ(0.15, centre)
    v, f = mesh_from_occupancy(occ, origin, VS, target_vertices=3000)
    return centre, 0.15, v, f, occ.sum() * VS**3


def test_sphere_closed_volume_and_count(sphere):
    centre, R, v, f, voxel_volume = sphere
    assert v.dtype == np.float64 and f.dtype == np.int32
    assert is_closed_manifold(f, v)
    rep = manifold_report(f, v)
    assert rep["euler"] == 2 and rep["components"] == 1
    # the voxelized ball is itself 1.3 % larger than the analytic one at R = 15 voxels
    assert abs(mesh_volume(v, f) / (4 / 3 * np.pi * R**3) - 1) < 0.02
    assert abs(mesh_volume(v, f) / voxel_volume - 1) < 0.005
    assert 2700 <= len(v) <= 3300
    r = np.linalg.norm(v - centre, axis=1)
    # world placement (voxel centres at origin + (ijk + 0.5) * vs) and a smooth round surface
    a = vertex_areas(v, f)
    assert np.linalg.norm(a @ v / a.sum() - centre) < 1e-3
    assert abs(r.mean() - R) < 2e-3 and r.std() < 2e-3


def test_torus_genus_one_and_volume():
    centre = np.array([-0.5, 0.2, 0.4])
    R, r = 0.2, 0.07
    occ, origin = _torus_occ(R, r, centre)
    v, f = mesh_from_occupancy(occ, origin, VS, target_vertices=4000)
    assert is_closed_manifold(f, v)
    assert manifold_report(f, v)["euler"] == 0
    assert abs(mesh_volume(v, f) / (2 * np.pi**2 * R * r * r) - 1) < 0.03
    assert 3600 <= len(v) <= 4400


def test_voxel_centre_convention_exact_box():
    # No blur, no smoothing, no decimation: the 0.5 level of a binary box lies exactly on the
    # voxel faces, half a voxel beyond the outermost centres.
    occ = np.zeros((20, 15, 12), dtype=bool)
    occ[4:14, 3:9, 2:10] = True
    origin = np.array([1.0, -2.0, 0.5])
    v, f = mesh_from_occupancy(occ, origin, VS, target_vertices=None, smooth_iterations=0,
                               blur_sigma=0.0)
    assert is_closed_manifold(f, v)
    assert np.allclose(v.min(axis=0), origin + np.array([4, 3, 2]) * VS, atol=1e-9)
    assert np.allclose(v.max(axis=0), origin + np.array([14, 9, 10]) * VS, atol=1e-9)


def test_largest_component_kept():
    occ, origin = _sphere_occ(0.12, np.zeros(3), margin=12)
    c = _grid(occ.shape, origin)
    small = np.linalg.norm(c - np.array([0.0, 0.0, 0.19]), axis=1) <= 0.04
    occ = occ | small.reshape(occ.shape)
    v, f = mesh_from_occupancy(occ, origin, VS, target_vertices=2000)
    assert is_closed_manifold(f, v)
    assert v[:, 2].max() < 0.125


def test_bad_occupancy_raises():
    with pytest.raises(HullcapError, match="empty"):
        mesh_from_occupancy(np.zeros((5, 5, 5), bool), np.zeros(3), VS)
    with pytest.raises(HullcapError, match="3D"):
        mesh_from_occupancy(np.ones((5, 5), bool), np.zeros(3), VS)


# ---- manifold checks and repair on small hand-made meshes -----------------------------------

def _octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def test_manifold_report_detects_each_defect():
    v, f = _octahedron()
    assert is_closed_manifold(f, v) and mesh_volume(v, f) > 0
    assert not is_closed_manifold(f[:, ::-1], v)                       # inward
    assert manifold_report(f[:-1], v)["boundary_edges"] == 3           # hole
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert manifold_report(flipped, v)["misoriented_edges"] == 3
    assert manifold_report(np.vstack([f, f[:1]]), v)["duplicate_faces"] == 2
    deg = np.vstack([f, [[0, 0, 1]]])
    assert manifold_report(deg, v)["index_degenerate"] == 1
    # two octahedra sharing vertex 0 (the second mirrored through it): a pinch, two components
    v2 = np.vstack([v, 2 * v[0] - v[1:]])
    g2 = np.where(f == 0, 0, f + 5)
    both = np.vstack([f, g2[:, ::-1]])
    rep = manifold_report(both, v2)
    assert rep["pinched_vertices"] == 1 and rep["components"] == 2
    assert not is_closed_manifold(both, v2)


def test_repair_fixes_holes_flips_and_pinches():
    v, f = _octahedron()
    flipped = f[:-1].copy()
    flipped[0] = flipped[0, ::-1]
    rv, rf = repair_mesh(v, flipped[:, ::-1])
    assert is_closed_manifold(rf, rv)
    assert abs(mesh_volume(rv, rf) - mesh_volume(v, f)) < 1e-12
    # pinch: keep the larger of two octahedra joined at a vertex
    v2 = np.vstack([v, 2 * v[0] - 0.5 * v[1:] - 0.5 * v[0]])
    g2 = np.where(f == 0, 0, f + 5)
    rv, rf = repair_mesh(v2, np.vstack([f, g2[:, ::-1]]))
    assert is_closed_manifold(rf, rv) and len(rf) == 8
    assert abs(mesh_volume(rv, rf) - mesh_volume(v, f)) < 1e-12


def test_repair_of_decimated_marching_cubes_is_manifold():
    occ, origin = _torus_occ(0.1, 0.03, np.zeros(3))
    v, f = mesh_from_occupancy(occ, origin, VS, target_vertices=None)
    dv, df = decimate(v, f, 300)  # aggressive: collapses are likely to leave defects
    rv, rf = repair_mesh(dv, df)
    assert is_closed_manifold(rf, rv)
    assert 240 <= len(rv) <= 360


# ---- smoothing ------------------------------------------------------------------------------

def test_taubin_removes_noise_and_keeps_volume():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    rng = np.random.default_rng(3)
    noisy = m.vertices + rng.normal(0, 0.004, m.vertices.shape)
    vol0 = mesh_volume(m.vertices, m.faces)
    sm = taubin_smooth(noisy, m.faces, iterations=10)
    r0 = np.linalg.norm(noisy, axis=1).std()
    r1 = np.linalg.norm(sm, axis=1).std()
    assert r1 < 0.45 * r0  # measured 0.38
    assert abs(mesh_volume(sm, m.faces) / vol0 - 1) < 0.01
    # the plain Laplacian flow (mu = 0) shrinks visibly: Taubin's point
    lap = taubin_smooth(noisy, m.faces, iterations=10, mu=0.0)
    assert mesh_volume(lap, m.faces) / vol0 < 0.97


# ---- voxelization of a surface --------------------------------------------------------------

def test_voxelize_mesh_solid_and_hole_tolerant():
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    v = m.vertices + np.array([0.5, 0.5, 1.0])
    occ, origin = voxelize_mesh(v, m.faces, 0.005)
    vol = occ.sum() * 0.005**3
    true = mesh_volume(v, m.faces)
    assert abs(vol / true - 1) < 0.03
    # punch a hole of about 2 cm: the closing seals it and the interior stays filled
    c = v[m.faces].mean(axis=1)
    keep = np.linalg.norm(c - (v.mean(0) + [0.1, 0, 0]), axis=1) > 0.012
    assert (~keep).sum() > 5
    occ2, _ = voxelize_mesh(v, m.faces[keep], 0.005, origin=origin, shape=occ.shape)
    assert abs(occ2.sum() / occ.sum() - 1) < 0.01


# ---- IO -------------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_save_load_roundtrip_exact(tmp_path, sphere, suffix):
    _, _, v, f, _ = sphere
    p = tmp_path / f"tmpl{suffix}"
    save_mesh(p, v, f)
    v2, f2 = load_mesh(p)
    assert np.array_equal(v2, v) and np.array_equal(f2, f)
    assert [q.name for q in tmp_path.iterdir()] == [p.name]  # no temp files left


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(HullcapError, match="missing.ply"):
        load_mesh(tmp_path / "missing.ply")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing here\n")
    with pytest.raises(HullcapError, match="empty.obj"):
        load_mesh(empty)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\n\x00\x01")
    with pytest.raises(HullcapError, match="junk.ply"):
        load_mesh(junk)
    with pytest.raises(HullcapError, match="stl"):
        load_mesh(tmp_path / "x.stl")
    with pytest.raises(HullcapError, match="out.ply"):
        save_mesh(tmp_path / "out.ply", np.zeros((0, 3)), np.zeros((0, 3), int))


def test_vertex_areas_sum_to_surface_area(sphere):
    _, R, v, f, _ = sphere
    a = vertex_areas(v, f)
    assert a.shape == (len(v),) and np.all(a > 0)
    assert abs(a.sum() / (4 * np.pi * R**2) - 1) < 0.02
