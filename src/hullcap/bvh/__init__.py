"""BVH motion files: reading, writing, forward kinematics, frame selection and resampling.

A :class:`Motion` holds a BVH file as it is: the joint hierarchy (names, parents, offsets in the
file's units), each joint's channels in file order and the raw channel values ``(F, C)`` (degrees
for rotations, file units for positions). :func:`read_bvh` / :func:`write_bvh` round-trip it
exactly (floats are written with ``repr``, the shortest text that reads back to the same double).

BVH conventions used here (those of the format's usual readers: Blender, MotionBuilder):

- a joint's local transform is ``T(offset + position channels) @ R``, where ``R`` is the product
  of its rotation channels in file order, e.g. ``Zrotation Yrotation Xrotation`` gives
  ``R = Rz(a) @ Ry(b) @ Rx(c)`` (intrinsic rotations, angles in degrees);
- a joint's global transform is its parent's global transform times its local one.

:func:`fk` returns frames in hullcap's world: metres, right-handed, z up. A y-up BVH (the default,
and what CMU/MotionBuilder files are) rests facing +z with +x on the subject's *left*; the world
rests the body facing +y with +x on the subject's right, so the conversion is the proper rotation
``world = (-x, z, y)`` (180 degrees about the (0, 1, 1) axis), which maps the BVH rest facing onto
the rig's rest facing.

Modules: :mod:`.motion` (the container), :mod:`.parse` and :mod:`.write` (the text format),
:mod:`.kinematics` (forward kinematics), :mod:`.frames` (frame selection, resampling).
"""

from .motion import CMU_UNIT, CHANNEL_NAMES, CANONICAL_CHANNELS, MAX_DEPTH, Motion
from .parse import parse_bvh, read_bvh
from .write import format_bvh, write_bvh
from .kinematics import FKResult, channel_rotations, fk, guess_scale, rest_fk, rest_positions, rest_values, up_rotation
from .frames import nearest_euler, resample, select_frames

__all__ = [
    "CMU_UNIT",
    "CHANNEL_NAMES",
    "Motion",
    "FKResult",
    "read_bvh",
    "write_bvh",
    "parse_bvh",
    "format_bvh",
    "fk",
    "rest_fk",
    "rest_positions",
    "rest_values",
    "guess_scale",
    "up_rotation",
    "select_frames",
    "resample",
    "channel_rotations",
    "MAX_DEPTH",
    "nearest_euler",
]
