"""`hullcap batch` on a local dask cluster: the same outputs as one machine, failures recorded,
and a worker killed mid-run costs nothing but time."""

import json
import os
import shutil
import signal
import threading
import time

import numpy as np
import pytest

from hullcap.cli import main
from hullcap.config import config_toml, default_config
from hullcap.demo import demo_clip_path
from hullcap.pipeline import run_take
from hullcap.synth import synthesize

SEED = 3
#: (file, array) pairs that must be bit-identical to the single-machine run
COMPARED = (("joints.npz", "positions"), ("poses.npz", "chi"), ("tracking.npz", "D"),
            ("tracking.npz", "segment_distance"))


def small_config() -> dict:
    cfg = default_config()
    cfg["search"].update(n_particles=30, n_layers=3)
    # checkpoints every 2 frames so that a killed run has finished frames to resume from
    cfg["tracking"].update(relabel=False, icp_rounds=1, checkpoint_every=2)
    cfg["run"].update(surface=False, report=False, exports=False)
    return cfg


@pytest.fixture(scope="module")
def cluster():
    """A local cluster of 2 single-threaded worker processes (hullcap.batch.local_cluster)."""
    from distributed import Client

    from hullcap.batch import local_cluster

    cl = local_cluster(2)
    client = Client(cl, timeout=30)
    try:
        client.wait_for_workers(2, timeout=60)
        yield cl, client
    finally:
        client.close()
        cl.close()


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """Two 5-frame takes and their single-machine runs (same config and seed), made once per
    pytest session even under xdist (the two tests may run in different xdist workers)."""
    import fcntl

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # shared by the session's xdist workers
    root = base / "batch-shared"
    cfg = small_config()
    a, b = root / "takes" / "a", root / "takes" / "b"
    with open(base / "batch-shared.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "ready").is_file():
            shutil.rmtree(root, ignore_errors=True)
            synthesize(demo_clip_path(), a, frames=(0, 5), fps=30, rig="ring8", seed=0)
            synthesize(demo_clip_path(), b, frames=(4, 9), fps=30, rig="ring8", seed=1)
            for t in (a, b):
                run_take(t, root / "ref" / t.name, config=cfg, seed=SEED, init_joints="truth", progress=False)
            (root / "ready").write_text("")
    return root, (a, b), cfg


def assert_same_as_reference(root, out, names=("a", "b")):
    for name in names:
        for fname, key in COMPARED:
            with np.load(root / "ref" / name / fname) as ref, np.load(out / name / fname) as got:
                assert np.array_equal(ref[key], got[key]), (name, fname, key)


def test_batch_matches_single_machine_and_records_failures(takes, cluster, capsys):
    root, (a, b), cfg = takes
    (root / "cfg.toml").write_text(config_toml(cfg))
    # a take whose frame 2 lost a mask (fails in its carve task) and a folder that is no take
    broken = root / "takes" / "broken"
    shutil.rmtree(broken, ignore_errors=True)
    shutil.copytree(a, broken)
    lost = sorted((broken / "masks").iterdir())[0] / "000002.png"
    lost.unlink()
    (root / "takes" / "notatake").mkdir(exist_ok=True)
    out = root / "out-cli"
    rc = main(["batch", str(a), str(b), str(broken), str(root / "takes" / "notatake"), "--out", str(out),
               "--scheduler", cluster[0].scheduler_address, "--config", str(root / "cfg.toml"), "--seed", str(SEED), "--init-joints", "truth",
               "--chunk", "2", "--timeout", "120", "--no-progress"])
    assert rc == 1  # some takes failed
    assert "frames/s overall" in capsys.readouterr().out
    rec = json.loads((out / "batch.json").read_text())
    by = {t["take"]: t for t in rec["takes"]}
    assert [t["take"] for t in rec["takes"]] == ["a", "b", "broken", "notatake"]
    assert rec["workers"] == 2 and rec["failed"] == 2 and rec["frames"] == 10 and rec["fps"] > 0
    for name in ("a", "b"):
        t = by[name]
        assert t["status"] == "ok" and t["frames"] == 5, t
        assert t["carved"] == 5 and t["carve_tasks"] == 3  # every frame carved by the carve tasks
        assert sorted(p.name for p in (out / name / "hulls").glob("*.npz")) == [f"{f:06d}.npz" for f in range(5)]
        assert t["seconds"]["carve"] > 0 and t["seconds"]["track"] > 0
        assert t["seconds_per_frame"]["track"] > 0 and t["fps"] > 0
        assert t["metrics"]["mpjpe_mm"] < 100.0
    assert by["broken"]["status"] == "failed" and by["broken"]["stage"] == "carve"
    assert str(lost) in by["broken"]["error"] and "missing" in by["broken"]["error"]
    assert not (out / "broken" / "joints.npz").exists()
    assert by["notatake"]["status"] == "failed" and "take.json" in by["notatake"]["error"]
    assert_same_as_reference(root, out)


@pytest.mark.slow
def test_worker_killed_mid_run_loses_nothing(takes, cluster):
    from hullcap.batch import run_batch

    root, (a, b), cfg = takes
    cluster, client = cluster
    out = root / "out-kill"
    result: dict = {}

    def batch():
        try:
            result["rec"] = run_batch([a, b], out, scheduler=cluster.scheduler_address, config=cfg, seed=SEED,
                                      init_joints="truth", chunk=2, timeout=150, progress=False)
        except BaseException as exc:  # reported by the assertion below
            result["exc"] = exc

    th = threading.Thread(target=batch, daemon=True)
    killed = None
    client.wait_for_workers(2, timeout=60)
    th.start()
    deadline = time.monotonic() + 120
    # kill the worker that runs a take's tracking once that take has checkpointed frames
    while killed is None and th.is_alive() and time.monotonic() < deadline:
        started = [n for n in ("a", "b") if (out / n / "checkpoint.npz").is_file()]
        if started:
            for addr, keys in client.processing().items():
                hit = [n for n in started if any(str(k).startswith(f"run-{n}-") for k in keys)]
                if hit:
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    os.kill(pid, signal.SIGKILL)
                    killed = (hit[0], pid)
                    break
        time.sleep(0.05)
    th.join(timeout=180)
    assert not th.is_alive(), "batch did not finish"
    assert killed is not None, "no worker was killed (the runs ended too soon?)"
    assert "exc" not in result, result.get("exc")
    rec = result["rec"]
    assert [t["status"] for t in rec["takes"]] == ["ok", "ok"], rec["takes"]
    # the killed take resumed from its checkpoint (first written after 2 frames): its finished
    # frames were not recomputed
    t = next(t for t in rec["takes"] if t["take"] == killed[0])
    assert t["frames_reused"] >= 2, t
    assert json.loads((out / killed[0] / "run.json").read_text())["frames_computed_this_run"] == 5 - t["frames_reused"]
    client.wait_for_workers(2, timeout=30)  # the nanny started a new worker in place of the dead one
    assert killed[1] not in client.run(os.getpid).values()
    assert_same_as_reference(root, out)
