"""Plausibility of a camera rig before carving.

:class:`~hullcap.cameras.Camera` only refuses what is not a camera at all (non-finite values, a
singular K, R not a rotation). A calibration can pass that and still make every hull garbage: a
rig in millimetres read as metres (the carving box then spans kilometres), a K normalized by the
image size, a huge skew or distortion, a camera rotated to look away. :func:`check_rig` looks for
these once per rig, before any large allocation:

- errors (:class:`~hullcap.errors.CalibrationError`) for what makes carving meaningless;
- warnings (:class:`~hullcap.errors.HullcapWarning`) for what is only doubtful.

Each message names the camera (or the rig) and says what is wrong and what to do. The limits are
wide: every rig the project ships or reads (the synthetic rigs, the INRIA and Utrecht captures,
the metric samples under ``shared/data/calibration-samples``) passes without a warning.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .cameras import Camera, distort_normalized
from .errors import CalibrationError, HullcapWarning

__all__ = ["RigProblem", "rig_problems", "check_rig", "camera_problems", "rig_fingerprint"]

#: Field of view (degrees, across the image width or height) outside which carving is meaningless:
#: a narrower view sees less than a hand at mocap distances, a wider one is no pinhole lens.
FOV_ERROR = (1.0, 170.0)
#: ... and outside which it is doubtful.
FOV_WARN = (3.0, 150.0)
#: |K[0,1]| / fx: skew beyond this is an error (pixels sheared by a tenth of the focal length) ...
SKEW_ERROR = 0.1
#: ... and beyond this a warning (real sensors have none; fitted ones a trace).
SKEW_WARN = 0.01
#: fx / fy outside [1/a, a]: an error for the first, a warning for the second.
ASPECT_ERROR = 3.0
ASPECT_WARN = 1.25
#: Principal point farther outside the image than this fraction of its size: an error (outside the
#: image at all: a warning).
PRINCIPAL_MARGIN = 1.0
#: Distortion: the ratio of distorted to undistorted radius over the image stays within
#: [1/a, a] (beyond the first an error, the second a warning) ...
DIST_SCALE_ERROR = 3.0
DIST_SCALE_WARN = 2.0
#: ... and the model stays monotone out to the border: a fold closer to the principal point than
#: this fraction of the way to the border is an error, than the second a warning (a fitted
#: polynomial may turn over in the outermost corners, beyond the calibration target's reach).
DIST_FOLD_ERROR = 0.7
DIST_FOLD_WARN = 0.95
#: Rig size, metres (median distance between camera centres): a human capture rig spans a few
#: metres; beyond these it is not a rig in metres.
RIG_SIZE = (0.3, 50.0)


@dataclass(frozen=True)
class RigProblem:
    """One finding: ``camera`` (None for the whole rig), ``message`` (names the camera) and
    ``error`` (True: carving is meaningless; False: doubtful)."""

    camera: str | None
    message: str
    error: bool


# --------------------------------------------------------------------------- one camera

def _fov_deg(f: float, size: int) -> float:
    return math.degrees(2.0 * math.atan(size / (2.0 * f)))


def _focal_problems(cam: Camera) -> list[RigProblem]:
    out = []
    where = f"camera {cam.name!r}"
    K = cam.K
    for axis, f, size, dim in (("fx", K[0, 0], cam.width, "width"), ("fy", K[1, 1], cam.height, "height")):
        fov = _fov_deg(f, size)
        if FOV_ERROR[0] <= fov <= FOV_ERROR[1] and FOV_WARN[0] <= fov <= FOV_WARN[1]:
            continue
        err = not FOV_ERROR[0] <= fov <= FOV_ERROR[1]
        if f < 10 and K[0, 2] < 2 and K[1, 2] < 2:
            hint = " (K looks normalized by the image size: multiply its first row by the width, the second by the height)"
        elif fov > 90:
            hint = " (is K in another unit, or for a much smaller image?)"
        else:
            hint = " (is K for a much larger image, or in another unit?)"
        lim = FOV_ERROR if err else FOV_WARN
        out.append(RigProblem(cam.name, f"{where}: focal length {axis} = {f:.6g} px gives a {fov:.1f}° field of view "
                                        f"across its {size}-px {dim}, outside the plausible {lim[0]:g}-{lim[1]:g}°{hint}",
                              err))
    return out


def _skew_aspect_problems(cam: Camera) -> list[RigProblem]:
    out = []
    where = f"camera {cam.name!r}"
    fx, fy, s = cam.K[0, 0], cam.K[1, 1], cam.K[0, 1]
    ratio = abs(s) / fx
    if ratio > SKEW_WARN:
        err = ratio > SKEW_ERROR
        lim = SKEW_ERROR if err else SKEW_WARN
        out.append(RigProblem(cam.name, f"{where}: K's skew K[0,1] = {s:.6g} px is {ratio:.3g} x fx (real cameras "
                                        f"have about 0; over {lim:g} is implausible): check K's layout (row-major 3x3, "
                                        "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]])", err))
    aspect = fx / fy
    if not 1 / ASPECT_WARN <= aspect <= ASPECT_WARN:
        err = not 1 / ASPECT_ERROR <= aspect <= ASPECT_ERROR
        lim = ASPECT_ERROR if err else ASPECT_WARN
        out.append(RigProblem(cam.name, f"{where}: focal lengths fx = {fx:.6g} and fy = {fy:.6g} px differ by a factor "
                                        f"{max(aspect, 1 / aspect):.3g} (square pixels give 1; over {lim:g} is implausible): "
                                        "was the image resized in one direction only?", err))
    return out


def _principal_problems(cam: Camera) -> list[RigProblem]:
    w, h = cam.width, cam.height
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    inside = -0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5
    if inside:
        return []
    mx, my = PRINCIPAL_MARGIN * w, PRINCIPAL_MARGIN * h
    err = not (-0.5 - mx <= cx <= w - 0.5 + mx and -0.5 - my <= cy <= h - 0.5 + my)
    hint = ""
    sx, sy = (cx + 0.5) / w, (cy + 0.5) / h
    if sx > 0 and abs(sx - sy) < 0.1 * sx and not 0.3 < sx < 0.7:
        k = 2 * sx
        hint = f"; K looks like that of a {round(w * k)}x{round(h * k)} image"
    where = f"camera {cam.name!r}"
    return [RigProblem(cam.name, f"{where}: principal point ({cx:.6g}, {cy:.6g}) px is outside its {w}x{h} image"
                                 f"{' by more than ' + format(PRINCIPAL_MARGIN, 'g') + ' x its size' if err else ''} "
                                 f"(it lies near the image centre on real cameras{hint}): check K and the image size", err)]


def _jacobian_det(xy: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) determinant of the Jacobian of :func:`distort_normalized` at ``xy`` (N, 2)."""
    k1, k2, p1, p2, k3 = d
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    a = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    dd = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    return a * dd - b * b


def _march(cam: Camera, n_dir: int = 64, step_deg: float = 0.1):
    """Walk out from the optical axis along ``n_dir`` undistorted directions, in steps of
    ``step_deg`` of view angle, through the distortion model. Returns per direction
    ``(fold_uv or None, ratios)``: the pixel where the map stops being monotone (its Jacobian's
    determinant or the radial factor reaches 0) before leaving the image, and the ratios
    distorted / undistorted radius of the steps inside the image."""
    d = cam.dist
    k1, k2, p1, p2, k3 = d
    phi = np.radians(np.arange(step_deg, 89.5, step_deg))
    r = np.tan(phi)
    out = []
    for a in np.linspace(0.0, 2 * np.pi, n_dir, endpoint=False):
        xy = r[:, None] * np.array([math.cos(a), math.sin(a)])
        with np.errstate(all="ignore"):
            xyd = distort_normalized(xy, d)
            r2 = r * r
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            bad = ~((_jacobian_det(xy, d) > 0) & (radial > 0) & np.all(np.isfinite(xyd), axis=1))
            uv = xyd @ cam.K[:2, :2].T + cam.K[:2, 2]
        inside = cam.in_image(uv)
        leave = np.flatnonzero(~inside)
        stop = leave[0] if len(leave) else len(r)
        fold = np.flatnonzero(bad[:stop])
        end = fold[0] if len(fold) else stop
        ratios = np.hypot(xyd[:end, 0], xyd[:end, 1]) / r[:end]
        out.append((uv[fold[0]] if len(fold) else None, ratios))
    return out


def _border_distance(cam: Camera, origin: np.ndarray, point: np.ndarray) -> float:
    """Distance (px) from ``origin`` (inside the image) to the image border through ``point``."""
    d = point - origin
    n = float(np.hypot(*d))
    if n == 0:
        return 0.0
    d = d / n
    lo = np.array([-0.5, -0.5])
    hi = np.array([cam.width - 0.5, cam.height - 0.5])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d > 0, (hi - origin) / d, np.where(d < 0, (lo - origin) / d, np.inf))
    return float(t.min())


def _distortion_problems(cam: Camera) -> list[RigProblem]:
    """The 5-term model over the image: monotone (its Jacobian and radial factor stay positive
    from the optical axis out to the image border, so the image has one inverse) and of a
    plausible size (the distorted / undistorted radius ratio)."""
    if not cam.has_distortion:
        return []
    where = f"camera {cam.name!r}"
    coeffs = ", ".join(f"{k} = {v:.6g}" for k, v in zip(("k1", "k2", "p1", "p2", "k3"), cam.dist) if v)
    size = f"{cam.width}x{cam.height}"
    fix = "check the coefficients' order (k1 k2 p1 p2 k3) and that they belong to this camera and image size"
    pp = cam.K[:2, 2]
    pp_inside = bool(cam.in_image(pp[None])[0])
    worst = 1.0
    ratios = []
    for fold, rat in _march(cam):
        ratios.append(rat)
        if fold is not None:
            rho = _border_distance(cam, pp, fold) if pp_inside else 0.0
            worst = min(worst, np.hypot(*(fold - pp)) / rho if rho > 0 else 0.0)
    if worst < DIST_FOLD_WARN:
        err = worst < DIST_FOLD_ERROR
        return [RigProblem(cam.name, f"{where}: the lens distortion ({coeffs}) folds back inside its {size} image, "
                                     f"{100 * worst:.0f} % of the way from the principal point to the border (the model "
                                     "is not invertible beyond; real lenses stay monotone over the image): " + fix, err)]
    allr = np.concatenate(ratios) if ratios else np.ones(1)
    lo, hi = (float(allr.min()), float(allr.max())) if allr.size else (1.0, 1.0)
    extreme = max(hi, 1.0 / lo) if lo > 0 else np.inf
    if extreme > DIST_SCALE_WARN:
        err = extreme > DIST_SCALE_ERROR
        lim = DIST_SCALE_ERROR if err else DIST_SCALE_WARN
        return [RigProblem(cam.name, f"{where}: the lens distortion ({coeffs}) scales the image radius by "
                                     f"{lo:.3g}-{hi:.3g} x over its {size} image (real lenses stay within "
                                     f"1/{lim:g}-{lim:g} x): " + fix, err)]
    return []


def camera_problems(cam: Camera) -> list[RigProblem]:
    """The intrinsic findings of one camera (focal length, skew, aspect, principal point, distortion)."""
    return _focal_problems(cam) + _skew_aspect_problems(cam) + _principal_problems(cam) + _distortion_problems(cam)


# --------------------------------------------------------------------------- the rig

def _unit_hint(size: float) -> str:
    f, unit = (1000, "millimetres") if size / 1000 >= RIG_SIZE[0] else (100, "centimetres")
    return f"is the calibration in {unit}? divide every camera's t by {f}"


def rig_size(cams: Sequence[Camera]) -> float:
    """The median distance between the cameras' centres, in the cameras' unit (0 for one camera)."""
    centres = np.stack([c.center for c in cams])
    D = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    return float(np.median(D[np.triu_indices(len(cams), 1)])) if len(cams) > 1 else 0.0


def unit_guess(cams: Sequence[Camera]) -> str | None:
    """``"mm"`` or ``"cm"`` when the rig is too large to be in metres (the unit that brings it into
    :data:`RIG_SIZE`), else None."""
    size = rig_size(cams)
    if size <= RIG_SIZE[1]:
        return None
    return "mm" if size / 1000 >= RIG_SIZE[0] else "cm"


def _axes_point(cams: Sequence[Camera]) -> np.ndarray | None:
    """(3,) the point nearest all optical axes (least squares, reweighted against one wild axis),
    or None when the axes are (nearly) parallel."""
    centres = np.stack([c.center for c in cams])
    dirs = np.stack([c.R[2] for c in cams])
    wts = np.ones(len(cams))
    p = None
    for _ in range(4):
        A = np.zeros((3, 3))
        b = np.zeros(3)
        for c, d, wt in zip(centres, dirs, wts):
            M = wt * (np.eye(3) - np.outer(d, d))
            A += M
            b += M @ c
        if np.linalg.cond(A) > 1e8:
            return p
        p = np.linalg.solve(A, b)
        off = centres - p
        res = np.linalg.norm(off - (off @ dirs.T).diagonal()[:, None] * dirs, axis=1)
        wts = 1.0 / np.maximum(res, 0.05 * max(float(np.median(res)), 1e-6) + 1e-3)
    return p


def _rig_size_problems(cams: Sequence[Camera]) -> list[RigProblem]:
    n = len(cams)
    centres = np.stack([c.center for c in cams])
    D = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    typical = float(np.median(D[np.triu_indices(n, 1)]))
    if typical > RIG_SIZE[1]:
        return [RigProblem(None, f"the {n} cameras are {typical:,.0f} m apart (the median distance between their "
                                 f"centres; a capture rig in metres spans {RIG_SIZE[0]:g}-{RIG_SIZE[1]:g} m): "
                                 f"{_unit_hint(typical)}", True)]
    if typical < RIG_SIZE[0]:
        return [RigProblem(None, f"the {n} cameras are only {typical:.3g} m apart (the median distance between their "
                                 f"centres; a capture rig in metres spans {RIG_SIZE[0]:g}-{RIG_SIZE[1]:g} m): a visual "
                                 "hull needs cameras around the subject; are the extrinsics missing (t = 0) or in "
                                 "another unit?", True)]
    out = []
    if n >= 3:
        for i, c in enumerate(cams):
            own = float(np.median(np.delete(D[i], i)))
            if own > RIG_SIZE[1]:
                out.append(RigProblem(c.name, f"camera {c.name!r} is {own:,.0f} m from the other cameras (which are "
                                              f"{typical:.3g} m apart): is its t in millimetres or centimetres?", True))
    return out


def _view_problems(cams: Sequence[Camera]) -> list[RigProblem]:
    """Each camera must face the point its rig looks at (the point nearest all optical axes)."""
    p = _axes_point(cams)
    if p is None:
        return []
    out = []
    behind = []
    for c in cams:
        uv, z = c.project_with_depth(p[None])
        if not z[0] > 0:
            behind.append(c.name)
            continue
        if not c.in_image(uv)[0]:
            out.append(RigProblem(c.name, f"camera {c.name!r} does not see the point where the rig's optical axes "
                                          f"meet ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m: it projects at pixel "
                                          f"({uv[0, 0]:.0f}, {uv[0, 1]:.0f}), outside its {c.width}x{c.height} image; "
                                          "check its rotation R", False))
    hint = (" (every camera faces away: is R the camera-to-world rotation? hullcap's is world-to-camera, "
            "x_cam = R X + t)") if len(behind) == len(cams) else ""
    for nm in behind:
        out.append(RigProblem(nm, f"camera {nm!r} looks away from the rig: the point where the cameras' optical axes "
                                  f"meet ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m is behind it; check its rotation R "
                                  f"(world-to-camera, x_cam = R X + t){hint}", True))
    return out


def rig_fingerprint(cameras: Sequence[Camera]) -> tuple:
    """A hashable key of the cameras' parameters (equal for equal rigs)."""
    return tuple((c.name, c.width, c.height, c.K.tobytes(), c.R.tobytes(), c.t.tobytes(), c.dist.tobytes())
                 for c in cameras)


@functools.lru_cache(maxsize=64)
def _problems_cached(key: tuple) -> tuple[RigProblem, ...]:
    cams = [Camera(nm, np.frombuffer(K).reshape(3, 3), np.frombuffer(R).reshape(3, 3), np.frombuffer(t), w, h,
                   np.frombuffer(d)) for nm, w, h, K, R, t, d in key]
    out: list[RigProblem] = []
    for c in cams:
        out += camera_problems(c)
    if len(cams) >= 2:
        size = _rig_size_problems(cams)
        out += size
        if not any(p.error for p in size):
            out += _view_problems(cams)
    return tuple(out)


def rig_problems(cameras: Sequence[Camera]) -> list[RigProblem]:
    """Every finding for ``cameras`` (computed once per distinct rig), errors and warnings."""
    return list(_problems_cached(rig_fingerprint(cameras)))


def check_rig(cameras: Sequence[Camera], *, where: str | None = None, warn: bool = True) -> list[RigProblem]:
    """Raise :class:`CalibrationError` for the first implausible camera (naming it, and how many
    more problems there are) and, with ``warn``, issue a :class:`HullcapWarning` for each doubtful
    one. ``where`` (e.g. the calibration file) prefixes the messages. Returns the findings."""
    found = rig_problems(cameras)
    pre = f"{where}: " if where else ""
    errors = [p for p in found if p.error]
    if errors:
        more = ""
        if len(errors) > 1:
            others = sorted({p.camera or "the rig" for p in errors[1:]})
            more = f" ({len(errors) - 1} more problem(s): {', '.join(others[:6])}{', ...' if len(others) > 6 else ''})"
        raise CalibrationError(f"{pre}{errors[0].message}{more}")
    if warn:
        for p in found:
            warnings.warn(f"{pre}{p.message}", HullcapWarning, stacklevel=2)
    return found
