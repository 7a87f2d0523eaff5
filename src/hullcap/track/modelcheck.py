"""The posed skeleton checked against the evidence: every camera's silhouette, the body's extent
and its handedness (:func:`check_model`, :func:`frame0_verdict`).

The label-free confidence of :mod:`hullcap.track.confidence` compares the posed *template* with
the hull; at the template frame the template is that hull, labelled by the skeleton, so a wrong
skeleton (too large, a joint misplaced, left and right swapped) agrees with it perfectly. The
checks here look at the skeleton itself, which the template does not make right:

- **per camera, per limb** (``outside`` (C, S)): the fraction of the sample points along segment
  ``s``'s bones (:data:`ALONG` of each bone) whose projection in camera ``c`` falls outside its
  silhouette by more than :data:`SLACK_M` metres at the point's depth (and :data:`TOL_PX`
  pixels). A joint lies inside the body, so a correct bone's points lie inside every
  silhouette; a point is *out* when at least :data:`MISSES`
  cameras say so (one bad mask, or a camera that does not see it, is not enough), and
  ``limb_out[s]`` is the fraction of segment ``s``'s points that are out;
- **unexplained silhouette** (``unexplained`` (C,)): the fraction of each camera's silhouette
  pixels (a regular subsample, at most :data:`N_PIXELS`) farther than :data:`REACH_M` metres
  (the pixel distance times depth over focal length) from every projected bone but nearer than
  :data:`NEAR_M` (farther is a blob or another object, not the body): a limb near the skeleton
  that it does not reach. The summary ``sil_unexplained`` is the :data:`MISSES`-th largest
  over cameras (one camera's blob is not a lost limb);
- **extent** (``extent_ratio``, :func:`hullcap.initcheck.extent_ratio`): the skeleton's points'
  extent over the hull's along the hull's principal axes, the largest of the three: the points
  lie in the body, so no more than about 1;
- **bone lengths** (``asymmetry``): the largest ratio of a left bone's length to its right
  twin's (one body's sides are alike; a joint moved along its limb keeps the bones inside the
  silhouettes but not their lengths);
- **handedness** (``handedness``, ``handedness_swapped``): the legs' cues of
  :func:`hullcap.initcheck.leg_handedness` (toes in front of the ankles, knees bending forwards
  in the body frame of the names) summed, for the names as given and with every left and right
  exchanged. The two labellings put the same points in the same places, so the silhouettes
  score them alike; the body's front tells them apart, and the swapped labelling scoring as
  well or better means the names are swapped.

:func:`model_penalty` folds the per-frame terms (limbs out, unexplained silhouette, handedness,
asymmetry; :func:`frame_terms`) into the reported confidence
(:func:`hullcap.track.confidence.confidence`); :func:`frame0_verdict` turns the template frame's
check into an error (sure: the check cannot fail on a correct skeleton) or a warning (likely),
each saying what is wrong and what to do. One frame costs one projection of ``19 × 9`` points
and a point-to-segment distance of at most ``N_PIXELS × 19`` pairs per camera, vectorised.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["ALONG", "MISSES", "N_PIXELS", "REACH_M", "SLACK_M", "TOL_PX", "RunChecks", "bone_segments", "check_model",
           "frame0_verdict", "frame_terms", "model_penalty", "raise_or_warn", "swap_names"]

#: Positions along each bone (fractions from its proximal joint) that are checked.
ALONG = np.linspace(0.1, 0.9, 9)
#: Pixels a projected bone point may lie outside the silhouette (mask and calibration error).
TOL_PX = 3
#: Metres a projected bone point may lie outside the silhouette (at its depth): a joint a few
#: centimetres off (an automatic fit's foot, a calibration error) is not a wrong model.
SLACK_M = 0.04
#: A point is out (a pixel unexplained) when at least this many cameras say so.
MISSES = 2
#: At most this many silhouette pixels per camera are tested for being explained.
N_PIXELS = 800
#: A silhouette pixel farther than this (m, at the body's depth) from every bone is unexplained.
REACH_M = 0.16
#: Silhouette pixels farther than this (m) from every bone are not the subject's (a blob, another
#: object): only the band between :data:`REACH_M` and this is a limb the skeleton misses.
NEAR_M = 0.45
#: Frame 0: a limb with this fraction of its bone points out is surely misplaced (an error).
LIMB_SURE = 0.5
#: Frame 0: a limb with this fraction out is likely misplaced (a warning).
LIMB_LIKELY = 0.25
#: Frame 0: the skeleton this many times the hull's extent is surely too large (an error).
EXTENT_SURE = 1.15
#: Frame 0: this many times the hull's extent is likely too large (a warning).
EXTENT_LIKELY = 1.07
#: Frame 0: this fraction of silhouette unexplained in two cameras is a part the skeleton misses.
UNEXPLAINED_LIKELY = 0.06
#: Frame 0: left and right bones this many times apart are likely misplaced (a warning); the
#: file check's :data:`hullcap.initcheck.ASYMMETRY` is sure (an error).
ASYMMETRY_LIKELY = 1.3
#: A segment whose bone points are all out costs the confidence this much (confidence terms).
LIMB_WEIGHT = 1.0
#: An unexplained silhouette fraction of this size costs as much as a limb wholly out.
UNEXPLAINED_SCALE = 0.25
#: A handedness this far below 0 (the swapped labelling's front fits this much better) costs as
#: much as a limb wholly out (the given labelling's legs score about +2 to +3).
HANDEDNESS_SCALE = 1.0
#: Left and right bones this many times apart cost nothing (one body's sides differ a little) ...
ASYMMETRY_FREE = 1.2
#: ... and each this much more costs as much as a limb wholly out (1.5x: the file check's error).
ASYMMETRY_SCALE = 0.3


def swap_names(names: list[str]) -> list[str]:
    """Every ``left_`` name as ``right_`` and back (the swapped-label hypothesis)."""
    return [n.replace("left_", "\0").replace("right_", "left_").replace("\0", "right_") for n in names]


@functools.lru_cache(maxsize=8)
def _bones_of(names: tuple) -> tuple[np.ndarray, np.ndarray]:
    return bone_segments(list(names))


def bone_segments(names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(bones (B, 2), segment (B,))``: each bone's (proximal, distal) point indices in ``names``
    and the spec segment (index) it belongs to (the one whose joint is its proximal end)."""
    from ..skeleton_spec import load_spec

    spec = load_spec()
    i = {n: k for k, n in enumerate(names)}
    bones, seg = [], []
    for s_idx, s in enumerate(spec["segments"]):
        ends = [c["joint"] for c in spec["segments"] if c.get("parent") == s["name"]]
        ends += [s["end"]] if s.get("end") else []
        for e in ends:
            bones.append((i[s["joint"]], i[e]))
            seg.append(s_idx)
    return np.array(bones, dtype=np.int64), np.array(seg, dtype=np.int64)


def _mask_hits(mask: np.ndarray, uv: np.ndarray, radius_px: np.ndarray) -> np.ndarray:
    """(K,) bool: the silhouette holds pixel ``uv`` (K, 2) or one at ``radius_px`` (K,) or half
    of it in one of 8 directions (17 probes: about "within ``radius_px`` of the silhouette"
    for parts wider than half of it)."""
    h, w = mask.shape
    hit = mask[np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1),
               np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)]
    for f in (0.5, 1.0):
        for ang in np.arange(8) * (np.pi / 4):
            u = np.rint(uv[:, 0] + f * radius_px * np.cos(ang)).astype(np.int64)
            v = np.rint(uv[:, 1] + f * radius_px * np.sin(ang)).astype(np.int64)
            hit |= mask[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)]
    return hit


def _pixel_sample(mask: np.ndarray, n: int) -> np.ndarray:
    """(K, 2) float pixel coordinates (u, v) of a regular subsample (a multiple of 4 pixels
    apart) of at most about ``n`` silhouette pixels."""
    coarse = mask[::4, ::4]
    step = 4 * max(1, int(np.ceil(np.sqrt(np.count_nonzero(coarse) / max(n, 1)))))
    vv, uu = np.nonzero(mask[::step, ::step])
    return np.stack([uu * step, vv * step], axis=1).astype(np.float64)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K,) distance of 2-D points ``p`` (K, 2) to the nearest of the segments ``a``-``b`` (B, 2)."""
    abx, aby = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    L2 = np.maximum(abx * abx + aby * aby, 1e-12)
    apx = p[:, 0:1] - a[None, :, 0]
    apy = p[:, 1:2] - a[None, :, 1]
    t = np.clip((apx * abx + apy * aby) / L2, 0.0, 1.0)
    dx, dy = apx - t * abx, apy - t * aby
    return np.sqrt(np.min(dx * dx + dy * dy, axis=1))


def _kth_largest(x: np.ndarray, k: int, axis: int = 0) -> np.ndarray:
    """The ``k``-th largest along ``axis`` ignoring NaN (the smallest when fewer values)."""
    x = np.where(np.isnan(x), -np.inf, x)
    s = -np.sort(-x, axis=axis)
    k = min(k, s.shape[axis]) - 1
    out = np.take(s, k, axis=axis)
    return np.where(np.isinf(out), np.nan, out)


def _handedness(points: np.ndarray, names: list[str]) -> tuple[float, float]:
    """Summed leg cues (:func:`hullcap.initcheck.leg_handedness`) of the names as given and
    swapped; NaN when the points have no body frame."""
    from ..errors import HullcapError
    from ..initcheck import leg_handedness

    try:
        given = leg_handedness(points, names)
        swapped = leg_handedness(points, swap_names(names))
    except HullcapError:
        return float("nan"), float("nan")
    return (float(sum(sum(v) for v in given.values())), float(sum(sum(v) for v in swapped.values())))


def _asymmetry(points: np.ndarray, names: list[str], bones: np.ndarray) -> tuple[float, str]:
    """The largest ratio (>= 1) of a left bone's length to its right twin's, and the longer
    bone's name (``"proximal -> distal"``): one body's two sides are alike."""
    length = {(names[a], names[b]): float(np.linalg.norm(points[b] - points[a])) for a, b in bones}
    worst, which = 1.0, ""
    for (a, b), la in length.items():
        if not b.startswith("left_"):
            continue
        twin = (a.replace("left_", "right_"), b.replace("left_", "right_"))
        lr = length.get(twin)
        if lr is None:
            continue
        r = max(la, lr) / max(min(la, lr), 1e-6)
        if r > worst:
            worst, which = r, " -> ".join((a, b) if la > lr else twin)
    return worst, which


def check_model(points, cameras, masks, names: list[str] | None = None, hull=None) -> dict:
    """The skeleton ``points`` (20, 3) metres of one frame against its evidence.

    cameras, masks: the take's cameras and the frame's silhouettes (bool (H, W) each, None for a
    camera without one); hull: the frame's :class:`~hullcap.carve.Hull` (for the extent; None:
    NaN). Returns ``outside`` (C, S) per camera and segment (NaN without a mask), ``limb_out``
    (S,), ``unexplained`` (C,), ``sil_unexplained``, ``extent_ratio``, ``handedness``,
    ``handedness_swapped``, ``asymmetry`` and ``asymmetric_bone`` (module docstring).
    """
    from ..initcheck import extent_ratio
    from ..skeleton_spec import point_names, segment_names

    names = point_names() if names is None else list(names)
    P = np.asarray(points, dtype=np.float64).reshape(len(names), 3)
    bones, seg = _bones_of(tuple(names))
    S, C = len(segment_names()), len(cameras)
    a, b = P[bones[:, 0]], P[bones[:, 1]]
    X = (a[:, None] + ALONG[None, :, None] * (b - a)[:, None]).reshape(-1, 3)  # (B * n, 3)
    seg_x = np.repeat(seg, len(ALONG))
    n_seg = np.bincount(seg_x, minlength=S)
    outside = np.full((C, S), np.nan)
    unexplained = np.full(C, np.nan)
    miss = np.zeros(len(X), dtype=np.int64)
    for c, (cam, mask) in enumerate(zip(cameras, masks)):
        if mask is None:
            continue
        mask = np.asarray(mask, dtype=bool)
        uv, z = cam.project_with_depth(X)
        seen = cam.in_image(uv) & (z > 0)
        radius = np.maximum(SLACK_M * float(cam.K[0, 0]) / np.maximum(z, 1e-6), TOL_PX)
        out = seen & ~_mask_hits(mask, uv, radius)
        miss += out
        outside[c] = np.bincount(seg_x, weights=out, minlength=S) / np.maximum(n_seg, 1)
        pix = _pixel_sample(mask, N_PIXELS)
        if len(pix) and seen.any():
            ends = np.stack([cam.project(a), cam.project(b)], axis=1)
            d_px = _segment_distance(pix, ends[:, 0], ends[:, 1])
            metres_per_px = float(np.median(z[seen])) / float(cam.K[0, 0])
            d_m = d_px * metres_per_px
            unexplained[c] = float(np.mean((d_m > REACH_M) & (d_m < NEAR_M)))
    n_views = sum(m is not None for m in masks)
    out_pt = miss >= min(MISSES, max(n_views, 1))
    limb_out = np.bincount(seg_x, weights=out_pt, minlength=S) / np.maximum(n_seg, 1)
    ratio = float("nan") if hull is None else extent_ratio(P, hull.centers, float(hull.grid.voxel_size))
    h_given, h_swapped = _handedness(P, names)
    asym, asym_bone = _asymmetry(P, names, bones)
    return {"outside": outside, "limb_out": limb_out, "unexplained": unexplained,
            "sil_unexplained": float(_kth_largest(unexplained, MISSES)), "extent_ratio": ratio,
            "handedness": h_given, "handedness_swapped": h_swapped, "asymmetry": asym, "asymmetric_bone": asym_bone}


def frame_terms(r: dict) -> np.ndarray:
    """(S + 3,) the per-frame terms of a :func:`check_model` result: ``limb_out`` (S), then
    ``sil_unexplained``, ``handedness`` and ``asymmetry`` (the row a run stores per frame)."""
    return np.concatenate([r["limb_out"], [r["sil_unexplained"], r["handedness"], r["asymmetry"]]])


def model_penalty(terms) -> np.ndarray:
    """The model check's cost (F,) in [0, 1] from rows of :func:`frame_terms` (F, S + 3):
    ``max(LIMB_WEIGHT · max_s limb_out[s], sil_unexplained / UNEXPLAINED_SCALE,
    −handedness / HANDEDNESS_SCALE, (asymmetry − ASYMMETRY_FREE) / ASYMMETRY_SCALE)``; a NaN
    term (not checked) costs 0."""
    t = np.atleast_2d(np.asarray(terms, dtype=np.float64))
    t = np.where(np.isnan(t), np.r_[np.zeros(t.shape[1] - 1), 1.0], t)
    worst = np.maximum.reduce([LIMB_WEIGHT * t[:, :-3].max(axis=1), t[:, -3] / UNEXPLAINED_SCALE,
                               -t[:, -2] / HANDEDNESS_SCALE, (t[:, -1] - ASYMMETRY_FREE) / ASYMMETRY_SCALE])
    return np.clip(worst, 0.0, 1.0)


def _advice(source: str) -> str:
    """What to do about a wrong skeleton from ``source`` (``"auto"``, or where given joints came from)."""
    if source == "auto":
        return ("the automatic skeleton does not fit this subject: pass --init-joints FILE with this frame's "
                "joints, or --subject-height")
    where = {"given": "the given joints", "groundtruth": "the take's ground truth (groundtruth/joints.npz)"}
    return f"correct {where.get(source, 'the joints in ' + source)}, or use --init-joints auto"


def frame0_verdict(r: dict, cameras, source: str) -> tuple[list[str], list[str]]:
    """``(errors, warnings)``: the template frame's :func:`check_model` result ``r`` as messages
    that say what is wrong and what to do. Errors where a correct skeleton cannot score so
    (:data:`EXTENT_SURE`, :data:`LIMB_SURE`, both legs' handedness reversed, bones
    :data:`hullcap.initcheck.ASYMMETRY` apart), warnings where it is likely wrong
    (:data:`EXTENT_LIKELY`, :data:`LIMB_LIKELY`, the swapped labelling scoring as well,
    :data:`UNEXPLAINED_LIKELY`). ``source``: ``"auto"`` or the given joints' origin."""
    from ..initcheck import ASYMMETRY
    from ..skeleton_spec import segment_names

    errors, warns = [], []
    todo = _advice(source)
    ext = r["extent_ratio"]
    if np.isfinite(ext) and ext > EXTENT_LIKELY:
        msg = (f"the skeleton is {ext:.2f}x the hull's extent (its joints lie inside the body, so at most about "
               f"1x): it is too large; check --init-joints units or pass --subject-height; {todo}")
        (errors if ext > EXTENT_SURE else warns).append(msg)
    segs = segment_names()
    lo = r["limb_out"]
    for s in np.argsort(-lo):
        if lo[s] <= LIMB_LIKELY:
            break
        per = r["outside"][:, s]
        cams = [cameras[c].name for c in np.argsort(-np.nan_to_num(per, nan=-1.0)) if per[c] > 0.25][:4]
        msg = (f"the {segs[s]} lies outside the silhouettes ({100 * lo[s]:.0f} % of its bone points outside "
               f"two or more cameras' masks: {', '.join(cams)}): a joint of it is misplaced; {todo}")
        (errors if lo[s] > LIMB_SURE else warns).append(msg)
    if r["asymmetry"] > ASYMMETRY_LIKELY:
        msg = (f"left and right bones differ in length ({r['asymmetric_bone']} {r['asymmetry']:.2f}x its twin): "
               f"a joint of it is misplaced along the limb; {todo}")
        (errors if r["asymmetry"] > ASYMMETRY else warns).append(msg)
    hg, hs = r["handedness"], r["handedness_swapped"]
    if np.isfinite(hg) and hs >= hg:
        msg = (f"left and right look swapped: with every left_ and right_ name exchanged the skeleton fits the "
               f"body as well as given and better by its front (toes ahead of the ankles, knees bending forwards: "
               f"{hs:+.2f} against {hg:+.2f}); re-run with the left_ and right_ names of --init-joints swapped"
               + ("" if source != "auto" else ", or pass --init-joints FILE"))
        (errors if hg < -1.0 else warns).append(msg)
    if np.isfinite(r["sil_unexplained"]) and r["sil_unexplained"] > UNEXPLAINED_LIKELY:
        warns.append(f"{100 * r['sil_unexplained']:.1f} % of the silhouettes of two or more cameras lie more than "
                     f"{REACH_M:.2f} m from every bone: the skeleton misses a part of the body; {todo}")
    return errors, warns


def raise_or_warn(r: dict, cameras, source: str, where: str) -> None:
    """Raise :class:`~hullcap.errors.TakeError` with every error of :func:`frame0_verdict` (and
    its warnings), or issue its warnings as :class:`~hullcap.errors.HullcapWarning`; ``where``
    names the frame. For the automatic skeleton (``source`` ``"auto"``) the errors are warnings
    too: the user gave nothing to correct, and the run's report then shows the skeleton."""
    import warnings

    from ..errors import HullcapWarning, TakeError

    errors, warns = frame0_verdict(r, cameras, source)
    if source == "auto":  # nothing the user gave to correct: the run goes on, its confidence low
        errors, warns = [], errors + warns
    if errors:
        raise TakeError(f"{where}: the skeleton does not fit the silhouettes: " + "; ".join(errors + warns))
    for w in warns:
        warnings.warn(f"{where}: {w}", HullcapWarning, stacklevel=3)


class RunChecks:
    """A run's per-frame model terms (``rows`` (F, S + 3), :func:`frame_terms`; NaN until
    checked): computed once per frame from the tracked points and the frame's masks, resumed
    from and saved to the checkpoint (key ``model``), and redone for the frames the backward pass
    replaced."""

    def __init__(self, n_frames: int, n_segments: int):
        self.rows = np.full((n_frames, n_segments + 3), np.nan)

    def resume(self, path, n_done: int) -> None:
        """Rows of a checkpoint ``path`` (an older checkpoint without them leaves NaN)."""
        with np.load(path, allow_pickle=False) as z:
            if "model" in z and len(z["model"]) >= n_done and z["model"].shape[1:] == self.rows.shape[1:]:
                self.rows[:n_done] = z["model"][:n_done]

    def check(self, i: int, points, cameras, masks, hull=None, source: str = "auto", where: str = "") -> None:
        """Row ``i`` from the frame's tracked ``points`` (20, 3) and ``masks``; with ``hull`` (the
        template frame) also the extent, and :func:`raise_or_warn` on the result."""
        r = check_model(points, cameras, masks, hull=hull)
        self.rows[i] = frame_terms(r)
        if hull is not None:
            raise_or_warn(r, cameras, source, where)

    def final(self, bw: dict | None, n_done: int, points, cameras, masks_of) -> np.ndarray:
        """The rows with those of the backward pass's kept frames redone from their final
        ``points`` (F, 20, 3); ``masks_of(k)`` reads frame ``k``'s masks."""
        rows = self.rows[:n_done].copy()
        if bw is None or int(bw["n"]) != n_done:
            return rows
        for k in np.asarray(bw["index"], np.int64)[np.asarray(bw["kept"], bool)]:
            rows[k] = frame_terms(check_model(points[k], cameras, masks_of(int(k))))
        return rows
