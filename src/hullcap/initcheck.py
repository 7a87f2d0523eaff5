"""Given initial joints checked against the template frame's hull, before the template is built.

A joints file (``--init-joints``) fixes the skeleton's bone lengths for the whole take, so a
file in another unit, another world frame, shifted, with a point misplaced or with left and right
swapped gives a wrong result from the first frame to the last. :func:`check_init_joints` reads
the 20 points (spec order, metres) and the frame's visual hull and raises a
:class:`~hullcap.errors.TakeError` that names the file, the points at fault, what is wrong and
what to do:

- *units*: the points' spread (RMS distance to their centre) against the hull voxels' spread;
  a ratio near 1000, 100 or 39.4 names millimetres, centimetres or inches;
- *placement*: most points (or several joint centres) outside the hull: when the hull stands
  upright and the points' body axis (pelvis -> neck) lies horizontal the file looks y-up;
  otherwise the message gives the shortest shift that brings them in (:func:`fit_translation`),
  or, when none does and the points span more (or much less) than the hull
  (:func:`extent_ratio`), says they are scaled, or says that nothing fits;
- *a point off*: a few points far outside a hull that holds the rest (named, with distances);
  bones that leave the hull though their points lie in it; left and right bones of very
  different lengths;
- *left and right*: the hip line against the shoulder line (a torso does not turn by more than a
  right angle), and the legs' handedness: the lateral axis of each leg, from the shank and the
  foot (and from the thigh and the shank when the knee is bent), points to the subject's left in
  the body frame of :func:`hullcap.skeleton.body_frame` for any flexion of hip, knee and ankle;
  with the names swapped it points to the (named) right. Both cues must agree for the error; a
  single foot turned backwards, or feet and knees that disagree, is a warning.

A point outside the hull but inside the silhouettes of all cameras but one is where the hull
lost a part (a hole in one mask), not a misplaced point, and is not blamed on the file.
The hull contains the body, so a point of a correct file lies inside it up to the carving's
voxel and the body's surface points (hand, toe and head ends). Only reads its inputs.
"""

from __future__ import annotations

import numpy as np

from .errors import TakeError

__all__ = ["check_init_joints", "extent_ratio", "hip_shoulder_cos", "leg_handedness", "outside_distance", "spread_ratio"]


def outside_distance(points: np.ndarray, centers: np.ndarray, voxel_size: float, tree=None) -> np.ndarray:
    """(K,) metres from each point (K, 3) to the hull (voxel centres (N, 3)); 0 inside a voxel."""
    from scipy.spatial import cKDTree

    tree = cKDTree(centers) if tree is None else tree
    d, _ = tree.query(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    return np.maximum(d - 0.5 * np.sqrt(3.0) * voxel_size, 0.0)


def silhouette_misses(points: np.ndarray, views, tol_px: int = 2) -> np.ndarray:
    """(K,) int: for each point (K, 3), the cameras of ``views`` ((camera, mask or None) pairs)
    whose silhouette does not hold its projection within ``tol_px`` pixels (out of the image or
    behind the camera counts as a miss); cameras without a mask are left out."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    miss = np.zeros(len(P), dtype=np.int64)
    for cam, mask in views:
        if mask is None:
            continue
        uv = cam.project(P)
        ok = cam.in_image(uv)
        h, w = mask.shape
        for k in range(len(P)):
            if not ok[k]:
                miss[k] += 1
                continue
            u, v = (int(x) for x in np.rint(uv[k]))
            win = mask[max(v - tol_px, 0):min(v + tol_px + 1, h), max(u - tol_px, 0):min(u + tol_px + 1, w)]
            miss[k] += not win.any()
    return miss


def fit_translation(points: np.ndarray, centers: np.ndarray, voxel_size: float, tree=None,
                    iterations: int = 50) -> np.ndarray:
    """(3,) m: a translation that brings ``points`` (K, 3) into the hull (voxel centres (N, 3)):
    steps by the mean offset of the outside points to their nearest voxel, until none is out (so
    about the shortest such move: the points end at the hull's surface)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(centers) if tree is None else tree
    t = np.zeros(3)
    for _ in range(iterations):
        q = points + t
        d, j = tree.query(q)
        out = d > voxel_size
        if not out.any():
            break
        t = t + (centers[j[out]] - q[out]).mean(axis=0)
    return t


def _spread(x: np.ndarray) -> float:
    """RMS distance (m) of the rows of ``x`` (K, 3) to their mean."""
    return float(np.sqrt(np.mean(np.sum((x - x.mean(axis=0)) ** 2, axis=1))))


def spread_ratio(points: np.ndarray, centers: np.ndarray) -> float:
    """The points' spread over the hull voxels' spread (about 1 for a body's joints in its hull)."""
    return _spread(points) / max(_spread(centers), 1e-12)


def extent_ratio(points: np.ndarray, centers: np.ndarray, voxel_size: float) -> float:
    """The largest ratio of the points' (K, 3) extent to the hull voxels' (N, 3) extent (plus a
    voxel) along the hull's principal axes: about 1 or less for a body's joints in its hull."""
    c0 = centers.mean(axis=0)
    _, evec = np.linalg.eigh(np.cov((centers - c0).T))
    hp = (centers - c0) @ evec
    pp = (np.asarray(points, dtype=np.float64) - c0) @ evec
    span_h = hp.max(axis=0) - hp.min(axis=0) + voxel_size
    return float(np.max((pp.max(axis=0) - pp.min(axis=0)) / np.maximum(span_h, 1e-9)))


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def hip_shoulder_cos(points: np.ndarray, names: list[str]) -> float:
    """Cosine of the angle between the left->right hip and left->right shoulder directions."""
    i = {n: k for k, n in enumerate(names)}
    a = points[i["right_hip"]] - points[i["left_hip"]]
    b = points[i["right_shoulder"]] - points[i["left_shoulder"]]
    return float(_unit(a) @ _unit(b))


def leg_handedness(points: np.ndarray, names: list[str]) -> dict[str, tuple[float, float]]:
    """Per leg (``"left"``, ``"right"``): ``(foot, knee)`` handedness cues in [-1, 1].

    foot: ``((knee - ankle) x (toe - ankle)) . (-right)`` over the two lengths, right the body
    frame's subject-right axis: the shank's up crossed with the foot's forward is the subject's
    left, whatever the flexion of hip, knee and ankle (rotations about that axis). knee:
    ``((hip - knee) x (ankle - knee)) . right`` likewise (the knee bends forward), large only
    when the knee is bent. Both change sign when left and right are swapped.
    """
    from .skeleton import body_frame

    i = {n: k for k, n in enumerate(names)}
    right = body_frame(points, names)[:, 0]
    out = {}
    for side in ("left", "right"):
        hip, knee, ankle, toe = (points[i[f"{side}_{p}"]] for p in ("hip", "knee", "ankle", "toe_end"))
        a, f = knee - ankle, toe - ankle
        u, d = hip - knee, ankle - knee
        foot = float(np.cross(a, f) @ -right / max(np.linalg.norm(a) * np.linalg.norm(f), 1e-12))
        kn = float(np.cross(u, d) @ right / max(np.linalg.norm(u) * np.linalg.norm(d), 1e-12))
        out[side] = (foot, kn)
    return out


#: A point this far (m) outside the hull cannot be the subject's (the hull contains the body).
FAR = 0.15
#: A joint centre (not an end point: head top, hand and toe ends) this far (m) outside the hull
#: is off; the ends lie on the body's surface and are judged by :data:`FAR` alone.
OFF = 0.05
#: The spread ratio (:func:`spread_ratio`) of a body's joints in its own hull.
TYPICAL_SPREAD_RATIO = 1.45
#: Spread ratios outside this range are not the take's units.
SPREAD_RATIO_RANGE = (0.5, 4.0)
#: Left and right bones whose lengths differ by more than this factor are not one body's.
ASYMMETRY = 1.5
#: A foot handedness sum (both legs, :func:`leg_handedness`) below this is a swapped body.
SWAPPED_FEET = -0.5
#: One foot's handedness below this, the other's not, is a foot turned backwards.
BACKWARD_FOOT = -0.3
#: Points whose extent is this many times the hull's (or this many times smaller) are scaled
#: (:func:`extent_ratio`; a body's joints span about 0.95 of its hull).
SCALED = 1.12
_ENDS = ("head_top",)
#: A point outside the silhouettes of at least this many cameras (or of all, with fewer) is not
#: the subject's: a hole in one mask removes a part from the hull while its joints stay right.
MISSES = 2
#: where along an end point's bone (from its joint) :func:`_end_bones_seen` looks
END_BONE_AT = 0.5


def _vec(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in v) + ") m"


def _is_end(name: str) -> bool:
    return name in _ENDS or name.endswith("_end")


def _check_units(points, centers, where, units):
    rho = spread_ratio(points, centers)
    lo, hi = SPREAD_RATIO_RANGE
    if lo <= rho <= hi:
        return
    from .take import JOINT_UNITS

    raw = rho / TYPICAL_SPREAD_RATIO * JOINT_UNITS.get(units or "m", 1.0)  # file numbers per hull metre
    guess = min(JOINT_UNITS, key=lambda u: abs(np.log(raw / JOINT_UNITS[u])))
    said = f'the file says "units": "{units}"' if units else "the file gives no units (metres)"
    span = f"the points spread {rho / TYPICAL_SPREAD_RATIO:.3g} times as wide as the hull"
    if abs(np.log(raw / JOINT_UNITS[guess])) < np.log(2.0) and guess != (units or "m"):
        name = {"m": "metres", "cm": "centimetres", "mm": "millimetres", "in": "inches"}[guess]
        raise TakeError(f'{where}: the points look like {name} ({span}; {said}): set "units": "{guess}" '
                        f"in the file or convert the points to metres")
    raise TakeError(f"{where}: the points are not at the scale of the hull ({span}; {said}): give them in "
                    f'the take\'s world units ("units": m, cm, mm or in), or use --init-joints auto')


def _hull_axis(centers: np.ndarray) -> tuple[np.ndarray, float]:
    """The hull's long axis (3,) (unit) and its elongation (largest over second variance)."""
    ev, evec = np.linalg.eigh(np.cov((centers - centers.mean(axis=0)).T))
    return evec[:, 2], float(ev[2] / max(ev[1], 1e-12))


def _misplaced(points, centers, voxel_size, d, names, where, bad, tree):
    """Raise the message for points that do not lie in the hull as a body (``bad`` names them)."""
    i = {n: k for k, n in enumerate(names)}
    up = _unit(points[i["neck"]] - points[i["pelvis"]])
    axis, elong = _hull_axis(centers)
    upright = elong > 2.0 and abs(axis[2]) > 0.8
    head = (f"{where}: the joints do not lie in the hull ({len(bad)} of {len(names)} points outside it, up to "
            f"{d.max():.2f} m: {', '.join(bad[:6])}{', ...' if len(bad) > 6 else ''})")
    if upright and abs(up[2]) < 0.5:
        along = "xyz"[int(np.argmax(np.abs(up)))]
        raise TakeError(f"{head}: their body axis (pelvis -> neck) lies horizontal, along {along}, while the hull "
                        f"stands upright along z: the file looks {along}-up, hullcap's world is z-up; rotate the "
                        f"points into the take's world (y-up to z-up: (x, y, z) -> (x, -z, y)), or use "
                        f"--init-joints auto")
    if upright and up[2] < -0.5:
        raise TakeError(f"{head}: their body axis (pelvis -> neck) points down while the hull stands upright: "
                        f"the file's world is upside down (z down?); hullcap's world is z-up, or use "
                        f"--init-joints auto")
    t = fit_translation(points, centers, voxel_size, tree)
    moved = outside_distance(points + t, centers, voxel_size, tree)
    if np.count_nonzero(moved > OFF) <= 1:
        raise TakeError(f"{head}: they are shifted: moved by {_vec(t)} (at least {np.linalg.norm(t):.2f} m) they fit it "
                        f"(another frame, take or world origin): give this frame's joints in the take's world "
                        f"(metres, z up), or use --init-joints auto")
    ratio = extent_ratio(points, centers, voxel_size)
    if not 1.0 / SCALED < ratio < SCALED:
        raise TakeError(f"{head}: the skeleton is {ratio:.2f}x the hull's extent (a body's joints lie inside it, at "
                        f"most about 1x): the points are scaled; check --init-joints units (\"units\" in the file) "
                        f"or pass --subject-height, or use --init-joints auto")
    raise TakeError(f"{head}; the hull's centre lies {_vec(centers.mean(axis=0) - points.mean(axis=0))} from the "
                    f"points' and no shift fits them: the points are of another pose, frame or take; give this "
                    f"frame's joints in the take's world (metres, z up), or use --init-joints auto")


def _silhouettes(views):
    """``seen(P) -> (K,) bool``: the frame's silhouettes hold each point (K, 3) in all cameras but
    fewer than :data:`MISSES`; all False without ``views``. A point outside the hull but seen so
    is where the hull lost a part (a hole in one mask), not a misplaced point: the template's own
    checks report that part. The views (a list or a callable giving it) are read at the first call."""
    cache = []

    def seen(P):
        if views is None:
            return np.zeros(len(P), dtype=bool)
        if not cache:
            cache.append(views() if callable(views) else list(views))
        n_views = sum(m is not None for _, m in cache[0])
        return silhouette_misses(P, cache[0]) < min(MISSES, n_views)
    return seen


def _end_bones_seen(points, names, which, seen) -> np.ndarray:
    """(K,) bool: for the end points among ``which`` (hand and toe tips, the head top), whether
    their bone is seen: the point :data:`END_BONE_AT` of the way from its joint to it lies in the
    silhouettes as :func:`_silhouettes` asks. An end sits on the body's surface, where an eroded
    or holed mask loses it first, and the hull with it; its bone still shows where it is."""
    out = np.zeros(len(names), dtype=bool)
    ends = [(a, b) for a, b in _bones(names) if which[b] and _is_end(names[b])]
    if ends:
        a, b = np.array(ends).T
        out[b] = seen(points[a] + END_BONE_AT * (points[b] - points[a]))
    return out


def _check_placement(points, centers, voxel_size, names, where, tree, seen):
    d = outside_distance(points, centers, voxel_size, tree)
    far = d > FAR
    off = (d > OFF) & ~np.array([_is_end(n) for n in names])
    if (far | off).any():
        ok = seen(points)
        far &= ~ok & ~_end_bones_seen(points, names, far & ~ok, seen)
        off &= ~ok
    n_joints = sum(not _is_end(n) for n in names)
    order = [names[k] for k in np.argsort(-d) if far[k] or off[k]]
    if far.sum() > len(names) // 2 or off.sum() >= max(3, n_joints // 5):
        _misplaced(points, centers, voxel_size, d, names, where, order, tree)
    if far.any():
        listed = ", ".join(f"{names[k]} {d[k]:.2f} m" for k in np.argsort(-d) if far[k])
        raise TakeError(f"{where}: {'a point lies' if far.sum() == 1 else 'points lie'} far outside the hull "
                        f"and the silhouettes ({listed}; the others fit): misplaced in the file; correct "
                        f"{'it' if far.sum() == 1 else 'them'}, or use --init-joints auto")
    if off.any():
        import warnings

        from .errors import HullcapWarning

        listed = ", ".join(f"{names[k]} {d[k]:.2f} m" for k in np.argsort(-d) if off[k])
        warnings.warn(f"{where}: joint centres outside the hull and the silhouettes ({listed}; a joint lies "
                      f"inside the body): check those points in the file", HullcapWarning, stacklevel=4)


def _bones(names: list[str]) -> list[tuple[int, int]]:
    """(proximal, distal) point indices of the skeleton's bones (spec segments)."""
    from .skeleton_spec import load_spec

    spec = load_spec()
    i = {n: k for k, n in enumerate(names)}
    out = []
    for s in spec["segments"]:
        ends = [c["joint"] for c in spec["segments"] if c.get("parent") == s["name"]]
        ends += [s["end"]] if s.get("end") else []
        out += [(i[s["joint"]], i[e]) for e in ends]
    return out


def _check_bones(points, centers, voxel_size, names, where, tree, seen):
    bones = _bones(names)
    t = np.linspace(0.1, 0.9, 9)[:, None, None]
    a, b = points[[p for p, _ in bones]], points[[q for _, q in bones]]
    S = (a + t * (b - a)).reshape(-1, 3)
    d = outside_distance(S, centers, voxel_size, tree)
    # an end bone's outer part is thin and at the surface, where an eroded or holed mask loses it
    # first (see _end_bones_seen): only its inner part is asked to lie in the body
    tip = (t[:, :, 0] > END_BONE_AT) & np.array([_is_end(names[q]) for _, q in bones])[None, :]
    d[tip.reshape(-1)] = 0.0
    if (d > FAR).any():
        d[d > FAR] *= ~seen(S[d > FAR])
    d = d.reshape(len(t), -1).max(axis=0)
    bad = [k for k in np.argsort(-d) if d[k] > FAR]
    if bad:
        listed = ", ".join(f"{names[bones[k][0]]} -> {names[bones[k][1]]} {d[k]:.2f} m" for k in bad)
        raise TakeError(f"{where}: bones pass outside the hull and the silhouettes though their points lie in it "
                        f"({listed}): the points are joined wrongly, left and right points mixed up?; correct "
                        f"them, or use --init-joints auto")


def _check_symmetry(points, names, where):
    """Left and right bones of very different lengths: a point of one of them is misplaced."""
    length = {(names[a], names[b]): float(np.linalg.norm(points[b] - points[a])) for a, b in _bones(names)}
    bad = []
    for a, b in [bn for bn in length if bn[1].startswith("left_")]:
        ra, rb = (n.replace("left_", "right_") for n in (a, b))
        lo, hi = sorted((length[(a, b)], length[(ra, rb)]))
        if hi > ASYMMETRY * max(lo, 1e-6):
            long_ = (a, b) if length[(a, b)] > length[(ra, rb)] else (ra, rb)
            bad.append(f"{long_[0]} -> {long_[1]} {hi:.2f} m against {lo:.2f} m on the other side")
    if bad:
        raise TakeError(f"{where}: left and right bones differ in length ({'; '.join(bad)}): a point of those bones "
                        f"is misplaced in the file; correct it, or use --init-joints auto")


def _check_sides(points, names, where):
    from .errors import HullcapError

    c = hip_shoulder_cos(points, names)
    if c < 0.0:
        raise TakeError(f"{where}: left and right are swapped between the hips and the shoulders (the left_hip -> "
                        f"right_hip and left_shoulder -> right_shoulder directions are "
                        f"{np.degrees(np.arccos(np.clip(c, -1, 1))):.0f} degrees apart; a torso does not turn past "
                        f"90): swap the left_ and right_ names of the legs or of the arms")
    try:
        cues = leg_handedness(points, names)
    except HullcapError as exc:  # degenerate torso points: no body frame
        raise TakeError(f"{where}: {exc}") from None
    feet = cues["left"][0] + cues["right"][0]
    knees = cues["left"][1] + cues["right"][1]
    if feet < SWAPPED_FEET and knees <= 0.0:
        raise TakeError(f"{where}: left and right are swapped: both feet point backwards (toe ends behind the "
                        f"ankles) and the knees bend backwards in the body frame of these names (forward = up x "
                        f"right, right = left_hip -> right_hip); swap every left_ and right_ name in the file")
    import warnings

    from .errors import HullcapWarning

    if feet < SWAPPED_FEET:
        warnings.warn(f"{where}: both feet point backwards in the body frame of these names (toe ends behind the "
                      f"ankles; forward = up x right, right = left_hip -> right_hip) though the knees bend "
                      f"forwards: left and right may be swapped in the file", HullcapWarning, stacklevel=3)
        return
    for side, other in (("left", "right"), ("right", "left")):
        if cues[side][0] < BACKWARD_FOOT and cues[other][0] > -BACKWARD_FOOT:
            warnings.warn(f"{where}: the {side} foot points backwards ({side}_toe_end behind {side}_ankle in the "
                          f"body frame) while the {other} points forwards: check the {side} leg's points",
                          HullcapWarning, stacklevel=3)


def check_init_joints(points: np.ndarray, hull, where: str, names: list[str] | None = None,
                      units: str | None = None, views=None) -> None:
    """Raise :class:`TakeError` (or warn) when ``points`` (20, 3) metres do not fit ``hull``.

    where: the joints' source for the message (the file, or the ground truth and frame);
    names: the points' names (default the spec's order); units: the file's ``"units"`` (for the
    units message); views: the frame's (camera, mask or None) pairs, or a callable giving them
    (read only when a point lies outside the hull), so that a part the hull lost is not blamed
    on the joints. Checks, in order: units, placement (y-up, shifted), points far outside, bones
    outside, left and right; the first failure raises.
    """
    from scipy.spatial import cKDTree

    from .skeleton_spec import point_names

    names = point_names() if names is None else list(names)
    P = np.asarray(points, dtype=np.float64).reshape(len(names), 3)
    C = hull.centers
    h = float(hull.grid.voxel_size)
    _check_units(P, C, where, units)
    tree = cKDTree(C)
    seen = _silhouettes(views)
    _check_placement(P, C, h, names, where, tree, seen)
    _check_bones(P, C, h, names, where, tree, seen)
    _check_symmetry(P, names, where)
    _check_sides(P, names, where)
