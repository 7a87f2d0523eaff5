"""``hullcap batch``: many takes on a dask cluster (:func:`hullcap.batch.run_batch`)."""

from __future__ import annotations

import argparse

from .. import rules
from .run import add_run_options


def configure(p: argparse.ArgumentParser) -> None:
    """The options of ``hullcap batch``."""
    p.add_argument("takes", nargs="+", metavar="TAKE", help="take folders (docs/take-format.md)")
    p.add_argument("--out", required=True, help="ROOT: one run folder ROOT/<take>/ per take, ROOT/batch.json")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running dask scheduler (tcp://host:port); default: a local cluster")
    p.add_argument("--workers", type=rules.positive_int, help="local cluster: worker processes (default: one per core)")
    add_run_options(p)  # --config, --frames, --method, --init-joints, --seed, --no-progress: for every take
    p.add_argument("--chunk", type=rules.positive_int, default=8, help="frames per carve task (default 8)")
    p.add_argument("--retries", type=rules.nonneg_int, default=2, help="re-runs of a task that raised (default 2)")
    p.add_argument("--numba-threads", type=rules.positive_int,
                   help="numba threads per task (default: 1 on the local cluster; elsewhere the host's cores / "
                        "dask threads on it)")
    p.add_argument("--timeout", type=rules.positive_float,
                   help="seconds without progress (no task finished, no output written), > 0, after which the "
                        "batch gives up on the takes left (default: none)")


def main(args: argparse.Namespace) -> int:
    """Run the batch; print its summary table without progress bars; exit 1 when a take failed."""
    from ..batch import print_summary, run_batch

    rec = run_batch(args.takes, args.out, scheduler=args.scheduler, workers=args.workers,
                    config=args.config, seed=args.seed, method=args.method,
                    init_joints=args.init_joints, frames=args.frames, chunk=args.chunk, retries=args.retries,
                    numba_threads=args.numba_threads, timeout=args.timeout, progress=not args.no_progress)
    if args.no_progress:
        print_summary(rec)
    return 1 if rec["failed"] else 0
