"""Throughput of ``hullcap batch`` (hullcap.batch.run_batch) with 1 and 2 local workers.

Renders (once, cached under ``--cache``) ``--takes`` synthetic ring8 takes of ``--frames``
frames each from the embedded demo walk (different noise seeds and start frames), then for each
worker count in ``--workers`` starts a local cluster, warms every worker up (imports, numba's
cached kernels: one 2-frame take carved and tracked per worker, not timed) and times one batch
of all takes into a fresh ROOT. Prints one JSON line per worker count:

    {"bench": "batch", "workers": 2, "takes": 4, "frames_per_take": 12, "frames": 48,
     "wall_s": ..., "fps": ..., "numba_threads": 1,
     "per_frame_s": {"carve": ..., "track": ..., "surface": ...}, "template_s": ...,
     "take_s": {"carve": ..., "track": ..., "surface": ..., "metrics": ...}}

and a last line {"bench": "batch-speedup", "fps": {workers: fps}, "speedup": fps(max)/fps(min)}.

``per_frame_s`` is measured inside the tasks (worker seconds): ``carve`` the carve tasks' time
per carved frame, ``track`` run_take's tracking time less the template, per tracked frame (the
template frame excluded), ``surface`` the surface stage per frame; ``template_s`` the template
build per take; ``take_s`` the mean seconds per take and stage (batch.json). ``fps`` is frames of
all takes / batch wall time (cluster start excluded).

Run: ``python benchmarks/bench_batch.py [--takes 4] [--frames 12] [--workers 1,2] [--reduced]``
(``--reduced``: 30 particles × 3 layers, no relabel pass, 1 ICP round; default: the default
search). ``--no-surface`` leaves the surface stage out; ``--numba-threads 2`` gives each worker a
2-thread numba pool (default 1).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path


def _warm_up(client, cache: Path, cfg: dict, n_workers: int) -> None:
    """One tiny take per worker through carve + run, so the timed batch pays no first-call costs."""
    from hullcap.batch import run_batch
    from hullcap.demo import demo_clip_path
    from hullcap.synth import synthesize

    takes = []
    for i in range(n_workers):
        t = cache / f"warm{i}"
        if not (t / "take.json").is_file():
            synthesize(demo_clip_path(), t, frames=(0, 2), fps=30, rig="ring8", seed=100 + i)
        takes.append(t)
    root = Path(tempfile.mkdtemp(prefix="warm-", dir=cache))
    run_batch(takes, root, scheduler=client, config=cfg, init_joints="truth", chunk=1, progress=False)
    shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    from distributed import Client

    from hullcap.batch import _cores, local_cluster, run_batch
    from hullcap.config import default_config
    from hullcap.demo import demo_clip_path
    from hullcap.synth import synthesize

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--takes", type=int, default=4)
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--chunk", type=int, default=4)
    ap.add_argument("--reduced", action="store_true", help="a small search (see the docstring)")
    ap.add_argument("--no-surface", action="store_true")
    ap.add_argument("--numba-threads", type=int, help="numba threads per worker (default 1)")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "hullcap-bench-batch"))
    args = ap.parse_args()

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    takes = []
    for i in range(args.takes):
        t = cache / f"take{i}_{args.frames}"
        if not (t / "take.json").is_file():
            start = 3 * i  # different poses per take
            synthesize(demo_clip_path(), t, frames=(start, start + args.frames), fps=30, rig="ring8", seed=i)
        takes.append(t)
    cfg = default_config()
    cfg["run"].update(report=False, exports=False, surface=not args.no_surface)
    if args.reduced:
        cfg["search"].update(n_particles=30, n_layers=3)
        cfg["tracking"].update(relabel=False, icp_rounds=1)

    fps = {}
    for n in [int(w) for w in args.workers.split(",")]:
        cluster = local_cluster(n, threads=args.numba_threads)
        client = Client(cluster)
        try:
            client.wait_for_workers(n, timeout=120)
            _warm_up(client, cache, cfg, n)
            root = Path(tempfile.mkdtemp(prefix=f"run-{n}w-", dir=cache))
            rec = run_batch(takes, root, scheduler=client, config=cfg, init_joints="truth", chunk=args.chunk,
                            numba_threads=args.numba_threads, progress=False)
        finally:
            client.close()
            cluster.close()
        ok = [t for t in rec["takes"] if t["status"] == "ok"]
        if len(ok) != len(takes):
            raise SystemExit(f"bench_batch: takes failed: {[t.get('error') for t in rec['takes'] if t not in ok]}")
        per = {}
        for stage in ("carve", "track", "surface"):
            vals = [t["seconds_per_frame"][stage] for t in ok if stage in t["seconds_per_frame"]]
            if vals:
                per[stage] = round(sum(vals) / len(vals), 4)
        stages = sorted({k for t in ok for k in t["seconds"]})
        take_s = {k: round(sum(t["seconds"].get(k, 0.0) for t in ok) / len(ok), 3) for k in stages}
        fps[n] = rec["fps"]
        print(json.dumps({"bench": "batch", "workers": n, "takes": len(takes), "frames_per_take": args.frames,
                          "frames": rec["frames"], "wall_s": rec["wall_seconds"], "fps": rec["fps"],
                          "numba_threads": args.numba_threads or 1, "cores": _cores(), "reduced": args.reduced,
                          "surface": not args.no_surface, "per_frame_s": per,
                          "template_s": round(sum(t["seconds_per_frame"].get("template", 0.0) for t in ok) / len(ok), 3),
                          "take_s": take_s, "mpjpe_mm": [round(t["metrics"].get("mpjpe_mm", float("nan")), 1) for t in ok]}),
              flush=True)
        shutil.rmtree(root, ignore_errors=True)
    lo, hi = min(fps), max(fps)
    print(json.dumps({"bench": "batch-speedup", "fps": fps, "speedup": round(fps[hi] / fps[lo], 3) if fps[lo] else None}))


if __name__ == "__main__":
    main()
