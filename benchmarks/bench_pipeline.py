"""The whole pipeline (``hullcap run``) per stage: ms a frame and frames/s, warm or cold.

Two takes: the demo take (:func:`hullcap.demo.make_demo_take`: the embedded 2-second walk, 8 ring
cameras) and the same clip seen by 4 cameras (``rig="ring4"``), both rendered once under
``--cache``. Each run is ``python -m hullcap run TAKE --out RUN --frames 0:N --seed 0`` in a
child process (a fresh run folder every time), so that a cold run starts from an empty numba
cache and nothing warm is carried between runs. One JSON line per run:

    {"bench": "pipeline", "take": "demo", "cameras": 8, "frames": 31, "mode": "warm",
     "wall_s": ..., "frames_per_s": ..., "ms_per_frame": {"carve": ..., "template": ...,
     "track": ..., "surface": ..., "metrics": ..., "exports": ..., "report": ...},
     "surface_parallelism": ..., "cpu_s": ..., "cores_used": ..., "machine_cpu_shares": {...}}

``ms_per_frame`` divides each stage's seconds (``run.json``: the tracker's ``seconds`` for carve
and template, ``pipeline_seconds`` for the rest; ``track`` is the tracking stage less those two)
by the run's frames; ``frames_per_s`` is frames over the child's wall time (imports included,
as a user waits for them; each stage's seconds include its one-off setup, so short runs read
high). ``cores_used`` is the child's CPU seconds over its wall time (2 on a quiet 2-core
machine when both are busy; less when neighbours take the cores); ``surface_parallelism`` the
surface stage's summed per-frame wall seconds over its wall time: how many frames were in
flight at once (its two frame threads), whether or not the cores were free to run them.
``machine_cpu_shares``: the machine's busy / idle / steal shares over the run
(``benchmarks/machine.py``).

``--cold``: the first run of each take uses a fresh ``NUMBA_CACHE_DIR`` (every kernel compiles on
first use), then a warm run with the cache it filled; the ``"mode": "cold"`` line adds
``compile_s``: per stage, cold seconds minus warm seconds (what compiling cost there).

Run: ``python benchmarks/bench_pipeline.py [--frames 31] [--takes demo,ring4] [--repeat 1] [--cold]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_shares, cpu_ticks  # noqa: E402

STAGES = ("carve", "template", "track", "surface", "metrics", "exports", "report")


def _take(cache: Path, name: str) -> Path:
    """The demo take (``demo``: 8 cameras) or the demo clip in the 4-camera ring (``ring4``)."""
    from hullcap.demo import make_demo_take

    rig = {"demo": "ring8", "ring4": "ring4"}[name]
    return make_demo_take(cache / name, rig=rig, seed=0, progress=False)


def _stage_seconds(run: Path) -> dict:
    """Seconds per stage of a finished run folder (see the module docstring)."""
    rec = json.loads((run / "run.json").read_text())
    tr, pipe = rec.get("seconds", {}), rec.get("pipeline_seconds", {})
    carve, template = float(tr.get("carve", 0.0)), float(tr.get("template_and_setup", 0.0))
    out = {"carve": carve, "template": template, "track": float(pipe.get("track", 0.0)) - carve - template}
    for s in ("surface", "metrics", "exports", "report"):
        out[s] = float(pipe.get(s, 0.0))
    return out


def _surface_parallelism(run: Path) -> float | None:
    path = run / "surface_metrics.json"
    if not path.is_file():
        return None
    sec = json.loads(path.read_text()).get("surface_seconds", {})
    summed = sum(float(sec.get(k, 0.0)) for k in ("skin", "render+match+solve", "refine", "metrics"))
    return round(summed / sec["wall"], 2) if sec.get("wall") else None


def _run_once(take: Path, work: Path, frames: int, env: dict) -> dict:
    """One ``hullcap run`` in a child process: stage seconds, wall and CPU seconds, machine shares."""
    run = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    cmd = [sys.executable, "-m", "hullcap", "run", str(take), "--out", str(run / "out"), "--frames",
           f"0:{frames}", "--seed", "0", "--no-progress"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    ticks, t0 = cpu_ticks(), time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    shares = cpu_shares(ticks, cpu_ticks())
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"bench_pipeline: {' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"run": run / "out", "stages": _stage_seconds(run / "out"), "wall": wall, "cpu": cpu, "shares": shares}


def _line(name: str, cameras: int, frames: int, mode: str, r: dict, warm: dict | None = None) -> dict:
    """The JSON line of one run (``warm``: the warm run of the same take, for ``compile_s``)."""
    row = {"bench": "pipeline", "take": name, "cameras": cameras, "frames": frames, "mode": mode,
           "wall_s": round(r["wall"], 2), "frames_per_s": round(frames / r["wall"], 3),
           "ms_per_frame": {s: round(1000.0 * r["stages"][s] / frames, 1) for s in STAGES},
           "stage_s": {s: round(r["stages"][s], 2) for s in STAGES},
           "surface_parallelism": _surface_parallelism(r["run"]), "cpu_s": round(r["cpu"], 1),
           "cores_used": round(r["cpu"] / r["wall"], 2), "machine_cpu_shares": r["shares"],
           "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "default")}
    if warm is not None:
        row["compile_s"] = {s: round(r["stages"][s] - warm["stages"][s], 1) for s in STAGES}
        row["compile_s"]["whole"] = round(r["wall"] - warm["wall"], 1)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per run, the template frame included")
    ap.add_argument("--takes", default="demo,ring4", help="comma-separated: demo (8 cameras), ring4 (4 cameras)")
    ap.add_argument("--repeat", type=int, default=1, help="warm runs per take")
    ap.add_argument("--cold", action="store_true", help="first a run with a fresh NUMBA_CACHE_DIR")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "hullcap-bench-pipeline"))
    args = ap.parse_args()
    if args.frames < 2:
        raise SystemExit("bench_pipeline: --frames must be at least 2 (the template frame and one tracked)")

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-pipeline-", dir=cache) as tmp:
        work = Path(tmp)
        for name in args.takes.split(","):
            take = _take(cache, name)
            cameras = len(json.loads((take / "cameras.json").read_text())["cameras"])
            frames = min(args.frames, len(json.loads((take / "take.json").read_text())["frames"]))
            env = dict(os.environ)
            if args.cold:
                env["NUMBA_CACHE_DIR"] = str(work / f"numba-cache-{name}")
                cold = _run_once(take, work, frames, env)
            for k in range(args.repeat):
                warm = _run_once(take, work, frames, env)
                print(json.dumps(_line(name, cameras, frames, "warm", warm)), flush=True)
            if args.cold:
                print(json.dumps(_line(name, cameras, frames, "cold", cold, warm)), flush=True)


if __name__ == "__main__":
    main()
