"""The backward pass over the frames a forward pass tracked with low confidence.

A frame tracked forwards inherits the errors of the frames before it: a limb that went wrong as
it passed another stays wrong for a few frames, until the motion pulls it free. Tracked backwards
from the frames after, those frames start from poses that have not been through the confusion
(:func:`track_backward`). :func:`backward_arrays` and :func:`apply_backward` keep its results
in a run's checkpoint and lay them over the forward results.
"""

from __future__ import annotations

import time

import numpy as np

from .confidence import confidence
from .tracker import STAGES

__all__ = ["BACKWARD_CONFIDENCE_SLACK", "apply_backward", "backward_arrays", "low_confidence_stretches",
           "track_backward"]

#: How much lower (confidence units) a backward pose's confidence may be than the forward one's
#: when its D is lower (see :func:`track_backward`).
BACKWARD_CONFIDENCE_SLACK = 0.05


def low_confidence_stretches(conf, below: float) -> list[tuple[int, int]]:
    """The runs of low-confidence frames after the first (the template frame).

    Parameters
    ----------
    conf : array_like, shape (F,)
        Per-frame confidence (:func:`hullcap.track.confidence.confidence`).
    below : float
        The confidence under which a frame is low.

    Returns
    -------
    list of (int, int)
        ``(first, last)`` frame indices (inclusive) of each run.
    """
    bad = np.asarray(conf, dtype=np.float64) < below
    out, i = [], 1
    while i < len(bad):
        if bad[i]:
            j = i
            while j + 1 < len(bad) and bad[j + 1]:
                j += 1
            out.append((i, j))
            i = j + 1
        else:
            i += 1
    return out


def track_backward(tracker, hull_of, frames, chi, D, outside, unexplained, *, seed: int,
                   below: float = 0.9, lead: int = 3, feed_back=None, progress=None, views_of=None) -> dict:
    """Re-track each stretch of low-confidence frames backwards in time and keep the better poses.

    Each stretch (those at most ``lead`` frames apart taken as one) is tracked again from the
    pose of the frame ``lead`` frames past its end, last stretch first (a stretch starts from the
    frames after it, mended first); a frame keeps the backward pose where its ``D`` under its own
    labels is lower and its confidence no more than :data:`BACKWARD_CONFIDENCE_SLACK` lower. A
    stretch that runs to the last frame has nothing after it and is left as it is. Every random
    step uses a generator seeded by ``(seed, 2, frame)``.

    Parameters
    ----------
    tracker : hullcap.track.tracker.Tracker
        The take's tracker.
    hull_of : callable
        ``hull_of(i)``: the hull of the i-th tracked frame.
    frames : array_like, shape (F,)
        Take frame numbers.
    chi : ndarray, shape (F, 42)
        The forward poses (read, not changed).
    D : ndarray, shape (F,)
        Their distances, metres.
    outside : ndarray, shape (F, S)
        Their per-segment outside fractions (:mod:`hullcap.track.confidence`).
    unexplained : ndarray, shape (F,)
        Their unexplained hull fractions.
    seed : int
        The run's seed.
    below : float
        The confidence under which a frame is re-tracked.
    lead : int
        Frames past a stretch's end to start from.
    feed_back : callable, optional
        ``feed_back(r, hull, i)``: the surface stage's loop, as in the forward pass (None: off).
    progress : callable, optional
        ``progress(done, total)``, called after each re-tracked frame.
    views_of : callable, optional
        ``views_of(i, hull)``: the i-th frame's per-camera evidence for
        :meth:`~hullcap.track.tracker.Tracker.step` (:class:`hullcap.track.views.ViewCoverage`;
        None: none).

    Returns
    -------
    dict
        ``"stretches"``: [(first, last), ...]; ``"index"`` (K,) the re-tracked frame indices;
        ``"kept"`` (K,) bool; ``"results"``: [FrameResult, ...] (K).
    """
    F = len(chi)
    conf = confidence(outside, unexplained)
    stretches = []
    for a, b in low_confidence_stretches(conf, below):
        # stretches closer than the lead are one: the later one's lead frames re-tracked once
        if stretches and a - stretches[-1][1] - 1 <= lead:
            stretches[-1] = (stretches[-1][0], b)
        else:
            stretches.append((a, b))
    chi = np.array(chi, dtype=np.float64)
    conf = conf.copy()
    D = np.array(D, dtype=np.float64)
    todo = sum(min(b + 1 + lead, F - 1) - a for a, b in stretches if b + 1 < F)
    index, kept, results = [], [], []
    # last stretch first: a stretch starts from the frames after it, mended first
    for a, b in reversed(stretches):
        if b + 1 >= F:
            continue
        g = min(b + 1 + lead, F - 1)
        for i in range(g - 1, a - 1, -1):
            f = int(frames[i])
            rng = np.random.default_rng([int(seed) % 2**32, 2, f % 2**32])
            t0 = time.perf_counter()
            hull = hull_of(i)
            t_carve = time.perf_counter() - t0
            nxt2 = chi[i + 2] if i + 2 < F else chi[i + 1]
            r = tracker.step(hull, chi[i + 1], nxt2, rng, D_recent=D[i + 1:][::-1],
                             views=None if views_of is None else views_of(i, hull))
            r.seconds["carve"] = t_carve
            if feed_back is not None:
                t0 = time.perf_counter()
                r = feed_back(r, hull, i)
                r.seconds["icp"] += time.perf_counter() - t0
            c = float(confidence(np.asarray(r.info["outside"])[None], [r.info["unexplained"]])[0])
            # the tracker's own criterion (each pose's D under its own labels), with the hull's
            # word as a guard: a lost limb can hide in the torso's voxels and still score well
            keep = bool(r.D < D[i] and c >= conf[i] - BACKWARD_CONFIDENCE_SLACK)
            if keep:
                chi[i], D[i], conf[i] = r.chi, r.D, c
            index.append(i)
            kept.append(keep)
            results.append(r)
            if progress is not None:
                progress(len(index), todo)
    return {"stretches": stretches, "index": np.array(index, np.int64), "kept": np.array(kept, bool),
            "results": results}


def backward_arrays(res: dict, F: int, n_dofs: int, S: int) -> dict:
    """:func:`track_backward`'s result as the checkpoint's ``bw_*`` arrays: ``n`` the frame
    count it ran for, ``n_stretches``, ``index`` and ``kept`` (K,), and per re-tracked frame its
    ``chi``, ``D``, ``Dst``, ``seconds`` (per stage), ``outside`` and ``unexplained``."""
    rs = res["results"]
    return {"n": np.array(F), "n_stretches": np.array(len(res["stretches"])), "index": res["index"],
            "kept": res["kept"],
            "chi": np.array([r.chi for r in rs]).reshape(-1, n_dofs), "D": np.array([r.D for r in rs]),
            "Dst": np.array([r.Dst for r in rs]).reshape(-1, S),
            "seconds": np.array([[r.seconds[k] for k in STAGES] for r in rs]).reshape(-1, len(STAGES)),
            "outside": np.array([r.info["outside"] for r in rs]).reshape(-1, S),
            "unexplained": np.array([r.info["unexplained"] for r in rs])}


def apply_backward(arrays, bw: dict | None, n_done: int):
    """The forward results ``arrays = (chi, D, Dst, seconds, outside, unexplained)`` with the
    backward pass's kept frames in place and its time added to the frames it re-tracked (copies;
    the arrays themselves when ``bw`` is None or was computed for another frame count)."""
    if bw is None or int(bw["n"]) != n_done:
        return arrays
    chi, D, Dst, sec, outside, unexplained = (np.array(a) for a in arrays)
    idx, kept = np.asarray(bw["index"], np.int64), np.asarray(bw["kept"], bool)
    np.add.at(sec, idx, bw["seconds"])
    for k, i in enumerate(idx):
        if kept[k]:
            chi[i], D[i], Dst[i] = bw["chi"][k], bw["D"][k], bw["Dst"][k]
            outside[i], unexplained[i] = bw["outside"][k], bw["unexplained"][k]
    return chi, D, Dst, sec, outside, unexplained
