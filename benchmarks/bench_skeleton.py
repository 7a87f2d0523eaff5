"""Speed of the skeleton's forward kinematics and point fitting (hullcap.skeleton).

The rest configuration is the MakeHuman body's 20 named points. Poses are random and in-limit.
Prints one JSON line per measurement (median of ``--repeat`` runs after a warm-up), e.g.

    {"bench": "fk", "impl": "numba", "particles": 100, "us": ..., "us_per_particle": ...}
    {"bench": "fit_points", "mode": "robust", "ms": ..., "max_err_mm": ...}

``fk`` numba is the kernel the tracker calls; ``fk`` numpy its reference twin. ``fit_points``
modes: ``robust`` (from the rest pose, the hierarchical pass), ``quick`` (from a start within
about 0.1 rad, one polish: the tracker's articulated combination), ``scipy`` (the quick path
with scipy's trf as the solver, for comparison).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from hullcap.body import load_body
from hullcap.skeleton import Skeleton


def median_time(f, repeat: int) -> float:
    f()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--fits", type=int, default=30)
    args = ap.parse_args()
    sk = Skeleton.from_points(load_body().points())
    rng = np.random.default_rng(0)

    def random_chi(n):
        c = rng.uniform(np.maximum(sk.lower, -np.pi), np.minimum(sk.upper, np.pi), (n, sk.n_dofs))
        c[:, :3] = rng.normal(0, 1, (n, 3))
        return c

    for n in (1, 100, 1000):
        chi = random_chi(n)
        for impl, f in (("numba", sk.fk), ("numpy", sk.fk_reference)):
            t = median_time(lambda: f(chi), args.repeat)
            print(json.dumps({"bench": "fk", "impl": impl, "particles": n, "us": round(t * 1e6, 1),
                              "us_per_particle": round(t * 1e6 / n, 3)}))
    chi = random_chi(1)[0]
    t = median_time(lambda: sk.jacobian(chi), args.repeat)
    print(json.dumps({"bench": "jacobian", "us": round(t * 1e6, 1)}))

    truths = random_chi(args.fits)
    for mode in ("robust", "quick", "scipy"):
        times, errs = [], []
        for truth in truths:
            target = sk.points(truth)
            t = time.perf_counter()
            if mode == "robust":
                chi = sk.fit_points(target)
            else:
                start = sk.clip(truth + rng.normal(0, 0.1, sk.n_dofs))
                chi = sk.fit_points(target, chi0=start, robust=False,
                                    solver="scipy" if mode == "scipy" else "lm")
            times.append(time.perf_counter() - t)
            errs.append(np.linalg.norm(sk.points(chi) - target, axis=1).max())
        print(json.dumps({"bench": "fit_points", "mode": mode, "fits": len(truths),
                          "ms": round(float(np.median(times)) * 1e3, 2),
                          "ms_max": round(float(np.max(times)) * 1e3, 2),
                          "max_err_mm": float(np.max(errs)) * 1e3}))


if __name__ == "__main__":
    main()
