"""``hullcap batch --timeout``: seconds without progress, not wall-clock time, so a slow batch on
a busy machine finishes and a stuck one is cut."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from hullcap.batch import _as_completed_while_progressing, _progress_mark


def _writes(folder: str, seconds: float) -> str:
    """A slow task that keeps writing (a tracker's checkpoints)."""
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        time.sleep(0.2)
        p = Path(folder) / f"out{k % 2}"
        tmp = Path(folder) / ".tmp"
        tmp.write_text(str(k))
        tmp.replace(p)  # as the atomic writes do: a rename into the folder
        k += 1
    return "wrote"


def _stalls(seconds: float) -> str:
    time.sleep(seconds)
    return "stalled"


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_a_slow_task_that_writes_outlives_the_timeout(client, tmp_path):
    (tmp_path / "take").mkdir()
    fut = client.submit(_writes, str(tmp_path / "take"), 2.5, pure=False)
    t0 = time.monotonic()
    done = list(_as_completed_while_progressing([fut], tmp_path, timeout=1.0, poll=0.1))
    assert done == [fut] and fut.result() == "wrote"
    assert time.monotonic() - t0 > 2.0  # longer than the timeout, and not cut


def test_a_task_that_writes_nothing_is_cut_after_the_timeout(client, tmp_path):
    fut = client.submit(_stalls, 30.0, pure=False)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError):
        list(_as_completed_while_progressing([fut], tmp_path, timeout=1.0, poll=0.1))
    assert time.monotonic() - t0 < 15
    fut.cancel()


def test_the_progress_mark_sees_a_rename_three_folders_down(tmp_path):
    d = tmp_path / "take" / "surfaces" / "frames"
    d.mkdir(parents=True)
    before = _progress_mark(tmp_path)
    time.sleep(0.02)
    (d / ".x").write_text("1")
    (d / ".x").replace(d / "000001.npz")
    assert _progress_mark(tmp_path) > before
