"""First-run compile cost: every numba kernel the demo compiles, with a fresh cache.

    NUMBA_NUM_THREADS=2 python benchmarks/bench_compile.py [--frames 3] [--cache DIR] [--out DIR]

Renders a short take of the embedded demo clip (``hullcap synth``'s path, so the render kernels
count) and runs :func:`hullcap.pipeline.run_take` on it with ``NUMBA_CACHE_DIR`` pointed at an
empty folder (``--cache``, default a fresh temporary one; pass a filled one to measure the warm
path). Compile cost does not depend on the frame count, so a few frames stand for the demo.

Prints JSON lines: one ``{"kernel", "signatures", "compiles", "compile_s", "compile_cpu_s"}`` per
dispatcher that compiled (``compile_s``: wall seconds inside numba's compile event, its callees'
own compiles excluded; ``signatures``: the specialisations it holds at the end), one
``{"stage", "seconds"}`` per stage (synth, import, then run.json's pipeline stages), and a
summary line with the totals, the process's user+sys CPU seconds and the machine's load
(``machine.py``'s CPU shares). Nothing here asserts a time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    r, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime + c.ru_utime + c.ru_stime  # the warmup process once waited for


class _CompileTimer:
    """A ``numba:compile`` listener: per dispatcher, wall and CPU seconds exclusive of nested
    compiles (a kernel's typing compiles the plain njit helpers it calls, each its own event).
    Registered through :func:`_listener` (numba is imported only once its cache folder is set)."""

    def __init__(self):
        self.stack = []  # [key, t_start, cpu_start, child_wall, child_cpu]
        self.rows = {}
        self.top = []  # dispatchers called from Python, in first-compile order

    def on_start(self, event):
        d = event.data["dispatcher"]
        key = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
        if not self.stack and d not in self.top:
            self.top.append(d)
        self.stack.append([key, time.perf_counter(), _cpu(), 0.0, 0.0])

    def on_end(self, event):
        key, t0, c0, cw, cc = self.stack.pop()
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        row = self.rows.setdefault(key, {"compiles": 0, "compile_s": 0.0, "compile_cpu_s": 0.0})
        row["compiles"] += 1
        row["compile_s"] += wall - cw
        row["compile_cpu_s"] += cpu - cc
        if self.stack:
            self.stack[-1][3] += wall
            self.stack[-1][4] += cpu



def _listener():
    import numba.core.event as ev

    class Listener(_CompileTimer, ev.Listener):
        pass

    return Listener()


def _dispatchers():
    """Every numba dispatcher bound at module level in an imported hullcap module."""
    from numba.core.registry import CPUDispatcher

    seen = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("hullcap") or mod is None:
            continue
        for obj in vars(mod).values():
            if isinstance(obj, CPUDispatcher):
                f = obj.py_func
                seen[f"{f.__module__}.{f.__qualname__}"] = obj
    return seen


def write_manifest(path: Path, dispatchers) -> None:
    """``hullcap/data/kernels.txt`` (:mod:`hullcap.warmup`) from the kernels a cold run called."""
    from hullcap.warmup import format_type

    lines = ["# The numba kernels the demo calls, one signature each, in first-use order:",
             "# hullcap.warmup compiles them ahead. Written by benchmarks/bench_compile.py --manifest",
             "# (HULLCAP_WARMUP=0, fresh cache); tests/test_warmup.py checks it against a run."]
    for d in dispatchers:
        f = d.py_func
        if not f.__module__.startswith("hullcap."):
            continue
        for sig in d.signatures:
            lines.append(" ".join([f.__module__, f.__qualname__, *(format_type(t) for t in sig)]))
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--cache", default=None, help="NUMBA_CACHE_DIR (default: a fresh empty folder)")
    ap.add_argument("--out", default=None, help="scratch folder for the take and run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-warmup", action="store_true", help="HULLCAP_WARMUP=0: compile in the run only")
    ap.add_argument("--warmup", action="store_true", help="HULLCAP_WARMUP=1: the background compile "
                    "whatever the load (by default only with a free core, as hullcap demo)")
    ap.add_argument("--manifest", default=None, help="write hullcap.warmup's kernel list here (implies --no-warmup)")
    args = ap.parse_args(argv)
    if args.no_warmup or args.manifest:
        os.environ["HULLCAP_WARMUP"] = "0"
    elif args.warmup:
        os.environ["HULLCAP_WARMUP"] = "1"
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-compile-"))
    cache = args.cache or tempfile.mkdtemp(prefix="numba-cache-", dir=out)
    os.environ["NUMBA_CACHE_DIR"] = str(cache)  # read when numba is first imported, below
    sys.path.insert(0, str(Path(__file__).resolve().parent))

    from machine import cpu_shares, cpu_ticks

    ticks = cpu_ticks()
    t_all, c_all = time.perf_counter(), _cpu()
    import numba.core.event as ev

    timer = _listener()
    ev.register("numba:compile", timer)
    stages = {}
    t0 = time.perf_counter()
    from hullcap.demo import demo_clip_path
    from hullcap.pipeline import run_take
    from hullcap.synth import synthesize

    try:  # as hullcap demo does (a tree without hullcap.warmup: none)
        from hullcap import warmup
    except ImportError:
        warmup = None
    stages["import"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    compiling = warmup.start() if warmup else None
    take = out / "take"
    synthesize(demo_clip_path(), take, frames=(0, args.frames), fps=30.0, rig="ring8", seed=args.seed,
               progress=False)
    stages["synth"] = time.perf_counter() - t0
    run_take(take, out / "run", seed=args.seed, progress=False)
    if warmup:
        warmup.stop(compiling)
    rec = json.loads((out / "run" / "run.json").read_text())
    stages.update(rec.get("pipeline_seconds", {}))
    wall, cpu = time.perf_counter() - t_all, _cpu() - c_all
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    ev.unregister("numba:compile", timer)

    disp = _dispatchers()
    if args.manifest:
        write_manifest(Path(args.manifest), timer.top)
    for key in sorted(set(timer.rows) | {k for k, d in disp.items() if d.signatures}):
        row = timer.rows.get(key, {"compiles": 0, "compile_s": 0.0, "compile_cpu_s": 0.0})
        nsig = len(disp[key].signatures) if key in disp else None
        print(json.dumps({"kernel": key, "signatures": nsig, "compiles": row["compiles"],
                          "compile_s": round(row["compile_s"], 3),
                          "compile_cpu_s": round(row["compile_cpu_s"], 3)}))
    for k, v in stages.items():
        print(json.dumps({"stage": k, "seconds": round(v, 3)}))
    summary = {"summary": True, "frames": args.frames, "cache": str(cache),
               "warmup": compiling is not None,
               "kernels_compiled": len(timer.rows),
               "compiles": sum(r["compiles"] for r in timer.rows.values()),
               "compile_s": round(sum(r["compile_s"] for r in timer.rows.values()), 2),
               "compile_cpu_s": round(sum(r["compile_cpu_s"] for r in timer.rows.values()), 2),
               "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
               "cpu_warmup_s": round(child.ru_utime + child.ru_stime, 2), "load1": os.getloadavg()[0],
               "machine": cpu_shares(ticks, cpu_ticks())}
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
