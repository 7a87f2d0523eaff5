"""Tracking confidence per frame: is the posed template still where the data is?

The likelihood's ``D`` cannot see a lost limb by itself: the target is labelled by the model, so
a forearm that drifted off its data takes nearby voxels of the thigh as its own and its segment
distance stays small. The check here is label-free, the pose against the hull alone (the visual
hull contains the body, so a posed segment outside it is wrong, and hull voxels far from every
posed segment are body parts the model lost):

- ``outside[s]``: the fraction of segment ``s``'s template sample that lies more than
  ``OUTSIDE_M`` (2 cm) outside the hull;
- ``unexplained``: the fraction of hull voxels more than ``UNEXPLAINED_M`` (4 cm) from every
  posed template voxel.

``confidence = 1 − max(max_s outside[s], unexplained / UNEXPLAINED_SCALE)``, clipped to [0, 1],
and a frame is ``lost`` when its confidence is below ``LOST_BELOW`` (0.6): a segment with 40 % of
itself out of the hull, or 4 % of the hull unexplained. The hull's phantom volume only adds
voxels, it never removes body, so the true pose stays well inside these bounds and a limb swung
off its data far outside them (the measured figures: docs/design-notes/track.md).

At the template frame the template *is* the hull, so this check cannot see a wrong skeleton;
the reported confidence is also bounded by the skeleton's own check against every silhouette
(:mod:`hullcap.track.modelcheck`: limbs outside the masks, silhouette far from every bone, the
legs' handedness, left and right bone lengths). The search's triggers (recovery, backward pass) use the hull terms alone.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LOST_BELOW", "OUTSIDE_M", "UNEXPLAINED_M", "UNEXPLAINED_SCALE", "confidence", "is_lost"]

#: A template point this far (metres) outside the hull counts as outside.
OUTSIDE_M = 0.02
#: A hull voxel this far (metres) from every posed template voxel is unexplained.
UNEXPLAINED_M = 0.04
#: An unexplained fraction of this size costs as much confidence as a segment wholly outside.
UNEXPLAINED_SCALE = 0.1
#: Frames below this confidence are reported as lost.
LOST_BELOW = 0.6


def confidence(outside, unexplained, model=None) -> np.ndarray:
    """Confidence (F,) in [0, 1] from per-segment outside fractions ``outside`` (F, S) and the
    unexplained hull fractions ``unexplained`` (F,) (NaN where unknown stays NaN); with
    ``model`` (F, S + 3), the skeleton's own check per frame
    (:func:`hullcap.track.modelcheck.frame_terms`), also at most ``1 − model_penalty``."""
    outside = np.atleast_2d(np.asarray(outside, dtype=np.float64))
    unexplained = np.atleast_1d(np.asarray(unexplained, dtype=np.float64))
    worst = np.maximum(outside.max(axis=1), unexplained / UNEXPLAINED_SCALE)
    if model is not None:
        from .modelcheck import model_penalty

        worst = np.maximum(worst, model_penalty(model))
    return np.clip(1.0 - worst, 0.0, 1.0)


def is_lost(conf) -> np.ndarray:
    """Lost frames (F,) bool: confidence below :data:`LOST_BELOW` (an unknown, NaN, one is not)."""
    return np.asarray(conf, dtype=np.float64) < LOST_BELOW
