"""Speed of articulated tracking (hullcap.track.run) and where the time goes.

Renders (once, cached under ``--cache``) a synthetic ring8 take of the CMU walk 07_01, builds the
template from its first frame with the ground-truth joints, then tracks ``--frames`` frames at
M layers × N particles and prints one JSON line per method:

    {"bench": "track", "method": "apf-lm", "frames": 20, "M": 10, "N": 100, "fps": ...,
     "ms_per_frame": {"carve": ..., "label": ..., "sample": ..., "target": ..., "search": ...,
     "icp": ..., "total": ...}, "mpjpe_mm": ..., "floor_fps": 5.0, "meets_floor": ..., "threads": 2}

``ms_per_frame`` is the mean wall time of each stage over the tracked frames (the template frame
excluded); ``process_cpu_s`` the run's CPU seconds (template included) and ``machine_cpu_shares``
the machine's busy / idle / steal shares over it (``benchmarks/machine.py``: on a shared virtual
machine the host's steal lowers fps with no change in the code); ``target`` is :meth:`Likelihood.set_target` (the per-frame candidate grids of the
labelled hull), ``search`` the annealing, ``icp`` the refinement and the relabelling pass's extra
bookkeeping. Run: ``python benchmarks/bench_track.py [--frames 20] [--layers 10] [--particles 100]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numba

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_shares, cpu_ticks  # noqa: E402

FLOOR_FPS = 5.0


def main() -> None:
    from hullcap.metrics import evaluate_run
    from hullcap.synth import synthesize
    from hullcap.track.apf import APFConfig
    from hullcap.track.options import TrackOptions
    from hullcap.track.run import track_take
    from hullcap.track.tracker import STAGES

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--layers", type=int, default=10)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--methods", default="apf-lm,apf")
    ap.add_argument("--no-relabel", action="store_true", help="one labelling pass per frame")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "hullcap-bench-track"))
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    args = ap.parse_args()

    cache = Path(args.cache)
    take = cache / "walk_07_01"
    if not (take / "take.json").is_file():
        clip = Path(args.data) / "motion" / "cmu" / "07_01.bvh"
        synthesize(clip, take, frames=(1, 1 + 4 * (args.frames + 1)), fps=30.0, rig="ring8")
    opts = TrackOptions(relabel=not args.no_relabel)
    for method in args.methods.split(","):
        # a fresh run folder each time (a finished one would be resumed, computing nothing),
        # removed after: only the rendered take is worth caching
        tmp = tempfile.TemporaryDirectory(prefix=f"bench-track-{method}-", dir=cache)
        out = Path(tmp.name)
        cfg = APFConfig(n_layers=args.layers, n_particles=args.particles)
        t0, c0 = cpu_ticks(), time.process_time()
        res = track_take(take, out, frames=f"0:{args.frames + 1}", method=method, init_joints="truth",
                         config=cfg, seed=0, options=opts, progress=False)
        shares, cpu_s = cpu_shares(t0, cpu_ticks()), time.process_time() - c0
        sec = res.seconds[1:]  # the template frame is not tracked
        ms = {s: round(1000.0 * float(sec[:, k].mean()), 1) for k, s in enumerate(STAGES)}
        ms["total"] = round(1000.0 * float(sec.sum(axis=1).mean()), 1)
        m = evaluate_run(out, take)
        print(json.dumps({"bench": "track", "method": method, "frames": len(sec), "M": args.layers,
                          "N": args.particles, "relabel": opts.relabel, "fps": round(res.fps, 3),
                          "ms_per_frame": ms, "mpjpe_mm": round(m["mpjpe_mm"], 1),
                          "template_s": round(res.run["seconds"]["template_and_setup"], 2),
                          "floor_fps": FLOOR_FPS, "meets_floor": bool(res.fps >= FLOOR_FPS),
                          "threads": numba.get_num_threads(), "process_cpu_s": round(cpu_s, 2),
                          "machine_cpu_shares": shares}))
        tmp.cleanup()


if __name__ == "__main__":
    main()
