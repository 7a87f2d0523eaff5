"""Many takes on a dask cluster: ``hullcap batch TAKES… --out ROOT [--scheduler ADDRESS]``.

:func:`run_batch` is the whole command as one importable function. Per take it submits

- **carve** tasks, one per chunk of ``chunk`` frames (:func:`hullcap.carve.carve_frame`), each
  writing ``ROOT/<take>/hulls/<frame:06d>.npz``: the per-frame work of a long take is spread over
  every worker;
- one **run** task that depends on the take's carve tasks and calls
  :func:`hullcap.pipeline.run_take` with ``hulls=ROOT/<take>/hulls`` into the run folder
  ``ROOT/<take>/`` (tracking is sequential within a take; takes run in parallel).

Fault behaviour: every task resumes from its files (a hull file per frame, the tracker's
``checkpoint.npz``, one file per surface frame, all written atomically), so a task that is run
again after its worker died (dask reschedules it; ``retries`` covers exceptions) finishes the
work without redoing what was written and gives the same numbers: every random step of tracking
is seeded per frame. An input error (:class:`HullcapError`) is *not* retried: the take is
recorded as failed with its message and the other takes go on.

The cluster: by default a :class:`distributed.LocalCluster` of ``workers`` processes (default:
one per core) with one thread each, and numba's and the BLAS/OpenMP pools set to one thread
through the workers' environment (``NUMBA_NUM_THREADS`` etc., read when the worker process
starts), so the workers do not oversubscribe the cores; ``scheduler="tcp://host:port"``
connects to a running scheduler instead (every worker must see the takes and ``ROOT`` at the
same paths). Each task also sets numba's thread count itself (``numba.set_num_threads``:
``numba_threads``, or the cores of its host // the dask threads on that host, capped by the
worker's ``NUMBA_NUM_THREADS``), which is what sizes it on workers started elsewhere.

``ROOT/batch.json`` records, per take, status, frames, seconds per stage and the error message of
a failed take, and overall frames per second and workers. See docs/batch.md.
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

from . import rules
from .carve import DEFAULT_TOLERANCE_PX
from .errors import HullcapError
from .rules import NONNEG_INT, POSITIVE_FLOAT, POSITIVE_INT, Invalid

__all__ = ["BATCH_FORMAT", "local_cluster", "print_summary", "run_batch"]

BATCH_FORMAT = "hullcap-batch"
#: the layout of ``ROOT/<take>/``: the run folder itself (docs/outputs.md) plus the hulls
HULLS = "hulls"
#: stages whose seconds a take's record lists (those of run_take's run.json plus carving)
STAGE_NAMES = ("carve", "track", "surface", "metrics", "exports", "report")

# Worker environment: one pool thread per core share. numba reads NUMBA_NUM_THREADS at import,
# the BLAS/OpenMP libraries theirs at load, so they must be set before the worker process starts.
_THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def local_cluster(workers: int | None = None, *, threads: int | None = None, allowed_failures: int = 3,
                  silence_logs: int | None = None):
    """A :class:`distributed.LocalCluster` of ``workers`` (default: cores) single-threaded worker
    processes whose numba/OpenMP/BLAS pools have ``threads`` threads (default 1: more cores are
    better used by more workers, docs/batch.md and docs/design-notes/outputs.md). ``allowed_failures``: worker deaths a task
    may see before the scheduler gives up on it (the scheduler is in this process, so the
    setting applies)."""
    import logging

    import dask
    from distributed import LocalCluster

    n = _count("--workers", workers, POSITIVE_INT) or _cores()
    nt = _count("--numba-threads", threads, POSITIVE_INT) or 1
    env = {v: str(nt) for v in _THREAD_VARS}
    env.setdefault("NUMBA_CACHE_DIR", os.environ.get("NUMBA_CACHE_DIR", ""))
    env = {k: v for k, v in env.items() if v}
    # env (the nanny's arguments) is applied in the worker process before anything imports numba;
    # it also covers the workers a nanny restarts after a death
    with dask.config.set({"distributed.scheduler.allowed-failures": int(allowed_failures)}):
        # ":0": a free port, as several clusters may run on one machine (two batches, test workers)
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                            env=env, silence_logs=logging.ERROR if silence_logs is None else silence_logs)


def _count(option: str, value, rule, optional: bool = True):
    """``value`` of a batch setting checked by ``rule`` (None passes when ``optional``): 0 workers
    is an error, not "the default"."""
    if value is None and optional:
        return None
    try:
        return rule.coerce(value)
    except Invalid:
        raise HullcapError(f"batch: {option} = {rules.show(value)}: expected {rule.expected(option.lstrip('-'))}") from None


# =========================================================================== worker side

def _set_threads(threads_per_host: dict | None, fixed: int | None) -> int:
    """Size numba's pool for this task (thread-local in numba): ``fixed``, or the host's cores
    shared among the dask threads on that host (``threads_per_host`` {host: threads})."""
    import numba

    n = fixed
    if not n:
        total = 1
        try:
            from distributed import get_worker

            w = get_worker()
            host = w.address.rsplit(":", 1)[0]
            total = int((threads_per_host or {}).get(host) or w.state.nthreads)
        except (ValueError, AttributeError):  # not on a worker (called directly)
            pass
        n = max(1, _cores() // max(1, total))
    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def carve_chunk(take_path: str, hull_dir: str, frames: list[int], voxel_size: float,
                threads_per_host: dict | None = None, numba_threads: int | None = None,
                tolerance_px: float = DEFAULT_TOLERANCE_PX) -> dict:
    """Carve ``frames`` of a take into ``hull_dir/<frame:06d>.npz`` (one task). Frames whose file
    exists are skipped (a re-run resumes). Returns ``{"frames", "carved", "seconds", "threads"}``,
    or ``{"error": message}`` for an input error (not retried: it would fail again)."""
    from .carve import carve_frame
    from .take import open_take

    t0 = time.perf_counter()
    try:
        nt = _set_threads(threads_per_host, numba_threads)
        take = open_take(take_path, check_files=False)  # the masks a frame needs are read (and checked) below
        out = Path(hull_dir)
        out.mkdir(parents=True, exist_ok=True)
        carved = 0
        for f in frames:
            p = out / f"{int(f):06d}.npz"
            if p.is_file():
                continue
            carve_frame(take, int(f), voxel_size=voxel_size, tolerance_px=tolerance_px).save_npz(p)
            carved += 1
    except HullcapError as exc:
        return {"error": str(exc), "stage": "carve", "seconds": time.perf_counter() - t0}
    return {"frames": len(frames), "carved": carved, "seconds": time.perf_counter() - t0, "threads": nt}


def run_one(take_path: str, run_dir: str, hull_dir: str, *, frames: str | None, config: dict, seed: int | None,
            method: str | None, init_joints, threads_per_host: dict | None = None,
            numba_threads: int | None = None, carves: tuple = ()) -> dict:
    """The run task of one take: :func:`hullcap.pipeline.run_take` into ``run_dir`` with the
    hulls of ``hull_dir``, once its carve tasks' results ``carves`` are in. Returns the take's
    record (``status``, ``frames``, ``seconds`` per stage, ``metrics`` summary, run.json
    figures) or, for an input error, ``{"status": "failed", "error": message}``."""
    from .pipeline import run_take
    from .runfolder import RunFolder

    bad = [c for c in carves if isinstance(c, dict) and "error" in c]
    if bad:
        return {"status": "failed", "stage": "carve", "error": bad[0]["error"]}
    t0 = time.perf_counter()
    try:
        nt = _set_threads(threads_per_host, numba_threads)
        metrics = run_take(take_path, run_dir, frames=frames, config=config, seed=seed, method=method,
                           init_joints=init_joints, hulls=hull_dir, progress=False)
    except HullcapError as exc:
        return {"status": "failed", "stage": "run", "error": str(exc)}
    wall = time.perf_counter() - t0
    rec = RunFolder(run_dir).record()
    keep = ("frames", "mpjpe_mm", "tracking_mpjpe_mm", "segment_distance_cm", "silhouette_mismatch",
            "surface_error_mm")
    return {"status": "ok", "frames": int(rec["frames"]["count"]),
            "seconds": dict(rec.get("pipeline_seconds", {})),
            "tracking_seconds": {k: float(v) for k, v in rec.get("seconds", {}).items()},
            # frames this attempt took from the checkpoint (a run resumed after a worker died)
            "frames_reused": int(rec["frames"]["count"]) - int(rec.get("frames_computed_this_run", 0)),
            "run_seconds": wall, "threads": nt, "pid": os.getpid(),
            "metrics": {k: metrics[k] for k in keep if k in metrics and isinstance(metrics[k], (int, float))}}


# =========================================================================== client side

def _plan(takes, frames: str | None, chunk: int) -> tuple[list[dict], list[dict]]:
    """(planned takes, failed ones): per take its name, absolute path and frame chunks."""
    from .take import open_take, parse_frames

    planned, failed, names = [], [], {}
    for t in takes:
        path = Path(t).expanduser().resolve()
        name = path.name
        if name in names:
            raise HullcapError(f"batch: takes {names[name]} and {path} have the same name {name!r}; "
                               f"their run folders would be the same ROOT/{name} (rename one)")
        names[name] = path
        try:
            take = open_take(path, check_files=False)
            sel = list(parse_frames(frames, take.frames))
        except HullcapError as exc:
            failed.append({"take": name, "path": str(path), "status": "failed", "stage": "plan", "error": str(exc),
                           "frames": 0})
            continue
        planned.append({"take": name, "path": str(path), "frames_selected": len(sel),
                        "chunks": [sel[i:i + chunk] for i in range(0, len(sel), chunk)]})
    return planned, failed


def _connect(scheduler, workers: int | None, numba_threads: int | None, allowed_failures: int):
    """(client, cluster or None, description, ours) for ``scheduler`` (None: a local cluster; an
    address; or a :class:`distributed.Client` to use as is); ``ours``: close the client after."""
    from distributed import Client

    if scheduler is None:
        cluster = local_cluster(workers, threads=numba_threads, allowed_failures=allowed_failures)
        client = Client(cluster)
        try:
            client.wait_for_workers(len(cluster.workers), timeout=120)
        except Exception:
            client.close()
            cluster.close()
            raise
        return client, cluster, "local", True
    if isinstance(scheduler, Client):
        return scheduler, None, str(scheduler.scheduler.address), False
    try:
        client = Client(str(scheduler), timeout=30)
    except (OSError, TimeoutError) as exc:
        raise HullcapError(f"batch: cannot reach the dask scheduler at {scheduler} ({exc})") from None
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        client.close()
        raise HullcapError(f"batch: the dask scheduler at {scheduler} has no workers (waited 60 s)") from None
    return client, None, str(scheduler), True


def _progress_mark(root: Path) -> int:
    """The newest modification time (ns) of ``root`` and the folders under it (3 levels): every
    output is renamed into its folder (atomic writes), which moves the folder's time."""
    newest, todo = 0, [(root, 0)]
    while todo:
        d, depth = todo.pop()
        try:
            newest = max(newest, d.stat().st_mtime_ns)
            if depth < 3:
                todo += [(Path(e.path), depth + 1) for e in os.scandir(d) if e.is_dir(follow_symlinks=False)]
        except OSError:
            continue
    return newest


def _as_completed_while_progressing(futures, root: Path, timeout: float | None, poll: float = 0.5):
    """Yield ``futures`` as they finish; TimeoutError once ``timeout`` seconds pass with no task
    finished and nothing written under ``root``, so a slow but working batch on a busy machine
    is never cut short, and a stuck one is."""
    from distributed import as_completed

    if timeout is None:
        yield from as_completed(futures)
        return
    ac = as_completed(futures)
    mark, last = _progress_mark(root), time.monotonic()
    while not ac.is_empty():
        if ac.has_ready():
            last = time.monotonic()
            yield from ac.next_batch(block=False)
            continue
        time.sleep(poll)
        now_mark = _progress_mark(root)
        if now_mark != mark:
            mark, last = now_mark, time.monotonic()
        elif time.monotonic() - last > timeout:
            raise TimeoutError


def _threads_per_host(client) -> dict:
    out: dict[str, int] = {}
    for addr, w in client.scheduler_info(n_workers=-1)["workers"].items():
        host = addr.rsplit(":", 1)[0]
        out[host] = out.get(host, 0) + int(w.get("nthreads", 1))
    return out


def _error_text(fut) -> str:
    try:
        exc = fut.exception(timeout=5)
    except Exception as e:  # cancelled or lost with the scheduler
        return f"{type(e).__name__}: {e}"
    return f"{type(exc).__name__}: {exc}"


def _checked_settings(takes, out, config, seed, method, init_joints, chunk, retries, workers, numba_threads,
                      timeout):
    """Every setting of :func:`run_batch` checked before a take is opened or a cluster started:
    ``(takes, root, cfg, chunk, retries, init_joints)`` with ``root`` the output folder (made)
    and ``cfg`` the checked configuration as plain data."""
    import json

    from .config import config_tree, load_config, run_settings, warn_unread

    chunk = _count("--chunk", chunk, POSITIVE_INT, optional=False)
    retries = _count("--retries", retries, NONNEG_INT, optional=False)
    _count("--workers", workers, POSITIVE_INT)
    _count("--numba-threads", numba_threads, POSITIVE_INT)
    _count("--timeout", timeout, POSITIVE_FLOAT)
    checked = load_config(config) if isinstance(config, (str, Path)) else config_tree(config, "config")
    warn_unread(checked, "batch", str(config) if isinstance(config, (str, Path)) else "config")
    run_settings(checked, "run_batch", seed=seed, method=method, init_joints=init_joints)
    takes = [str(t) for t in takes]
    if not takes:
        raise HullcapError("batch: no takes given")
    root = Path(out).expanduser().resolve()
    if root.exists() and not root.is_dir():
        raise HullcapError(f"{root}: output path is a file, not a folder")
    root.mkdir(parents=True, exist_ok=True)
    cfg = json.loads(json.dumps(checked))  # plain data, the same on every worker
    if isinstance(init_joints, (str, Path)) and str(init_joints) not in ("auto", "truth", "groundtruth"):
        init_joints = str(Path(init_joints).expanduser().resolve())
    return takes, root, cfg, chunk, retries, init_joints


def _submit(client, planned: list[dict], root: Path, cfg: dict, tph: dict, *, frames, seed, method, init_joints,
            retries: int, numba_threads) -> tuple[dict, list, dict]:
    """Submit every take's carve tasks and its run task: ``(key -> (take, stage), futures,
    take -> its running record)``."""
    from .config import carving

    carve = carving(cfg)  # the run's carving: what run_take checks the pre-carved hulls against
    voxel = float(carve["voxel_size"])
    tolerance = float(carve["tolerance_px"])
    token = uuid.uuid4().hex[:8]  # keys unique per batch: a long-lived scheduler must not reuse results
    meta, futures, status = {}, [], {}
    for p in planned:
        name = p["take"]
        run_dir = root / name
        hull_dir = run_dir / HULLS
        status[name] = {"take": name, "path": p["path"], "status": "running", "frames": 0,
                        "carve_seconds": 0.0, "carved": 0, "carve_tasks": len(p["chunks"])}
        cf = []
        for i, ch in enumerate(p["chunks"]):
            f = client.submit(carve_chunk, p["path"], str(hull_dir), ch, voxel, tph, numba_threads, tolerance,
                              key=f"carve-{name}-{i}-{token}", retries=retries, pure=False)
            meta[f.key] = (name, "carve")
            cf.append(f)
        # run tasks first once ready: tracking is a take's critical path
        f = client.submit(run_one, p["path"], str(run_dir), str(hull_dir), frames=frames, config=cfg, seed=seed,
                          method=method, init_joints=init_joints, threads_per_host=tph,
                          numba_threads=numba_threads, carves=cf, key=f"run-{name}-{token}",
                          retries=retries, pure=False, priority=10)
        meta[f.key] = (name, "run")
        futures += cf + [f]
    return meta, futures, status


def _collect(futures, meta: dict, status: dict, root: Path, timeout, bar, task, n_takes: int) -> None:
    """Fold each task's result into its take's record in ``status`` as it finishes; on
    ``timeout`` seconds without progress, cancel the rest and mark the takes not done failed."""
    remaining = set(futures)
    try:
        for fut in _as_completed_while_progressing(futures, root, timeout):
            remaining.discard(fut)
            name, stage = meta[fut.key]
            s = status[name]
            if fut.status != "finished":
                if s["status"] == "running":
                    s.update(status="failed", stage=stage, error=_error_text(fut))
            else:
                r = fut.result()
                if stage == "carve":
                    if "error" in r:
                        s.setdefault("error", r["error"])
                    else:
                        s["carve_seconds"] += r["seconds"]
                        s["carved"] += r["carved"]
                elif r["status"] == "ok":
                    s.update({k: v for k, v in r.items() if k != "status"}, status="ok")
                else:
                    s.update(status="failed", stage=r.get("stage", "run"), error=r["error"])
            if bar is not None:
                done = sum(v["status"] != "running" for v in status.values())
                bar.update(task, advance=1, description=f"batch: {done}/{n_takes} takes done "
                                                        f"({stage} {name})")
    except TimeoutError:
        for fut in remaining:
            fut.cancel()
        for s in status.values():
            if s["status"] == "running":
                s.update(status="failed", stage="timeout",
                         error=f"batch: no progress for {timeout} s (no task finished, no output written)")


def _finish_take_record(s: dict) -> dict:
    """A take's record with its seconds per stage, per frame and its frames per second."""
    sec = {"carve": round(s.pop("carve_seconds"), 3)}
    sec.update({k: round(float(v), 3) for k, v in (s.pop("seconds", None) or {}).items()})
    s["seconds"] = sec
    n = s.get("frames") or 0
    carved = s.get("carved") or 0
    tr = s.get("tracking_seconds") or {}
    per = {}
    if carved:
        per["carve"] = sec["carve"] / carved
    if n > 1 and "track" in sec:
        # the template frame is built, not tracked: its cost is template_and_setup
        per["track"] = (sec["track"] - tr.get("template_and_setup", 0.0)) / (n - 1)
        per["template"] = tr.get("template_and_setup", 0.0)
    if n and "surface" in sec:
        per["surface"] = sec["surface"] / n
    s["seconds_per_frame"] = {k: round(v, 4) for k, v in per.items()}
    busy = sum(v for k, v in sec.items())
    s["fps"] = round(n / busy, 4) if s["status"] == "ok" and busy > 0 else None
    return s


def _run_on_cluster(planned: list[dict], root: Path, cfg: dict, *, scheduler, workers, frames, seed, method,
                    init_joints, retries: int, numba_threads, timeout, progress: bool) -> dict:
    """Connect (or start a local cluster), run the planned takes and close what was opened:
    ``{"status": take -> record, "where", "n_workers", "wall", "startup"}``."""
    t_connect = time.perf_counter()
    client = cluster = None
    ours = False
    where = "none"
    n_workers = 0
    status: dict[str, dict] = {}
    t0 = time.perf_counter()
    bar = task = None
    try:
        if planned:
            client, cluster, where, ours = _connect(scheduler, workers, numba_threads, retries + 1)
            info = client.scheduler_info(n_workers=-1)["workers"]
            n_workers = len(info)
            if progress and any(int(w.get("nthreads", 1)) > 1 for w in info.values()):
                print("hullcap batch: some workers run several dask threads; numba's workqueue layer cannot run "
                      "their kernels concurrently: start workers with --nthreads 1 (docs/batch.md)")
            tph = _threads_per_host(client)
        startup = time.perf_counter() - t_connect
        t0 = time.perf_counter()
        meta, futures = {}, []
        if planned:
            meta, futures, status = _submit(client, planned, root, cfg, tph, frames=frames, seed=seed,
                                            method=method, init_joints=init_joints, retries=retries,
                                            numba_threads=numba_threads)
        if progress and futures:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
            bar.start()
            task = bar.add_task(f"batch: {len(planned)} takes on {n_workers} workers", total=len(futures))
        _collect(futures, meta, status, root, timeout, bar, task, len(planned))
    finally:
        if bar is not None:
            bar.stop()
        wall = time.perf_counter() - t0
        if client is not None and ours:
            client.close()
        if cluster is not None:
            cluster.close()
    return {"status": status, "where": where, "n_workers": n_workers, "wall": wall, "startup": startup}


def run_batch(takes, out, *, scheduler=None, workers: int | None = None, config: dict | str | Path | None = None,
              seed: int | None = None, method: str | None = None, init_joints=None, frames: str | None = None,
              chunk: int = 8, retries: int = 2, numba_threads: int | None = None, timeout: float | None = None,
              progress: bool = True) -> dict:
    """Process ``takes`` (take folders) into ``out`` on a dask cluster.

    Per take: carve tasks of ``chunk`` frames each into ``out/<take>/hulls/``, then one run task
    (:func:`hullcap.pipeline.run_take`, with ``config``, ``seed``, ``method``, ``init_joints``,
    ``frames`` ``"A:B"`` applied to every take) into the run folder ``out/<take>/``. A take that
    fails does not stop the others.

    Parameters
    ----------
    takes : sequence of str or Path
        Take folders (their folder names must differ).
    out : str or Path
        ROOT: one run folder per take and ``batch.json``.
    config : dict, str or Path, optional
        The configuration tree, or a TOML file's path (:func:`hullcap.config.load_config`).
    scheduler : None, str or distributed.Client
        None (a :func:`local_cluster` of ``workers`` processes, default one per core), a
        scheduler address ``"tcp://host:port"`` or a client.
    retries : int
        How often a task that raised (other than an input error) is run again; a worker's death
        is handled by the scheduler (``allowed-failures``, set to ``retries + 1`` on the local
        cluster).
    numba_threads : int, optional
        numba threads per task and, on the local cluster, the workers' pool size (default: 1
        there; on other workers the host's cores shared among its dask threads).
    timeout : float, optional
        Seconds without progress (no task finished, no output written under ``out``) after which
        the takes not done are recorded as failed; a batch that keeps working is never cut.

    Returns
    -------
    dict
        The batch record (also written to ``out/batch.json``): ``takes`` [{take, status, frames,
        seconds {stage: s}, seconds_per_frame, metrics, error}] (a failed take has ``status:
        "failed"`` and the ``error`` message), ``frames``, ``wall_seconds``, ``fps`` (frames of
        finished takes / wall time of the batch, cluster start excluded), ``workers``.
    """
    from .io_utils import write_json

    takes, root, cfg, chunk, retries, init_joints = _checked_settings(
        takes, out, config, seed, method, init_joints, chunk, retries, workers, numba_threads, timeout)
    planned, records = _plan(takes, frames, int(chunk))
    ran = _run_on_cluster(planned, root, cfg, scheduler=scheduler, workers=workers, frames=frames, seed=seed,
                          method=method, init_joints=init_joints, retries=retries, numba_threads=numba_threads,
                          timeout=timeout, progress=progress)
    wall = ran["wall"]
    for s in ran["status"].values():
        records.append(_finish_take_record(s))
    order = {str(Path(t).expanduser().resolve().name): i for i, t in enumerate(takes)}
    records.sort(key=lambda r: order.get(r["take"], 0))
    ok_frames = sum(r.get("frames") or 0 for r in records if r["status"] == "ok")
    computed = sum((r.get("frames") or 0) - (r.get("frames_reused") or 0) for r in records if r["status"] == "ok")
    rec = {"format": BATCH_FORMAT, "out": str(root), "scheduler": ran["where"], "workers": ran["n_workers"],
           "config": cfg, "seed": seed, "method": method, "frames_spec": frames, "chunk": int(chunk),
           "retries": int(retries), "takes": records, "frames": ok_frames, "frames_computed": computed,
           "failed": sum(r["status"] != "ok" for r in records),
           "wall_seconds": round(wall, 3) if planned else 0.0, "startup_seconds": round(ran["startup"], 3),
           "fps": round(ok_frames / wall, 4) if planned and wall > 0 else 0.0}
    write_json(root / "batch.json", rec)
    if progress:
        print_summary(rec)
    return rec


def print_summary(rec: dict) -> None:
    """The batch's table (take, frames, fps, mpjpe, status) and its overall throughput."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"hullcap batch: {rec['out']}")
    for col, just in (("take", "left"), ("frames", "right"), ("fps", "right"), ("mpjpe mm", "right"),
                      ("status", "left")):
        t.add_column(col, justify=just)
    for r in rec["takes"]:
        mp = (r.get("metrics") or {}).get("mpjpe_mm")
        st = "ok" if r["status"] == "ok" else f"failed ({r.get('stage')}): {r.get('error', '')}"
        t.add_row(r["take"], str(r.get("frames") or 0), f"{r['fps']:.2f}" if r.get("fps") else "–",
                  f"{mp:.1f}" if mp is not None else "–", st)
    con = Console()
    con.print(t)
    con.print(f"{rec['frames']} frames in {rec['wall_seconds']:.1f} s on {rec['workers']} workers: "
              f"{rec['fps']:.2f} frames/s overall; {rec['failed']} failed; record: {rec['out']}/batch.json")
