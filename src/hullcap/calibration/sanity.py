"""Sanity of an imported rig: its unit (camera distances of a room), its world (z up or a camera's
frame), turning a world to z up, and intrinsics matched to the media's image size.

Every format can be read in the wrong unit (``--units``) or in a world that is one camera's frame
(Pose2Sim and anipose calibrate against the first camera when no board is on the floor: camera 0
at the origin, identity rotation, y down). hullcap's world is metres with z up
(``docs/cameras.md``), so an import checks both once, before it writes anything.
"""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ..cameras import Camera
from ..errors import CalibrationError, HullcapWarning
from .detect import UNITS
from .world import similarity_transform, transform_world

#: Plausible median distance between two cameras of a human capture rig, metres (a room).
RIG_DISTANCE = (0.5, 50.0)
#: ``--up`` values: the calibration world's axis that points up (``cameras``: estimated as the
#: mean of the cameras' image-up directions, for rigs of upright cameras).
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z", "cameras")
#: A world whose cameras' mean image-up direction is farther than this from +z is not z up (degrees).
UP_TOLERANCE_DEG = 45.0


def median_camera_distance(cams: Sequence[Camera]) -> float:
    """The median distance between two camera centres (the rig's unit); 0 for one camera."""
    c = np.stack([cam.center for cam in cams])
    d = np.linalg.norm(c[:, None] - c[None], axis=2)[np.triu_indices(len(cams), 1)]
    return float(np.median(d)) if d.size else 0.0


def check_rig_scale(cams: Sequence[Camera], where: str, units: str | None = None) -> float:
    """Refuse a rig whose cameras are not a room apart (:data:`RIG_DISTANCE`); returns the distance.

    ``units``: the ``--units`` the file was read with (None: the format's own). The error names
    the unit that would bring the rig into a room, from the distance in the file's own numbers.
    """
    d = median_camera_distance(cams)
    if len(cams) < 2 or RIG_DISTANCE[0] <= d <= RIG_DISTANCE[1]:
        return d
    native = d / UNITS.get(units or "m", 1.0)
    fits = [u for u in UNITS if RIG_DISTANCE[0] <= native * UNITS[u] <= RIG_DISTANCE[1]]
    given = f" read with --units {units}" if units else ""
    hint = (f"pass --units {fits[0]}" if fits else "no unit of m, cm or mm makes it a room: check the translations")
    raise CalibrationError(
        f"{where}: the {len(cams)} cameras are a median {d:,.4g} m apart{given} (a capture room is "
        f"{RIG_DISTANCE[0]:g}-{RIG_DISTANCE[1]:g} m): {hint}")


def camera_frame_world(cams: Sequence[Camera], tol: float = 1e-6) -> str | None:
    """The name of the camera whose frame the world is (at the origin with identity rotation), or None."""
    for c in cams:
        scale = max(1.0, float(np.abs(c.t).max()))
        if np.abs(c.R - np.eye(3)).max() <= tol and np.abs(c.t).max() <= tol * scale:
            return c.name
    return None


def cameras_up(cams: Sequence[Camera]) -> np.ndarray:
    """(3,) unit vector: the mean of the cameras' image-up directions in the world (``-R[1]``).

    Rigs stand their cameras upright (rolled by less than a right angle), so this is the room's up.
    """
    v = -np.sum([c.R[1] for c in cams], axis=0)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.array([0.0, 0.0, 1.0])


def _axis(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def rotation_to_z(a: np.ndarray) -> np.ndarray:
    """(3, 3) the shortest proper rotation taking the unit vector ``a`` to +z (180° about x for -z)."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    z = np.array([0.0, 0.0, 1.0])
    c = float(a @ z)
    if c < -1 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    v = np.cross(a, z)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def up_direction(cams: Sequence[Camera], up: str) -> np.ndarray:
    """(3,) the calibration world's up for ``--up`` (:data:`UP_AXES`)."""
    if up not in UP_AXES:
        raise CalibrationError(f"--up {up!r}: expected one of {', '.join(UP_AXES)}")
    return cameras_up(cams) if up == "cameras" else _axis(up)


def turn_up(cams: Sequence[Camera], up: str) -> tuple[list[Camera], np.ndarray]:
    """The cameras in the world turned so that ``up`` (:data:`UP_AXES`) becomes +z, and the (3, 3)
    rotation applied (``X_new = Q X_old``). Pixels are unchanged."""
    Q = rotation_to_z(up_direction(cams, up))
    return transform_world(cams, similarity_transform(Q)), Q


def world_up_warning(cams: Sequence[Camera], where: str) -> str | None:
    """A message (also issued as a :class:`HullcapWarning`) when the world is not z up: a camera's
    frame, or cameras whose mean image-up is far from +z; it names the ``--up`` to pass. None if z up."""
    up = cameras_up(cams)
    angle = float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
    own = camera_frame_world(cams)
    if own is None and angle <= UP_TOLERANCE_DEG:
        return None
    k = int(np.argmax(np.abs(up)))
    axis = ("+" if up[k] > 0 else "-") + "xyz"[k]
    what = (f"the calibration's world is camera {own!r}'s frame (at the origin with identity rotation: x right, "
            "y down, z forward)" if own is not None else
            f"the calibration's world is not z up (the cameras' mean up direction is {angle:.0f}° from +z, nearest {axis})")
    msg = (f"{where}: {what}; hullcap's world is z up: pass --up={axis} (or --up cameras) to turn it, and --floor "
           "to put the floor under the subject")
    warnings.warn(msg, HullcapWarning, stacklevel=2)
    return msg


def match_media_size(cam: Camera, width: int, height: int, where: str) -> tuple[Camera, bool]:
    """The camera for media of ``width x height`` pixels, and whether its intrinsics were rescaled.

    Same size: as is. Same aspect ratio exactly (``w * H == W * h``): K is scaled to the media
    (``f' = s f``, ``c' = s (c + 0.5) - 0.5``: pixel centres at integers), distortion and pose kept.
    Anything else (a rotated or cropped video) is a :class:`CalibrationError` naming the camera.
    """
    if (cam.width, cam.height) == (width, height):
        return cam, False
    if cam.width * height != width * cam.height:
        rot = " (the video is rotated against the calibration: portrait vs landscape)" if (
            (cam.width - cam.height) * (width - height) < 0) else " (cropped media?)"
        raise CalibrationError(f"{where}: camera {cam.name!r} is calibrated at {cam.width}x{cam.height} but its media "
                               f"are {width}x{height}, another aspect ratio{rot}: calibrate at the media's size")
    s = width / cam.width
    K = cam.K.copy()
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 1] *= s
    K[0, 2] = s * (K[0, 2] + 0.5) - 0.5
    K[1, 2] = s * (K[1, 2] + 0.5) - 0.5
    return cam.copy(K=K, width=width, height=height), True
