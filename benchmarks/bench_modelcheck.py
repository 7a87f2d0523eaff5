"""Wrong initial skeletons against the tracker's confidence (issue 24, part 3).

Renders five one-to-three-frame takes (CMU clips on ring8, ring4 and corners4, seeds 0-2),
makes ten wrong initial skeletons from their ground truth (scaled 1.3x about the pelvis, left
and right swapped, one joint moved 0.3 m in a seeded random direction) and tracks each take
from its truth and from each wrong skeleton with the file check (:mod:`hullcap.initcheck`)
switched off, so that what the tracker itself says is measured: one JSON line per run with the
per-frame confidence, the MPJPE against the ground truth and the frame-0 error or warnings.
Run it with ``PYTHONPATH`` on any checkout (main has no model check: its confidence alone).
``--cost`` instead times the model check inside a 20-frame tracked walk (CPU share).

    PYTHONPATH=src NUMBA_NUM_THREADS=1 python benchmarks/bench_modelcheck.py --out /tmp/mc
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_shares, cpu_ticks

MOTION = Path(__file__).resolve().parents[2] / "shared" / "data" / "motion" / "cmu"
TAKES = {"walk8": ("07_01", "ring8", 0, (1, 13)), "run4": ("09_11", "ring4", 1, (1, 13)),
         "dance8": ("55_01", "ring8", 2, (41, 53)), "jump4": ("13_26", "ring4", 0, (1, 13)),
         "walkc4": ("08_02", "corners4", 1, (1, 13))}
CASES = [("walk8", "scale", 1.3), ("run4", "scale", 1.3), ("dance8", "swap", None), ("jump4", "swap", None),
         ("walkc4", "move", ("left_knee", 0)), ("walk8", "move", ("right_wrist", 1)),
         ("run4", "move", ("left_elbow", 2)), ("dance8", "move", ("right_ankle", 3)),
         ("jump4", "move", ("neck", 4)), ("walkc4", "scale", 1.3)]


def doctored(P: np.ndarray, names: list[str], kind: str, arg) -> np.ndarray:
    if kind == "scale":
        return P[0] + arg * (P - P[0])
    if kind == "swap":
        sw = [n.replace("left_", "\0").replace("right_", "left_").replace("\0", "right_") for n in names]
        return P[[names.index(n) for n in sw]]
    name, seed = arg
    v = np.random.default_rng(seed).normal(size=3)
    Q = P.copy()
    Q[names.index(name)] += 0.3 * v / np.linalg.norm(v)
    return Q


def cases(out: Path) -> None:
    import hullcap.initcheck
    from hullcap.errors import HullcapError
    from hullcap.skeleton_spec import point_names
    from hullcap.synth import synthesize
    from hullcap.take import open_take
    from hullcap.track.run import track_take

    hullcap.initcheck.check_init_joints = lambda *a, **k: None  # the tracker's own say
    names = point_names()
    runs = [(f"truth {t}", t, None) for t in TAKES] + [(f"case{k} {t} {kd} {a}", t, (kd, a))
                                                        for k, (t, kd, a) in enumerate(CASES)]
    for label, t, doc in runs:
        clip, rig, seed, fr = TAKES[t]
        if not (out / t / "take.json").is_file():
            synthesize(MOTION / f"{clip}.bvh", out / t, frames=fr, fps=30, rig=rig, seed=seed, progress=False)
        tk = open_take(out / t)
        gn, gp = tk.groundtruth_joints()
        gp = gp[:, [gn.index(n) for n in names]]
        init = "truth" if doc is None else doctored(gp[0], names, *doc)
        row = {"bench": "modelcheck", "run": label}
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            try:
                res = track_take(tk, out / "runs" / label.split()[0] / t, init_joints=init, progress=False)
                row.update(confidence=[round(float(c), 3) for c in res.confidence],
                           mpjpe_mm=round(1000 * float(np.linalg.norm(res.joints - gp, axis=2).mean()), 1))
            except HullcapError as exc:  # the frame-0 error (or the template's own)
                row["error"] = str(exc)[:240]
        row["warnings"] = [str(x.message)[:160] for x in w if "silhouettes" in str(x.message)
                           or "skeleton" in str(x.message)]
        print(json.dumps(row), flush=True)


def cost(out: Path) -> None:
    import hullcap.track.modelcheck as mc
    from hullcap.synth import synthesize
    from hullcap.track.run import track_take

    take = out / "cost-walk"
    if not (take / "take.json").is_file():
        synthesize(MOTION / "07_01.bvh", take, frames=(1, 81), fps=30, rig="ring8", seed=0, progress=False)
    acc = {"wall": 0.0, "cpu": 0.0, "n": 0}
    orig = mc.RunChecks.check

    def timed(self, *a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return orig(self, *a, **k)
        finally:
            acc["wall"] += time.perf_counter() - t0
            acc["cpu"] += time.process_time() - c0
            acc["n"] += 1

    mc.RunChecks.check = timed
    ticks, c0 = cpu_ticks(), time.process_time()
    res = track_take(take, out / "cost-run", init_joints="truth", progress=False)
    cpu = time.process_time() - c0
    print(json.dumps({"bench": "modelcheck-cost", "frames": acc["n"], "check_ms_cpu": 1000 * acc["cpu"] / acc["n"],
                      "check_ms_wall": 1000 * acc["wall"] / acc["n"], "process_cpu_s": cpu,
                      "check_share_cpu": acc["cpu"] / cpu, "fps": res.fps,
                      "machine_cpu_shares": cpu_shares(ticks, cpu_ticks())}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--cost", action="store_true")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    (cost if a.cost else cases)(a.out)


if __name__ == "__main__":
    main()
