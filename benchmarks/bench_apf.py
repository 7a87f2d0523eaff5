"""Accuracy and speed of the pose search (hullcap.track.apf): plain APF against APF with local
memorization at the same budget (M layers × N particles), on the MakeHuman body.

Template: the body voxelized at ``--voxel`` (1.2 cm), labelled by the nearest body vertex, a 2 %
octree sample (the likelihood uses the dense voxels for its nearest-point searches) and a 25 %
sample for the self-intersection test. Per trial: a walking pose with 8° of noise on every
joint; the target is the template voxels moved rigidly per segment by it, snapped to the lattice
and re-sampled with another seed; the previous frame differs by 5–10 cm of translation, up to 8°
of turn and 10–25° at six joints. Each method runs from the same start with the same seed.
Prints one JSON line per method and output estimate:

    {"bench": "apf_search", "method": "apf-lm", "estimate": "mean", "trials": 10, "M": 10,
     "N": 100, "joints_cm": ..., "joints_cm_max": ..., "points_cm": ..., "D_gap_mm": ...,
     "start_cm": ..., "ms_wall": ..., "ms_cpu": ..., "evaluations": 1001, "threads": 2}

joints_cm: mean error of the 15 joint centres; points_cm: of all 20 named points (with head
top, hand and toe ends); D_gap_mm: the output's D minus the true pose's D (search shortfall);
ms_wall / ms_cpu: median wall and process CPU time per search (process CPU sums numba threads).
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np
from pykdtree.kdtree import KDTree

from hullcap.body import load_body
from hullcap.mesh.surface import voxelize_mesh
from hullcap.sampling import octree_sample
from hullcap.skeleton import Skeleton
from hullcap.track.apf import APFConfig, annealed_search
from hullcap.track.collision import SelfIntersection
from hullcap.track.likelihood import Likelihood

WALK = dict(left_hip_rx=25, right_hip_rx=-15, right_knee_rx=-35, left_knee_rx=-10,
            left_shoulder_rx=-20, right_shoulder_rx=25, left_elbow_rx=30, right_elbow_rx=40,
            pelvis_rz=20, waist_rz=-8, neck_rz=10, tx=0.3, ty=0.2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--voxel", type=float, default=0.012)
    ap.add_argument("--no-collision", action="store_true")
    args = ap.parse_args()

    vs = args.voxel
    body = load_body()
    sk = Skeleton.from_points(body.points())
    occ, origin = voxelize_mesh(body.vertices, body.faces, vs)
    ijk = np.argwhere(occ)
    cen = origin + (ijk + 0.5) * vs
    lab = body.labels[KDTree(body.vertices).query(cen)[1]].astype(np.int64)
    pick = octree_sample(ijk, lab, np.random.default_rng(0), rate=0.02, n_segments=15)
    lik = Likelihood(cen[pick], lab[pick], tpl_dense=(cen, lab))
    dense = octree_sample(ijk, lab, np.random.default_rng(5), rate=0.25, n_segments=15)
    coll = None if args.no_collision else SelfIntersection(sk, cen[dense], lab[dense])

    def chi_of(spec):
        c = np.zeros(sk.n_dofs)
        for k, v in spec.items():
            c[sk.dof_names.index(k)] = v if k in ("tx", "ty", "tz") else np.deg2rad(v)
        return c

    def err(chi, ref, n):
        return float(np.linalg.norm(sk.points(chi)[:n] - sk.points(ref)[:n], axis=1).mean())

    methods = ("apf", "apf-lm")
    rows = {(m, e): [] for m in methods for e in ("mean", "best")}
    times = {m: [] for m in methods}
    starts = []
    # warm-up: numba kernels compiled / loaded from cache outside the timings
    lik.set_target(cen[pick], lab[pick])
    annealed_search(np.zeros(sk.n_dofs), sk, lik, APFConfig(n_layers=2), collision=coll)
    for k in range(args.trials):
        rng = np.random.default_rng(100 + k)
        chi_true = chi_of(WALK)
        chi_true[6:] += rng.normal(0, np.deg2rad(8), sk.n_dofs - 6)
        chi_true = sk.clip(chi_true)
        T = sk.fk(chi_true)[0]
        P = np.einsum("mij,mj->mi", T[lab, :3, :3], cen) + T[lab, :3, 3]
        q, first = np.unique(np.floor(P / vs).astype(np.int64), axis=0, return_index=True)
        L, C = lab[first], (q + 0.5) * vs
        tp = octree_sample(q, L, np.random.default_rng(1000 + k), rate=0.02, n_segments=15)
        lik.set_target(C[tp], L[tp], (C, L))
        D_true = float(lik(T[None])[0][0])
        c = chi_true.copy()
        d = rng.normal(size=3)
        c[:3] += rng.uniform(0.05, 0.10) * d / np.linalg.norm(d)
        c[3] += np.deg2rad(rng.uniform(-8, 8))
        cols = rng.choice(np.arange(6, sk.n_dofs), 6, replace=False)
        c[cols] += np.deg2rad(rng.uniform(10, 25, 6)) * rng.choice([-1, 1], 6)
        chi_prev = sk.clip(c)
        starts.append(err(chi_prev, chi_true, 15))
        for m in methods:
            cfg = APFConfig(method=m, n_layers=args.layers, n_particles=args.particles, output="better")
            t0, c0 = time.perf_counter(), time.process_time()
            r = annealed_search(chi_prev, sk, lik, cfg, np.random.default_rng(k), collision=coll)
            times[m].append((time.perf_counter() - t0, time.process_time() - c0, r.n_evaluations))
            for est, chi, D in (("mean", r.chi_mean, r.D_mean), ("best", r.chi_best, r.D_best)):
                rows[(m, est)].append((err(chi, chi_true, 15), err(chi, chi_true, 20), D - D_true))
    for (m, est), v in rows.items():
        v = np.array(v)
        t = np.array(times[m])
        print(json.dumps({
            "bench": "apf_search", "method": m, "estimate": est, "trials": args.trials,
            "M": args.layers, "N": args.particles, "collision": coll is not None,
            "joints_cm": round(100 * v[:, 0].mean(), 2), "joints_cm_max": round(100 * v[:, 0].max(), 2),
            "points_cm": round(100 * v[:, 1].mean(), 2), "D_gap_mm": round(1000 * v[:, 2].mean(), 2),
            "start_cm": round(100 * float(np.mean(starts)), 2),
            "ms_wall": round(1000 * float(np.median(t[:, 0])), 1),
            "ms_cpu": round(1000 * float(np.median(t[:, 1])), 1),
            "evaluations": int(t[0, 2]), "threads": numba.get_num_threads()}))


if __name__ == "__main__":
    main()
