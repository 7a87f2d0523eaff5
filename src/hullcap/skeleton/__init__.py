"""The articulated skeleton: 15 segments, 14 joints, 42 DOF, product-of-exponentials kinematics.

The structure (segments, their proximal joint points, DOF axes and limits, named points) comes
from the spec file ``data/skeleton.json`` (:mod:`hullcap.skeleton_spec`); the geometry (where the
joints are) comes from 20 named points of a rest configuration, e.g. a user's joints file at
frame 0 or the body model's rig.

Pose vector ``chi`` (42,) = ``(tx, ty, tz, θ1 … θ39)``: the global translation (metres) and then
the rotation angles (radians) of the joints in the order of the spec's ``dofs`` table, the root
joint (``pelvis``, the global rotation) first. :attr:`Skeleton.dof_names` spells it out
(``tx, ty, tz, pelvis_rz, pelvis_ry, pelvis_rx, waist_rz, …``).

Kinematics (paper eqs. 1–3): every rotational DOF is a revolute twist with unit axis
``ω = R_b @ axis`` through its joint centre ``J`` in the rest configuration, where ``R_b`` is the
body frame of the rest points (columns: subject right, forward, up). Its exponential is
``[[exp(ω̂θ), (I − exp(ω̂θ)) J], [0, 1]]``. A segment's transform is the product of the
exponentials of all DOFs from the root down to its own joint, in order (a joint's DOFs in their
listed order, the first outermost), and then the global translation is added. ``chi = 0`` is the
rest configuration: every transform is the identity. Transforms map rest-configuration world
coordinates of a segment to posed world coordinates.

A joint point moves with the segment it is the proximal joint of (the same as moving with its
parent, since the joint's own rotations fix it); an end point (``head_top``, hand and toe ends)
with the segment that names it as ``end``.

Signs follow the right-hand rule about the body-frame axes: with x the subject's right, hip and
elbow flexion and ankle dorsiflexion are positive, knee flexion and forward bending negative.

Modules:

- :mod:`~hullcap.skeleton.model`: :class:`Skeleton` (structure, rest points, markers);
- :mod:`~hullcap.skeleton.limits`: the DOF table, anatomical limits and rest angles, clipping;
- :mod:`~hullcap.skeleton.kinematics`: :meth:`Skeleton.fk` (numba), :meth:`Skeleton.fk_reference`
  (its numpy twin), the Jacobian;
- :mod:`~hullcap.skeleton.joints`: joint angles from rotations, :meth:`Skeleton.untwist`;
- :mod:`~hullcap.skeleton.fitting`: :meth:`Skeleton.fit_points` (numba Levenberg–Marquardt,
  scipy's ``least_squares`` as the reference solver);
- :mod:`~hullcap.skeleton.kernels`: the numba kernels;
- :mod:`~hullcap.skeleton.geometry`: the body frame and small rotation helpers.
"""

from .geometry import body_frame
from .joints import HINGE_SEGMENTS
from .model import SegmentPoints, Skeleton

__all__ = ["HINGE_SEGMENTS", "SegmentPoints", "Skeleton", "body_frame"]
