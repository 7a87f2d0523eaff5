"""Visual hull carving: the hierarchical carve against the dense reference, quality on known
geometry and on the real INRIA dancer, and each rule (misses, unseen cameras, blobs)."""

from __future__ import annotations

import glob

import numpy as np
import pytest

from hullcap.cameras import Camera
from hullcap.carve import (Hull, bounding_box_from_cameras, carve, carve_reference, remove_small_components,
                           render_hull_masks, silhouette_coverage)
from hullcap.errors import HullcapError, TakeError
from hullcap.volume import VoxelGrid, grid_covering


# =========================================================================== analytic scenes

class Scene:
    """A union of ellipsoids and axis-aligned boxes with exact inside tests and ray casts."""

    def __init__(self):
        self.ell = []  # (centre (3,), M (3, 3)) with inside iff |M (X - c)| <= 1
        self.boxes = []  # (lo (3,), hi (3,))

    def ellipsoid(self, centre, radii, axes=None):
        Q = np.eye(3) if axes is None else np.asarray(axes, float)
        self.ell.append((np.asarray(centre, float), np.diag(1.0 / np.asarray(radii, float)) @ Q.T))
        return self

    def limb(self, p, q, radius):
        p, q = np.asarray(p, float), np.asarray(q, float)
        a = (q - p) / np.linalg.norm(q - p)
        b = np.cross(a, [0.0, 0.0, 1.0] if abs(a[2]) < 0.9 else [1.0, 0.0, 0.0])
        b /= np.linalg.norm(b)
        return self.ellipsoid((p + q) / 2, [np.linalg.norm(q - p) / 2 + radius * 0.5, radius, radius],
                              np.stack([a, b, np.cross(a, b)], 1))

    def box(self, lo, hi):
        self.boxes.append((np.asarray(lo, float), np.asarray(hi, float)))
        return self

    def inside(self, X):
        X = np.atleast_2d(X)
        out = np.zeros(len(X), bool)
        for c, M in self.ell:
            rho = 1.0 / np.linalg.svd(M, compute_uv=False).min()
            near = np.flatnonzero(np.all(np.abs(X - c) <= rho, axis=1))
            d = X[near] - c
            q = d[:, :1] * M[:, 0] + d[:, 1:2] * M[:, 1] + d[:, 2:] * M[:, 2]
            out[near[(q * q).sum(1) <= 1.0]] = True
        for lo, hi in self.boxes:
            out |= np.all((X >= lo) & (X <= hi), axis=1)
        return out

    def render(self, cam: Camera) -> np.ndarray:
        """Mask: pixel centres whose (undistorted) ray meets the scene in front of the camera."""
        jj, ii = np.mgrid[0:cam.height, 0:cam.width]
        o, d = cam.rays(np.stack([ii.ravel(), jj.ravel()], 1).astype(float))
        o = o[0]
        hit = np.zeros(len(d), bool)
        for c, M in self.ell:
            # only rays within the cone of the bounding sphere can hit
            rho = 1.0 / np.linalg.svd(M, compute_uv=False).min()
            to = c - o
            dist = np.linalg.norm(to)
            cand = np.flatnonzero(d @ (to / dist) >= np.sqrt(max(0.0, 1 - (rho / dist) ** 2)) - 1e-9)
            oo = (o - c) @ M.T
            dd = d[cand] @ M.T
            a = (dd * dd).sum(1)
            b = 2 * dd @ oo
            cc = oo @ oo - 1
            disc = b * b - 4 * a * cc
            ok = disc >= 0
            far = (-b + np.sqrt(np.where(ok, disc, 0))) / (2 * a)
            hit[cand[ok & (far > 0)]] = True
        for lo, hi in self.boxes:
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (lo - o) / d
                t2 = (hi - o) / d
            tn = np.nanmax(np.minimum(t1, t2), axis=1)
            tf = np.nanmin(np.maximum(t1, t2), axis=1)
            hit |= (tn <= tf) & (tf > 0)
        return hit.reshape(cam.height, cam.width)


def human_scene(x0=0.0, y0=0.0) -> Scene:
    """A 1.75 m figure from ellipsoids, arms half raised."""
    o = np.array([x0, y0, 0.0])
    s = Scene()
    s.ellipsoid(o + [0, 0, 1.62], [0.09, 0.10, 0.12])  # head
    s.ellipsoid(o + [0, 0, 1.25], [0.17, 0.11, 0.27])  # chest
    s.ellipsoid(o + [0, 0, 0.95], [0.16, 0.11, 0.13])  # pelvis
    for side in (-1, 1):
        sh = o + [0.19 * side, 0, 1.43]
        el = o + [0.42 * side, 0.05, 1.25]
        s.limb(sh, el, 0.05)
        s.limb(el, o + [0.60 * side, 0.12, 1.10], 0.04)
        hip = o + [0.09 * side, 0, 0.9]
        kn = o + [0.11 * side, 0.03, 0.5]
        s.limb(hip, kn, 0.075)
        s.limb(kn, o + [0.12 * side, 0.0, 0.08], 0.055)
        s.ellipsoid(o + [0.12 * side, 0.07, 0.04], [0.05, 0.12, 0.04])  # foot
    return s


def ring(n=8, *, radius=3.5, size=(320, 240), f=300.0, target=(0, 0, 0.9), distorted=(1, 4, 6)):
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        eye = [radius * np.cos(a), radius * np.sin(a), 1.0 if i % 2 else 2.3]
        dist = None
        if i in distorted:
            dist = np.array([-0.22, 0.06, 8e-4, -5e-4, 0.01]) * (1 + 0.3 * (i % 3))
        cams.append(Camera.look_at(f"cam{i:02d}", eye, target, f=f, width=size[0], height=size[1], dist=dist))
    return cams


@pytest.fixture(scope="module")
def human():
    scene = human_scene()
    cams = ring()
    return scene, cams, [scene.render(c) for c in cams]


def close_ups():
    """Two cameras close to the figure that see only its upper half."""
    return [Camera.look_at(f"up{i}", [2.0 * np.cos(a), 2.0 * np.sin(a), 1.5], [0, 0, 1.45], f=500,
                           width=320, height=240) for i, a in enumerate((0.9, 2.6))]


@pytest.fixture(scope="module")
def human_close(human):
    scene, cams, masks = human
    close = close_ups()
    return scene, cams + close, masks + [scene.render(c) for c in close]


BOX = np.array([[-0.8, -0.5, -0.05], [0.8, 0.5, 1.85]])


def _same(a: Hull, b: Hull):
    assert a.grid == b.grid
    assert a.ijk.shape == b.ijk.shape and np.array_equal(a.ijk, b.ijk), (
        f"{len(a.ijk)} vs {len(b.ijk)} voxels; "
        f"{len(set(map(tuple, a.ijk)) ^ set(map(tuple, b.ijk)))} differ")


# =========================================================================== grid

def test_voxel_grid_conventions():
    g = VoxelGrid([0.1, -0.2, 0.0], 0.05, [4, 5, 6])
    ijk = np.array([[0, 0, 0], [3, 4, 5]])
    np.testing.assert_allclose(g.centers(ijk), [[0.125, -0.175, 0.025], [0.275, 0.025, 0.275]])
    np.testing.assert_array_equal(g.index(g.centers(ijk)), ijk)
    np.testing.assert_allclose(g.bounds, [[0.1, -0.2, 0.0], [0.3, 0.05, 0.3]])
    assert g.all_centers().shape == (4, 5, 6, 3)
    np.testing.assert_allclose(g.all_centers()[3, 4, 5], g.centers(ijk)[1])
    c = grid_covering([[0.013, -0.021, 0.0], [0.5, 0.25, 1.0]], 0.02)
    np.testing.assert_allclose(c.origin / 0.02, np.round(c.origin / 0.02), atol=1e-9)  # on the lattice
    assert np.all(c.bounds[0] <= [0.013, -0.021, 0.0]) and np.all(c.bounds[1] >= [0.5, 0.25, 1.0])
    assert np.all(c.bounds[1] - c.bounds[0] < np.array([0.487, 0.271, 1.0]) + 0.041)
    with pytest.raises(HullcapError):
        VoxelGrid([0, 0, 0], 0.0, [1, 1, 1])
    with pytest.raises(HullcapError):
        grid_covering([[0, 0, 0], [-1, 1, 1]], 0.01)


# =========================================================================== exactness

@pytest.mark.parametrize("max_misses,unseen,vs,levels", [
    (0, "keep", 0.02, None), (1, "keep", 0.025, None), (1, "carve", 0.02, 3), (2, "carve", 0.025, 5),
    (3, "carve", 0.03, 2),
])
def test_hierarchical_equals_dense_on_synthetic_scene(human_close, max_misses, unseen, vs, levels):
    # ring cameras (three distorted) and two close-ups that see only the upper body, so that the
    # unseen policy matters; a box wider than the figure
    scene, cams, masks = human_close
    box = np.array([[-1.2, -1.0, -0.2], [1.2, 1.0, 2.1]])
    h = carve(cams, masks, voxel_size=vs, bbox=box, max_misses=max_misses, unseen=unseen, levels=levels)
    d = carve_reference(cams, masks, voxel_size=vs, bbox=box, max_misses=max_misses, unseen=unseen)
    _same(h, d)
    assert h.n_voxels > 1000
    # the coarse levels did the work: far fewer single-voxel tests than voxels in the grid
    assert h.info["levels"][-1]["cells"] < 0.2 * h.grid.n_voxels


def test_hierarchical_equals_dense_on_noisy_masks_strong_distortion():
    """Speckled masks (footprints rarely uniform), barrel distortion that folds back inside the
    image for far-off-axis points, tilted cameras, an odd-sized grid, no blob removal."""
    rng = np.random.default_rng(7)
    scene = human_scene(0.1, -0.05).box([0.3, 0.2, 0.0], [0.5, 0.45, 0.6])
    cams = []
    for i in range(6):
        a = 2 * np.pi * i / 6 + rng.uniform(-0.2, 0.2)
        eye = [3.0 * np.cos(a), 3.0 * np.sin(a), rng.uniform(0.5, 2.8)]
        dist = np.array([rng.uniform(-0.45, -0.25), rng.uniform(0.0, 0.1), rng.normal(0, 2e-3),
                         rng.normal(0, 2e-3), rng.uniform(-0.02, 0.02)]) if i % 2 == 0 else None
        cams.append(Camera.look_at(f"c{i}", eye, rng.normal([0, 0, 0.9], 0.2), up=rng.normal([0, 0, 1], 0.15),
                                   f=rng.uniform(180, 260), width=200 + 13 * i, height=150 + 7 * i, dist=dist))
    masks = []
    for c in cams:
        m = scene.render(c)
        flip = rng.random(m.shape) < 0.01
        masks.append(m ^ flip)
    box = np.array([[-1.37, -1.11, -0.23], [1.29, 1.03, 2.11]])
    for max_misses, unseen in ((0, "keep"), (1, "carve"), (1, "keep")):
        kw = dict(voxel_size=0.027, bbox=box, max_misses=max_misses, unseen=unseen, min_views=3,
                  min_component_fraction=0.0)
        _same(carve(cams, masks, **kw), carve_reference(cams, masks, **kw))


@pytest.mark.parametrize("tol", [1.0, 1.5, 2.3])
def test_tolerance_dilates_the_crop_as_the_image(tol):
    """The pack dilates each silhouette's box, not the image (the carve's tolerance): the same
    boxes, crops and tables as packing the dilated images, for silhouettes cut by the image
    border, specks, an empty mask and a one-pixel one; and the carve equals the dense reference's,
    which dilates whole images."""
    from hullcap.carve.masks import MaskPack, dilate_masks

    rng = np.random.default_rng(11)
    masks = []
    for k, (h, w) in enumerate([(120, 160), (97, 133), (64, 64), (80, 90), (50, 70)]):
        m = np.zeros((h, w), bool)
        if k == 0:  # a blob cut by the left and top borders, specks in one corner
            m[:40, :30] = True
            m[100:, 140:] = rng.random((h - 100, w - 140)) < 0.1
        elif k == 1:  # an ellipse cut by the right border
            yy, xx = np.mgrid[0:h, 0:w]
            m = ((yy - 50) / 30.0) ** 2 + ((xx - 125) / 20.0) ** 2 <= 1.0
        elif k == 3:
            m[45, 60] = True
        elif k == 4:  # reaches every border
            m[:, 35] = True
            m[25, :] = True
        masks.append(m)
    got, ref = MaskPack(masks, tol), MaskPack(dilate_masks(masks, tol))
    for name in ("box", "crop_off", "sat_off", "crop", "sat"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    np.testing.assert_array_equal(MaskPack(masks, 0.0).box, MaskPack(masks).box)

    scene = human_scene(0.05, 0.1)
    cams = [Camera.look_at(f"c{i}", [2.6 * np.cos(a), 2.6 * np.sin(a), 1.4], [0, 0, 0.9], f=150, width=160,
                           height=120) for i, a in enumerate(np.linspace(0, 2 * np.pi, 5, endpoint=False))]
    sil = [scene.render(c) ^ (rng.random((120, 160)) < 0.003) for c in cams]
    kw = dict(voxel_size=0.03, bbox=np.array([[-0.6, -0.6, -0.1], [0.6, 0.6, 1.9]]), tolerance_px=tol,
              min_component_fraction=0.0)
    _same(carve(cams, sil, **kw), carve_reference(cams, sil, **kw))


def test_more_than_64_cameras_and_empty_masks():
    """Camera bitsets span several words; empty silhouettes carve everything away."""
    scene = human_scene()
    cams = [Camera.look_at(f"c{i}", [3 * np.cos(a), 3 * np.sin(a), 1.0 + (i % 3) * 0.6], [0, 0, 0.9], f=26,
                           width=40, height=30) for i, a in enumerate(np.linspace(0, 2 * np.pi, 70, endpoint=False))]
    masks = [scene.render(c) for c in cams]
    kw = dict(voxel_size=0.05, bbox=BOX, max_misses=3)
    h = carve(cams, masks, **kw)
    _same(h, carve_reference(cams, masks, **kw))
    assert h.n_voxels > 200
    empty = carve(cams, [np.zeros_like(m) for m in masks], **kw)
    assert empty.n_voxels == 0 and empty.dense().shape == tuple(empty.grid.shape)


def _dancer(shared_data):
    import cv2

    root = shared_data / "real" / "inria-dancer"
    try:
        from hullcap.calibration import read_projection_folder

        cams = read_projection_folder(root / "calibration")
    except ImportError:  # pragma: no cover - calibration module not there yet
        cams = _dancer_cameras_rq(root)
    masks = []
    for cam in cams:
        files = sorted(glob.glob(str(root / f"silh_{cam.name}_*.pbm")))
        assert files, f"no silhouette for {cam.name}"
        masks.append(cv2.imread(files[0], cv2.IMREAD_GRAYSCALE) > 127)
    return cams, masks


def _dancer_cameras_rq(root):  # pragma: no cover
    import re

    import cv2
    from scipy.linalg import rq

    cams = []
    for i in range(8):
        txt = (root / "calibration" / f"cam{i:02d}.xml").read_text()
        P = np.array(re.search(r"<camera>(.*)</camera>", txt, re.S).group(1).split(), float).reshape(3, 4)
        K, R = rq(P[:, :3])
        S = np.diag(np.sign(np.diag(K)))
        K, R = K @ S, S @ R
        if np.linalg.det(R) < 0:
            R, P = -R, -P
        t = np.linalg.solve(K, P[:, 3])
        h, w = cv2.imread(glob.glob(str(root / f"silh_cam{i:02d}_*.pbm"))[0], 0).shape
        cams.append(Camera(f"cam{i:02d}", K / K[2, 2], R, t / K[2, 2], w, h))
    return cams


@pytest.fixture(scope="module")
def dancer(shared_data):
    return _dancer(shared_data)


@pytest.mark.parametrize("vs,max_misses", [(0.02, 0), (0.01, 1)])
def test_hierarchical_equals_dense_on_dancer(dancer, vs, max_misses):
    cams, masks = dancer
    h = carve(cams, masks, voxel_size=vs, max_misses=max_misses)
    _same(h, carve_reference(cams, masks, voxel_size=vs, max_misses=max_misses, bbox=h.grid))


# =========================================================================== quality

def test_known_geometry_interior_kept_and_masks_covered(human):
    scene, cams, masks = human
    vs = 0.02
    h = carve(cams, masks, voxel_size=vs, bbox=BOX)
    ctr = h.grid.all_centers().reshape(-1, 3)
    shape = tuple(h.grid.shape)
    inside = scene.inside(ctr).reshape(shape)  # centre inside
    interior = inside.copy()  # the whole cube inside: the voxel is not cut by the surface
    for o in np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T:
        interior &= scene.inside(ctr + o * vs).reshape(shape)
    kept = h.dense()
    assert interior.sum() > 4000
    frac = (kept & interior).sum() / interior.sum()
    assert frac >= 0.999, frac  # measured 1.0
    # centres just inside the surface can round to a background pixel (pixel-centre rule; a pixel
    # here is 1.2 cm): measured 0.963 of centre-inside voxels kept at 320x240, 0.985 at 640x480
    frac = (kept & inside).sum() / inside.sum()
    assert frac >= 0.95, frac
    # a visual hull of 8 views is bigger than the object, but not by much for a convex-ish figure
    assert kept.sum() < 1.6 * inside.sum(), kept.sum() / inside.sum()
    cov = silhouette_coverage(h, cams, masks)
    assert np.all(cov >= 0.99), cov
    # and the projection is not much wider than the silhouettes
    for m, r in zip(masks, render_hull_masks(h, cams)):
        assert (r & ~m).sum() < 0.15 * m.sum()
    # one figure, 1.75 m tall (to the voxel)
    b = h.bounds()
    assert abs((b[1, 2] - b[0, 2]) - 1.75) < 0.045


def test_auto_bbox_is_conservative(human):
    scene, cams, masks = human
    bb = bounding_box_from_cameras(cams, masks)
    g = grid_covering(BOX, 0.02).all_centers().reshape(-1, 3)
    pts = g[scene.inside(g)]
    true = np.stack([pts.min(0) - 0.01, pts.max(0) + 0.01])  # the figure's box, to 1 cm
    assert np.all(bb[0] <= true[0] + 0.01) and np.all(bb[1] >= true[1] - 0.01)
    # the hull is wider than the figure (8 views), the box a cell (4 cm) wider than the hull
    assert np.all(bb[0] > true[0] - 0.12) and np.all(bb[1] < true[1] + 0.12), (bb, true)
    # carving the automatic box keeps exactly what carving a wide box keeps
    auto = carve(cams, masks, voxel_size=0.02)
    wide = carve(cams, masks, voxel_size=0.02, bbox=[[-2, -2, -0.4], [2, 2, 2.6]])
    assert np.array_equal(_lattice(auto), _lattice(wide)) and auto.n_voxels > 5000
    with pytest.raises(HullcapError, match="silhouettes"):
        bounding_box_from_cameras(cams, [np.zeros_like(m) for m in masks])


def _lattice(h: Hull) -> np.ndarray:
    """Voxel indices on the world lattice (grids are snapped to multiples of the voxel size), sorted."""
    idx = np.round(h.centers / h.grid.voxel_size - 0.5).astype(np.int64)
    return idx[np.lexsort(idx.T[::-1])]


def test_dancer_single_figure_and_coverage(dancer):
    cams, masks = dancer
    h = carve(cams, masks, voxel_size=0.01, max_misses=1)
    cov = silhouette_coverage(h, cams, masks)
    print("dancer 1 cm, max_misses=1: coverage per view", np.round(cov, 4).tolist())
    # cam03 and cam04 see a thin pole and specks that no other view confirms (about 6 % of cam03's
    # silhouette pixels): measured 0.929 and 0.941, the other views 0.97-0.998
    assert np.all(cov >= 0.92), cov
    assert np.median(cov) >= 0.975, cov
    # one figure after blob removal, 1.6-1.7 m tall
    from scipy import ndimage

    _, n = ndimage.label(h.dense(), structure=np.ones((3, 3, 3)))
    assert n == 1
    b = h.bounds()
    assert 1.6 <= b[1, 2] - b[0, 2] <= 1.7, b
    assert 0.09 < h.volume < 0.2  # an adult's 0.06-0.08 m³ plus the hull's excess with one miss allowed


# =========================================================================== the rules

def test_max_misses_tolerates_a_hole_in_one_or_two_views(human):
    scene, cams, masks = human
    head = np.array([0.0, 0.0, 1.62])
    holed = [m.copy() for m in masks]
    for c in (0, 3):  # erase the head (and around it) from two views
        u, v = cams[c].project(head[None])[0]
        jj, ii = np.mgrid[0:cams[c].height, 0:cams[c].width]
        holed[c][(ii - u) ** 2 + (jj - v) ** 2 < 20 ** 2] = False
    g = grid_covering(BOX, 0.02)
    c = g.all_centers().reshape(-1, 3)
    in_head = (np.linalg.norm((c - head) / [0.09, 0.10, 0.12], axis=1) < 0.8).reshape(tuple(g.shape))

    def head_kept(mm, ms):
        h = carve(cams, ms, bbox=g, max_misses=mm, min_component_fraction=0.0)
        return (h.dense() & in_head).sum() / in_head.sum()

    assert head_kept(0, masks) == 1.0
    assert head_kept(0, holed[:1] + masks[1:]) == 0.0  # one view without the head carves it
    assert head_kept(1, holed[:1] + masks[1:]) == 1.0  # ... unless one miss is allowed
    assert head_kept(1, holed) == 0.0  # two holes: two misses
    assert head_kept(2, holed) == 1.0


def test_unseen_policy(human, human_close):
    scene, cams, masks = human
    _, allc, allm = human_close
    close = allc[len(cams):]
    g = grid_covering(BOX, 0.02)
    ctr = g.all_centers().reshape(-1, 3)
    inside = scene.inside(ctr)
    n_close = np.zeros(len(ctr), int)  # how many close-ups see each voxel
    for c in close:
        uv, z = c.project_with_depth(ctr)
        n_close += (z > 0) & c.in_image(uv)
    both, none = n_close == 2, n_close == 0
    assert 0.2 < (inside & both).sum() / inside.sum() < 0.8  # the test needs both parts
    assert (inside & none).sum() > 0.2 * inside.sum()

    def kept(cameras=allc, ms=allm, **kw):
        return carve(cameras, ms, bbox=g, min_component_fraction=0.0, **kw).dense().ravel()

    ring_only = kept(cams, masks)
    keep = kept(unseen="keep")
    assert (keep & inside & both).sum() > 0.95 * (inside & both).sum()
    # cameras that do not see a voxel do not carve it: the legs are the ring's legs
    assert np.array_equal(keep[none], ring_only[none])
    assert (keep & inside & none).sum() > 0.95 * (inside & none).sum()
    # with "carve" they do: only what both close-ups see survives
    carve0 = kept(unseen="carve")
    assert np.array_equal(carve0, keep & both)
    # ... an unseen camera counts as a miss: one miss allowed is not enough for the legs, two are
    carve1 = kept(unseen="carve", max_misses=1)
    assert not np.any(carve1[none]) and np.any(carve1[~both & ~none])
    carve2 = kept(unseen="carve", max_misses=2)
    assert np.array_equal(carve2[none], ring_only[none])
    # min_views: voxels seen by fewer cameras are dropped even when nothing misses them
    assert np.array_equal(kept(min_views=10), carve0)
    assert np.array_equal(kept(min_views=9)[none], np.zeros(none.sum(), bool))


def test_blob_removal(human):
    from scipy import ndimage

    scene, cams, masks = human
    blob = Scene().ellipsoid([0.55, -0.3, 0.3], [0.06, 0.06, 0.06])
    both = [m | blob.render(c) for m, c in zip(masks, cams)]
    g = grid_covering(BOX, 0.02)
    full = carve(cams, both, bbox=g, min_component_fraction=0.0)
    lab, n = ndimage.label(full.dense(), structure=np.ones((3, 3, 3)))
    assert n >= 2
    sizes = np.bincount(lab.ravel())[1:]
    figure = lab == 1 + np.argmax(sizes)
    blob_ijk = tuple(g.index([[0.55, -0.3, 0.3]])[0])
    blob_lab = lab[blob_ijk]
    assert blob_lab > 0 and not figure[blob_ijk]
    n_blob = int(sizes[blob_lab - 1])
    assert 20 < n_blob < 0.05 * sizes.max()  # carved as a separate, small component
    # default: components under 5 % of the largest go, the figure stays whole
    default = carve(cams, both, bbox=g)
    np.testing.assert_array_equal(default.dense(), figure | (lab > 0) & (sizes[lab - 1] >= 0.05 * sizes.max()))
    assert not default.dense()[blob_ijk]
    # by absolute count
    by_count = carve(cams, both, bbox=g, min_component_fraction=0.0, min_component_voxels=n_blob + 1)
    assert not by_count.dense()[blob_ijk] and by_count.dense()[figure].all()
    keep_small = carve(cams, both, bbox=g, min_component_fraction=0.0, min_component_voxels=n_blob)
    assert keep_small.dense()[lab == blob_lab].all()
    # by fraction, just above / below the blob's share
    share = n_blob / sizes.max()
    assert not carve(cams, both, bbox=g, min_component_fraction=share * 1.01).dense()[blob_ijk]
    assert carve(cams, both, bbox=g, min_component_fraction=share * 0.99).dense()[blob_ijk]


def test_components_match_scipy_labelling():
    from scipy import ndimage

    rng = np.random.default_rng(3)
    for density in (0.05, 0.2, 0.35):
        vol = rng.random((23, 17, 29)) < density
        vol[5, 5, 5] = vol[6, 6, 6] = True  # a purely diagonal contact
        lab, n = ndimage.label(vol, structure=np.ones((3, 3, 3)))
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        for frac, mv in ((0.0, 3), (0.01, 0), (0.3, 0), (0.0, 0)):
            keep = (sizes >= mv) & (sizes >= frac * sizes.max()) & (sizes > 0)
            ref = np.argwhere(keep[lab])
            got = remove_small_components(vol, min_component_fraction=frac, min_component_voxels=mv)
            np.testing.assert_array_equal(got, ref)


# =========================================================================== files and errors

def test_save_load_roundtrip_and_errors(human, tmp_path):
    scene, cams, masks = human
    h = carve(cams, masks, voxel_size=0.03, bbox=BOX)
    p = tmp_path / "out" / "hull.npz"
    h.save_npz(p)
    assert sorted(x.name for x in p.parent.iterdir()) == ["hull.npz"]  # no temporary left behind
    back = Hull.load_npz(p)
    assert back.grid == h.grid and np.array_equal(back.ijk, h.ijk)
    assert back.info["max_misses"] == 0 and back.info["unseen"] == "keep"
    np.testing.assert_allclose(back.centers, h.centers)
    assert back.dense().sum() == h.n_voxels
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(HullcapError, match="bad.npz"):
        Hull.load_npz(bad)
    with pytest.raises(HullcapError, match="missing"):
        Hull.load_npz(tmp_path / "nope.npz")


def test_input_errors(human):
    scene, cams, masks = human
    with pytest.raises(TakeError, match="cam02"):
        carve(cams, masks[:2] + [masks[2][:-1]] + masks[3:], bbox=BOX)
    with pytest.raises(TakeError, match="7 masks for 8 cameras"):
        carve(cams, masks[:-1], bbox=BOX)
    with pytest.raises(HullcapError, match="unseen"):
        carve(cams, masks, bbox=BOX, unseen="ignore")
    with pytest.raises(HullcapError, match="max_misses"):
        carve(cams, masks, bbox=BOX, max_misses=-1)
    # uint8 masks (0/255) are accepted as silhouettes
    h8 = carve(cams, [m.astype(np.uint8) * 255 for m in masks], voxel_size=0.04, bbox=BOX)
    assert np.array_equal(h8.ijk, carve(cams, masks, voxel_size=0.04, bbox=BOX).ijk)
