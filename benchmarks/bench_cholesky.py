"""Eq. 11's factorization: the supernodal Cholesky against SuperLU's LU, alternated.

    python benchmarks/bench_cholesky.py [--template RUN/template] [--reps 9] [--constraints 3000]

The matrix is a :class:`hullcap.surface.SilhouetteDeformer`'s ``LᵀL + diag`` on a template: a
run's ``template/`` folder (``--template``), or by default the MakeHuman body voxelized at 6 mm
and remeshed to 15 000 vertices (a run's template is built the same way, from the hull). The
diagonal is ``ε`` plus ``α`` times 1–4 on ``--constraints`` random vertices (rim constraints).
Both solvers share the deformer's ordering; each repetition factorizes and solves (3 right-hand
sides) with both, in alternating order, after one warm call each.

Prints one JSON line: per solver the median factorization and solve ms, the solutions' largest
difference and residuals (relative to the largest entry), the factor's size, the symbolic
analysis' seconds and the load average. Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp


def _template(path: str | None):
    if path:
        from hullcap.template import Template

        t = Template.load(Path(path))
        return t.vertices, t.faces, str(path)
    from hullcap.body import load_body
    from hullcap.mesh.surface import mesh_from_occupancy, voxelize_mesh

    b = load_body()
    occ, origin = voxelize_mesh(np.asarray(b.vertices, float), np.asarray(b.faces, np.int64), 0.006)
    v, f = mesh_from_occupancy(occ, origin, 0.006, target_vertices=15000)
    return v, f, "makehuman body, 6 mm, 15 k vertices"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--template", default=None, help="a run's template folder (default: the MakeHuman body)")
    ap.add_argument("--reps", type=int, default=9)
    ap.add_argument("--constraints", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from hullcap.surface import SilhouetteDeformer
    from hullcap.surface.cholesky import SupernodalCholesky

    v, f, name = _template(args.template)
    solvers = {"superlu": SilhouetteDeformer(v, f, solver="superlu"), "cholesky": SilhouetteDeformer(v, f)}
    d = solvers["cholesky"]
    A0 = sp.csc_matrix(d.LtL)
    t0 = time.perf_counter()
    sym = SupernodalCholesky(A0, d.perm)
    t_sym = time.perf_counter() - t0
    rng = np.random.default_rng(args.seed)
    diag = np.full(d.n, d.eps)
    diag[rng.choice(d.n, args.constraints)] += d.alpha * rng.integers(1, 5, args.constraints)
    rhs = rng.random((d.n, 3))
    A = (d.LtL + sp.diags(diag)).tocsr()
    times = {k: {"factor": [], "solve": []} for k in solvers}
    x = {}
    for k, s in solvers.items():  # warm: compile or load the kernels outside the timing
        x[k] = s.solve(s.factorize(diag), rhs)
    for rep in range(args.reps):
        for k in (list(solvers) if rep % 2 == 0 else list(solvers)[::-1]):
            s = solvers[k]
            t0 = time.perf_counter()
            F = s.factorize(diag)
            t1 = time.perf_counter()
            x[k] = s.solve(F, rhs)
            times[k]["factor"].append(t1 - t0)
            times[k]["solve"].append(time.perf_counter() - t1)
    scale = np.abs(x["superlu"]).max()
    out = {"template": name, "n": d.n, "nnz_A": int(A.nnz), "reps": args.reps}
    for k, t in times.items():
        out[k] = {"factor_ms": round(1e3 * float(np.median(t["factor"])), 2),
                  "solve_ms": round(1e3 * float(np.median(t["solve"])), 2),
                  "residual": float(np.abs(A @ x[k] - rhs).max() / np.abs(rhs).max())}
    out["solution_difference"] = float(np.abs(x["cholesky"] - x["superlu"]).max() / scale)
    out["factor_nnz"] = sym.nnz_factor
    out["factor_stored"] = int(sym.lxptr[-1])
    out["supernodes"] = sym.n_supernodes
    out["symbolic_s"] = round(t_sym, 3)
    out["loadavg"] = [round(a, 2) for a in os.getloadavg()]
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
