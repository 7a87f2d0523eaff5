"""Accuracy measures of a run, and ``hullcap eval``.

With ground truth (synthetic takes): MPJPE over the 15 joints (pelvis + the 14 joints of the
spec), the error at the 5 end points, per joint and per frame. Without it: what the run itself
measured (the paper's per-segment distance between the posed template and the target hull,
silhouette mismatch) is still reported.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import HullcapError
from .io_utils import load_npz
from .rigid import procrustes_rotations, twist_angle, wrap_angle
from .skeleton_spec import load_spec

END_POINTS = ("head_top", "left_hand_end", "right_hand_end", "left_toe_end", "right_toe_end")


def joint_errors(est_names, est, gt_names, gt) -> tuple[list[str], np.ndarray]:
    """Per-frame, per-point Euclidean errors (frames, P) in metres for the points both sides name.

    est, gt: (frames, points, 3) arrays with their name lists; frames must agree.
    """
    est_names, gt_names = list(est_names), list(gt_names)
    if est.shape[0] != gt.shape[0]:
        raise HullcapError(f"estimate has {est.shape[0]} frames but ground truth has {gt.shape[0]}")
    names = [n for n in load_spec()["points"] if n in est_names and n in gt_names]
    e = est[:, [est_names.index(n) for n in names]]
    g = gt[:, [gt_names.index(n) for n in names]]
    return names, np.linalg.norm(e - g, axis=2)


def pose_metrics(est_names, est, gt_names, gt) -> dict:
    """MPJPE summary (mm) of estimated points against ground truth.

    ``mpjpe_mm``: mean over the 15 joints and all frames; ``ends_mm``: mean over the 5 ends;
    ``max_joint_error_mm``: the largest error of any of the 15 joints in any frame; per-joint and
    per-frame means; ``frames``.
    """
    names, err = joint_errors(est_names, est, gt_names, gt)
    joints = [i for i, n in enumerate(names) if n not in END_POINTS]
    ends = [i for i, n in enumerate(names) if n in END_POINTS]
    ej = err[:, joints] * 1000.0
    out = {
        "frames": int(err.shape[0]),
        "mpjpe_mm": float(ej.mean()),
        "max_joint_error_mm": float(ej.max()),
        "per_joint_mm": {names[i]: float(err[:, i].mean() * 1000.0) for i in range(len(names))},
        "per_frame_mpjpe_mm": [float(x) for x in ej.mean(axis=1)],
        "per_frame_max_joint_mm": [float(x) for x in ej.max(axis=1)],
    }
    if ends:
        out["ends_mm"] = float(err[:, ends].mean() * 1000.0)
    return out


def rotation_errors(R_est: np.ndarray, R_gt: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle and twist (both (F, S) degrees) between estimated and true segment rotations
    R_est, R_gt (F, S, 3, 3), each taking the template's segment to the frame's. The error
    rotation ``E = R_gtᵀ R_est`` acts on template-frame vectors; ``angle`` is its whole angle and
    ``twist`` the magnitude of its twist about the segment's long axis ``axes`` (S, 3) unit
    vectors in the template frame (swing–twist: ``2 atan2(q_v · a, q_w)`` of E's quaternion)."""
    E = np.einsum("fsji,fsjk->fsik", R_gt, R_est)
    tr = np.trace(E, axis1=2, axis2=3)
    angle = np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))
    tw = np.stack([twist_angle(E[:, s], axes[s]) for s in range(E.shape[1])], axis=1)
    return angle, np.abs(np.degrees(wrap_angle(tw)))


def segment_rotation_metrics(out: Path, take, frames: list[int] | None) -> dict:
    """Per-segment rotation errors of a run against a synthetic take's ground-truth meshes
    (``groundtruth/meshes.npz``): the tracked segment rotations (``poses.npz`` through the run's
    template skeleton) relative to the template frame, against the rotation that best carries
    each true mesh segment's vertices from the template frame to the frame (Procrustes). The
    joint errors cannot see a limb turned about its own bone; these can. Empty when the run has
    no poses or template, or the take no meshes or not the template's frame."""
    from .runfolder import RunFolder

    rf = RunFolder(out)
    mesh_path = take.groundtruth_dir / "meshes.npz"
    if not (mesh_path.is_file() and rf.has_poses() and rf.has_template()):
        return {}
    tpl = rf.template()
    z = rf.poses()
    chi = z["chi"].astype(np.float64)
    fr = [int(f) for f in z["frames"].ravel()] if "frames" in z else frames
    if fr is None or tpl.frame not in take.frames or any(f not in take.frames for f in fr):
        return {}
    z = load_npz(mesh_path, "ground-truth meshes file", ["vertices", "labels", "segment_names"],
                 numeric=["vertices", "labels"])
    V, labels, mesh_names = z["vertices"], z["labels"], [str(n) for n in z["segment_names"].ravel()]
    sk = tpl.skeleton()
    # the meshes are indexed as the take's frames (as the ground-truth joints are)
    f0, idx = take.frames.index(tpl.frame), [take.frames.index(f) for f in fr]
    if max(idx + [f0]) >= len(V):
        return {}
    T, T0 = sk.fk(chi)[0], sk.fk(np.zeros(sk.n_dofs))[0]
    R_est = np.einsum("fsij,skj->fsik", T[:, :, :3, :3], T0[:, :3, :3])
    R_gt = np.empty_like(R_est)
    for s, name in enumerate(sk.segment_names):
        if name not in mesh_names:
            return {}
        own = labels == mesh_names.index(name)
        R_gt[:, s] = procrustes_rotations(V[f0, own], V[idx][:, own])
    angle, twist = rotation_errors(R_est, R_gt, sk.bone_axes()[1])
    return {"segment_rotation_error_deg": float(angle.mean()),
            "segment_twist_error_deg": float(twist.mean()),
            "per_segment_rotation_error_deg": {n: float(v) for n, v in zip(sk.segment_names, angle.mean(0))},
            "per_segment_twist_error_deg": {n: float(v) for n, v in zip(sk.segment_names, twist.mean(0))},
            "per_frame_segment_rotation_error_deg": [float(v) for v in angle.mean(1)]}


def evaluate_run(out: str | Path, truth: str | Path | None = None) -> dict:
    """All metrics of a run folder (joints.npz, tracking.npz, surface metrics if present).

    Parameters
    ----------
    out : str or Path
        The run folder (:class:`hullcap.runfolder.RunFolder`).
    truth : str or Path, optional
        The take with ground truth (defaults to the take recorded in ``out/run.json``).

    Returns
    -------
    dict
        What docs/outputs.md lists for ``metrics.json`` (MPJPE in mm, per-segment distance in
        cm, confidence, ``complete``); also written to ``out/metrics.json`` (atomically).

    References
    ----------
    Paper section 7: the distance between the posed template and the target (Fig. 6; eqs. 5
    and 7 of :mod:`hullcap.track.likelihood`) and the silhouette matching error (Fig. 7,
    :func:`hullcap.surface.deform.silhouette_mismatch`).
    """
    from .runfolder import RunFolder, warn_if_incomplete
    from .take import open_take

    out = Path(out)
    if not out.is_dir():
        raise HullcapError(f"{out}: run folder does not exist")
    rf = RunFolder(out)
    run = rf.record()
    explicit = truth is not None
    if truth is None and run.get("take"):
        truth = rf.find_take("no ground-truth metrics (MPJPE, segment rotations) are computed")
    status = warn_if_incomplete(out)
    result: dict = {"run": str(out), "complete": status["complete"]}
    if not status["complete"]:
        result["incomplete"] = status["problems"]
    names, est = rf.points()
    frames = None
    if rf.has_poses():
        z = rf.poses(keys=(), numeric=("frames",))
        if "frames" in z:
            frames = [int(f) for f in z["frames"].ravel()]
    if rf.has_tracking():
        z = rf.tracking()
        if "segment_distance" in z:
            sd = z["segment_distance"]  # (frames, 15) metres
            result["segment_distance_cm"] = float(sd.mean() * 100.0)
            seg_names = [s["name"] for s in load_spec()["segments"]]
            result["per_segment_distance_cm"] = {n: float(v * 100.0) for n, v in zip(seg_names, sd.mean(0))}
            result["per_frame_segment_distance_cm"] = [float(x) for x in sd.mean(1) * 100.0]
        if "confidence" in z:
            conf = z["confidence"]
            fr = [int(f) for f in z["frames"]] if "frames" in z else list(range(len(conf)))
            result["per_frame_confidence"] = [None if not np.isfinite(c) else float(c) for c in conf]
            result["lost_frames"] = [f for f, c, lost in zip(fr, conf, z["lost"]) if np.isfinite(c) and lost]
            finite = conf[np.isfinite(conf)]
            result["mean_confidence"] = float(finite.mean()) if len(finite) else None
        if "frames" in z and frames is None:
            frames = [int(f) for f in z["frames"]]
    if truth is not None:
        take = open_take(truth, check_files=False)
        if not take.has_groundtruth and explicit:
            raise HullcapError(f"{truth}: take has no ground truth to evaluate against")
    if truth is not None and take.has_groundtruth:
        gt_names, gt = take.groundtruth_joints()
        if frames is not None:
            idx = [take.frames.index(f) for f in frames]
            gt = gt[idx]
        elif gt.shape[0] != est.shape[0]:
            raise HullcapError(f"{out}: {est.shape[0]} frames but the take has {gt.shape[0]}; record 'frames' in poses.npz")
        result.update(pose_metrics(names, est, gt_names, gt))
        result.update(segment_rotation_metrics(out, take, frames))
        if rf.has_joints("tracking"):
            # the surface stage replaced the final motion by the refined one: report tracking alone too
            tn, te = rf.points("tracking")
            tm = pose_metrics(tn, te, gt_names, gt)
            result["tracking_mpjpe_mm"] = tm["mpjpe_mm"]
            result["tracking_max_joint_error_mm"] = tm["max_joint_error_mm"]
            result["tracking_per_frame_mpjpe_mm"] = tm["per_frame_mpjpe_mm"]
    result.update(rf.surface_metrics())
    rf.write_metrics(result)
    return result
