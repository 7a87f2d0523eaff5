"""The tracker's per-frame choices besides the search settings (:class:`TrackOptions`).

The measured reasons behind the defaults (seed-by-seed MPJPE tables, what was tried) are in
docs/design-notes/track.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import HullcapError

__all__ = ["TrackOptions"]


@dataclass
class TrackOptions:
    """Per-frame choices of the tracker besides the search settings (:class:`~hullcap.track.apf.APFConfig`).

    Attributes
    ----------
    label_pose : str
        "best" (of the pose of t−1 and its constant-velocity predictions damped by ``prediction_damping`` and 1, the one the hull fits best, :meth:`hullcap.track.tracker.Tracker.hull_fit`), "prediction" or "previous".
    label_damping : float
        The constant-velocity factor of ``label_pose="prediction"`` (× the last step).
    labels_from : str
        "voxels" (nearest template voxel moved with its segment, paper section 5) or "vertices" (nearest template mesh vertex, section 2.2).
    repair : bool
        Apply the extremity repair (:func:`hullcap.labelling.repair_extremities`) to the labels.
    prediction_damping : float
        The search's constant-velocity factor (0: search around t−1).
    icp : str
        The refinement after the search: "segments", "articulated" or "none".
    icp_rounds : int
        ICP + joint-fit rounds of the "segments" method (≥ 1).
    relabel : bool
        A second pass per frame: the hull labelled by the first pass's pose, kept when its ``D`` under the new labels is lower.
    relabel_layers : int
        Annealing layers of the relabel pass (and of the recovery's polish and the rescue's second pass).
    relabel_std : float
        The relabel pass's diffusion, × the configured one.
    untwist : bool
        Move each elbow's twist about the upper arm into the shoulder after every pass (:meth:`hullcap.skeleton.Skeleton.untwist`).
    rescue_jump : float
        A second label hypothesis (labelled by t−1) when ``D`` exceeds this × the recent median ``D`` (0: off, else > 1).
    rescue_std : float
        The rescue's first search's diffusion, × the configured one.
    rescue_window : int
        Tracked frames (≥ 3) of the rescue's median ``D``.
    backward : bool
        The backward pass over low-confidence stretches after the forward one (:func:`hullcap.track.backward.track_backward`).
    backward_below : float
        The confidence, in (0, 1], under which a frame is tracked again backwards.
    backward_lead : int
        Frames past a stretch's end (≥ 0) that the backward pass starts from.
    sample_rate : float
        The target's octree sample rate, in (0, 1].
    collision_rate : float
        The template sample rate of the self-intersection test, in (0, 1].
    recover : bool
        The label-free limb recovery of low-confidence frames (:mod:`hullcap.track.recover`).
    recover_outside : float
        Recovery is tried for a limb with more than this share of itself outside the hull.
    recover_unexplained : float
        Recovery is tried for a frame with more than this share of its hull unexplained.
    recover_skip_below : float
        Metres: no recovery for a limb whose recovery score is already below it (:class:`hullcap.track.recover.RecoveryOptions`).
    views : bool
        Per-camera evidence (:mod:`hullcap.track.views`) where the take's masks are at hand (:func:`hullcap.track.run.track_take`): the template's phantom voxels (beyond their segment's core and covered by the core in every camera) left out of the model; hull voxels far from the model counted as unexplained (the confidence, the recovery's trigger and its coverage set) only where some camera shows mask pixels the posed model leaves uncovered; the label pose, the recovery and the rescue chosen by the uncovered mask share.
    views_min_phantom : float
        The share of the template that must be phantom (:func:`hullcap.track.views.template_phantom`) for ``views`` to apply: a dense rig's hull holds little phantom volume, and the rules cost time there.
    phantom : bool
        With ``views``: the labelled target leaves out hull voxels farther than ``phantom_m`` from the label pose that every camera shows covered by the posed model (the phantom volume of a sparse rig).
    phantom_m : float
        Metres: the distance from the posed template beyond which a covered hull voxel is phantom.
    silhouette : float
        With ``views``: λ of the silhouette term every pass ranks poses by, ``D + λ m`` with ``m`` the share of the frame's mask cells the posed tracking sample leaves uncovered (:mod:`hullcap.track.silhouette`), metres per unit share; 0, the default, turns it off (where it helps and where it hurts, with the weights measured: docs/design-notes/track.md). The run's ``D`` stays eq. 7's.
    feedback : bool
        The paper's loop (section 6): every tracked pose refined by the surface stage (the ``refine`` step of :func:`hullcap.track.run.track_take`), kept where the hull agrees no worse.
    checkpoint_every : int
        Frames between checkpoints (≥ 1).
    """

    label_pose: str = "best"
    label_damping: float = 0.5
    labels_from: str = "voxels"
    repair: bool = False
    prediction_damping: float = 0.5
    icp: str = "segments"
    icp_rounds: int = 3
    relabel: bool = True
    relabel_layers: int = 5
    relabel_std: float = 0.5
    untwist: bool = True
    rescue_jump: float = 1.25
    rescue_std: float = 2.0
    rescue_window: int = 10
    backward: bool = True
    backward_below: float = 0.9
    backward_lead: int = 3
    sample_rate: float = 0.02
    collision_rate: float = 0.25
    recover: bool = True
    recover_outside: float = 0.10
    recover_unexplained: float = 0.01
    recover_skip_below: float = 0.03
    views: bool = True
    views_min_phantom: float = 0.12
    phantom: bool = True
    phantom_m: float = 0.04
    silhouette: float = 0.0
    feedback: bool = False
    checkpoint_every: int = 10

    def validate(self) -> None:
        """Raise :class:`~hullcap.errors.HullcapError` for options that cannot run."""
        if self.label_pose not in ("best", "prediction", "previous"):
            raise HullcapError(f"track: label_pose must be 'best', 'prediction' or 'previous', got {self.label_pose!r}")
        if self.labels_from not in ("voxels", "vertices"):
            raise HullcapError(f"track: labels_from must be 'voxels' or 'vertices', got {self.labels_from!r}")
        if self.icp not in ("segments", "articulated", "none"):
            raise HullcapError(f"track: icp must be 'segments', 'articulated' or 'none', got {self.icp!r}")
        if self.icp_rounds < 1:
            raise HullcapError(f"track: icp_rounds must be ≥ 1, got {self.icp_rounds}")
        if not 0.0 < self.sample_rate <= 1.0 or not 0.0 < self.collision_rate <= 1.0:
            raise HullcapError("track: sample rates must be in (0, 1]")
        if self.relabel and (self.relabel_layers < 1 or not self.relabel_std > 0):
            raise HullcapError("track: relabel_layers must be ≥ 1 and relabel_std > 0")
        if (not (self.rescue_jump == 0 or self.rescue_jump > 1) or not self.rescue_std > 0
                or self.rescue_window < 3):
            raise HullcapError("track: rescue_jump must be 0 (off) or > 1, rescue_std > 0, rescue_window ≥ 3")
        if not 0.0 < self.backward_below <= 1.0 or self.backward_lead < 0:
            raise HullcapError("track: backward_below must be in (0, 1] and backward_lead ≥ 0")
        if not 0.0 <= self.views_min_phantom <= 1.0:
            raise HullcapError(f"track: views_min_phantom must be in [0, 1], got {self.views_min_phantom}")
        if not 0.0 <= self.silhouette < float("inf"):
            raise HullcapError(f"track: silhouette must be a finite weight >= 0 (metres), got {self.silhouette}")
        if not self.phantom_m > 0:
            raise HullcapError(f"track: phantom_m must be > 0 metres, got {self.phantom_m}")
        if self.checkpoint_every < 1:
            raise HullcapError(f"track: checkpoint_every must be ≥ 1, got {self.checkpoint_every}")
