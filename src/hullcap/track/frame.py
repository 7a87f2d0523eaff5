"""One frame's record and work in progress for :class:`hullcap.track.tracker.Tracker`: the timed
stages, the tracked frame (:class:`FrameResult`), the passes' shared state (:class:`FrameWork`)
and the diffusion scaling of the shorter passes."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from .apf import APFConfig

__all__ = ["STAGES", "FrameResult", "FrameWork", "diffusion_scaled"]


#: The timed stages of a frame, in order.
STAGES = ("carve", "label", "sample", "target", "search", "icp")


@dataclass
class FrameResult:
    """One tracked frame.

    Attributes
    ----------
    chi : ndarray, shape (42,)
        The pose.
    points : ndarray, shape (20, 3)
        Its named points, metres.
    D : float
        Its distance to the frame's labelled hull (eq. 7), metres.
    Dst : ndarray, shape (15,)
        Its per-segment distances (eq. 5), metres.
    seconds : dict
        ``{stage: s}`` over :data:`STAGES`.
    info : dict
        Search, ICP and pass diagnostics; ``outside`` (15,) and ``unexplained`` its agreement
        with the hull (:mod:`hullcap.track.confidence`).
    """

    chi: np.ndarray
    points: np.ndarray
    D: float
    Dst: np.ndarray
    seconds: dict
    info: dict = field(default_factory=dict)


def diffusion_scaled(cfg: APFConfig, factor: float, **changes) -> APFConfig:
    """``cfg`` with its layer-0 diffusion (translation, root rotation, joints) times ``factor``
    (and ``changes`` applied)."""
    return replace(cfg, std_translation=cfg.std_translation * factor,
                   std_root_rotation=cfg.std_root_rotation * factor, std_joint=cfg.std_joint * factor,
                   **changes)


class FrameWork:
    """The work on one frame: its hull and generator, the estimate so far (``chi``, ``D``,
    ``Dst``, ``outside``, ``unexplained``), the diagnostics ``info`` and the per-stage clock."""

    def __init__(self, hull, rng: np.random.Generator, views=None):
        self.hull, self.rng, self.views = hull, rng, views
        self.info: dict = {}
        self.seconds = dict.fromkeys(STAGES, 0.0)
        self._last = time.perf_counter()
        self.chi = self.D = self.Dst = self.outside = self.unexplained = None

    def lap(self, stage: str) -> None:
        """Add the time since the last lap to ``stage``."""
        now = time.perf_counter()
        self.seconds[stage] += now - self._last
        self._last = now

    def estimate(self, chi, D, Dst) -> None:
        self.chi, self.D, self.Dst = chi, D, Dst
