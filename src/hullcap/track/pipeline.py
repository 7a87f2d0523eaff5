"""Articulated tracking of a take, frame by frame (paper sections 4–6), and ``hullcap track``.

:func:`track_take` builds (or reloads) the segmented template at the first tracked frame, whose
skeleton's rest configuration is that frame's pose (``chi = 0``), and then for every following
frame ``t``:

1. **carve** the visual hull (:func:`hullcap.carve.carve_frame`: cameras whose mask is declared
   missing are left out; the run's silhouette tolerance ``tolerance_px``, 1 pixel by default, as
   the template's), or read it from a folder of pre-carved hulls (``hulls``);
2. **label** its voxels by the template posed at a *label pose*: every template voxel moved
   rigidly by its segment's transform, each hull voxel takes the label of the nearest moved
   template voxel (``labels_from="voxels"``, the paper's section 5 rule, through the template's
   candidate grids: :class:`GridLabeller`; ``"vertices"``: the nearest template *mesh vertex*,
   section 2.2); optionally the extremity repair (:func:`hullcap.labelling.repair_extremities`).
   The label pose (``label_pose="best"``) is whichever of ``χ_{t−1}``, the damped
   constant-velocity prediction and the undamped one the hull fits best by a label-free chamfer
   distance (:meth:`Tracker.hull_fit`);
3. **sample** the labelled hull (2 % octree sample, :func:`hullcap.sampling.octree_sample`);
4. **target**: :meth:`hullcap.track.likelihood.Likelihood.set_target` with the sample and the
   dense labelled voxels;
5. **search**: the annealed particle filter (with local memorization for ``method="apf-lm"``)
   from the damped constant-velocity prediction, with self-intersection rejection
   (:mod:`hullcap.track.apf`);
6. **icp**: the pose refined by ICP of each segment's template voxels against the target voxels
   of its label and a fit of the pose to the registered segments' joints, ``icp_rounds`` times
   (:mod:`hullcap.track.icp`), kept only when ``D`` improves; then (``untwist``) each elbow's
   rotation about its upper arm's bone goes to the shoulder (:meth:`hullcap.skeleton.Skeleton.untwist`:
   no joint moves, the hull can hardly tell the two apart, and the elbow is a hinge);
7. **relabel** (``relabel=True``): steps 2–6 once more with the labels of this frame's own
   estimate, a shorter annealing (``relabel_layers``) with half the diffusion, kept when its ``D``
   is lower than the first estimate's against the same labels;
8. **confidence** (:mod:`hullcap.track.confidence`): the pose against the hull without labels
   (the share of each segment's template sample outside the hull, the share of the hull far
   from the model); below :data:`~hullcap.track.confidence.LOST_BELOW` the frame is reported
   *lost* (tracking.npz, metrics.json, the report);
9. **recover** (``recover=True``): when a limb is far outside the hull or much of the hull is
   unexplained, that limb's DOFs are searched against the hull alone
   (:mod:`hullcap.track.recover`), a recovered pose is polished by one more labelled pass from
   it, and the result is kept only when its confidence is higher than the frame's was;
10. **rescue** (``rescue_jump`` > 0): when the frame's ``D`` exceeds ``rescue_jump`` × the median
    ``D`` of the last ``rescue_window`` frames, a second label hypothesis: the hull labelled by the
    pose of t−1, a full search from it with ``rescue_std`` × the diffusion, then a relabel pass
    from its estimate; kept when its ``D`` under its own labels is lower than the frame's under
    its own and the hull agrees with it no worse (confidence). Labelled by the pose being
    sought, ``D`` cannot leave a wrong pose (07_01 walk, frame 8 at seed 0: 0.833 cm for the
    estimate against 2.107 for the truth under the estimate's labels, 0.682 against 1.386 under
    the truth's), but each pose's ``D`` under its own labels still prefers the truth, and the
    frames that go wrong are where ``D`` jumps (0.72-0.91 cm at frames 6-10, 0.49-0.66 before).

After the last frame, the **backward pass** (``backward=True``, :func:`track_backward`): each
stretch of frames whose confidence is below ``backward_below`` is tracked again backwards in
time, starting from the pose of the frame ``backward_lead`` frames past its end, and a frame keeps
the backward pose where its ``D`` under its own labels is lower (and its confidence no more than
0.05 lower). A forward pass that lost a limb as it passed another keeps it lost for a few frames;
the frames after the confusion see it from the other side. A stretch that runs to the last frame
has nothing after it and stays as it is.

Recorded per frame: the pose ``chi`` (42,), the 20 named points by forward kinematics, ``D`` and
the per-segment distances ``Dst`` (15,) (eqs. 5–7, metres) of the final pose, its agreement with
the hull (``outside`` (15,), ``unexplained``; ``confidence`` and ``lost`` in tracking.npz), and the time of
each stage (``label``, ``sample``, ``target``, ``search``, ``icp`` summed over the passes).
Every random step uses a generator seeded by ``(seed, 1, frame)``, so a run is reproducible from
its seed and a resumed run gives the same numbers as an uninterrupted one.

Why (measured on synthetic ring8 takes of CMU 07_01, 1 cm voxels, ground-truth init, 30–40
frames, seeds 0 and 1; the full floors and commands are in the project's report):

- The labels are the crux. Labelled by the pose being sought they make ``D`` prefer that pose:
  a label pose off by a perturbation keeps 0.2–0.8 of it in the estimate (per mode: global
  translation and rotation worst), so label errors are inherited frame to frame. With labels
  from the true mesh the same tracker gives 13 mm MPJPE (30 frames), with labels from its own
  previous estimates 26–270 mm.
- The undamped constant-velocity prediction extrapolates the last frame's error into the labels:
  on 30 frames it failed (lost arms, 270 mm) for one seed of three; damped by 0.5 it gave
  30–33 mm on 40 frames (two seeds), and choosing the label pose by the label-free hull fit
  22–36 mm.
- The relabel pass is the largest single gain: 112 → 30 mm (30 frames, same seed) with the
  take's own template, 270 → 23 mm with a ground-truth-labelled one.
- Voxel labels beat vertex labels: at the true pose ``D`` is 0.6 cm with voxel labels against
  0.7–1.4 cm with vertex labels (a hand against the thigh: the nearest mesh vertex of a voxel
  inside the thigh can be the hand's).
- The search alone stops 10–20 mm from the pose that minimizes ``D``; ICP with 3 rounds of
  segment ICP + joint fit takes that to 13 mm with exact labels, better than the articulated
  variant (18 mm) and than 1 round (18 mm).
- The joint fits (ICP's and the articulated combination's) also fit one marker per segment, a
  point 10 cm off its bone (:meth:`hullcap.skeleton.Skeleton.markers`): fitted to joints alone,
  a segment's twist about its bone moves nothing the fit sees, and the tracked twists of
  forearms, upper arms, hands, the head and the feet jumped by 40-230° between frames, which
  the constant-velocity prediction then extrapolated (its named points up to 0.32 m from the
  frame's result): 52 of the 79-frame walk's frames (seed 0) had a DOF jump over 40° or a
  prediction more than 0.1 m off, 10 with markers. With
  markers at weight 0.25: the 07_01 walk (seeds 0-4) 26.0, 19.6, 21.5, 18.2, 21.8 -> 18.9,
  17.1, 19.1, 18.0, 16.7 mm and frames with a joint over 80 mm 22 -> 3; the 09_11 run (seeds
  0-5) 25.3 -> 21.4 mm mean, 31 -> 15 such frames.
- The extremity repair is off: it raised ``D`` at the true pose and the tracking error (55 vs
  30 mm over 30 frames); it relabels only inside the hand's own chain, so thigh voxels a hand
  took cannot go back.
- What limits accuracy most on these takes is the template's segmentation where a hand or an
  arm touches the body at the template frame (07_01: the right hand's segment takes part of the
  thigh, the left upper arm part of the chest): 40 frames track to 19–20 mm with a template
  labelled from the true mesh against 22–36 mm with the take's own, and the whole 79-frame walk
  to 22 mm against 36–59 mm. The failures that remain are a forearm and hand that leave the
  data for good (their labels then follow the model): the worst joint reaches 0.1–0.5 m.

Outputs (atomic, see docs/outputs.md): ``joints.npz``, ``poses.npz``, ``tracking.npz``,
``motion.bvh`` (:mod:`hullcap.export_bvh`), ``run.json``, ``template/``. ``checkpoint.npz``
holds the finished frames (every ``checkpoint_every`` frames and at the end); a re-run with the
same parameters resumes after them without recomputing them.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from numba import njit, prange

from .. import rules
from ..errors import HullcapError, RunMismatchError
from ..rules import SEED, TOLERANCE_PX, VOXEL_SIZE
from .apf import APFConfig, annealed_search, predict_constant_velocity
from .confidence import confidence, is_lost
from .likelihood import _candidate, _inv_scales

__all__ = [
    "STAGES",
    "FrameResult",
    "GridLabeller",
    "TrackOptions",
    "TrackResult",
    "Tracker",
    "cli_main",
    "configure_parser",
    "track_take",
]

#: The timed stages of a frame, in order.
STAGES = ("carve", "label", "sample", "target", "search", "icp")

CHECKPOINT = "checkpoint.npz"
RUN_FORMAT = "hullcap-run"


@dataclass
class TrackOptions:
    """Per-frame choices of the tracker besides the search settings (:class:`APFConfig`).

    label_pose: "best" (of the pose of t−1 and its constant-velocity predictions with
    ``prediction_damping`` and 1, the one the hull fits best, :meth:`Tracker.hull_fit`),
    "prediction" (constant velocity, ``label_damping`` × the last step) or "previous" (the pose
    of t−1); labels_from: "voxels" (nearest template voxel moved with its
    segment) or "vertices" (nearest template mesh vertex moved with its segment); repair: apply
    the extremity repair to the labels; prediction_damping: the search's constant-velocity
    factor (0: search around t−1); icp: "segments", "articulated" or "none"; icp_rounds: ICP +
    joint-fit rounds of the "segments" method; relabel: a second pass per frame (the hull
    labelled again by the first pass's pose, a second annealing of ``relabel_layers`` layers
    from it with ``relabel_std`` × the configured diffusion, ICP again; kept when its ``D``
    against the new labels is lower than the first pass's pose has there); sample_rate: the
    target's octree sample;
    collision_rate: the template sample for the self-intersection test; recover: the
    label-free limb recovery of frames whose confidence is low (:mod:`hullcap.track.recover`),
    tried for a limb more than ``recover_outside`` outside the hull or a frame with more than
    ``recover_unexplained`` of its hull unexplained, unless its recovery score is already below
    ``recover_skip_below`` (metres: :class:`hullcap.track.recover.RecoveryOptions`); feedback: the paper's loop (section 6): every tracked pose goes
    through the surface stage's deformation and refinement
    (:class:`hullcap.surface.stage.FrameSurface`) and the refined pose is the frame's result
    and the next frame's start, where the hull agrees with it no worse than with the tracked
    one; rescue_jump, rescue_std, rescue_window: the second label hypothesis of a frame whose
    ``D`` jumped (module docstring, step 10; 0 turns it off); checkpoint_every: frames between
    checkpoints; untwist: each elbow's twist about the upper arm moved into the shoulder after
    every pass (:meth:`hullcap.skeleton.Skeleton.untwist`); backward, backward_below,
    backward_lead: the backward pass over the stretches of frames with a confidence below
    ``backward_below``, each started ``backward_lead`` frames past its end (module docstring,
    :func:`track_backward`).

    The rescue, measured on the 79-frame 07_01 walk (ring8, ground-truth init), seeds 0-4:
    MPJPE 21.6, 21.3, 21.2, 23.4, 48.4 mm without it (58 frames with a joint over 80 mm) and
    26.0, 19.6, 21.5, 18.2, 21.8 mm with it (22 frames; kept on lower D alone, 21.0 mm mean and
    19 frames, but the demo's take then lost its right arm for 16 frames: 40.3 against 32.3 mm,
    33.0 with the confidence guard). 1.15 rescued twice as many frames (17 of 78 against 10) for
    no clear gain. The 09_11 run (seeds 0-2) was unchanged; the 300-frame 55_01 dance (seed 0)
    16.6 mm, drift 1.41 (16.2 and 1.38 without). A rescued frame costs two more passes:
    bench_track's 20 walk frames 4.16 -> 3.73 frames/s. Measured again on the current pipeline
    (markers, relabel pass, recovery, backward pass; ring8 takes at seeds 0-4 unless named;
    :func:`track_take` and :func:`hullcap.metrics.evaluate_run` per take and seed, one numba
    thread per process, the commands in issue 4's closing note of 2026-12-21):
    without the rescue the walk 17.5, 17.2, 18.4, 17.9, 19.2 mm against 17.1, 17.0, 18.5, 18.1,
    19.3 with it, the run and the dance (seed 0) 19.2 and 15.5 mm either way, 42 frames of the
    run with holed masks on two bodies 36.2 and 32.7 against 35.9 and 32.7, but the 4-camera
    walk 64.7 against 56.1 mm: it stays for sparse rigs. It triggered on 8-14 of the walk's 78
    frames and was kept on 1-4 (the pre-rescue confidence of the kept ones 0.91-0.97, of the
    others 0.91-0.99: no gate there), and on 2 of bench_track's 20, neither kept (those two
    steps took 0.42 s each against 0.26 s for the others: about 6 % of the run).

    The relabel pass's cost (a third of a frame), measured on the walk (seeds 0-4), run (0-1)
    and dance (0-1) floors against 5 layers × 100 particles (walk 17.0-19.3 mm, 5 frames over
    80 mm in all; run 19.2, 18.2 mm; dance 15.5, 15.3 mm): 3 layers gave walk (seeds 0-1) 20.2,
    17.0, run 19.6, 20.9 (2 frames over 80); 2 layers run 21.9, 20.5 (7 frames over 80); no
    annealing (labels and ICP only) run 26.7, 23.0 with a joint 0.3 m off; half the particles
    where the hull agrees with the first pass's pose (confidence ≥ 0.9) held every floor (walk
    16.9-19.9, run 21.2, 17.7, dance 14.6, 14.9) but was slower: bench_track's walk 3.2-3.4 ->
    2.2-2.6 frames/s, as 8 of its 20 frames fell below the backward pass's confidence and were
    tracked twice. Half the particles in the relabel pass alone (the recovery's polish and the
    rescue's second pass keeping all; measured as the rescue above) lost the walk floor at seed
    0: 19.9 mm with 4 frames over 80 mm (seeds 1-4 18.3, 20.2, 17.4, 17.7; run 17.9, 18.6;
    dance 14.7, 14.9; the 4-camera walk 62.9 against 56.1).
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
    feedback: bool = False
    checkpoint_every: int = 10

    def validate(self) -> None:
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
        if self.checkpoint_every < 1:
            raise HullcapError(f"track: checkpoint_every must be ≥ 1, got {self.checkpoint_every}")


@dataclass
class FrameResult:
    """One tracked frame: ``chi`` (42,), ``points`` (20, 3) metres, ``D`` metres, ``Dst`` (15,)
    metres, ``seconds`` {stage: s}, ``info`` (search and ICP diagnostics)."""

    chi: np.ndarray
    points: np.ndarray
    D: float
    Dst: np.ndarray
    seconds: dict
    info: dict = field(default_factory=dict)


@dataclass
class TrackResult:
    """What :func:`track_take` produced: ``out`` folder, ``frames`` take frame numbers (F,),
    ``chi`` (F, 42), ``joints`` (F, 20, 3) metres, ``D`` (F,) and ``Dst`` (F, 15) metres,
    ``seconds`` (F, 6) per frame and stage (:data:`STAGES`), ``computed`` frames computed by this
    call (the others came from the checkpoint), ``fps`` tracked frames per second (stage time of
    all tracked frames), ``run`` the run record (run.json), ``confidence`` (F,) per frame
    (:mod:`hullcap.track.confidence`)."""

    out: Path
    frames: list
    chi: np.ndarray
    joints: np.ndarray
    D: np.ndarray
    Dst: np.ndarray
    seconds: np.ndarray
    computed: int
    fps: float
    run: dict
    confidence: np.ndarray | None = None


# =========================================================================== labelling kernel

@njit(inline="always")
def _label_try(s, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach):
    """Squared distance (metres²) from world point (x, y, z) to segment s's nearest candidate
    (``iq[s]``: 1 / its grid's record scale), or 2e300 when s's bounding sphere (world centre
    ``wc[s]``) shows it cannot be nearer than the best so far, ``reach`` its square root: the
    test needs no transform into s's rest frame, no square root."""
    ex, ey, ez = x - wc[s, 0], y - wc[s, 1], z - wc[s, 2]
    dd = ex * ex + ey * ey + ez * ez
    far = radius[s] + reach
    if dd >= far * far and dd > radius[s] * radius[s]:
        return 2e300
    rx = M[s, 0, 0] * x + M[s, 0, 1] * y + M[s, 0, 2] * z + M[s, 0, 3]
    ry = M[s, 1, 0] * x + M[s, 1, 1] * y + M[s, 1, 2] * z + M[s, 1, 3]
    rz = M[s, 2, 0] * x + M[s, 2, 1] * y + M[s, 2, 2] * z + M[s, 2, 3]
    ux = (rx - origin[s, 0]) / h[s]
    uy = (ry - origin[s, 1]) / h[s]
    uz = (rz - origin[s, 2]) / h[s]
    nx, ny, nz = shape[s, 0], shape[s, 1], shape[s, 2]
    ix = int(np.floor(min(max(ux, 0.0), nx - 1.0) + 0.5))
    iy = int(np.floor(min(max(uy, 0.0), ny - 1.0) + 0.5))
    iz = int(np.floor(min(max(uz, 0.0), nz - 1.0) + 0.5))
    g = off[s] + (ix * ny + iy) * nz + iz
    out = 2e300
    for t in range(4):
        cx, cy, cz = _candidate(rec, g, t, iq[s])
        out = min(out, ((cx - ux) ** 2 + (cy - uy) ** 2 + (cz - uz) ** 2) * h[s] * h[s])
    return out


@njit(parallel=True, cache=True)
def _label_kernel(X, M, rec, off, shape, origin, h, active, centre, radius, out_lab, out_d):
    """For each point X[q] (N, 3): per active segment s, the point mapped into s's rest frame by
    M[s] (3, 4), looked up in s's candidate grid (records ``rec[off[s]:]``, ``shape[s]``,
    ``origin[s]``, spacing ``h[s]``); out_lab[q] the segment with the nearest candidate,
    out_d[q] that distance (metres). A segment whose bounding sphere (rest ``centre[s]``,
    ``radius[s]``, posed once per call) is further than the best distance so far is skipped (it
    cannot be nearer), tested in world space: a walk frame's hull 1.9 lookups a voxel of 15.
    Points come in chunks, and each point first tries the label of the point before it: hull
    voxels arrive in scan order, neighbours mostly share a segment, and a near first answer lets
    the spheres skip most others. Ties go to the lowest segment index, as in a plain scan."""
    S = M.shape[0]
    N = X.shape[0]
    iq = _inv_scales(shape)
    wc = np.empty((S, 3))  # the spheres' centres posed: M⁻¹ c = Rᵀ (c − t) for M = [R | t]
    for s in range(S):
        for e in range(3):
            wc[s, e] = ((centre[s, 0] - M[s, 0, 3]) * M[s, 0, e] + (centre[s, 1] - M[s, 1, 3]) * M[s, 1, e]
                        + (centre[s, 2] - M[s, 2, 3]) * M[s, 2, e])
    chunk = 256
    for c in prange((N + chunk - 1) // chunk):
        hint = -1
        for q in range(c * chunk, min(N, (c + 1) * chunk)):
            x, y, z = X[q, 0], X[q, 1], X[q, 2]
            best = 1e300
            reach = 1e150
            bl = -1
            if hint >= 0:
                d = _label_try(hint, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach)
                if d < best:
                    best = d
                    reach = np.sqrt(d)
                    bl = hint
            for s in range(S):
                if not active[s] or s == hint:
                    continue
                d = _label_try(s, x, y, z, M, rec, off, shape, origin, h, iq, wc, radius, reach)
                if d < best or (d == best and s < bl):
                    best = d
                    reach = np.sqrt(d)
                    bl = s
            out_lab[q] = bl
            out_d[q] = np.sqrt(best)
            hint = bl


class GridLabeller:
    """Nearest posed template voxel through the template's candidate grids (one per segment, in
    its rest frame: :attr:`hullcap.track.likelihood.Likelihood.template_grids`): a hull voxel is
    mapped into every segment's rest frame and looked up there, and takes the segment whose
    candidate is nearest. With the likelihood's dense template grids this is the nearest
    template voxel moved rigidly by its segment (exact inside each grid's 2 cm margin, the
    distance to a real voxel of the segment beyond it), without building a search tree per
    frame. grids: per segment a :class:`~hullcap.track.likelihood.KnnGrid` or None; points
    (M, 3), labels (M,): the rest-pose points the grids were built from (bounding spheres).
    :meth:`label_numpy` is the plain numpy twin (no pruning: the same answer)."""

    def __init__(self, grids: list, points: np.ndarray, labels: np.ndarray):
        S = len(grids)
        self.grids = grids
        self.active = np.array([g is not None for g in grids])
        if not self.active.any():
            raise HullcapError("labelling: the template has no segment grids")
        sizes = np.array([g.n_nodes if g is not None else 0 for g in grids], np.int64)
        self.off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        words = {g.records.shape[1] for g in grids if g is not None}
        if len(words) != 1:
            raise HullcapError("labelling: the segment grids must share one record format")
        self.rec = np.zeros((max(int(sizes.sum()), 1), words.pop()), np.uint32)
        self.shape = np.full((S, 3), 2, np.int64)
        self.origin = np.zeros((S, 3))
        self.h = np.ones(S)
        for s, g in enumerate(grids):
            if g is not None:
                self.rec[self.off[s]:self.off[s] + sizes[s]] = g.records
                self.shape[s], self.origin[s], self.h[s] = g.shape, g.origin, g.spacing
        # bounding spheres of the segments' points (rest frame), for pruning
        P = np.asarray(points, dtype=np.float64)
        L = np.asarray(labels)
        self.centre = np.zeros((S, 3))
        self.radius = np.full(S, 1e9)
        for s in range(S):
            own = P[L == s]
            if len(own):
                self.centre[s] = 0.5 * (own.min(axis=0) + own.max(axis=0))
                self.radius[s] = float(np.linalg.norm(own - self.centre[s], axis=1).max())

    @staticmethod
    def _inverse(T: np.ndarray) -> np.ndarray:
        R = T[:, :3, :3]
        Rt = np.swapaxes(R, 1, 2)
        return np.ascontiguousarray(np.concatenate([Rt, -np.einsum("sij,sj->si", Rt, T[:, :3, 3])[:, :, None]], axis=2))

    def label(self, points: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Labels (N,) int64 and distances (N,) metres of world points (N, 3) for segment
        transforms T (S, 4, 4) (rest → posed)."""
        X = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        lab = np.empty(len(X), np.int64)
        d = np.empty(len(X))
        _label_kernel(X, self._inverse(np.asarray(T, dtype=np.float64)), self.rec, self.off, self.shape,
                      self.origin, self.h, self.active, self.centre, self.radius, lab, d)
        return lab, d

    def label_numpy(self, points: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plain numpy twin of :meth:`label`."""
        from .icp import grid_nearest_numpy

        X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        Minv = self._inverse(np.asarray(T, dtype=np.float64))
        D = np.full((len(X), len(self.grids)), np.inf)
        for s, g in enumerate(self.grids):
            if g is not None:
                D[:, s] = grid_nearest_numpy(g, X, Minv[s])[1]
        lab = np.argmin(D, axis=1).astype(np.int64)
        return lab, D[np.arange(len(X)), lab]


# =========================================================================== one frame

class Tracker:
    """The per-take tracking state: skeleton, likelihood, self-intersection test and ICP built
    from a :class:`hullcap.template.Template`; :meth:`step` tracks one frame.

    config: the search settings (:class:`APFConfig`); options: :class:`TrackOptions`; seed:
    the run's seed (the collision sample's generator is seeded by ``(seed, 0)``).
    """

    def __init__(self, template, config: APFConfig | None = None, options: TrackOptions | None = None,
                 seed: int = 0):
        from ..sampling import octree_sample
        from .collision import SelfIntersection
        from .icp import SegmentICP
        from .likelihood import Likelihood

        self.template = template
        self.config = APFConfig() if config is None else config
        self.options = TrackOptions() if options is None else options
        self.options.validate()
        self.sk = template.skeleton()
        self.config.validate(self.sk.n_dofs)
        self.n_segments = len(self.sk.segment_names)
        centres, labels = template.voxel_centers, template.voxel_labels
        self.centres, self.labels = centres, labels
        # the template's properties compute their arrays on each access
        self.sample = (template.sample_centers, template.sample_labels)
        self.likelihood = Likelihood(*self.sample,
                                     tpl_dense=(centres, labels))
        rng = np.random.default_rng([int(seed) % 2**32, 0])
        pick = octree_sample(template.voxel_ijk, labels, rng, rate=self.options.collision_rate,
                             n_segments=self.n_segments)
        self.collision = SelfIntersection(self.sk, centres[pick], labels[pick])
        self.icp = SegmentICP(centres, labels, n_segments=self.n_segments)
        self.labeller = GridLabeller(self.likelihood.template_grids, centres, labels)
        self.expected_counts = np.bincount(labels, minlength=self.n_segments)
        self.recovery = None
        if self.options.recover:
            from .recover import LimbRecovery, RecoveryOptions

            ropt = RecoveryOptions(trigger_outside=self.options.recover_outside,
                                   trigger_unexplained=self.options.recover_unexplained,
                                   skip_below=self.options.recover_skip_below)
            self.recovery = LimbRecovery(template, self.sk, self.labeller, self.collision, ropt, seed=seed)

    # -- labelling
    def label(self, centres: np.ndarray, chi: np.ndarray) -> np.ndarray:
        """Labels (N,) of hull voxel centres (N, 3) by the template posed at ``chi`` (42,)."""
        from scipy.spatial import cKDTree

        from ..labelling import repair_extremities

        T, P = self.sk.fk(chi)
        if self.options.labels_from == "voxels":
            lab = self.labeller.label(centres, T)[0]
        else:
            src, src_lab = self.template.vertices, self.template.vertex_labels
            posed = np.einsum("nij,nj->ni", T[src_lab, :3, :3], src) + T[src_lab, :3, 3]
            # scipy's single-threaded tree: pykdtree's OpenMP pool stalls right after numba's
            # parallel kernels on a small machine (measured 20-40x slower queries in this loop)
            lab = src_lab[cKDTree(posed).query(centres, k=1)[1]]
        if self.options.repair:
            lab = repair_extremities(centres, lab, P, spec=self.sk.spec, expected_counts=self.expected_counts)
        return np.asarray(lab, dtype=np.int64)

    def set_target(self, hull, labels: np.ndarray, rng: np.random.Generator) -> None:
        from ..sampling import octree_sample

        pick = octree_sample(hull.ijk, labels, rng, rate=self.options.sample_rate, n_segments=self.n_segments)
        centres = hull.centers
        self.likelihood.set_target(centres[pick], labels[pick], (centres, labels))

    def evaluate(self, chi: np.ndarray) -> tuple[float, np.ndarray]:
        """``(D, Dst (15,))`` of pose ``chi`` against the current target, metres."""
        D, Dst = self.likelihood(self.sk.fk(chi)[0][None])
        return float(D[0]), Dst[0]

    def agreement(self, hull, chi: np.ndarray, n_hull: int = 6000) -> tuple[np.ndarray, float]:
        """Label-free agreement of pose ``chi`` (42,) with the hull
        (:mod:`hullcap.track.confidence`): ``(outside (S,), unexplained)``, the fraction of each
        segment's template sample more than 2 cm outside the hull and of (up to ``n_hull``)
        hull voxels more than 4 cm from every posed template voxel."""
        from ..distance import capped_distance
        from .confidence import OUTSIDE_M, UNEXPLAINED_M

        ijk = hull.ijk
        occ, lo = hull.occupancy_box()
        vs = hull.grid.voxel_size
        T = self.sk.fk(chi)[0]
        tp, tl = self.sample
        posed = np.einsum("nij,nj->ni", T[tl, :3, :3], tp) + T[tl, :3, 3]
        idx = np.floor((posed - hull.grid.origin) / vs).astype(np.int64) - lo
        r = int(np.ceil(OUTSIDE_M / vs)) + 1
        out_pt = capped_distance(occ, idx, r) * vs > OUTSIDE_M + 1e-9
        S = self.n_segments
        n = np.bincount(tl, minlength=S)
        outside = np.bincount(tl, weights=out_pt, minlength=S) / np.maximum(n, 1)
        step = max(1, len(ijk) // n_hull)
        far = self.labeller.label(hull.centers[::step], T)[1] > UNEXPLAINED_M
        return outside, float(far.mean())

    def hull_fit(self, hull, chis: np.ndarray, cap: float = 0.05, n_hull: int = 3000) -> np.ndarray:
        """Label-free distance (K,) metres between the template posed by each pose ``chis`` (K, 42)
        and the hull: the mean over (up to ``n_hull``) hull voxels of the distance to the nearest
        posed template voxel, plus the mean over the template sample of the posed points'
        distance outside the hull, each distance capped at ``cap`` (a chamfer distance)."""
        from ..distance import capped_distance

        ijk = hull.ijk
        occ, lo = hull.occupancy_box()
        vs = hull.grid.voxel_size
        r = int(np.ceil(cap / vs))
        step = max(1, len(ijk) // n_hull)
        hp = hull.centers[::step]
        tp, tl = self.sample
        out = np.empty(len(chis))
        for k, chi in enumerate(np.atleast_2d(chis)):
            T = self.sk.fk(chi)[0]
            cov = np.minimum(self.labeller.label(hp, T)[1], cap).mean()
            posed = np.einsum("nij,nj->ni", T[tl, :3, :3], tp) + T[tl, :3, 3]
            idx = np.floor((posed - hull.grid.origin) / vs).astype(np.int64) - lo
            d = np.minimum(capped_distance(occ, idx, r) * vs, cap)
            out[k] = cov + d.mean()
        return out

    def first(self, hull, rng: np.random.Generator) -> FrameResult:
        """The template frame: ``chi = 0`` by construction; its D against the frame's target."""
        t0 = time.perf_counter()
        chi = np.zeros(self.sk.n_dofs)
        lab = self.label(hull.centers, chi)
        t1 = time.perf_counter()
        self.set_target(hull, lab, rng)
        t2 = time.perf_counter()
        D, Dst = self.evaluate(chi)
        sec = {"carve": 0.0, "label": t1 - t0, "sample": 0.0, "target": t2 - t1, "search": 0.0, "icp": 0.0}
        outside, unexplained = self.agreement(hull, chi)
        return FrameResult(chi, self.sk.points(chi), D, Dst, sec,
                           {"template_frame": True, "outside": outside, "unexplained": unexplained})

    def step(self, hull, chi_prev: np.ndarray, chi_prev2: np.ndarray, rng: np.random.Generator,
             D_recent=None) -> FrameResult:
        """Track one frame from its hull and the two previous poses (see the module docstring);
        ``D_recent``: the tracked frames' ``D`` so far (metres, oldest first), for the rescue's
        jump test (None: no rescue). ``seconds["carve"]`` is left 0 (the caller carves)."""
        from ..sampling import octree_sample
        from .icp import refine_pose

        o = self.options
        sec = dict.fromkeys(STAGES, 0.0)
        clock = [time.perf_counter()]

        def lap(stage):
            now = time.perf_counter()
            sec[stage] += now - clock[0]
            clock[0] = now

        pred = predict_constant_velocity(chi_prev, chi_prev2, self.sk, o.prediction_damping)
        centres = hull.centers
        info = {}
        if o.label_pose == "previous":
            label_at = chi_prev
        elif o.label_pose == "prediction":
            label_at = predict_constant_velocity(chi_prev, chi_prev2, self.sk, o.label_damping)
        else:
            # the candidate that the hull itself supports best (label-free score): a wrong
            # velocity extrapolates the last frame's error, no velocity lags behind the motion
            cands = np.array([chi_prev, pred, predict_constant_velocity(chi_prev, chi_prev2, self.sk, 1.0)])
            scores = self.hull_fit(hull, cands)
            label_at = cands[int(np.argmin(scores))]
            info["label_candidate"] = int(np.argmin(scores))

        def one_pass(label_pose, start, prediction, config, tag):
            lab = self.label(centres, label_pose)
            lap("label")
            pick = octree_sample(hull.ijk, lab, rng, rate=o.sample_rate, n_segments=self.n_segments)
            lap("sample")
            self.likelihood.set_target(centres[pick], lab[pick], (centres, lab))
            lap("target")
            res = annealed_search(start, self.sk, self.likelihood, config, rng, chi_pred=prediction,
                                  collision=self.collision)
            lap("search")
            chi, D, Dst = res.chi, float(res.D), np.asarray(res.Dst)
            info[f"D_search{tag}"] = D
            info[f"rejected{tag}"] = int(res.n_rejected)
            if o.icp != "none":
                chi, D, Dst, ri = refine_pose(self.sk, chi, self.icp, self.likelihood, centres, lab,
                                              method=o.icp, D0=D, rounds=o.icp_rounds)
                info[f"icp_accepted{tag}"] = bool(ri["accepted"])
            if o.untwist:
                chi_u = self.sk.untwist(chi)
                if not np.array_equal(chi_u, chi):
                    chi = chi_u
                    D, Dst = self.evaluate(chi)
            lap("icp")
            return chi, D, Dst

        chi, D, Dst = one_pass(label_at, chi_prev, pred, self.config, "")
        # the relabel pass and the polish of a recovered pose: shorter, half the diffusion
        cfg2 = _diffusion_scaled(self.config, o.relabel_std, n_layers=o.relabel_layers)
        if o.relabel:
            # labels from this frame's own estimate: the first pass's labels lag behind the motion
            # by the prediction's error, and the pose found for them inherits part of it
            chi1 = chi
            chi2, D2, Dst2 = one_pass(chi1, chi1, chi1, cfg2, "_relabel")
            D1, Dst1 = self.evaluate(chi1)  # the first pose against the new labels
            lap("icp")
            if D2 <= D1:
                chi, D, Dst = chi2, D2, Dst2
            else:
                chi, D, Dst = chi1, D1, Dst1
            info["relabel_kept"] = bool(D2 <= D1)
        outside, unexplained = self.agreement(hull, chi)
        lap("icp")
        if self.recovery is not None and self.recovery.triggered(outside, unexplained):
            # a limb away from its data: search it against the hull alone, then polish the
            # recovered pose with labels taken from it; kept only when the hull agrees better
            chi_r, rinfo = self.recovery.recover(hull, chi, outside, unexplained, rng)
            info["recover"] = rinfo
            if any(v[2] for v in rinfo.values()):
                chi3, D3, Dst3 = one_pass(chi_r, chi_r, chi_r, cfg2, "_recover")
                conf0 = confidence(outside, unexplained)[0]
                best = None
                for cand in (chi3, chi_r):
                    oc, uc = self.agreement(hull, cand)
                    cc = confidence(oc, uc)[0]
                    if cc > conf0 + 1e-9 and (best is None or cc > best[0]):
                        best = (cc, cand, oc, uc)
                if best is not None:
                    _, chi, outside, unexplained = best
                    if chi is chi3:
                        D, Dst = D3, Dst3
                    else:
                        D, Dst = self.evaluate(chi)
                info["recovered"] = best is not None
            lap("search")
        if (o.rescue_jump > 0 and D_recent is not None and len(D_recent) >= 3
                and D > o.rescue_jump * float(np.median(D_recent[-o.rescue_window:]))):
            # D jumped: a second label hypothesis (module docstring, step 10)
            cfg3 = _diffusion_scaled(self.config, o.rescue_std)
            chi_a, _, _ = one_pass(chi_prev, chi_prev, chi_prev, cfg3, "_rescue")
            chi_b, D_b, Dst_b = one_pass(chi_a, chi_a, chi_a, cfg2, "_rescue2")
            info["rescue"] = [float(D), float(D_b)]
            if D_b < D:
                # and the hull agrees no worse: under its own labels a lost arm can hide in the
                # torso's voxels and still score well (the demo's take lost its right arm so)
                o_b, u_b = self.agreement(hull, chi_b)
                if confidence(o_b[None], [u_b])[0] >= confidence(outside[None], [unexplained])[0] - 1e-9:
                    chi, D, Dst = chi_b, D_b, Dst_b
                    outside, unexplained = o_b, u_b
                    info["rescued"] = True
            lap("search")
        info["outside"], info["unexplained"] = outside, unexplained
        return FrameResult(chi, self.sk.points(chi), float(D), np.asarray(Dst, dtype=np.float64), sec, info)


    def feed_back(self, r: FrameResult, hull, chi_refined: np.ndarray) -> FrameResult:
        """Frame result ``r`` with the surface stage's refined pose (42,) in place of its own
        when the hull agrees with that pose no worse (confidence, :mod:`.confidence`) and D
        against the frame's labels grows by no more than 10 %; ``info["feedback"]`` says
        which was kept."""
        o, u = self.agreement(hull, chi_refined)
        c_new = confidence(o[None], [u])[0]
        c_old = confidence(np.asarray(r.info["outside"])[None], [r.info["unexplained"]])[0]
        D, Dst = self.evaluate(chi_refined)
        keep = bool(c_new >= c_old - 1e-9 and D <= 1.1 * r.D)
        r.info["feedback"] = keep
        if not keep:
            return r
        info = {**r.info, "outside": o, "unexplained": u}
        return FrameResult(np.asarray(chi_refined, dtype=np.float64), self.sk.points(chi_refined), float(D),
                           np.asarray(Dst, dtype=np.float64), r.seconds, info)


# =========================================================================== a take

def _diffusion_scaled(cfg: APFConfig, factor: float, **changes) -> APFConfig:
    """``cfg`` with its layer-0 diffusion (translation, root rotation, joints) times ``factor``."""
    return replace(cfg, std_translation=cfg.std_translation * factor,
                   std_root_rotation=cfg.std_root_rotation * factor, std_joint=cfg.std_joint * factor,
                   **changes)


def _versions() -> dict:
    import numba
    import scipy

    from .. import __version__

    return {"hullcap": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "numba": numba.__version__}


def _config_dict(cfg: APFConfig) -> dict:
    d = asdict(cfg)
    if d.get("std_scale") is not None:
        d["std_scale"] = [float(v) for v in np.asarray(d["std_scale"]).ravel()]
    return d


def _joints_arg(init_joints):
    """(argument for build_template, JSON-able description)."""
    if init_joints is None or (isinstance(init_joints, str) and init_joints == "auto"):
        return "auto", "auto"
    if isinstance(init_joints, str) and init_joints in ("truth", "groundtruth"):
        return "groundtruth", "groundtruth"
    if isinstance(init_joints, (str, Path)):
        from ..take import read_joints_doc

        p = Path(init_joints)
        read_joints_doc(p)  # a malformed file fails here, before any frame is carved
        digest = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
        return str(p), {"file": str(p.resolve()), "sha256": digest}
    arr = np.asarray(init_joints, dtype=np.float64)
    return arr, {"array_sha256": hashlib.sha256(arr.tobytes()).hexdigest()[:16]}


def _checked(name: str, value, rule):
    """A :func:`track_take` argument checked by its :mod:`hullcap.rules` rule (as the config's)."""
    from ..rules import Invalid, show

    try:
        return rule.coerce(value)
    except Invalid as exc:
        raise HullcapError(f"track: {name} = {show(value)}: expected {rule.expected(name)}"
                           + (f" {exc.hint}" if exc.hint else "")) from None


def _select_frames(take, frames) -> list[int]:
    from ..take import parse_frames

    if frames is None or isinstance(frames, str):
        return list(parse_frames(frames, take.frames))
    sel = [int(f) for f in frames]
    bad = [f for f in sel if f not in take.frames]
    if bad:
        raise HullcapError(f"{take.root}: frames {bad[:5]} are not in the take ({take.frames[0]}..{take.frames[-1]})")
    if not sel or sorted(set(sel)) != sel:
        raise HullcapError("track: frames must be a non-empty increasing list of take frame numbers")
    return sel


def _fingerprint(params: dict) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()


def _load_checkpoint(path: Path, fingerprint: str, params: dict, frames: list[int]):
    """The finished prefix of ``frames`` from a checkpoint: (n, chi, D, Dst, seconds, outside,
    unexplained, severed, backward) or None; ``backward``: the backward pass's arrays (None when
    it has not run)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            fp = str(z["fingerprint"])
            old = json.loads(str(z["params"]))
            done = [int(f) for f in z["frames"]]
            arrays = (z["chi"].copy(), z["D"].copy(), z["Dst"].copy(), z["seconds"].copy())
            # the agreement arrays came later: a checkpoint without them resumes with NaN there
            F0 = len(arrays[0])
            fit = (z["outside"].copy() if "outside" in z else np.full((F0, arrays[2].shape[1]), np.nan),
                   z["unexplained"].copy() if "unexplained" in z else np.full(F0, np.nan),
                   z["severed"].copy() if "severed" in z else np.zeros(F0, bool))
            # the backward pass's frames, when it ran (see track_take)
            bw = {k[3:]: z[k].copy() for k in z.files if k.startswith("bw_")} or None
    except Exception as exc:
        raise HullcapError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc}); delete it to start over") from exc
    if fp != fingerprint:
        diff = sorted(k for k in set(old) | set(params) if old.get(k) != params.get(k))
        raise RunMismatchError(f"{path}: the run in this folder used other parameters ({', '.join(diff)}); "
                               f"use another --out or delete the folder to start over")
    n = 0
    while n < min(len(done), len(frames)) and done[n] == frames[n]:
        n += 1
    if n == 0:
        raise HullcapError(f"{path}: the run in this folder starts at frame {done[0] if done else '?'}, "
                           f"not at {frames[0]}; use another --out")
    if n < len(done):
        # a re-run never discards finished frames: fewer or other frames go to another folder
        raise HullcapError(f"{path.parent}: holds {len(done)} finished frames ({done[0]}..{done[-1]}); the frames "
                           f"asked for ({len(frames)}: {frames[0]}..{frames[-1]}) would discard "
                           f"{len(done) - n} of them. Use another --out for a shorter or different range, or ask "
                           f"for the frames already done (and more, to extend the run)")
    chi, D, Dst, sec = arrays
    return n, chi[:n], D[:n], Dst[:n], sec[:n], fit[0][:n], fit[1][:n], fit[2][:n], bw


def _write_outputs(out: Path, sk, frames, chi, D, Dst, seconds, outside, unexplained, severed, run: dict,
                   fps: float) -> None:
    from ..export_bvh import export_bvh
    from ..io_utils import save_npz, write_json

    frames_a = np.asarray(frames, dtype=np.int64)
    P = sk.points(chi) if len(chi) else np.zeros((0, len(sk.point_names), 3))
    save_npz(out / "joints.npz", names=np.array(sk.point_names), positions=P, frames=frames_a)
    save_npz(out / "poses.npz", chi=chi, dof_names=np.array(sk.dof_names), frames=frames_a)
    conf = confidence(outside, unexplained) if len(D) else np.zeros(0)
    save_npz(out / "tracking.npz", segment_distance=Dst, D=D, frames=frames_a,
             segment_names=np.array(sk.segment_names), seconds=seconds, stages=np.array(STAGES),
             outside=outside, unexplained=unexplained, confidence=conf, lost=is_lost(conf),
             severed_fallback=np.asarray(severed, bool))
    export_bvh(out / "motion.bvh", sk, chi, fps)
    write_json(out / "run.json", run)


#: How much lower (confidence units) a backward pose's confidence may be than the forward one's
#: when its D is lower (see :func:`track_backward`).
BACKWARD_CONFIDENCE_SLACK = 0.05


def low_confidence_stretches(conf, below: float) -> list[tuple[int, int]]:
    """``(first, last)`` indices (inclusive) of each run of frames after the first (the
    template frame) whose confidence ``conf`` (F,) is below ``below``."""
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


def track_backward(tracker: "Tracker", hull_of, frames, chi, D, outside, unexplained, *, seed: int,
                   below: float = 0.9, lead: int = 3, feed_back=None, progress=None) -> dict:
    """Re-track each stretch of low-confidence frames backwards in time, from the pose of a frame
    ``lead`` frames past its end, and keep per frame the backward pose where its ``D`` (under its
    own labels) is lower and its confidence no more than :data:`BACKWARD_CONFIDENCE_SLACK` lower.

    A frame tracked forwards inherits the errors of the frames before it: a limb that went wrong
    as it passed another stays wrong for a few frames, until the motion pulls it free. Tracked
    backwards from the frames after, those frames start from poses that have not been through the
    confusion. ``tracker``: the take's :class:`Tracker`; ``hull_of(i)``: the hull of the i-th
    tracked frame; ``frames`` (F,) take frame numbers; ``chi`` (F, 42), ``D`` (F,), ``outside``
    (F, S), ``unexplained`` (F,): the forward results (read, not changed); ``below``: the
    confidence under which a frame is re-tracked; ``feed_back(r, hull, i)``: the surface stage's
    loop, as in the forward pass (None: off); ``progress(done, total)``: called after each
    re-tracked frame. Every random step uses a generator seeded by ``(seed, 2, frame)``.

    Stretches at most ``lead`` frames apart are re-tracked as one. Returns ``{"stretches":
    [(first, last), ...], "index": (K,) re-tracked frame indices, "kept": (K,) bool, "results":
    [FrameResult, ...]}``; a stretch that runs to the last frame has nothing after it to start
    from and is left as it is.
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
            r = tracker.step(hull, chi[i + 1], nxt2, rng, D_recent=D[i + 1:][::-1])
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


def track_take(take, out, *, frames=None, method: str = "apf-lm", init_joints=None,
               config: APFConfig | None = None, seed: int = 0, voxel_size: float = 0.01,
               options: TrackOptions | None = None, template=None, hulls=None,
               tolerance_px: float | None = None, max_misses: int | None = None,
               progress: bool = True) -> TrackResult:
    """Track the skeleton through ``take`` (a :class:`hullcap.take.Take` or its folder) into ``out``.

    frames: None (all), ``"A:B"`` (take frame numbers, B excluded) or a list; the first is the
    template frame. method: "apf" or "apf-lm" (overrides ``config.method``). init_joints: the
    template frame's 20 points: None / "auto" (automatic fit), "truth" (a synthetic take's
    ground truth), a joints JSON path (``groundtruth/init_joints.json`` format) or a (20, 3)
    array. config: the search settings (:class:`APFConfig`; M = 10, N = 100 by default); seed:
    every random step (per frame ``default_rng((seed, 1, frame))``); voxel_size: metres;
    options: :class:`TrackOptions`; template: a prebuilt :class:`hullcap.template.Template` (or
    its folder, from ``hullcap template``) of the first tracked frame instead of building one
    (``init_joints`` is then unused); hulls: a folder of pre-carved frames
    (``<frame:06d>.npz`` from :func:`hullcap.carve.carve_take`) used where present;
    tolerance_px: the carving's silhouette tolerance (pixels; None: 1, the pipeline's default): a
    voxel counts as inside a camera's silhouette within that many pixels of it, so that thin
    parts survive small calibration errors (raise it for a rig calibrated to a few pixels);
    max_misses: 0 (every camera must see a voxel), 1 (all but one) or None (the default: 1 when
    the masks have holes, :func:`hullcap.carve.masks_with_holes`, checked on 3 frames (a
    calibration off by more than the tolerance looks the same to it, and one miss helps there
    too), with a
    :class:`~hullcap.errors.HullcapWarning`; run.json's ``holes_check`` gives the figures), for
    the template and every frame alike; progress: a progress bar.

    Re-running with the same parameters resumes from ``out/checkpoint.npz`` (finished frames
    are not recomputed); other parameters raise :class:`~hullcap.errors.RunMismatchError`. Returns a
    :class:`TrackResult`.
    """
    from ..carve import DEFAULT_TOLERANCE_PX
    from ..folders import FolderLock, check_output_folder
    from ..take import Take, open_take

    tol = DEFAULT_TOLERANCE_PX if tolerance_px is None else float(_checked("tolerance_px", tolerance_px, TOLERANCE_PX))
    seed, voxel_size = _checked("seed", seed, SEED), _checked("voxel_size", voxel_size, VOXEL_SIZE)
    # the settings are checked before the run folder is touched
    cfg = replace(APFConfig() if config is None else config, method=method, seed=int(seed))
    cfg.validate()
    opts = TrackOptions() if options is None else options
    opts.validate()

    t_start = time.perf_counter()
    tk = take if isinstance(take, Take) else open_take(take)
    out = check_output_folder(out, inputs=[tk.root] + ([init_joints] if isinstance(init_joints, (str, Path))
                                                       and Path(init_joints).is_file() else []))
    with FolderLock(out, "track"):
        return _track_take(tk, out, frames=frames, method=method, init_joints=init_joints, cfg=cfg, seed=seed,
                           voxel_size=voxel_size, opts=opts, template=template, hulls=hulls, tol=tol,
                           max_misses=max_misses, progress=progress, t_start=t_start)


def _track_take(tk, out: Path, *, frames, method, init_joints, cfg: APFConfig, seed, voxel_size, opts: TrackOptions,
                template, hulls, tol: float, max_misses, progress: bool, t_start: float) -> TrackResult:
    """:func:`track_take` once its take is open, its folder checked and locked."""
    from ..io_utils import save_npz
    from ..template import Template, build_template

    out.mkdir(parents=True, exist_ok=True)
    sel = _select_frames(tk, frames)
    holes = None
    if max_misses is None:
        from ..carve import masks_with_holes

        holes = masks_with_holes(tk, sel, voxel_size=voxel_size, tolerance_px=tol)
        max_misses = holes["max_misses"]
        if max_misses:
            import warnings

            from ..errors import HullcapWarning

            warnings.warn(f"{tk.root}: the strict hull leaves up to "
                          f"{100 * max(max(u) for u in holes['uncovered']):.1f} % of a silhouette's inside uncovered "
                          f"at frames {holes['frames']} (holes in the masks, or a calibration off by more than the "
                          f"{tol:g} px tolerance): carving every frame with one miss allowed", HullcapWarning,
                          stacklevel=2)
    elif max_misses not in (0, 1):
        raise HullcapError(f"track: max_misses must be 0, 1 or None (decide from the masks), got {max_misses!r}")
    given = None
    if template is not None:
        given = template if isinstance(template, Template) else Template.load(template)
        if given.frame != sel[0]:
            raise HullcapError(f"track: the template was built at frame {given.frame}, but tracking starts at "
                               f"frame {sel[0]}; pass --frames starting at {given.frame}")
        if abs(given.voxel_size - voxel_size) > 1e-12:
            raise HullcapError(f"track: the template's voxels are {given.voxel_size} m, not {voxel_size} m")
        digest = hashlib.sha256(np.ascontiguousarray(given.voxel_labels).tobytes()
                                + np.ascontiguousarray(given.points).tobytes()
                                + np.ascontiguousarray(given.sample).tobytes()).hexdigest()[:16]
        joints_arg, joints_desc = None, {"template": digest}
    else:
        joints_arg, joints_desc = _joints_arg(init_joints)
    params = {"take": str(Path(tk.root).resolve()), "first_frame": sel[0], "method": method,
              "init_joints": joints_desc, "seed": int(seed), "voxel_size": float(voxel_size),
              "tolerance_px": tol, "max_misses": int(max_misses), "apf": _config_dict(cfg),
              "options": {k: v for k, v in asdict(opts).items() if k != "checkpoint_every"}}
    fingerprint = _fingerprint(params)

    # the template (reused when a previous run of these parameters left it)
    tpl_dir = out / "template"
    t0 = time.perf_counter()
    tpl = None
    ckpt = _load_checkpoint(out / CHECKPOINT, fingerprint, params, sel)
    if ckpt is not None and (tpl_dir / "template.npz").is_file():
        tpl = Template.load(tpl_dir)
        if tpl.frame != sel[0] or abs(tpl.voxel_size - voxel_size) > 1e-12:
            tpl = None
    if given is not None:
        tpl = given
        tpl.save(tpl_dir)
    elif tpl is None:
        tpl = build_template(tk, frame=sel[0], voxel_size=voxel_size, max_misses=int(max_misses), joints=joints_arg,
                             seed=seed, carve_options={"tolerance_px": tol})
        tpl.save(tpl_dir)
        ckpt = None
    t_template = time.perf_counter() - t0
    tracker = Tracker(tpl, cfg, opts, seed)
    sk = tracker.sk
    surface_step = None
    if opts.feedback:
        from ..surface.stage import FrameSurface

        surface_step = FrameSurface(tpl)
    S, nd = tracker.n_segments, sk.n_dofs

    F = len(sel)
    chi = np.zeros((F, nd))
    D = np.zeros(F)
    Dst = np.zeros((F, S))
    sec = np.zeros((F, len(STAGES)))
    outside = np.full((F, S), np.nan)
    unexplained = np.full(F, np.nan)
    severed = np.zeros(F, bool)  # the frame's hull kept a severed part (carve_frame's fallback)
    n0 = 0
    if ckpt is not None:
        n0 = ckpt[0]
        chi[:n0], D[:n0], Dst[:n0], sec[:n0], outside[:n0], unexplained[:n0], severed[:n0] = ckpt[1:8]
    n_checkpointed = n0

    def run_record(n_done: int, sec=sec, D=D) -> dict:
        tot = sec[:n_done].sum(axis=0)
        per = sec[:n_done].mean(axis=0) if n_done else tot
        tracked = float(sec[1:n_done].sum()) if n_done > 1 else 0.0
        fps = (n_done - 1) / tracked if tracked > 0 else 0.0
        return {"format": RUN_FORMAT, "command": "track", "take": str(tk.root), "out": str(out),
                "frames": {"first": sel[0], "last": sel[n_done - 1] if n_done else None, "count": n_done,
                           "selected": F},
                "complete": False,  # set by the final record only (hullcap.runstatus)
                "params": params, "seed": int(seed), "versions": _versions(),
                "template": {"frame": tpl.frame, "joints": tpl.info.get("joints"),
                             "seconds": tpl.info.get("seconds"), "n_voxels": len(tpl.voxel_labels),
                             "n_sample": len(tpl.sample)},
                "seconds": {"template_and_setup": t_template, **{s: float(v) for s, v in zip(STAGES, tot)},
                            "total_tracking": float(tot.sum())},
                "seconds_per_frame": {s: float(v) for s, v in zip(STAGES, per)},
                "fps": fps, "frames_computed_this_run": n_done - n0,
                "mean_D_cm": float(D[:n_done].mean() * 100.0) if n_done else None,
                "severed_fallback_frames": [int(sel[k]) for k in np.flatnonzero(severed[:n_done])],
                "holes_check": holes}

    def checkpoint(n_done: int, bw: dict | None = None) -> tuple:
        # the forward results, and the backward pass's frames (bw) once it ran: a longer re-run
        # continues from the forward poses, as an uninterrupted run would have
        extra = {} if bw is None else {f"bw_{k}": v for k, v in bw.items()}
        save_npz(out / CHECKPOINT, fingerprint=np.array(fingerprint), params=np.array(json.dumps(params, default=str)),
                 frames=np.asarray(sel[:n_done], np.int64), chi=chi[:n_done], D=D[:n_done], Dst=Dst[:n_done],
                 seconds=sec[:n_done], outside=outside[:n_done], unexplained=unexplained[:n_done],
                 severed=severed[:n_done], **extra)
        final = _apply_backward((chi, D, Dst, sec, outside, unexplained), bw, n_done)
        rec = run_record(n_done, final[3], final[1])
        if bw is not None:
            rec["backward"] = {"stretches": int(bw["n_stretches"]), "retracked_frames": int(len(bw["index"])),
                               "replaced_frames": [int(sel[k]) for k in bw["index"][bw["kept"]]]}
        _write_outputs(out, sk, sel[:n_done], *[a[:n_done] for a in final[:3]], final[3][:n_done],
                       final[4][:n_done], final[5][:n_done], severed[:n_done], rec, tk.fps)
        return final, rec

    todo = range(n0, F)
    bar = None
    if progress and len(todo):
        from rich.progress import Progress

        bar = Progress(transient=False)
        bar.start()
        task = bar.add_task("tracking", total=F, completed=n0)
    # the next frame's masks are read (PNG decoding, GIL released) while this frame is tracked
    # (measured on bench_track: the carve stage 43 -> 33 ms a frame)
    reader = ThreadPoolExecutor(1)
    ahead = {}

    def read_ahead(k):
        if k < F and k not in ahead and not _precarved(hulls, sel[k]):
            ahead[k] = reader.submit(tk.masks, sel[k])

    try:
        read_ahead(n0)
        for i in todo:
            f = sel[i]
            rng = np.random.default_rng([int(seed) % 2**32, 1, int(f) % 2**32])
            t0 = time.perf_counter()
            masks = ahead.pop(i).result() if i in ahead else None
            read_ahead(i + 1)
            hull = _frame_hull(tk, f, voxel_size, hulls, tol, masks, int(max_misses))
            t_carve = time.perf_counter() - t0
            if i == 0:
                r = tracker.first(hull, rng)
            else:
                r = tracker.step(hull, chi[i - 1], chi[i - 2] if i >= 2 else chi[i - 1], rng,
                                 D_recent=D[1:i])
            r.seconds["carve"] = t_carve
            if surface_step is not None and i > 0:
                t0 = time.perf_counter()
                seen = tk.masks(f) if masks is None else masks
                r = tracker.feed_back(r, hull, surface_step(r.chi, tk.cameras, seen)["chi"])
                r.seconds["icp"] += time.perf_counter() - t0
            chi[i], D[i], Dst[i] = r.chi, r.D, r.Dst
            outside[i], unexplained[i] = r.info["outside"], r.info["unexplained"]
            severed[i] = "severed_fallback" in hull.info
            sec[i] = [r.seconds[s] for s in STAGES]
            if (i + 1 - n_checkpointed) >= opts.checkpoint_every:
                checkpoint(i + 1)
                n_checkpointed = i + 1
            if bar is not None:
                bar.update(task, advance=1, description=f"tracking (D {100 * r.D:.2f} cm)")
        bw = ckpt[8] if ckpt is not None and n0 == F else None
        if opts.backward and bw is None:
            checkpoint(F)  # the forward pass is safe before the backward one starts

            def hull_of(k):
                return _frame_hull(tk, sel[k], voxel_size, hulls, tol, None, int(max_misses))

            back_task = None
            if bar is not None:
                back_task = bar.add_task("re-tracking low-confidence frames backwards", total=None)
            res = track_backward(tracker, hull_of, sel, chi, D, outside, unexplained, seed=seed,
                                 below=opts.backward_below, lead=opts.backward_lead,
                                 feed_back=None if surface_step is None else
                                 (lambda r, hull, k: tracker.feed_back(
                                     r, hull, surface_step(r.chi, tk.cameras, tk.masks(sel[k]))["chi"])),
                                 progress=None if back_task is None else
                                 (lambda k, n: bar.update(back_task, completed=k, total=n)))
            bw = _backward_arrays(res, F, nd, S)
    finally:
        reader.shutdown(wait=True, cancel_futures=True)
        if bar is not None:
            bar.stop()
    final, rec = checkpoint(F, bw)
    chi_f, D_f, Dst_f, sec_f, out_f, unex_f = final
    rec["seconds"]["wall"] = time.perf_counter() - t_start
    rec["complete"] = True
    from ..io_utils import write_json

    write_json(out / "run.json", rec)
    return TrackResult(out=out, frames=list(sel), chi=chi_f, joints=sk.points(chi_f), D=D_f, Dst=Dst_f,
                       seconds=sec_f, computed=F - n0, fps=rec["fps"], run=rec,
                       confidence=confidence(out_f, unex_f))


def _backward_arrays(res: dict, F: int, n_dofs: int, S: int) -> dict:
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


def _apply_backward(arrays, bw: dict | None, n_done: int):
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


def _precarved(hulls, frame: int) -> Path | None:
    """The pre-carved file of ``frame`` in the folder ``hulls`` (None: no folder or no file)."""
    path = None if hulls is None else Path(hulls) / f"{int(frame):06d}.npz"
    return path if path is not None and path.is_file() else None


def _frame_hull(tk, frame: int, voxel_size: float, hulls, tolerance_px: float, masks=None, max_misses: int = 0):
    """The visual hull of ``frame``: from ``hulls/<frame:06d>.npz`` when a pre-carved folder
    (:func:`hullcap.carve.carve_take`, e.g. spread over workers by ``hullcap batch``) has it with
    this run's voxel size and tolerance, otherwise carved here (the same rule either way) from
    ``masks`` (the frame's, already read) or the take's files; ``max_misses`` 1: one miss
    allowed (holed masks, :func:`hullcap.carve.masks_with_holes`), and a pre-carved strict hull
    is carved again."""
    from ..carve import Hull, carve_frame

    path = _precarved(hulls, frame)
    hull = None if path is None else Hull.load_npz(path)
    if hull is not None and max_misses and hull.info.get("max_misses", 0) != max_misses:
        hull = None
    if hull is not None:
        tol = hull.info.get("tolerance_px")
        if (abs(hull.grid.voxel_size - voxel_size) > 1e-12 or tol is None
                or abs(float(tol) - tolerance_px) > 1e-12):
            raise HullcapError(f"{path}: carved with {hull.grid.voxel_size} m voxels and {tol} px tolerance, "
                               f"this run needs {voxel_size} m and {tolerance_px} px")
        return hull
    return carve_frame(tk, frame, voxel_size=voxel_size, tolerance_px=tolerance_px, masks=masks,
                       **({"max_misses": max_misses} if max_misses else {}))


# =========================================================================== CLI

def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("take", help="take folder (docs/take-format.md)")
    p.add_argument("--out", required=True, help="run folder (joints.npz, poses.npz, tracking.npz, motion.bvh, run.json)")
    p.add_argument("--frames", help="START:STOP of the take's frame numbers (STOP excluded; default all); "
                                    "the first is the template frame")
    p.add_argument("--method", choices=["apf", "apf-lm"], default="apf-lm",
                   help="plain annealed particle filter or with local memorization (default)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--init-joints", metavar="FILE",
                   help="joints JSON of the first frame ({\"points\": {name: [x, y, z]}}, e.g. a synthetic take's "
                        "groundtruth/init_joints.json), or 'truth' for a synthetic take's own")
    g.add_argument("--auto-init", action="store_true", help="fit the default skeleton to the first hull (the default)")
    p.add_argument("--template", metavar="DIR", help="a template folder from 'hullcap template' (built at the first "
                                                     "tracked frame) instead of building one")
    from ..config import option_type

    p.add_argument("--seed", type=rules.seed, default=0, help="every random step's seed, 0 <= seed < 2**32 (default 0)")
    p.add_argument("--particles", type=option_type("search", "n_particles"), default=100,
                   help="particles per layer, N (default 100)")
    p.add_argument("--layers", type=option_type("search", "n_layers"), default=10, help="annealing layers, M (default 10)")
    p.add_argument("--voxel-size", type=rules.voxel_size, default=0.01, help="metres, 0.001 to 0.2 (default 0.01)")
    p.add_argument("--tolerance-px", type=rules.tolerance_px, default=None,
                   help="carving tolerance in pixels (default 1; raise it when thin parts vanish from the hulls "
                        "because the calibration is off by a few pixels)")
    p.add_argument("--icp", choices=["segments", "articulated", "none"], default="segments",
                   help="pose refinement after the search (default segments)")
    p.add_argument("--no-recover", action="store_true",
                   help="no label-free search for limbs that left the hull (hullcap.track.recover)")
    p.add_argument("--no-backward", action="store_true",
                   help="no backward pass over the low-confidence frames after the forward one")
    p.add_argument("--feedback", action="store_true",
                   help="the paper's loop: each tracked pose is refined by the surface stage before the next "
                        "frame (about 5x slower)")
    p.add_argument("--no-progress", action="store_true")


def cli_main(args: argparse.Namespace) -> int:
    init = "auto" if args.auto_init or not args.init_joints else args.init_joints
    cfg = APFConfig(n_particles=args.particles, n_layers=args.layers)
    res = track_take(args.take, args.out, frames=args.frames, method=args.method, init_joints=init, config=cfg,
                     seed=args.seed, voxel_size=args.voxel_size, tolerance_px=args.tolerance_px,
                     options=TrackOptions(icp=args.icp, recover=not args.no_recover, feedback=args.feedback,
                                          backward=not args.no_backward),
                     template=args.template, progress=not args.no_progress)
    speed = f"{res.fps:.2f} frames/s" if len(res.frames) > 1 else "the template frame only"
    lost = int(np.sum(is_lost(res.confidence)))
    back = res.run.get("backward")
    n_mended = len(back["replaced_frames"]) if back else 0
    mended = f", {n_mended} low-confidence frames mended backwards" if n_mended else ""
    print(f"tracked {len(res.frames)} frames ({res.computed} computed) into {res.out}: {speed}{mended}, "
          f"mean D {100 * float(res.D.mean()):.2f} cm" + (f", tracking lost in {lost} frames (see tracking.npz)"
                                                          if lost else ""))
    return 0
