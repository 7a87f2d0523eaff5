"""Mesh rasterization (hullcap.render): coverage rule, references, depth, distortion, clipping."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh
from pykdtree.kdtree import KDTree
from scipy import ndimage

from hullcap import render
from hullcap.render import api, raster, reference
from hullcap.cameras import Camera
from hullcap.errors import HullcapError
from hullcap.render import (
    project_vertices,
    render_ids,
    render_ids_many,
    render_ids_reference,
    render_silhouette,
    render_silhouette_reference,
    render_silhouettes,
)


# ----------------------------------------------------------------------------- fixtures
def ring(n=8, size=1000, radius=3.0, f=1100.0, target=(0.0, 0.0, 0.85), dist=None):
    cams = []
    for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        eye = [radius * np.cos(a), radius * np.sin(a), 1.2 + 0.4 * (k % 2)]
        cams.append(Camera.look_at(f"cam{k}", eye, target, f=f, width=size, height=size, dist=dist))
    return cams


def icosphere(subdiv=4, radius=0.5, center=(0.0, 0.0, 0.85)):
    m = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    return np.asarray(m.vertices, float) + center, np.asarray(m.faces, np.int64)


def capsule():
    m = trimesh.creation.capsule(height=1.4, radius=0.15, count=[48, 48])
    return np.asarray(m.vertices, float) + [0.0, 0.0, 0.85], np.asarray(m.faces, np.int64)


def body_mesh():
    try:
        from hullcap.body import load_body
    except ImportError:
        return None
    b = load_body()
    return np.asarray(b.vertices, float), np.asarray(b.faces, np.int64)


MESHES = {"icosphere": lambda: icosphere(4), "capsule": capsule, "body": body_mesh}


@pytest.fixture(scope="module", params=list(MESHES))
def mesh(request):
    m = MESHES[request.param]()
    if m is None:
        pytest.skip("hullcap.body is not available")
    return request.param, m


@pytest.fixture(scope="module")
def cams1000():
    return ring()


def cv2_silhouette(V, F, cam):
    """Per-triangle cv2.fillConvexPoly with 8 subpixel bits (OpenCV fills its boundary generously)."""
    uv = cam.project(V)
    pts = np.round(uv * 256).astype(np.int32)[F]
    m = np.zeros((cam.height, cam.width), np.uint8)
    for tri in pts:
        cv2.fillConvexPoly(m, tri, 1, lineType=cv2.LINE_8, shift=8)
    return m.astype(bool)


def edge_distance(points_uv, V, F, cam, step=0.2):
    """Upper bound (within ``step / 2``) on the distance of each point (N, 2) to the projected mesh edges.

    The edges are sampled every ``step`` px; the distance to the nearest sample is never below the
    true distance to the segments, so ``edge_distance <= 1`` proves "within 1 px of an edge".
    """
    E = np.unique(np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    uv = cam.project(V)
    a, b = uv[E[:, 0]], uv[E[:, 1]]
    n = np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64) + 1
    idx = np.repeat(np.arange(len(E)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    t = (np.arange(n.sum()) - first) / np.maximum(n[idx] - 1, 1)
    samples = a[idx] + t[:, None] * (b - a)[idx]
    d, _ = KDTree(np.ascontiguousarray(samples)).query(np.ascontiguousarray(points_uv, dtype=np.float64), k=1)
    return d


# ----------------------------------------------------------------------------- against OpenCV
def test_silhouettes_match_cv2_fillconvexpoly_up_to_the_boundary(mesh, cams1000):
    name, (V, F) = mesh
    masks = render_silhouettes(V, F, cams1000)
    # the meshes are closed and outward: drawing only the faces turned to the camera changes nothing
    for a, b in zip(masks, render_silhouettes(V, F, cams1000, closed=True)):
        np.testing.assert_array_equal(a, b)
    total_diff = total_area = ours_only = 0
    for cam, ours in zip(cams1000, masks):
        assert ours.shape == (1000, 1000) and ours.dtype == bool
        ref = cv2_silhouette(V, F, cam)
        diff = np.argwhere(ours != ref)[:, ::-1].astype(np.float64)  # (u, v)
        area = int(ref.sum())
        assert area > 20_000, "the mesh should fill a good part of the view"
        if len(diff):
            d = edge_distance(diff, V, F, cam)
            assert d.max() <= 1.0, f"{name}/{cam.name}: a differing pixel is {d.max():.2f} px from every edge"
        total_diff += len(diff)
        total_area += area
        ours_only += int((ours & ~ref).sum())
    # OpenCV also fills the pixels its edges only touch: it is the larger one, on the boundary band.
    # Measured: 0.56 % (icosphere), 1.07 % (capsule), 2.3 % (body) of the area; none ours only.
    frac = total_diff / total_area
    bound = {"icosphere": 0.008, "capsule": 0.014, "body": 0.03}[name]
    assert frac < bound, f"{name}: {total_diff} differing pixels = {frac:.4f} of the silhouette area"
    assert ours_only <= 1e-4 * total_area


def test_silhouettes_of_many_cameras_equal_single_renders():
    V, F = capsule()
    cams = ring(3, size=300, f=330.0) + [Camera.look_at("odd", [0, -3, 1], [0, 0, 0.85], f=300, width=211,
                                                      height=157)]
    many = render_silhouettes(V, F, cams)
    for cam, m in zip(cams, many):
        assert m.shape == (cam.height, cam.width)
        np.testing.assert_array_equal(m, render_silhouette(V, F, cam))
    ids = render_ids_many(V, F, cams)
    for cam, m, (tri, depth) in zip(cams, many, ids):
        np.testing.assert_array_equal(tri >= 0, m)
        t1, d1 = render_ids(V, F, cam)
        np.testing.assert_array_equal(tri, t1)
        np.testing.assert_array_equal(depth, d1)


# ----------------------------------------------------------------------------- numba == numpy
def _reference_cases():
    """(name, vertices, faces, camera, near): plain, distorted, and the clipping paths."""
    V, F = icosphere(3)
    dist = np.array([-0.28, 0.09, 0.0012, -0.0009, -0.01])
    cases = [("ring", V, F, ring(1, size=200, f=220.0)[0], 0.01)]
    cases.append(("distorted", V, F, ring(1, size=200, f=160.0, dist=dist)[0], 0.01))
    # the camera sits inside the sphere
    cases.append(("inside", V, F, Camera.look_at("in", [0.1, 0.0, 0.85], [1.0, 0.2, 0.9], f=120, width=180,
                                                 height=140), 0.01))
    # 5 mm above the sphere with a 20 cm near plane: the cap is cut off, the far side shows through
    cases.append(("sliced", V, F, Camera.look_at("cut", [0.02, 0.0, 0.85 + 0.5 + 0.005], [0.0, 0.0, 0.0],
                                                 up=(0, 1, 0), f=30, width=160, height=120), 0.2))
    # ground plane seen at a slant: triangles cross the near plane (and, with a tiny near, the guard band)
    g = np.linspace(-6, 6, 9)
    gx, gy = np.meshgrid(g, g)
    Vg = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    quads = [(i * 9 + j, i * 9 + j + 1, (i + 1) * 9 + j + 1, (i + 1) * 9 + j) for i in range(8) for j in range(8)]
    Fg = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    cam_g = Camera.look_at("g", [0.3, -0.2, 1.0], [3.0, 2.0, 0.2], f=140, width=200, height=150, dist=dist)
    cases.append(("ground", Vg, Fg, cam_g, 0.01))
    cases.append(("ground-guard", Vg, Fg, cam_g, 1e-4))
    return cases


@pytest.mark.parametrize("case", _reference_cases(), ids=lambda c: c[0])
def test_numba_kernels_equal_numpy_reference(case):
    name, V, F, cam, near = case
    ours = render_silhouette(V, F, cam, near=near)
    ref = render_silhouette_reference(V, F, cam, near=near)
    np.testing.assert_array_equal(ours, ref)
    assert ours.sum() > 200, name
    tri, depth, bary = render_ids(V, F, cam, near=near, barycentric=True)
    rtri, rdepth, rbary = render_ids_reference(V, F, cam, near=near)
    np.testing.assert_array_equal(tri, rtri)
    np.testing.assert_array_equal(depth, rdepth)
    np.testing.assert_allclose(bary, rbary, atol=2e-6)
    np.testing.assert_array_equal(tri >= 0, ours)
    seen = tri >= 0
    np.testing.assert_allclose(bary[seen].sum(axis=1), 1.0, atol=1e-5)
    assert bary[seen].min() > -1e-5 and bary[seen].max() < 1 + 1e-5
    # the seen points lie in front of the near plane, on the ray of their pixel
    pts = np.einsum("nk,nkd->nd", bary[seen].astype(np.float64), V[F[tri[seen]]])
    assert (cam.to_camera(pts)[:, 2] > near * (1 - 1e-6)).all()
    np.testing.assert_allclose(cam.to_camera(pts)[:, 2], depth[seen], rtol=2e-5)
    extras = api._prepare(V, F, [cam], near)["extras"]
    if name in ("sliced", "ground", "ground-guard"):
        assert len(extras[5]) > 0, "clipped triangles are drawn"
    if name == "ground-guard":
        assert np.abs(extras[0]).max() == 2**20 * 256, "the guard band clipped some"
    if name == "sliced":
        # through the hole the camera sees the inside of the far side, well beyond the cap
        assert depth[seen].max() > 0.9


def test_bands_and_thread_counts_do_not_change_the_result(monkeypatch):
    V, F = icosphere(3)
    cam = ring(1, size=240, f=260.0)[0]
    ref = render_silhouette(V, F, cam)
    rtri, rdepth = render_ids(V, F, cam)
    p = api._prepare(V, F, [cam], 0.01)
    eX, eY, ebb, eIZ, _, _, eoff = p["extras"]
    for nb in (2, 3, 7):  # interleaved 8-row bands, as the parallel path uses
        out = np.zeros(cam.width * cam.height, dtype=bool)
        raster.raster_mask_kernel(p["faces"], p["P"], eX, eY, ebb, eoff, p["sizes"], p["offs"], nb, False, out)
        np.testing.assert_array_equal(out.reshape(ref.shape), ref)
        tri = np.full(out.size, -1, np.int32)
        zb = np.full(out.size, np.nan, np.float32)  # read only where a triangle was already drawn
        raster.raster_depth_kernel(p["faces"], p["P"], eX, eY, ebb, eIZ, eoff, p["sizes"], p["offs"], nb, zb, tri)
        np.testing.assert_array_equal(tri.reshape(ref.shape), rtri)
    # force the multi-threaded path for these small jobs
    monkeypatch.setattr(api, "_RASTER_PER_THREAD", 1)
    monkeypatch.setattr(api, "_PROJECT_PER_THREAD", 1)
    monkeypatch.setattr(api, "_FINISH_PER_THREAD", 1)
    np.testing.assert_array_equal(render_silhouette(V, F, cam), ref)
    tri, depth = render_ids(V, F, cam)
    np.testing.assert_array_equal(tri, rtri)
    np.testing.assert_array_equal(depth, rdepth)


# ----------------------------------------------------------------------------- coverage rule
def test_pixel_aligned_tiling_covers_each_pixel_exactly_once():
    """Vertices and diagonals on pixel centres: the top-left rule gives a half-open rectangle, once each."""
    f = 100.0
    cam = Camera("px", np.array([[f, 0, 0], [0, f, 0], [0, 0, 1]]), np.eye(3), np.zeros(3), 64, 48)
    us = np.arange(8, 57, 4.0)  # 8 .. 56 in steps of 4 px: diagonals pass through pixel centres
    vs = np.arange(4, 45, 4.0)
    gu, gv = np.meshgrid(us, vs)
    V = np.stack([gu.ravel() / f, gv.ravel() / f, np.ones(gu.size)], axis=1)
    nu = len(us)
    F = []
    for j in range(len(vs) - 1):
        for i in range(nu - 1):
            a, b, c, d = j * nu + i, j * nu + i + 1, (j + 1) * nu + i + 1, (j + 1) * nu + i
            F += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    F = np.array(F)
    expected = np.zeros((48, 64), bool)
    expected[4:44, 8:56] = True  # left/top edges in, right/bottom out
    np.testing.assert_array_equal(render_silhouette(V, F, cam), expected)
    count = np.zeros((48, 64), int)
    for X, Y, _, _, _ in reference._reference_triangles(V, F, cam):
        jj, ii, _ = reference._reference_coverage(X, Y, 48, 64)
        np.add.at(count, (jj, ii), 1)
    np.testing.assert_array_equal(count, expected.astype(int))


def test_closed_convex_mesh_has_no_pinholes_and_no_double_cover():
    V, F = icosphere(3, radius=0.6)
    cam = Camera.look_at("c", [2.1, -0.7, 1.3], [0, 0, 0.85], f=1300, width=1000, height=1000)
    mask = render_silhouette(V, F, cam)
    # the silhouette of a convex polyhedron is the convex hull of its projected vertices
    uv = cam.project(V)
    hull = cv2.convexHull(np.round(uv * 256).astype(np.int32))
    hull_mask = np.zeros_like(mask, np.uint8)
    cv2.fillConvexPoly(hull_mask, hull, 1, lineType=cv2.LINE_8, shift=8)
    hull_mask = hull_mask.astype(bool)
    diff = mask != hull_mask
    ring_band = hull_mask & ~ndimage.binary_erosion(hull_mask, iterations=2)
    assert not (diff & ~ring_band & ~ndimage.binary_dilation(ring_band, iterations=1)).any()
    interior = ndimage.binary_erosion(hull_mask, iterations=2)
    assert mask[interior].all() and interior.sum() > 300_000
    # OpenCV's fill takes in the pixels the hull's outline touches: about half the perimeter here
    perimeter = cv2.arcLength(hull.astype(np.float32) / 256, True)
    assert diff.sum() < 0.7 * perimeter
    assert (mask & ~hull_mask).sum() <= 5
    # every pixel of the silhouette is covered by exactly one front-facing and one back-facing triangle
    raw = uv[F]
    facing = np.sign((raw[:, 1, 0] - raw[:, 0, 0]) * (raw[:, 2, 1] - raw[:, 0, 1])
                     - (raw[:, 1, 1] - raw[:, 0, 1]) * (raw[:, 2, 0] - raw[:, 0, 0]))
    counts = {1: np.zeros(mask.shape, int), -1: np.zeros(mask.shape, int)}
    for X, Y, _, _, fi in reference._reference_triangles(V, F, cam):
        jj, ii, _ = reference._reference_coverage(X, Y, 1000, 1000)
        np.add.at(counts[int(facing[fi])], (jj, ii), 1)
    np.testing.assert_array_equal(counts[1], mask.astype(int))
    np.testing.assert_array_equal(counts[-1], mask.astype(int))


# ----------------------------------------------------------------------------- depth and ids
def _plane_case():
    cam = Camera.look_at("p", [0.4, -2.5, 1.4], [0.0, 0.0, 0.9], f=500, width=320, height=240)
    n = np.array([0.2, -1.0, 0.35])
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0, 0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    c0 = np.array([0.0, 0.0, 0.9])
    s = 4.0
    V = np.array([c0 + s * (a * e1 + b * e2) for a, b in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    return cam, V, F, n, c0


def test_depth_of_a_plane_is_the_analytic_ray_depth():
    cam, V, F, n, c0 = _plane_case()
    tri, depth, bary = render_ids(V, F, cam, barycentric=True)
    assert (tri >= 0).all(), "the plane fills the view"
    jj, ii = np.mgrid[0:cam.height, 0:cam.width]
    uv = np.stack([ii.ravel(), jj.ravel()], axis=1).astype(float)
    d_cam = np.hstack([cam.pixels_to_normalized(uv), np.ones((len(uv), 1))])  # z = 1 rays
    n_cam, p_cam = cam.R @ n, cam.R @ c0 + cam.t
    z = (n_cam @ p_cam) / (d_cam @ n_cam)
    rel = np.abs(depth.ravel() - z) / z
    # float32 output and the 1/256 px vertex snapping: measured 4.2e-7
    assert rel.max() < 1e-6, f"max relative depth error {rel.max():.2e}"
    # the barycentrics give back the 3D point seen at the pixel centre
    pts = np.einsum("nk,nkd->nd", bary.reshape(-1, 3).astype(np.float64), V[F[tri.ravel()]])
    back = cam.project(pts)
    assert np.abs(back - uv).max() < 2e-3


def test_depth_stays_exact_when_the_plane_is_clipped_by_the_near_plane():
    cam, V, F, n, c0 = _plane_case()
    # the same plane, now huge: its corners lie behind the camera
    V = c0 + (V - c0) * 50.0
    assert (cam.to_camera(V)[:, 2] < 0).any()
    tri, depth, bary = render_ids(V, F, cam, barycentric=True)
    seen = tri >= 0
    assert seen.mean() > 0.3
    jj, ii = np.nonzero(seen)
    uv = np.stack([ii, jj], axis=1).astype(float)
    d_cam = np.hstack([cam.pixels_to_normalized(uv), np.ones((len(uv), 1))])
    n_cam, p_cam = cam.R @ n, cam.R @ c0 + cam.t
    z = (n_cam @ p_cam) / (d_cam @ n_cam)
    assert np.abs(depth[seen] - z).max() / z.min() < 1e-6
    pts = np.einsum("nk,nkd->nd", bary[seen].astype(np.float64), V[F[tri[seen]]])
    assert np.abs(cam.project(pts) - uv).max() < 0.05  # float32 barycentrics of a 400 m plane
    # the pixels it misses are those whose ray leaves the plane behind or beyond its edge
    d_all = np.hstack([cam.pixels_to_normalized(np.stack(np.meshgrid(np.arange(320), np.arange(240)), -1)
                                                .reshape(-1, 2).astype(float)), np.ones((240 * 320, 1))])
    hits = (n_cam @ p_cam) / (d_all @ n_cam) > 0
    assert np.mean(hits.reshape(240, 320) != seen) < 0.01


def test_nearest_of_two_overlapping_triangles_wins_in_either_order():
    cam = Camera("c", np.array([[400.0, 0, 99.5], [0, 400.0, 79.5], [0, 0, 1]]), np.eye(3), np.zeros(3), 200, 160)
    near = np.array([[-0.3, -0.2, 2.0], [0.3, -0.25, 2.1], [0.0, 0.35, 2.05]])
    far = np.array([[-0.4, 0.3, 3.0], [0.1, -0.4, 3.2], [0.45, 0.2, 2.6]])
    for order in ((near, far), (far, near)):
        V = np.vstack(order)
        F = np.array([[0, 1, 2], [3, 4, 5]])
        tri, depth = render_ids(V, F, cam)
        near_id = 0 if order[0] is near else 1
        m_near = render_silhouette(near, np.array([[0, 1, 2]]), cam)
        m_far = render_silhouette(far, np.array([[0, 1, 2]]), cam)
        both = m_near & m_far
        assert both.sum() > 1000 and (m_far & ~m_near).sum() > 500
        assert (tri[both] == near_id).all()
        assert (tri[m_far & ~m_near] == 1 - near_id).all()
        assert (tri[~(m_near | m_far)] == -1).all() and np.isinf(depth[tri < 0]).all()
        assert depth[both].max() < 2.2 and depth[m_far & ~m_near].min() > 2.5


# ----------------------------------------------------------------------------- distortion
def test_distorted_sphere_silhouette_matches_projected_surface_points():
    dist = np.array([-0.32, 0.12, 0.002, -0.0015, -0.02])
    # the sphere sits towards a corner of the view, where the distortion moves its outline by tens of px
    cam = Camera.look_at("d", [0.0, -1.6, 0.85], [0.0, 0.0, 0.85], f=600, width=800, height=600, dist=dist)
    cam_und = cam.copy(dist=np.zeros(5))
    center, radius = np.array([0.5, 0.0, 1.15]), 0.5
    V, F = icosphere(5, radius=radius, center=center)
    mask = render_silhouette(V, F, cam)
    rng = np.random.default_rng(7)
    p = rng.normal(size=(3_000_000, 3))
    p = center + radius * p / np.linalg.norm(p, axis=1, keepdims=True)
    # points binned at half-pixel resolution; a pixel is in if the bin of its centre is
    uv2 = np.round(2.0 * cam.project(p)).astype(int)
    ok = (uv2[:, 0] >= 0) & (uv2[:, 0] < 1600) & (uv2[:, 1] >= 0) & (uv2[:, 1] < 1200)
    fine = np.zeros((1200, 1600), bool)
    fine[uv2[ok, 1], uv2[ok, 0]] = True
    pts_mask = ndimage.binary_fill_holes(fine)[::2, ::2]

    def iou(a, b):
        return (a & b).sum() / (a | b).sum()

    assert pts_mask.sum() > 100_000
    assert iou(mask, pts_mask) > 0.993  # measured 0.9963
    # the check can tell: ignoring the distortion does far worse
    assert iou(render_silhouette(V, F, cam_und), pts_mask) < 0.9  # measured 0.80


def test_project_vertices_is_the_camera_model_inside_the_fold_radius():
    dist = np.array([-0.45, 0.05, 0.001, 0.002, 0.0])
    cam = Camera.look_at("d", [0.0, -3.0, 1.0], [0.0, 0.0, 1.0], f=600, width=640, height=480, dist=dist)
    rf = render.distortion_fold_radius(dist)
    assert 0.8 < rf < 2.0
    rng = np.random.default_rng(1)
    X = rng.uniform([-1.5, -1.0, -0.5], [1.5, 1.0, 2.5], size=(2000, 3))
    uv, z = project_vertices(X, cam)
    uv_cam, z_cam = cam.project_with_depth(X)
    xy = cam.to_camera(X)
    r = np.hypot(xy[:, 0], xy[:, 1]) / xy[:, 2]
    inside = r < rf
    assert inside.mean() > 0.9
    np.testing.assert_allclose(uv[inside], uv_cam[inside], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(z, z_cam)
    # beyond the fold radius the raw polynomial folds back towards the centre; ours keeps going out
    ray = np.stack([np.linspace(0.01, 6.0, 600), np.zeros(600), np.ones(600)], axis=1)
    Xr = (ray - cam.t) @ cam.R
    ur = project_vertices(Xr, cam)[0][:, 0]
    assert np.all(np.diff(ur) > 0)
    assert np.any(np.diff(cam.project(Xr)[:, 0]) < 0)


# ----------------------------------------------------------------------------- inputs
def test_bad_inputs_raise_hullcap_errors():
    V, F = icosphere(1)
    cam = ring(1, size=64, f=70.0)[0]
    with pytest.raises(HullcapError, match="vertices"):
        render_silhouette(V[:, :2], F, cam)
    with pytest.raises(HullcapError, match="non-finite"):
        render_silhouette(np.where(np.arange(len(V))[:, None] == 3, np.nan, V), F, cam)
    with pytest.raises(HullcapError, match="face indices"):
        render_silhouette(V, F + 1000, cam)
    with pytest.raises(HullcapError, match="integer"):
        render_silhouette(V, F.astype(float), cam)
    with pytest.raises(HullcapError, match="near"):
        render_ids(V, F, cam, near=0.0)
    with pytest.raises(HullcapError, match="Camera"):
        render_silhouettes(V, F, [cam, "cam1"])
    assert render_silhouettes(V, F, []) == []
    empty = render_silhouette(V, np.zeros((0, 3), int), cam)
    assert empty.shape == (64, 64) and not empty.any()
    tri, depth = render_ids(V, np.zeros((0, 3), int), cam)
    assert (tri == -1).all() and np.isinf(depth).all()
