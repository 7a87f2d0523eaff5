"""Is an automatic skeleton an adult's? Its bone lengths against an adult's of the subject's height.

The automatic fit (:func:`hullcap.autofit.fit_skeleton_to_hull`) reads the subject's height from
the hull's vertical extent unless it is told (``subject_height``), and scales the default body to
the hull by a free factor: a hull that is not one standing person (a seated subject on a chair,
phantom volume of a sparse rig, a crouch) gives it a skeleton of the wrong size, whose every
later frame inherits the error. The check here compares each long bone of the skeleton with the
same bone of the reference adult of the subject's height, the MakeHuman body of that height
(:func:`hullcap.autofit.default_body_points`), whose joints are defined as this skeleton's (a
table of segment lengths, e.g. Drillis & Contini's in Winter, *Biomechanics and Motor Control of
Human Movement*, table 4.1, measures between bony landmarks instead; the two are compared in
docs/design-notes/template.md). The subject's height is the given one, else the hull's
(the fit's assumption: standing upright), and then it must be an adult's too
(:data:`ADULT_HEIGHT`).
"""

from __future__ import annotations

import numpy as np

from ..errors import HullcapError

#: A bone may differ from the reference adult's by this fraction (the issue's floor).
BONE_TOLERANCE = 0.15
#: Standing heights (m) read as a person's when the height comes from the hull: wider than the
#: adult range, so that a short or a very tall subject (and the hull's few cm of hair and shoes)
#: passes, while a hull of the wrong size (a unit slip, a seated subject's) does not.
ADULT_HEIGHT = (1.20, 2.20)
#: The bones checked: (name, from point, to point), both sides where there are two.
BONES = (("thigh", "hip", "knee"), ("shank", "knee", "ankle"), ("upper arm", "shoulder", "elbow"),
         ("forearm", "elbow", "wrist"))
TRUNK = ("trunk", "pelvis", "neck")
#: A hull holding more than this many times the fitted body's volume is not one person alone
#: (a chair or other furniture fused with the subject, or the phantom volume of too few
#: cameras): a sparse rig's phantom volume and a heavy body stay well below it.
MAX_VOLUME_RATIO = 3.5


class ImplausibleSkeletonError(HullcapError):
    """The automatic skeleton's bones are not an adult's of the subject's height."""


def bone_lengths(points: np.ndarray) -> dict[str, float]:
    """``{"left thigh": m, ..., "trunk": m}`` of a skeleton's 20 points (spec order), metres."""
    from ..skeleton_spec import point_names

    P = dict(zip(point_names(), np.asarray(points, dtype=np.float64)))
    out = {}
    for side in ("left", "right"):
        for name, a, b in BONES:
            out[f"{side} {name}"] = float(np.linalg.norm(P[f"{side}_{b}"] - P[f"{side}_{a}"]))
    out[TRUNK[0]] = float(np.linalg.norm(P[TRUNK[2]] - P[TRUNK[1]]))
    return out


def plausibility(points: np.ndarray, height: float) -> dict:
    """The skeleton's bones against the reference adult of ``height`` m.

    Returns ``{"height": m, "stature": m (the height the bones imply: ``height`` times their
    median ratio), "ratios": {bone: fitted / reference}, "off": [bones whose ratio is outside
    1 +- BONE_TOLERANCE]}``.
    """
    from .body import default_body_points

    fit = bone_lengths(points)
    ref = bone_lengths(default_body_points(float(height)))
    ratios = {k: fit[k] / ref[k] for k in fit}
    off = [k for k, r in ratios.items() if abs(r - 1.0) > BONE_TOLERANCE]
    return {"height": float(height), "stature": float(height) * float(np.median(list(ratios.values()))),
            "ratios": ratios, "off": off}


def check_auto_skeleton(points: np.ndarray, *, height: float, given: bool, where: str,
                        volume_ratio: float | None = None) -> dict:
    """Raise :class:`ImplausibleSkeletonError` when the automatic skeleton ``points`` (20, 3) m is
    not an adult's of ``height`` m: a bone off by more than :data:`BONE_TOLERANCE`, (``given``
    False: the height is the hull's) a height outside :data:`ADULT_HEIGHT`, or a hull of more than
    :data:`MAX_VOLUME_RATIO` times the fitted body's volume (``volume_ratio``, the fit's). ``where``
    names the take and frame. Returns :func:`plausibility`'s report when it passes."""
    rep = plausibility(points, height)
    rep["volume_ratio"] = volume_ratio
    lo, hi = ADULT_HEIGHT
    problems = []
    if rep["off"]:
        worst = sorted(rep["off"], key=lambda k: -abs(rep["ratios"][k] - 1.0))
        problems.append("its " + ", ".join(f"{k} is {100 * bone_lengths(points)[k]:.0f} cm "
                                           f"({rep['ratios'][k]:.2f}x)" for k in worst[:3])
                        + f" against an adult's of {height:.2f} m (more than {100 * BONE_TOLERANCE:.0f} % off)")
    if not given and not lo <= height <= hi:
        problems.append(f"the hull is {height:.2f} m tall, which is not a standing adult's ({lo}-{hi} m)")
    if volume_ratio is not None and volume_ratio > MAX_VOLUME_RATIO:
        problems.append(f"the hull holds {volume_ratio:.1f} times the fitted body's volume (more than "
                        f"{MAX_VOLUME_RATIO:g}): it is not one person alone (a chair or furniture fused with the "
                        f"subject, or phantom volume of too few cameras)")
    if not problems:
        return rep
    how = "given" if given else "read from the hull, which assumes the subject stands upright"
    raise ImplausibleSkeletonError(
        f"{where}: the automatic skeleton is not plausible: {'; and '.join(problems)} (height {how}; the bones "
        f"imply a subject {rep['stature']:.2f} m tall). The hull is probably not one upright person (seated, "
        f"crouched, on a chair, or phantom volume of too few cameras). Pass the subject's standing height "
        f"(--subject-height METRES), the frame's joints (--init-joints FILE), or build the template at a frame "
        f"where the subject stands with the arms clear of the body (--init-frame N)")
