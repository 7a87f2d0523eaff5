"""Camera model: projection against OpenCV, back-projection, frustum, numba twin, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numba import njit

from hullcap.cameras import Camera, distort_normalized, project_point_nb, undistort_normalized
from hullcap.errors import CalibrationError


def random_camera(rng: np.random.Generator, name: str = "c", skew: bool = True) -> Camera:
    """A camera 3–6 m from the origin looking near it, with a realistic (invertible) distortion.

    K has unequal focal lengths, an off-centre principal point and (unless ``skew=False``, for
    comparisons with OpenCV, whose projection ignores ``K[0, 1]``) a skew. The distortion is drawn
    until the radial map is monotonic (derivative > 0.4) well past the image corners, as a real
    calibrated lens is over its image.
    """
    w, h = int(rng.integers(320, 1280)), int(rng.integers(240, 960))
    f = rng.uniform(0.7, 1.8) * max(w, h)
    K = np.array([[f, rng.uniform(-2.0, 2.0) if skew else 0.0, (w - 1) / 2 + rng.uniform(-0.05, 0.05) * w],
                  [0.0, f * rng.uniform(0.95, 1.05), (h - 1) / 2 + rng.uniform(-0.05, 0.05) * h],
                  [0.0, 0.0, 1.0]])
    corners = np.array([[-0.5, -0.5, 1], [w - 0.5, -0.5, 1], [w - 0.5, h - 0.5, 1], [-0.5, h - 0.5, 1]])
    rd_max = np.linalg.norm((corners @ np.linalg.inv(K).T)[:, :2], axis=1).max()
    r = np.linspace(0.0, 2.0 * rd_max, 128)
    while True:
        k1, k2, k3 = rng.uniform(-0.35, 0.15), rng.uniform(-0.1, 0.2), rng.uniform(-0.05, 0.05)
        r2 = r * r
        deriv = 1 + 3 * k1 * r2 + 5 * k2 * r2**2 + 7 * k3 * r2**3
        rd = r * (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3)
        if deriv.min() > 0.4 and rd[-1] > 1.2 * rd_max:
            break
    p1, p2 = rng.uniform(-1e-3, 1e-3, 2)
    eye = rng.normal(size=3)
    eye *= rng.uniform(3.0, 6.0) / np.linalg.norm(eye)
    cam = Camera.look_at(name, eye, rng.normal(scale=0.3, size=3), f=f, width=w, height=h,
                         dist=[k1, k2, p1, p2, k3])
    return cam.copy(K=K)


def points_in_view(cam: Camera, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) world points whose undistorted projection falls inside the image, 0.5–10 m deep."""
    uv = np.column_stack([rng.uniform(0, cam.width - 1, n), rng.uniform(0, cam.height - 1, n)])
    xy = uv @ np.linalg.inv(cam.K)[:2, :2].T + np.linalg.inv(cam.K)[:2, 2]
    z = rng.uniform(0.5, 10.0, n)
    Xc = np.column_stack([xy * z[:, None], z])
    return (Xc - cam.t) @ cam.R


def image_corners(cam: Camera) -> np.ndarray:
    w, h = cam.width, cam.height
    return np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])


def test_projection_matches_opencv_with_distortion():
    rng = np.random.default_rng(1)
    worst = 0.0
    for i in range(100):
        cam = random_camera(rng, skew=False)
        X = points_in_view(cam, rng, 300)
        rvec = cv2.Rodrigues(cam.R)[0]
        ref, _ = cv2.projectPoints(X.reshape(-1, 1, 3), rvec, cam.t, cam.K, cam.dist)
        uv = cam.project(X)
        worst = max(worst, float(np.abs(uv - ref.reshape(-1, 2)).max()))
    assert worst < 1e-6, worst


def test_depth_and_points_behind():
    rng = np.random.default_rng(2)
    cam = random_camera(rng)
    X = points_in_view(cam, rng, 50)
    uv, z = cam.project_with_depth(X)
    np.testing.assert_allclose(z, cam.to_camera(X)[:, 2], rtol=0, atol=1e-12)
    assert np.all(z > 0) and np.all(np.isfinite(uv))
    behind = 2 * cam.center - X  # mirrored through the centre: negative depth
    assert np.all(np.isnan(cam.project(behind)))
    assert not cam.in_image(cam.project(behind)).any()


def test_rays_through_projected_points_pass_through_world_points():
    rng = np.random.default_rng(3)
    worst_dist, worst_px = 0.0, 0.0
    for _ in range(60):
        cam = random_camera(rng)
        X = points_in_view(cam, rng, 300)
        uv = cam.project(X)
        o, d = cam.rays(uv)
        np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(o, np.broadcast_to(cam.center, o.shape), atol=1e-12)
        v = X - o
        along = (v * d).sum(1)
        assert np.all(along > 0)  # the ray points forward, towards the point
        off = np.linalg.norm(v - along[:, None] * d, axis=1)
        worst_dist = max(worst_dist, float(off.max()))
        # and the other way round: points on rays of random pixels project back to those pixels
        uv2 = np.column_stack([rng.uniform(-0.5, cam.width - 0.5, 300), rng.uniform(-0.5, cam.height - 0.5, 300)])
        o2, d2 = cam.rays(uv2)
        back = cam.project(o2 + d2 * rng.uniform(0.3, 20.0, (300, 1)))
        worst_px = max(worst_px, float(np.abs(back - uv2).max()))
    assert worst_dist < 1e-9, worst_dist
    assert worst_px < 1e-6, worst_px


def test_undistort_inverts_distort_and_matches_opencv():
    rng = np.random.default_rng(4)
    for _ in range(30):
        cam = random_camera(rng, skew=False)
        X = points_in_view(cam, rng, 200)
        uv = cam.project(X)
        xy_true = cam.to_camera(X)
        xy_true = xy_true[:, :2] / xy_true[:, 2:]
        xy = cam.pixels_to_normalized(uv)
        np.testing.assert_allclose(xy, xy_true, atol=1e-12)
        np.testing.assert_allclose(distort_normalized(undistort_normalized(
            distort_normalized(xy_true, cam.dist), cam.dist), cam.dist), distort_normalized(xy_true, cam.dist),
            atol=1e-14)
        ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
        # OpenCV stops after 5 fixed-point iterations: only close to the exact inverse
        assert np.abs(ref - xy).max() < 5e-3


def test_frustum_corners_project_to_image_corners():
    rng = np.random.default_rng(5)
    for _ in range(40):
        cam = random_camera(rng)
        near, far = rng.uniform(0.05, 0.5), rng.uniform(3.0, 30.0)
        fr = cam.frustum(near, far)
        assert fr.shape == (8, 3)
        uv, z = cam.project_with_depth(fr)
        np.testing.assert_allclose(uv, np.vstack([image_corners(cam)] * 2), atol=1e-6)
        np.testing.assert_allclose(z, [near] * 4 + [far] * 4, rtol=1e-12)


@njit(cache=True)
def _project_all_nb(X, R, t, K, dist):
    out = np.empty((X.shape[0], 3))
    for i in range(X.shape[0]):
        u, v, z = project_point_nb(X[i, 0], X[i, 1], X[i, 2], R, t, K, dist)
        out[i, 0], out[i, 1], out[i, 2] = u, v, z
    return out


def test_numba_projection_matches_numpy():
    rng = np.random.default_rng(6)
    for _ in range(10):
        cam = random_camera(rng)
        X = points_in_view(cam, rng, 500)
        got = _project_all_nb(X, *cam.as_arrays())
        uv, z = cam.project_with_depth(X)
        np.testing.assert_allclose(got[:, :2], uv, atol=1e-9)
        np.testing.assert_allclose(got[:, 2], z, atol=1e-12)


def test_look_at_geometry():
    cam = Camera.look_at("c", [4.0, -3.0, 2.0], [0.0, 0.0, 1.0], f=800.0, width=640, height=480)
    np.testing.assert_allclose(cam.center, [4.0, -3.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(cam.project(np.array([[0.0, 0.0, 1.0]])), [[319.5, 239.5]], atol=1e-9)
    # world up appears as image up (smaller v)
    uv = cam.project(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]]))
    assert uv[1, 1] < uv[0, 1] - 50 and abs(uv[1, 0] - uv[0, 0]) < 1e-6
    assert np.linalg.det(cam.R) == pytest.approx(1.0, abs=1e-12)
    P = cam.P
    Xh = np.array([0.3, -0.2, 1.4, 1.0])
    p = P @ Xh
    np.testing.assert_allclose(p[:2] / p[2], cam.project(Xh[None, :3])[0], atol=1e-9)


def test_in_image_pixel_centre_rule():
    cam = Camera.look_at("c", [0, -5, 1], [0, 0, 1], f=500.0, width=10, height=8)
    uv = np.array([[-0.5, -0.5], [-0.51, 0], [9.49, 7.49], [9.5, 0], [0, 7.5], [np.nan, 1.0]])
    assert cam.in_image(uv).tolist() == [True, False, True, False, False, False]


def _good() -> dict:
    return dict(name="bad", K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), R=np.eye(3),
                t=np.array([0.0, 0, 3]), width=640, height=480)


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(K=np.array([[500.0, 0, 320], [0, np.nan, 240], [0, 0, 1]])), "non-finite"),
        (dict(K=np.array([[-500.0, 0, 320], [0, 500, 240], [0, 0, 1]])), "focal"),
        (dict(K=np.zeros((3, 3))), "singular"),
        (dict(K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 2]])), "upper triangular"),
        (dict(K=np.array([[500.0, 0, 320], [3, 500, 240], [0, 0, 1]])), "upper triangular"),
        (dict(R=np.diag([1.0, 1.0, -1.0])), "rotation"),
        (dict(R=np.array([[1.0, 0.1, 0], [0, 1, 0], [0, 0, 1]])), "rotation"),
        (dict(R=np.full((3, 3), np.inf)), "non-finite"),
        (dict(t=np.array([0.0, np.nan, 3])), "non-finite"),
        (dict(width=0), "size"),
        (dict(dist=np.array([0.1, 0, 0, 0, 0, 0.2, 0, 0])), "5-term"),
    ],
)
def test_camera_rejects_bad_parameters(change, words):
    kw = _good()
    kw.update(change)
    with pytest.raises(CalibrationError, match=words) as info:
        Camera(**kw)
    assert "'bad'" in str(info.value)  # names the camera


def test_camera_accepts_trailing_zero_distortion_and_copies():
    kw = _good()
    kw["dist"] = [0.1, -0.01, 0, 0, 0, 0, 0, 0]
    cam = Camera(**kw)
    np.testing.assert_array_equal(cam.dist, [0.1, -0.01, 0, 0, 0])
    other = cam.copy(name="other")
    other.K[0, 0] = 1.0
    assert cam.K[0, 0] == 500.0 and other.name == "other"
