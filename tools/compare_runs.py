"""Compare two run folders array by array: the check that a pure refactor changed nothing.

    python tools/compare_runs.py RUN_A RUN_B

Every array of every ``.npz`` under RUN_A (the run files, surfaces, template, checkpoint) must
equal RUN_B's exactly (NaN equal to NaN), and ``motion.bvh`` / ``joints.csv`` byte for byte.
Timings and records that hold them (``seconds``, ``info``, ``params``, ``fingerprint``) are
skipped. Prints each difference and ``IDENTICAL`` or ``N DIFFERENCES``; exits 1 on any.

To record the runs, run the same commands on both trees, e.g. ``hullcap run TAKE --out A
--frames 0:6 --init-joints truth --seed 0`` with ``PYTHONPATH=TREE/src``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

SKIPPED_KEYS = ("seconds", "params", "fingerprint", "info")
BYTE_FILES = ("motion.bvh", "joints.csv")


def compare(a: Path, b: Path) -> list[str]:
    """The differences between run folders ``a`` and ``b`` (empty when identical)."""
    out = []
    for pa in sorted(a.rglob("*.npz")):
        if pa.name.startswith("."):
            continue
        rel = pa.relative_to(a)
        pb = b / rel
        if not pb.is_file():
            out.append(f"missing in {b}: {rel}")
            continue
        with np.load(pa, allow_pickle=False) as za, np.load(pb, allow_pickle=False) as zb:
            for k in za.files:
                if k in SKIPPED_KEYS:
                    continue
                x = za[k]
                y = zb[k] if k in zb.files else None
                if y is None or x.shape != y.shape or not np.array_equal(x, y, equal_nan=x.dtype.kind in "fc"):
                    out.append(f"differs: {rel} [{k}]")
    for name in BYTE_FILES:
        if (a / name).is_file() and (not (b / name).is_file() or (a / name).read_bytes() != (b / name).read_bytes()):
            out.append(f"differs: {name}")
    return out


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    diffs = compare(Path(argv[0]), Path(argv[1]))
    for d in diffs:
        print(d)
    print("IDENTICAL" if not diffs else f"{len(diffs)} DIFFERENCES")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
