"""Pinhole cameras with OpenCV lens distortion.

Convention (the only one in the package):

- world points ``X`` are in metres in a right-handed frame with z up;
- ``x_cam = R @ X + t`` (world to camera), camera looks along +z, x right, y down;
- normalized coordinates ``(x, y) = (x_cam / z, y_cam / z)`` are distorted with the OpenCV
  5-term model ``(k1, k2, p1, p2, k3)`` and mapped to pixels by ``K``;
- pixel ``(u, v)``: u to the right (column), v down (row), origin at the top-left pixel's
  centre, so pixel ``(i, j)`` of a mask ``mask[j, i]`` is centred at ``(u, v) = (i, j)``.

Calibration readers live in :mod:`hullcap.calibration`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .errors import CalibrationError

__all__ = ["Camera", "camera_arrays", "distort_normalized", "undistort_normalized", "project_point_nb"]


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply OpenCV distortion to normalized coordinates.

    xy: (N, 2) undistorted normalized coordinates; dist: (5,) ``k1, k2, p1, p2, k3``.
    Returns (N, 2) distorted normalized coordinates.
    """
    k1, k2, p1, p2, k3 = (float(d) for d in dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=1)


def undistort_normalized(xyd: np.ndarray, dist: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Invert :func:`distort_normalized` by fixed-point iteration (as ``cv2.undistortPoints``).

    xyd: (N, 2) distorted normalized coordinates. Returns (N, 2) undistorted ones.
    """
    k1, k2, p1, p2, k3 = (float(d) for d in dist)
    xd, yd = xyd[:, 0].astype(np.float64), xyd[:, 1].astype(np.float64)
    x, y = xd.copy(), yd.copy()
    if not np.any(dist):
        return np.stack([x, y], axis=1)
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return _newton_polish(x, y, xd, yd, (k1, k2, p1, p2, k3))


def _newton_polish(x, y, xd, yd, dist, steps: int = 4) -> np.ndarray:
    """Refine undistorted ``(x, y)`` by Newton steps on ``distort(x, y) = (xd, yd)``.

    The fixed point above converges only linearly, with a ratio near 0.5 for strong barrel
    distortion at the image corners (20 iterations leave ~1e-4 px there); Newton makes it
    exact to rounding wherever the model is locally invertible. A step is kept only where it
    lowers the residual, so points beyond the fold of the polynomial (no inverse exists) keep
    the fixed-point estimate.
    """
    k1, k2, p1, p2, k3 = dist

    def residual(x, y):
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        fx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
        fy = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
        return fx, fy, r2, radial

    fx, fy, r2, radial = residual(x, y)
    err = fx * fx + fy * fy
    for _ in range(steps):
        drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        a = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        c = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        d = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        det = a * d - b * c
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = x - (d * fx - b * fy) / det
            yn = y - (a * fy - c * fx) / det
        fxn, fyn, r2n, radn = residual(xn, yn)
        errn = fxn * fxn + fyn * fyn
        better = np.isfinite(errn) & (errn < err)
        x = np.where(better, xn, x)
        y = np.where(better, yn, y)
        fx, fy = np.where(better, fxn, fx), np.where(better, fyn, fy)
        r2, radial = np.where(better, r2n, r2), np.where(better, radn, radial)
        err = np.where(better, errn, err)
    return np.stack([x, y], axis=1)


def camera_arrays(cameras) -> tuple:
    """``(Rs (C, 3, 3), ts (C, 3), Ks (C, 3, 3), ds (C, 5))``, contiguous float64: the cameras as
    the projecting kernels take them (:func:`project_point_nb` on ``Rs[c], ts[c], Ks[c], ds[c]``)."""
    return tuple(np.ascontiguousarray(np.stack([getattr(c, k) for c in cameras]), dtype=np.float64)
                 for k in ("R", "t", "K", "dist"))


@njit(cache=True, inline="always")
def project_point_nb(X, Y, Z, R, t, K, dist):
    """Project one world point in a numba kernel; returns ``(u, v, z_cam)``.

    R (3, 3), t (3,), K (3, 3), dist (5,) float64 arrays. Same model as :meth:`Camera.project`.
    """
    xc = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
    yc = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
    zc = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
    x = xc / zc
    y = yc / zc
    r2 = x * x + y * y
    radial = 1.0 + r2 * (dist[0] + r2 * (dist[1] + r2 * dist[4]))
    xd = x * radial + 2.0 * dist[2] * x * y + dist[3] * (r2 + 2.0 * x * x)
    yd = y * radial + dist[2] * (r2 + 2.0 * y * y) + 2.0 * dist[3] * x * y
    u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    v = K[1, 1] * yd + K[1, 2]
    return u, v, zc


#: Distortion vector lengths OpenCV defines (none; k1 k2 p1 p2; + k3; + k4 k5 k6; + s1..s4; + tx ty).
_DIST_SIZES = (0, 4, 5, 8, 12, 14)


@dataclass
class Camera:
    """A calibrated camera.

    Attributes: ``name``; ``K`` (3, 3) intrinsics in pixels; ``dist`` (5,) OpenCV
    ``k1, k2, p1, p2, k3``; ``R`` (3, 3) and ``t`` (3,) world-to-camera (metres);
    ``width``, ``height`` in pixels.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        d = np.zeros(5)
        given = np.asarray(self.dist, dtype=np.float64).ravel()
        if given.size not in _DIST_SIZES:
            # 1-3 or 6-7 terms match no OpenCV model: padding them with zeros would guess a meaning
            raise CalibrationError(
                f"camera {self.name!r}: distortion has {given.size} coefficients; OpenCV models have "
                f"{', '.join(map(str, _DIST_SIZES[1:]))} (k1 k2 p1 p2 [k3 ...]) or none"
            )
        if given.size > 5 and np.any(given[5:]):
            raise CalibrationError(
                f"camera {self.name!r}: only the 5-term OpenCV distortion model is supported, "
                f"got {given.size} non-zero coefficients"
            )
        d[: min(5, given.size)] = given[:5]
        self.dist = d
        self.width = int(self.width)
        self.height = int(self.height)
        self.validate()

    def validate(self) -> None:
        """Raise :class:`CalibrationError` naming the camera if it is not a real camera."""
        where = f"camera {self.name!r}"
        for nm in ("K", "R", "t", "dist"):
            if not np.all(np.isfinite(getattr(self, nm))):
                raise CalibrationError(f"{where}: {nm} has non-finite values")
        if self.width <= 0 or self.height <= 0:
            raise CalibrationError(f"{where}: image size {self.width}x{self.height} is not positive")
        K = self.K
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-9:
            raise CalibrationError(f"{where}: K is singular or has non-positive focal lengths: {K.tolist()}")
        if abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9 or abs(K[2, 2] - 1) > 1e-9:
            raise CalibrationError(f"{where}: K is not upper triangular with K[2,2] = 1: {K.tolist()}")
        R = self.R
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-5 or np.linalg.det(R) < 0.999:
            raise CalibrationError(f"{where}: R is not a rotation (R Rᵀ ≠ I or det R ≠ +1)")

    # ------------------------------------------------------------------ geometry
    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix ``K [R | t]`` (ignores distortion)."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def to_camera(self, X: np.ndarray) -> np.ndarray:
        """World points (N, 3) to camera coordinates (N, 3)."""
        X = np.asarray(X, dtype=np.float64)
        # explicit 3x3 arithmetic: a BLAS call here is slower than this for any N (thread start-up)
        R = self.R
        return X[..., 0:1] * R[:, 0] + X[..., 1:2] * R[:, 1] + X[..., 2:3] * R[:, 2] + self.t

    def project(self, X: np.ndarray) -> np.ndarray:
        """Project world points (N, 3) to pixels (N, 2), with distortion.

        Points behind the camera (z ≤ 0) give NaN.
        """
        uv, _ = self.project_with_depth(X)
        return uv

    def project_with_depth(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3); returns pixels (N, 2) and camera depth z (N,) in metres."""
        Xc = self.to_camera(np.atleast_2d(X))
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = Xc[:, :2] / z[:, None]
        xy[z <= 0] = np.nan
        if self.has_distortion:
            xy = distort_normalized(xy, self.dist)
        uv = xy @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, z

    def pixels_to_normalized(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) to undistorted normalized coordinates (N, 2)."""
        uv = np.atleast_2d(np.asarray(uv, dtype=np.float64))
        Kinv = np.linalg.inv(self.K)
        xyd = uv @ Kinv[:2, :2].T + Kinv[:2, 2]
        return undistort_normalized(xyd, self.dist) if self.has_distortion else xyd

    def rays(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels (N, 2) to world rays: origins (N, 3) (the centre) and unit directions (N, 3)."""
        xy = self.pixels_to_normalized(uv)
        d_cam = np.hstack([xy, np.ones((len(xy), 1))])
        d = d_cam @ self.R  # R.T @ d for each row
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.center, d.shape).copy(), d

    def frustum(self, near: float = 0.1, far: float = 10.0) -> np.ndarray:
        """(8, 3) world corners of the view frustum: 4 at ``near`` then 4 at ``far`` (depth in metres).

        Corners are the image corners (pixel edges), undistorted, in the order
        top-left, top-right, bottom-right, bottom-left.
        """
        w, h = self.width, self.height
        uv = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
        xy = self.pixels_to_normalized(uv)
        d_cam = np.hstack([xy, np.ones((4, 1))])
        pts = np.vstack([d_cam * near, d_cam * far])
        return (pts - self.t) @ self.R  # R.T @ (p - t)

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: pixel coordinates fall inside the image (pixel-centre rule, NaN is outside)."""
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)

    def copy(self, **changes) -> "Camera":
        """A copy with some attributes replaced."""
        kw = dict(name=self.name, K=self.K.copy(), R=self.R.copy(), t=self.t.copy(),
                  width=self.width, height=self.height, dist=self.dist.copy())
        kw.update(changes)
        return Camera(**kw)

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(R, t, K, dist)`` as contiguous float64 arrays, for numba kernels (see :func:`project_point_nb`)."""
        return (np.ascontiguousarray(self.R), np.ascontiguousarray(self.t),
                np.ascontiguousarray(self.K), np.ascontiguousarray(self.dist))

    @staticmethod
    def look_at(name: str, eye, target, up=(0.0, 0.0, 1.0), *, f: float, width: int, height: int,
                dist=None) -> "Camera":
        """A camera at ``eye`` looking at ``target`` with image ``up`` roughly along world ``up``."""
        eye = np.asarray(eye, float)
        fwd = np.asarray(target, float) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(up, float))
        if np.linalg.norm(right) < 1e-9:
            right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])
        K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1]])
        return Camera(name, K, R, -R @ eye, width, height, np.zeros(5) if dist is None else dist)
