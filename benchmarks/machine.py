"""What the machine gave a benchmark: CPU shares from /proc/stat (Linux; None elsewhere).

On a shared virtual machine the host can take a vCPU away ("steal"), and wall-clock rates then
drop with no change in the code. The benchmarks print these shares beside their rates so that a
slow figure can be told from a slow machine.
"""

from __future__ import annotations

from pathlib import Path


def cpu_ticks() -> list[int] | None:
    """The machine's cumulative CPU ticks (user, nice, system, idle, iowait, irq, softirq, steal)."""
    try:
        first = Path("/proc/stat").read_text().splitlines()[0].split()
    except OSError:
        return None
    return [int(v) for v in first[1:9]] if first and first[0] == "cpu" else None


def cpu_shares(before: list[int] | None, after: list[int] | None) -> dict | None:
    """Fractions of the machine's CPU time between two :func:`cpu_ticks` readings: ``busy``
    (user, nice, system, irq, softirq), ``idle`` (idle, iowait) and ``steal`` (taken by the host)."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after)]
    total = sum(d)
    if total <= 0:
        return None
    busy = d[0] + d[1] + d[2] + d[5] + d[6]
    return {"busy": round(busy / total, 3), "idle": round((d[3] + d[4]) / total, 3), "steal": round(d[7] / total, 3)}
