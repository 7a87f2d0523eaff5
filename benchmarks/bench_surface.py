"""Surface stage (paper section 6) on a synthetic walk: quality per frame and speed per stage.

A take is synthesized (CMU 07_01 by default, 8 ring cameras at 1000×1000), the template is the
frame-0 ground-truth mesh remeshed through a voxelization (``--voxel`` m, about 12 k vertices)
and segmented with the frame-0 joints, and the skin weights are computed (eq. 9). Per frame the
"tracked" pose is the skeleton fitted to the true joints (``--pose fit``: Skeleton.fit_points,
robust; ``seq``: a quick fit from the previous frame's pose; ``oracle``: per-segment Kabsch of
the true mesh, the best any 15-rigid-segment tracker could do), then LBS (eq. 10), the
silhouette deformation (eq. 11) and the reference surface (eq. 12, Kabsch; ``--icp`` adds ICP
of the template's 5 % volume sample onto the carved hull).

Prints JSON lines:

- ``{"bench": "surface_weights", "seconds", "l1_vs_rig", ...}``: weights on the MakeHuman body
  against its rig weights (mean per-vertex L1 over the 15 segments);
- ``{"bench": "surface_frame", "frame", "mismatch_lbs", "mismatch_deformed", "mismatch_reference",
  "err_mm_lbs", "err_mm_deformed", "rev_mm_deformed", "err_mm_reference", "ms": {...}}`` per
  frame: silhouette mismatch ``|proj XOR obs| / |obs|`` (mean over cameras), mean distance of
  estimated vertices to the true surface (``err``) and of true vertices to the estimate
  (``rev``), and the wall-clock split (lbs, render, match, solve, refine, total; metrics not
  included);
- ``{"bench": "surface_summary", "frames_per_s", "cpu_frames_per_s", ...}``: means over frames.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numba
import numpy as np


def _data_dir() -> Path:
    return Path(os.environ.get("HULLCAP_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", default=str(_data_dir() / "motion/cmu/07_01.bvh"))
    ap.add_argument("--frames", default="1,61", help="clip frames START,STOP (clip rate)")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--voxel", type=float, default=0.005, help="template remesh voxel (m)")
    ap.add_argument("--vertices", type=int, default=12000)
    ap.add_argument("--alpha", type=float, default=0.01)
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--pose", choices=("fit", "seq", "oracle"), default="fit")
    ap.add_argument("--icp", action="store_true")
    args = ap.parse_args()

    from hullcap.body import load_body
    from hullcap.carve import carve
    from hullcap.labelling import label_voxels
    from hullcap.mesh.segment import segment_template
    from hullcap.mesh.surface import mesh_from_occupancy, voxelize_mesh
    from hullcap.skeleton import Skeleton
    from hullcap.rigid import kabsch
    from hullcap.surface import (SilhouetteDeformer, pose_template, refine_pose, silhouette_mismatch,
                                 skeleton_bones, skin_weights, surface_distance, weight_difference)
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    # weights on the body itself, against the rig
    body = load_body()
    bones_b = skeleton_bones(Skeleton.from_points(body.point_rest))
    t0 = time.perf_counter()
    Wb = skin_weights(body.vertices, body.faces, body.labels, bones_b)
    dt = time.perf_counter() - t0
    d = weight_difference(Wb, body.segment_weights())
    print(json.dumps({"bench": "surface_weights", "mesh": "makehuman_body", "vertices": len(body.vertices),
                      "seconds": round(dt, 3), "l1_vs_rig": round(d["l1_mean"], 4),
                      "tv_vs_rig": round(d["tv_mean"], 4), "argmax_agree": round(d["argmax_agree"], 4)}), flush=True)

    start, stop = (int(x) for x in args.frames.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "take"
        synthesize(args.motion, out, frames=(start, stop), fps=args.fps, rig="ring8")
        take = open_take(out)
        gt = np.load(out / "groundtruth/meshes.npz")
        V = gt["vertices"].astype(np.float64)
        F = gt["faces"].astype(np.int64)
        P = np.load(out / "groundtruth/joints.npz")["positions"]
        cams = take.cameras

        t0 = time.perf_counter()
        occ, origin = voxelize_mesh(V[0], F, args.voxel)
        tv, tf = mesh_from_occupancy(occ, origin, args.voxel, target_vertices=args.vertices)
        lab = segment_template(tv, tf, P[0])
        t_template = time.perf_counter() - t0
        sk = Skeleton.from_points(P[0])
        t0 = time.perf_counter()
        W = skin_weights(tv, tf, lab, skeleton_bones(sk))
        t_weights = time.perf_counter() - t0
        t0 = time.perf_counter()
        deformer = SilhouetteDeformer(tv, tf, alpha=args.alpha, iterations=args.iterations)
        t_setup = time.perf_counter() - t0
        print(json.dumps({"bench": "surface_setup", "template_vertices": len(tv), "template_s": round(t_template, 3),
                          "weights_s": round(t_weights, 3), "deformer_setup_s": round(t_setup, 3),
                          "cameras": len(cams), "frames": len(P), "threads": numba.get_num_threads()}), flush=True)
        glab = segment_template(V[0], F, P[0]) if args.pose == "oracle" else None
        if args.icp:
            occ_t, org_t = voxelize_mesh(tv, tf, 0.01)
            centers = org_t + (np.argwhere(occ_t) + 0.5) * 0.01
            rng = np.random.default_rng(0)
            sample = centers[rng.choice(len(centers), len(centers) // 20, replace=False)]
            sample_labels = label_voxels(sample, tv, lab)

        rows = []
        chi = np.zeros(sk.n_dofs)
        for t in range(len(P)):
            masks = take.masks(t)
            if args.pose == "oracle":
                T = np.stack([kabsch(V[0][glab == s], V[t][glab == s]) for s in range(15)])
            elif args.pose == "seq":
                chi = sk.fit_points(P[t], chi0=chi, robust=False)
                T = sk.fk(chi)[0]
            else:
                T = sk.fk(sk.fit_points(P[t]))[0]
            c0 = time.process_time()
            w0 = time.perf_counter()
            vs = pose_template(tv, W, T)
            w1 = time.perf_counter()
            vd, info = deformer.deform(vs, cams, masks)
            w2 = time.perf_counter()
            if args.icp:
                hull = carve(cams, masks, voxel_size=0.01)
                tl = label_voxels(hull.centers, vd, lab)
                Tr, ref = refine_pose(tv, vd, lab, W, T_init=T, sample=sample, sample_labels=sample_labels,
                                      target=hull.centers, target_labels=tl)
            else:
                Tr, ref = refine_pose(tv, vd, lab, W, T_init=T)
            w3 = time.perf_counter()
            cpu = time.process_time() - c0
            row = {"bench": "surface_frame", "frame": t, "pose": args.pose,
                   "mismatch_lbs": silhouette_mismatch(vs, tf, cams, masks)[1],
                   "mismatch_deformed": silhouette_mismatch(vd, tf, cams, masks)[1],
                   "mismatch_reference": silhouette_mismatch(ref, tf, cams, masks)[1],
                   "err_mm_lbs": 1e3 * surface_distance(vs, V[t], F).mean(),
                   "rev_mm_lbs": 1e3 * surface_distance(V[t], vs, tf).mean(),
                   "err_mm_deformed": 1e3 * surface_distance(vd, V[t], F).mean(),
                   "rev_mm_deformed": 1e3 * surface_distance(V[t], vd, tf).mean(),
                   "err_mm_reference": 1e3 * surface_distance(ref, V[t], F).mean(),
                   "constraints": int(np.mean(info.constraints)),
                   "ms": {"lbs": 1e3 * (w1 - w0), "render": 1e3 * info.t_render, "match": 1e3 * info.t_match,
                          "solve": 1e3 * info.t_solve, "refine": 1e3 * (w3 - w2), "total": 1e3 * (w3 - w0),
                          "cpu_total": 1e3 * cpu}}
            row = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
            row["ms"] = {k: round(v, 1) for k, v in row["ms"].items()}
            rows.append(row)
            print(json.dumps(row), flush=True)

    def mean(key, sub=None):
        vals = [r[sub][key] if sub else r[key] for r in rows]
        return round(float(np.mean(vals)), 4)

    total = mean("total", "ms")
    print(json.dumps({"bench": "surface_summary", "pose": args.pose, "alpha": args.alpha,
                      "iterations": args.iterations, "icp": args.icp, "frames": len(rows),
                      "mismatch_lbs": mean("mismatch_lbs"), "mismatch_deformed": mean("mismatch_deformed"),
                      "mismatch_reference": mean("mismatch_reference"),
                      "err_mm_lbs": mean("err_mm_lbs"), "err_mm_deformed": mean("err_mm_deformed"),
                      "rev_mm_deformed": mean("rev_mm_deformed"), "err_mm_reference": mean("err_mm_reference"),
                      "ms": {k: mean(k, "ms") for k in rows[0]["ms"]},
                      "frames_per_s": round(1e3 / total, 3),
                      "cpu_frames_per_s": round(1e3 / mean("cpu_total", "ms"), 3)}), flush=True)


if __name__ == "__main__":
    main()
