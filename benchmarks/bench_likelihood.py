"""Benchmark of the tracker's likelihood (hullcap.track.likelihood): accuracy against the exact
reference and speed, on the capsule body of tests/test_likelihood.py (69 k voxels at 1 cm, 2 %
octree samples: ~1,380 template and ~1,380 target points), posed by a known articulated motion.

Prints JSON lines:

- ``{"kind": "accuracy", "spacing": …}``: per grid spacing, the mean absolute error of D (mm)
  against :func:`distances_reference` at the true pose and for particle sets around it (joint
  angles perturbed by 1°, 3°, 10°, 30° rms), Spearman's rank correlation of D, grid memory and
  target build time. The default spacing is chosen from this table.
- ``{"kind": "speed", …}``: likelihood evaluations per second (one evaluation = one particle
  against one frame), batches of 100 particles after warm-up, 1 and 2 numba threads, best of
  several repeats (wall clock; the CPU-time rate is printed too because the machine is shared, and
  the machine's busy / idle / steal shares over the repeats, ``benchmarks/machine.py``),
  near and far particles, and the reference for comparison.
- ``{"kind": "build", …}``: time to build one frame's target grids (``set_target``), 1 and 2 threads.
- ``{"kind": "dense", …}``: the dense-set option (full voxel sets for the nearest-point searches).
- ``{"kind": "records", …}``: the tracker's configuration (dense voxel sets, grids at their own
  1 cm) with lattice (16-byte) and fine (32-byte) records, interleaved: evaluations per second of
  the 10° particles (median, wall clock), target build time and grid memory.

Run: ``python benchmarks/bench_likelihood.py [--quick]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np
from scipy.stats import spearmanr

from hullcap.track.likelihood import DEFAULT_MARGIN, DEFAULT_SPACING, Likelihood, distances_reference

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from machine import cpu_shares, cpu_ticks  # noqa: E402


def _fixture():
    """The capsule body helpers of tests/test_likelihood.py (one definition for tests and benchmark)."""
    spec = importlib.util.spec_from_file_location("_lik_fixture", HERE.parent / "tests" / "test_likelihood.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def emit(**kw) -> None:
    print(json.dumps(kw), flush=True)


def best_time(fn, repeats: int, inner: int) -> tuple[float, float]:
    """Best (wall, cpu) seconds per call over ``repeats`` rounds of ``inner`` calls."""
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(inner):
            fn()
        wall = min(wall, (time.perf_counter() - t0) / inner)
        cpu = min(cpu, (time.process_time() - c0) / inner)
    return wall, cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer spacings and repeats")
    args = ap.parse_args(argv)
    fx = _fixture()
    rng = np.random.default_rng(0)
    case = fx.body_case(0)
    tpl, tgt = case["tpl"], case["tgt"]
    emit(kind="setup", template_points=len(tpl[1]), target_points=len(tgt[1]),
         template_voxels=len(case["tpl_dense"][1]), cpus=os.cpu_count(), numba_threads=numba.config.NUMBA_NUM_THREADS,
         load_avg=os.getloadavg())

    sets = {"truth": case["T"]}
    for deg, m in [(1, 0.003), (3, 0.01), (10, 0.03), (30, 0.10)]:
        sets[f"{deg}deg"] = fx.particles(case, 100, deg, m, rng)
    refs = {k: distances_reference(T, *tpl, *tgt)[0] for k, T in sets.items()}

    # ---- accuracy against the exact reference, per grid spacing
    spacings = [0.015, 0.02, 0.03] if args.quick else [0.01, 0.015, 0.02, 0.025, 0.03]
    for sp in spacings:
        L = Likelihood(*tpl, spacing=sp)
        L.set_target(*tgt)
        numba.set_num_threads(1)
        build, _ = best_time(lambda L=L: L.set_target(*tgt), 2, 1)
        T3 = sets["3deg"]
        L(T3)
        _, cpu = best_time(lambda L=L, T3=T3: L(T3), 3, 5)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        row = dict(kind="accuracy", spacing=sp, margin=DEFAULT_MARGIN, grid_mb=round(L.grid_bytes / 1e6, 2),
                   target_build_ms_1thread=round(build * 1e3, 2), cpu_us_per_eval_1thread=round(cpu / len(T3) * 1e6, 2))
        for k, T in sets.items():
            D, _ = L(T)
            row[f"mae_mm_{k}"] = round(float(np.abs(D - refs[k]).mean() * 1e3), 4)
            row[f"max_mm_{k}"] = round(float(np.abs(D - refs[k]).max() * 1e3), 4)
            if len(D) > 1:
                row[f"spearman_{k}"] = round(float(spearmanr(D, refs[k])[0]), 5)
        row["mean_D_mm"] = {k: round(float(v.mean() * 1e3), 2) for k, v in refs.items()}
        emit(**row)

    # ---- speed of the default configuration
    L = Likelihood(*tpl)
    L.set_target(*tgt)
    repeats, inner = (3, 5) if args.quick else (7, 10)
    for name in ("3deg", "30deg"):
        T = np.ascontiguousarray(sets[name])
        L(T)  # warm-up (compiled and cached on first use)
        for threads in (1, 2):
            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            t0 = cpu_ticks()
            wall, cpu = best_time(lambda T=T: L(T), repeats, inner)
            emit(kind="speed", impl="fast", particles=name, batch=len(T), threads=threads, spacing=DEFAULT_SPACING,
                 evals_per_s=round(len(T) / wall), us_per_eval=round(wall / len(T) * 1e6, 2),
                 cpu_us_per_eval=round(cpu / len(T) * 1e6, 2), load_avg=os.getloadavg()[0],
                 machine_cpu_shares=cpu_shares(t0, cpu_ticks()))
    numba.set_num_threads(1)
    T = sets["3deg"]
    wall, _ = best_time(lambda: distances_reference(T, *tpl, *tgt), 2, 1)
    emit(kind="speed", impl="reference (k-d trees)", particles="3deg", batch=len(T), threads=1,
         evals_per_s=round(len(T) / wall), us_per_eval=round(wall / len(T) * 1e6, 1))

    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        wall, cpu = best_time(lambda: L.set_target(*tgt), repeats, 1)
        emit(kind="build", what="target grids per frame", threads=threads, ms=round(wall * 1e3, 2),
             cpu_ms=round(cpu * 1e3, 2), nodes=L._ga.n_nodes, load_avg=os.getloadavg()[0])
    t0 = time.perf_counter()
    Likelihood(*tpl)
    emit(kind="build", what="template grids per take", threads=2, ms=round((time.perf_counter() - t0) * 1e3, 2))

    # ---- the dense-set option
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for sp in ([None] if args.quick else [None, 0.02]):  # None: the voxels' own spacing (1 cm)
        t0 = time.perf_counter()
        Ld = Likelihood(*tpl, tpl_dense=case["tpl_dense"], dense_spacing=sp)
        t_tpl = time.perf_counter() - t0
        t0 = time.perf_counter()
        Ld.set_target(*tgt, tgt_dense=case["tgt_dense"])
        t_tgt = time.perf_counter() - t0
        T = np.concatenate([case["T"], sets["3deg"]])
        D, _ = Ld(T)
        Dr, _ = Ld.reference(T)
        numba.set_num_threads(1)
        _, cpu = best_time(lambda Ld=Ld, T=T: Ld(T), 3, 3)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        emit(kind="dense", spacing=Ld.template_grids[0].spacing, margin=Ld.dense_margin, D_truth_mm=round(float(D[0] * 1e3), 3),
             D_truth_ref_mm=round(float(Dr[0] * 1e3), 3),
             D_truth_samples_only_mm=round(float(refs["truth"][0] * 1e3), 3),
             mae_mm=round(float(np.abs(D - Dr).mean() * 1e3), 4), spearman=round(float(spearmanr(D, Dr)[0]), 5),
             template_build_ms=round(t_tpl * 1e3, 1), target_build_ms=round(t_tgt * 1e3, 1),
             cpu_us_per_eval_1thread=round(cpu / len(T) * 1e6, 2), grid_mb=round(Ld.grid_bytes / 1e6, 1))
    # ---- the record formats of the tracker's grids (dense voxel sets at their own 1 cm: every
    # grid on its node lattice), interleaved so that both see the same machine
    Lr = {f: Likelihood(*tpl, tpl_dense=case["tpl_dense"], lattice_records=f) for f in (True, False)}
    T = sets["10deg"]
    evals, builds = {True: [], False: []}, {True: [], False: []}
    for r in range(3 if args.quick else 8):
        for f in ((True, False) if r % 2 else (False, True)):
            t0 = time.perf_counter()
            Lr[f].set_target(*tgt, tgt_dense=case["tgt_dense"])
            builds[f].append(time.perf_counter() - t0)
            evals[f].append(best_time(lambda L=Lr[f]: L(T), 1, 5)[0] / len(T))
    dD = float(np.abs(Lr[True](T)[0] - Lr[False](T)[0]).max())
    for f in (True, False):
        emit(kind="records", format="lattice" if f else "fine", bytes_per_node=16 if f else 32,
             threads=numba.get_num_threads(), evals_per_s=round(1.0 / float(np.median(evals[f]))),
             target_build_ms=round(float(np.median(builds[f])) * 1e3, 2), grid_mb=round(Lr[f].grid_bytes / 1e6, 1),
             max_abs_dD_mm=round(dD * 1e3, 7))
    emit(kind="done", threading_layer=numba.threading_layer(), load_avg=os.getloadavg())
    return 0


if __name__ == "__main__":
    sys.exit(main())
