"""LBS + silhouette-constrained Laplacian deformation (eqs. 10, 11) and the reference surface (eq. 12).

The take test: a 15-frame synthetic walk (CMU 07_01, 8 cameras). The template is the frame-0
ground-truth mesh remeshed through a 6 mm voxelization (about 12 k vertices), segmented with
the frame-0 joints; the "tracked" pose of a frame is the skeleton fitted to that frame's true
joints (what a perfect joint tracker gives: limb twist is not observable from joints, so the
skinned surface is off by 5–15 mm). Measured on the frames tested here (α = 0.01, 8 iterations):
mismatch 0.10–0.15 → about 0.02, surface error 6–10 mm → about 3 mm, flat over the frames.
"""

from __future__ import annotations

import numpy as np
import pytest

from hullcap.cameras import Camera
from hullcap.errors import HullcapError
from hullcap.render import render_silhouettes
from hullcap.rigid import kabsch
from hullcap.surface import (
    ContourField,
    SilhouetteDeformer,
    icp_segments,
    pose_template,
    refine_pose,
    rim_correspondences,
    rims_all,
    segment_transforms,
    silhouette_mismatch,
    skeleton_bones,
    skin_weights,
    surface_distance,
    vertex_normals,
)
from hullcap.surface.deform import closest_on_triangles_reference as _closest_on_triangles
from hullcap.surface.deform import pcg_solve
from hullcap.surface.rims import _bilinear_nb, _search_kernel, bilinear_reference, search_reference

FRAMES = (0, 5, 10, 14)


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def walk(tmp_path_factory, shared_data):
    from hullcap.mesh.segment import segment_template
    from hullcap.mesh.surface import mesh_from_occupancy, voxelize_mesh
    from hullcap.skeleton import Skeleton
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    out = tmp_path_factory.mktemp("surface") / "walk"
    synthesize(shared_data / "motion/cmu/07_01.bvh", out, frames=(1, 61), fps=30, rig="ring8")
    take = open_take(out)
    gt = np.load(out / "groundtruth/meshes.npz")
    V = gt["vertices"].astype(np.float64)
    F = gt["faces"].astype(np.int64)
    P = np.load(out / "groundtruth/joints.npz")["positions"]
    occ, origin = voxelize_mesh(V[0], F, 0.006)
    tv, tf = mesh_from_occupancy(occ, origin, 0.006, target_vertices=12000)
    lab = segment_template(tv, tf, P[0])
    sk = Skeleton.from_points(P[0])
    W = skin_weights(tv, tf, lab, skeleton_bones(sk))
    deformer = SilhouetteDeformer(tv, tf)
    rows = {}
    for t in FRAMES:
        T = sk.fk(sk.fit_points(P[t]))[0]
        masks = take.masks(t)
        vs = pose_template(tv, W, T)
        vd, info = deformer.deform(vs, take.cameras, masks)
        rows[t] = dict(T=T, vs=vs, vd=vd, info=info, masks=masks)
    return dict(take=take, cams=take.cameras, V=V, F=F, P=P, tv=tv, tf=tf, lab=lab, W=W,
                deformer=deformer, rows=rows)


def _sphere(radius=0.3, subdivisions=4, center=(0.0, 0.0, 1.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, float) + np.asarray(center), np.asarray(m.faces, np.int64)


def _ring_cameras(n=4, dist=3.0, center=(0.0, 0.0, 1.0), f=600.0, size=400):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        eye = np.asarray(center) + [dist * np.cos(a), dist * np.sin(a), 0.4 * (-1) ** i]
        cams.append(Camera.look_at(f"c{i}", eye, center, f=f, width=size, height=size))
    return cams


# ------------------------------------------------------------------------------ the walk
def test_deformation_matches_silhouettes_on_walk(walk):
    cams, V, F, tf = walk["cams"], walk["V"], walk["F"], walk["tf"]
    before, after, err_b, err_a, rev_a = [], [], [], [], []
    for t, r in walk["rows"].items():
        before.append(silhouette_mismatch(r["vs"], tf, cams, r["masks"])[1])
        after.append(silhouette_mismatch(r["vd"], tf, cams, r["masks"])[1])
        err_b.append(surface_distance(r["vs"], V[t], F).mean())
        err_a.append(surface_distance(r["vd"], V[t], F).mean())
        rev_a.append(surface_distance(V[t], r["vd"], tf).mean())
        assert len(r["info"].constraints) == 8 and min(r["info"].constraints) > 3000
    before, after = np.array(before), np.array(after)
    err_b, err_a, rev_a = map(np.array, (err_b, err_a, rev_a))
    # the paper reports about 7 %; the project's floor is 5 %; measured about 2 %
    assert after.max() < 0.035
    moved = before > 0.06
    assert moved.sum() >= 3 and np.all(after[moved] < before[moved] / 3)
    # surface error (estimated → true surface, and back; the floor is 15 mm): measured 1.6–3.3 mm
    # and 2.2–6.0 mm (the true surface is missed most where the fitted pose twists a limb)
    assert err_a.max() < 5e-3 and rev_a.max() < 8e-3
    assert np.all(err_a[1:] < err_b[1:])
    # it does not grow over the frames
    assert err_a[-1] < np.median(err_a) + 1.5e-3
    assert after[-1] < np.median(after) + 0.01


def test_factorization_reuse_keeps_the_exact_solves_quality(walk):
    """Factorizing every other iteration with warm-started CG between fits the silhouettes and
    the true surface almost as well as a factorization every iteration (the default), on every
    frame: a regression of either solver breaks it."""
    cams, V, F, tf, d = walk["cams"], walk["V"], walk["F"], walk["tf"], walk["deformer"]
    assert d.refactor_every == 1  # the default: the fixture's rows are the exact solves
    fast = SilhouetteDeformer(walk["tv"], tf, refactor_every=2, cg_steps=3)
    for t, r in walk["rows"].items():
        assert r["info"].factorizations == 8 and r["info"].cg_steps == 0
        ve = r["vd"]
        vf, info = fast.deform(r["vs"], cams, r["masks"])
        assert info.factorizations == 4 and info.cg_steps == 12
        m_fast = silhouette_mismatch(vf, tf, cams, r["masks"])[1]
        m_exact = silhouette_mismatch(ve, tf, cams, r["masks"])[1]
        e_fast, e_exact = (surface_distance(x, V[t], F).mean() for x in (vf, ve))
        rev_fast, rev_exact = (surface_distance(V[t], x, tf).mean() for x in (vf, ve))
        # measured: mismatch up to 0.0001 worse, errors within 0.04 mm either way
        assert m_fast < m_exact + 0.0015
        assert e_fast < e_exact + 1.5e-4 and rev_fast < rev_exact + 1.5e-4
        # the meshes agree to 0.2 mm (median) and 5 mm (99th percentile: where a rim vertex
        # was matched in one and not the other)
        gap = np.linalg.norm(vf - ve, axis=1)
        assert np.median(gap) < 1e-3 and np.percentile(gap, 99) < 8e-3


def test_first_iteration_render_is_the_skinned_silhouettes(walk):
    r = walk["rows"][FRAMES[1]]
    cams, tf = walk["cams"], walk["tf"]
    reused = silhouette_mismatch(r["vs"], tf, cams, r["masks"], rendered=r["info"].rendered_input)
    fresh = silhouette_mismatch(r["vs"], tf, cams, r["masks"])
    np.testing.assert_array_equal(reused[0], fresh[0])
    with pytest.raises(HullcapError, match="rendered"):
        silhouette_mismatch(r["vs"], tf, cams, r["masks"], rendered=r["info"].rendered_input[:2])


def test_pcg_solve_reaches_the_solution():
    """CG preconditioned by a nearby matrix's factorization converges to the new system's solution."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    v, f = _sphere(0.3, subdivisions=3)
    d = SilhouetteDeformer(v, f)
    rng = np.random.default_rng(4)
    diag0 = np.full(d.n, d.eps)
    diag0[rng.choice(d.n, 200, replace=False)] += 0.02
    diag1 = diag0.copy()
    diag1[rng.choice(d.n, 40, replace=False)] += 0.01
    rhs = rng.normal(size=(d.n, 3))
    x_true = sla.spsolve((d.LtL + sp.diags(diag1)).tocsc(), rhs)
    lu = d.factorize(diag0)
    x0 = d.solve(lu, rhs)
    err = [np.abs(pcg_solve(d.LtL, diag1, rhs, x0, lambda r: d.solve(lu, r), k) - x_true).max() for k in (1, 4, 12)]
    err0 = np.abs(x0 - x_true).max()
    assert err0 > 1e-3 and err[0] < err0 and err[1] < 1e-3 * err0 and err[2] < 1e-8 * err0
    # with the exact factorization one step is the solution
    lu1 = d.factorize(diag1)
    np.testing.assert_allclose(pcg_solve(d.LtL, diag1, rhs, x0, lambda r: d.solve(lu1, r), 1), x_true,
                               atol=1e-8 * np.abs(x_true).max())


def test_mismatch_falls_over_the_iterations(walk):
    r = walk["rows"][FRAMES[-1]]
    off = r["info"].mean_offset_px
    assert off[0] > 1.0 and off[-1] < 0.6 * off[0]  # mean |offset| px before each solve


def test_reference_surface_beats_the_tracked_pose(walk):
    cams, V, F, tv, tf, lab, W = (walk[k] for k in ("cams", "V", "F", "tv", "tf", "lab", "W"))
    for t in FRAMES[2:]:
        r = walk["rows"][t]
        T, ref = refine_pose(tv, r["vd"], lab, W, T_init=r["T"])
        assert T.shape == (15, 4, 4)
        np.testing.assert_allclose(T[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2), np.broadcast_to(np.eye(3), (15, 3, 3)), atol=1e-12)
        m_lbs = silhouette_mismatch(r["vs"], tf, cams, r["masks"])[1]
        m_ref = silhouette_mismatch(ref, tf, cams, r["masks"])[1]
        e_lbs = surface_distance(r["vs"], V[t], F).mean()
        e_ref = surface_distance(ref, V[t], F).mean()
        # measured (frames 5, 10, 14): mismatch 0.117 → 0.084, 0.079 → 0.068, 0.109 → 0.089,
        # error 8.9 → 7.2, 6.25 → 6.23, 7.9 → 7.6 mm (with the hips' and knees' limits relative
        # to frame 0 the fitted pose was worse, and the gain larger: frame 14 0.153 → 0.096)
        assert m_ref < 0.9 * m_lbs
        assert e_ref < e_lbs


def test_reference_icp_on_the_carved_hull(walk):
    """Kabsch start, then ICP of the labelled template volume onto the labelled visual hull."""
    from hullcap.carve import carve
    from hullcap.labelling import label_voxels
    from hullcap.mesh.surface import voxelize_mesh

    cams, tv, tf, lab, W = (walk[k] for k in ("cams", "tv", "tf", "lab", "W"))
    occ, origin = voxelize_mesh(tv, tf, 0.01)
    centers = origin + (np.argwhere(occ) + 0.5) * 0.01
    rng = np.random.default_rng(0)
    sample = centers[rng.choice(len(centers), len(centers) // 20, replace=False)]
    sample_labels = label_voxels(sample, tv, lab)
    t = FRAMES[-1]
    r = walk["rows"][t]
    hull = carve(cams, r["masks"], voxel_size=0.01)
    target = hull.centers
    target_labels = label_voxels(target, r["vd"], lab)
    T, ref, info = refine_pose(tv, r["vd"], lab, W, T_init=r["T"], sample=sample, sample_labels=sample_labels,
                               target=target, target_labels=target_labels, return_info=True)
    icp = info["icp"]
    ok = np.isfinite(icp["rms_after"])
    assert ok.sum() >= 14
    # ICP lowers the sample-to-hull distance of the segments (hull voxels are 1 cm)
    assert np.nanmean(icp["rms_after"]) <= np.nanmean(icp["rms_before"]) + 1e-9
    assert np.nanmean(icp["rms_after"]) < 0.012
    m_ref = silhouette_mismatch(ref, tf, cams, r["masks"])[1]
    m_lbs = silhouette_mismatch(r["vs"], tf, cams, r["masks"])[1]
    assert m_ref < m_lbs


def test_numba_kernels_match_numpy_reference(walk):
    r = walk["rows"][FRAMES[2]]
    cams, tf = walk["cams"], walk["tf"]
    v = r["vs"]
    fields = [ContourField(m, margin=16) for m in r["masks"]]
    rendered = render_silhouettes(v, tf, cams, closed=True)
    a = rims_all(v, tf, cams, fields, rendered, kernel="numba")
    b = rims_all(v, tf, cams, fields, rendered, kernel="numpy")
    for ra, rb in zip(a, b):
        assert ra.n_rim == rb.n_rim > 200
        np.testing.assert_array_equal(ra.vertex_ids, rb.vertex_ids)
        np.testing.assert_allclose(ra.offset_px, rb.offset_px, atol=1e-9)
        np.testing.assert_allclose(ra.targets, rb.targets, atol=1e-12)
    # the search kernel on random lines, including misses
    rng = np.random.default_rng(1)
    fld = fields[0]
    uv = rng.uniform([fld.x0, fld.y0], [fld.x0 + fld.sdf.shape[1], fld.y0 + fld.sdf.shape[0]], (500, 2))
    ang = rng.uniform(0, 2 * np.pi, 500)
    n2 = np.stack([np.cos(ang), np.sin(ang)], 1)
    found, off = np.empty(500, bool), np.empty(500)
    _search_kernel(uv, n2, fld.sdf, float(fld.x0), float(fld.y0), 7.3, 0.5, 0.3, found, off)
    f_np, o_np = search_reference(uv, n2, fld.sdf, fld.x0, fld.y0, 7.3, 0.5, 0.3)
    np.testing.assert_array_equal(found, f_np)
    assert 20 < found.sum() < 480
    np.testing.assert_allclose(off, o_np, atol=1e-9)
    x = rng.uniform(-2, fld.sdf.shape[1] + 2, 50)
    y = rng.uniform(-2, fld.sdf.shape[0] + 2, 50)
    np.testing.assert_allclose([_bilinear_nb(fld.sdf, xi, yi) for xi, yi in zip(x, y)],
                               bilinear_reference(fld.sdf, x, y), atol=1e-12)


# ------------------------------------------------------------------------------ spheres
def test_rim_correspondences_of_a_sphere():
    v, f = _sphere(0.30)
    cam = _ring_cameras(1)[0]
    big_v, big_f = _sphere(0.33)
    mask = render_silhouettes(big_v, big_f, [cam], closed=True)[0]
    r = rim_correspondences(v, f, cam, mask)
    assert len(r.vertex_ids) > 60 and len(r.vertex_ids) == len(np.unique(r.vertex_ids))
    # the rim lies on the contour generator: normal ⟂ viewing ray
    n = vertex_normals(v, f)[r.vertex_ids]
    view = v[r.vertex_ids] - cam.center
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", n, view)).max() < 0.15
    # offsets: the projected radius difference (both spheres seen from the same distance)
    d = np.linalg.norm(cam.center - [0, 0, 1.0])
    fpx = cam.K[0, 0]

    def proj_radius(rad):
        return fpx * rad / np.sqrt(d**2 - rad**2)

    expect = proj_radius(0.33) - proj_radius(0.30)
    assert abs(np.median(r.offset_px) - expect) < 0.5
    assert np.all(r.offset_px > 0)
    # targets are on the rays through the contour points, nearest to their vertex
    to_t = r.targets - r.center
    cross = np.cross(to_t, r.ray_dirs)
    assert np.abs(cross).max() < 1e-9
    np.testing.assert_allclose(np.einsum("ij,ij->i", v[r.vertex_ids] - r.targets, r.ray_dirs), 0, atol=1e-9)
    np.testing.assert_allclose(cam.project(r.targets), r.uv_contour, atol=1e-6)


def test_numba_matches_numpy_with_lens_distortion():
    v, f = _sphere(0.3)
    cams = [c.copy(dist=np.array([-0.25, 0.08, 0.001, -0.001, 0.0])) for c in _ring_cameras(3)]
    masks = render_silhouettes(*_sphere(0.315), cams, closed=True)
    rendered = render_silhouettes(v, f, cams, closed=True)
    a = rims_all(v, f, cams, masks, rendered, kernel="numba")
    b = rims_all(v, f, cams, masks, rendered, kernel="numpy")
    for ra, rb in zip(a, b):
        assert len(ra.vertex_ids) > 50
        np.testing.assert_array_equal(ra.vertex_ids, rb.vertex_ids)
        np.testing.assert_allclose(ra.offset_px, rb.offset_px, atol=1e-9)
        np.testing.assert_allclose(ra.targets, rb.targets, atol=1e-12)


def test_deform_sphere_to_bigger_silhouettes():
    v, f = _sphere(0.30)
    cams = _ring_cameras(6)
    big_v, big_f = _sphere(0.32)
    masks = render_silhouettes(big_v, big_f, cams, closed=True)
    before = silhouette_mismatch(v, f, cams, masks)
    d = SilhouetteDeformer(v, f, alpha=0.1, iterations=8)
    out, info = d.deform(v, cams, masks)
    after = silhouette_mismatch(out, f, cams, masks)
    assert before[1] > 0.1 and after[1] < 0.3 * before[1]
    assert len(info.constraints) == 8 and info.t_solve > 0 and info.t_render > 0
    # the (smooth, low-frequency) growth is what the Laplacian term lets through
    rad = np.linalg.norm(out - [0, 0, 1.0], axis=1)
    assert abs(np.median(rad) - 0.32) < 0.006
    # no iterations: identity; unused cameras (None masks) are skipped
    same, _ = d.deform(v, cams, masks, iterations=0)
    np.testing.assert_array_equal(same, v)
    part, info2 = d.deform(v, cams, [masks[0]] + [None] * 5, iterations=2)
    assert info2.constraints[0] < info.constraints[0]


def test_contour_field_is_a_half_pixel_signed_distance():
    m = np.zeros((40, 60), bool)
    m[:, :30] = True  # inside: columns 0..29; the contour is at u = 29.5
    fld = ContourField(m, margin=8)
    u = np.array([25.0, 29.0, 29.5, 30.0, 33.25])
    np.testing.assert_allclose(fld.sample(np.stack([u, np.full(5, 20.0)], 1)), u - 29.5, atol=1e-6)
    empty = ContourField(np.zeros((10, 10), bool))
    assert empty.empty and empty.sample(np.zeros((3, 2))).min() > 1e5
    with pytest.raises(HullcapError):
        ContourField(np.zeros(10, bool))


def test_silhouette_mismatch_definition():
    v, f = _sphere(0.3)
    cams = _ring_cameras(3)
    masks = [m.copy() for m in render_silhouettes(v, f, cams)]
    per, mean = silhouette_mismatch(v, f, cams, masks)
    np.testing.assert_array_equal(per, 0.0)
    area = masks[1].sum()
    masks[1][:5, :10] = True  # 50 extra pixels (the sphere is far from the corner)
    masks[2] = None
    per, mean = silhouette_mismatch(v, f, cams, masks)
    assert per[1] == pytest.approx(50 / (area + 50))
    assert np.isnan(per[2]) and mean == pytest.approx(per[1] / 2)
    with pytest.raises(HullcapError, match="c0"):
        silhouette_mismatch(v, f, cams, [np.zeros((3, 3), bool), None, None])


def test_surface_distance_is_exact():
    v, f = _sphere(0.3, subdivisions=2)
    rng = np.random.default_rng(0)
    p = rng.normal([0, 0, 1.0], 0.3, (200, 3))
    d = surface_distance(p, v, f)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    brute = np.array([np.linalg.norm(_closest_on_triangles(np.repeat(q[None], len(f), 0), a, b, c) - q, axis=1).min()
                      for q in p])
    np.testing.assert_allclose(d, brute, atol=1e-12)
    np.testing.assert_allclose(d, surface_distance(p, v, f, kernel="numpy"), rtol=0, atol=1e-15)


def test_surface_distance_kernel_matches_numpy_reference(walk):
    """The numba kernel against the numpy reference, both ways between the template and the truth."""
    r = walk["rows"][FRAMES[1]]
    t, V, F, tf = FRAMES[1], walk["V"], walk["F"], walk["tf"]
    for p, v, f in ((r["vd"], V[t], F), (V[t], r["vd"], tf)):
        a = surface_distance(p, v, f)
        b = surface_distance(p, v, f, kernel="numpy")
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
        assert 1e-3 < a.mean() < 1e-2
    with pytest.raises(HullcapError, match="kernel"):
        surface_distance(p, v, f, kernel="gpu")


def test_deformer_input_errors():
    v, f = _sphere(0.3, subdivisions=2)
    cams = _ring_cameras(2)
    with pytest.raises(HullcapError, match="alpha"):
        SilhouetteDeformer(v, f, alpha=0)
    with pytest.raises(HullcapError, match="kernel"):
        SilhouetteDeformer(v, f, kernel="cuda")
    with pytest.raises(HullcapError, match="refactor_every"):
        SilhouetteDeformer(v, f, refactor_every=0)
    d = SilhouetteDeformer(v, f)
    with pytest.raises(HullcapError, match="vertices"):
        d.deform(v[:-1], cams, [None, None])
    with pytest.raises(HullcapError, match="masks"):
        d.deform(v, cams, [None])
    with pytest.raises(HullcapError, match="c1"):
        d.deform(v, cams, [None, np.zeros((5, 5), bool)])


# ------------------------------------------------------------------------------ eq. 12
def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_kabsch_recovers_rigid_motions():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(50, 3))
    R = _random_rotation(rng)
    t = rng.normal(size=3)
    T = kabsch(A, A @ R.T + t)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t, atol=1e-12)
    # a mirrored target still gives a proper rotation
    Tm = kabsch(A, A * [-1, 1, 1])
    assert np.linalg.det(Tm[:3, :3]) == pytest.approx(1.0)
    # weights: outliers with zero weight do not matter
    B = A @ R.T + t
    B[:5] += 1.0
    w = np.ones(50)
    w[:5] = 0
    np.testing.assert_allclose(kabsch(A, B, w)[:3, :3], R, atol=1e-12)
    with pytest.raises(HullcapError):
        kabsch(A, B[:10])
    with pytest.raises(HullcapError):
        kabsch(A, B, np.zeros(50))


def test_segment_transforms_and_icp_recover_per_segment_motions():
    rng = np.random.default_rng(4)
    S = 4
    # four blobs, one per segment, with known rigid motions
    centres = np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]], float)
    lab = np.repeat(np.arange(S), 300)
    rest = centres[lab] + rng.normal(0, 0.08, (len(lab), 3)) * [1.0, 0.6, 0.3]
    Ts = []
    posed = np.empty_like(rest)
    for s in range(S):
        T = np.eye(4)
        T[:3, :3] = _random_rotation(rng) if s else np.eye(3)
        T[:3, 3] = rng.normal(0, 0.2, 3)
        Ts.append(T)
        posed[lab == s] = rest[lab == s] @ T[:3, :3].T + T[:3, 3]
    Ts = np.array(Ts)
    est = segment_transforms(rest, posed, lab, n_segments=S)
    np.testing.assert_allclose(est, Ts, atol=1e-10)
    # ICP: a sample of asymmetric solids (1 cm voxel centres) against all voxels of the moved
    # solids, from a start off by a few degrees and a centimetre
    def l_block(pts):  # an L-shaped block 20 x 10 x 6 cm, no symmetry
        return pts[(pts[:, 0] < 0.08) | (pts[:, 2] < 0.03)]

    g = np.stack(np.meshgrid(np.arange(20), np.arange(10), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
    g = l_block((g + 0.5) * 0.01)
    solid = np.concatenate([g + centres[s] for s in range(S)])
    slab = np.repeat(np.arange(S), len(g))
    # the target: dense random points of the moved solids (a lattice would trap ICP on lattice shifts)
    dense = l_block(rng.uniform(0, 1, (40000, 3)) * [0.2, 0.1, 0.06])
    target = np.concatenate([(dense + centres[s]) @ Ts[s, :3, :3].T + Ts[s, :3, 3] for s in range(S)])
    tlab = np.repeat(np.arange(S), len(dense))
    pick = rng.random(len(solid)) < 0.3
    start = Ts.copy()
    for s in range(S):
        d = np.eye(4)
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
        K = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
        th = np.deg2rad(6.0)
        d[:3, :3] = np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
        c = solid[slab == s].mean(axis=0)  # about the block's own centre
        d[:3, 3] = c - d[:3, :3] @ c + rng.normal(0, 0.008, 3)
        start[s] = start[s] @ d
    out, info = icp_segments(start, solid[pick], slab[pick], target, tlab, iterations=40,
                             max_distance=0.05, trim=1.0, return_info=True)
    e, e0 = [], []
    for s in range(S):
        truth = solid[slab == s] @ Ts[s, :3, :3].T + Ts[s, :3, 3]
        for T, acc in ((out[s], e), (start[s], e0)):
            acc.append(np.linalg.norm(solid[slab == s] @ T[:3, :3].T + T[:3, 3] - truth, axis=1).mean())
    # volumetric point-to-point ICP only sees the block's boundary (interior points match
    # anything): from 9–21 mm it gets to about 6 mm (measured), the residual to 1.8 mm
    assert np.mean(e) < 0.7 * np.mean(e0) and max(e) < 8e-3
    assert np.all(info["rms_after"] < 2.5e-3)
    assert np.all(info["rms_after"] < info["rms_before"])


def test_refine_pose_argument_checks():
    rng = np.random.default_rng(5)
    v = rng.normal(size=(30, 3))
    lab = np.repeat(np.arange(3), 10)
    W = np.eye(3)[lab]
    T, ref = refine_pose(v, v + [0.1, 0, 0], lab, W)
    np.testing.assert_allclose(ref, v + [0.1, 0, 0], atol=1e-12)
    with pytest.raises(HullcapError, match="ICP needs"):
        refine_pose(v, v, lab, W, sample=v)
    with pytest.raises(HullcapError, match="labels"):
        segment_transforms(v, v, lab[:-1], n_segments=3)
