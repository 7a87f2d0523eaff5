"""``hullcap run`` killed with SIGKILL, again and again: every output stays complete, and the
re-run finishes the take with exactly the numbers of an uninterrupted run, without recomputing
finished frames (issues 6 and 7).

One uninterrupted reference run (through ``tools/faultrun.py``, which logs every file the
process opens for writing and every rename) gives the duration and the write sequence. Then a
second run folder is interrupted five times, each run resuming the previous one: three kills
at seeded random times spread over a run's duration, two just before a seeded random rename of
the surface and export stages (the moment an atomic writer has a complete temporary file and the
target is still the old one). After each kill every file in the folder must be a complete,
valid file of its type (or a temporary file of :mod:`hullcap.io_utils`'s naming); a last run
finishes the take. The assertions hold wherever a kill lands (during the template, the
tracking, the surfaces, the exports, after the end).
"""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hullcap.bvh import read_bvh
from hullcap.config import config_toml, default_config
from hullcap.demo import demo_clip_path
from hullcap.export.tables import read_csv_table
from hullcap.folders import LOCK_NAME, PROBE_PREFIX
from hullcap.io_utils import TEMP_NAME
from hullcap.synth import synthesize

REPO = Path(__file__).resolve().parents[1]
FAULTRUN = REPO / "tools" / "faultrun.py"
N_FRAMES = 5
SEED = 67  # kill times and kill points


def _small_config() -> dict:
    """Everything on (surface, exports, report), everything small; a checkpoint every frame."""
    cfg = default_config()
    cfg["run"].update(init_joints="truth", voxel_size=0.02)
    cfg["search"].update(n_layers=2, n_particles=20, fit_iterations=10)
    cfg["tracking"].update(checkpoint_every=1, relabel_layers=2, icp_rounds=1)
    cfg["surface"].update(iterations=2)
    return cfg


def _hullcap_args(take: Path, out: Path, config: Path) -> list[str]:
    return ["run", str(take), "--out", str(out), "--init-joints", "truth", "--config", str(config), "--no-progress"]


def _env() -> dict:
    # NUMBA_CACHE_DIR (if set) is inherited, so the subprocesses share this session's compiled kernels
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "src")] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def _parse_log(path: Path) -> list[tuple[str, ...]]:
    return [tuple(line.split("\t")) for line in path.read_text().splitlines() if line]


# ----------------------------------------------------------------------------- file checks

def _check_ply(p: Path) -> None:
    data = p.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii").splitlines()
    assert head[0] == "ply" and head[1] == "format binary_little_endian 1.0", p
    counts = {ln.split()[1]: int(ln.split()[2]) for ln in head if ln.startswith("element ")}
    assert head.count("property double x") == 1 and "property list uchar int vertex_indices" in head, p
    nv, nf = counts["vertex"], counts["face"]
    assert len(data) == end + 24 * nv + 13 * nf, f"{p}: {len(data)} bytes, header says {end + 24 * nv + 13 * nf}"
    rec = np.frombuffer(data, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=nf, offset=end + 24 * nv)
    assert np.all(rec["n"] == 3) and rec["i"].min() >= 0 and rec["i"].max() < nv, p


def _check_glb(p: Path) -> None:
    import pygltflib

    data = p.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2, p
    assert length == len(data), f"{p}: header says {length} bytes, has {len(data)}"
    n, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    json.loads(data[20:20 + n])
    g = pygltflib.GLTF2.load_binary(str(p))
    assert g.animations and len(g.binary_blob()) == g.buffers[0].byteLength


def check_file(p: Path) -> None:
    """Raise AssertionError (or the reader's error) unless ``p`` is a complete file of its type."""
    ext = p.suffix
    if ext == ".npz":
        with np.load(p, allow_pickle=False) as z:
            for k in z.files:
                z[k]  # inflates every member: zip's CRC catches a torn file
    elif ext == ".json":
        json.loads(p.read_text())
    elif ext == ".ply":
        _check_ply(p)
    elif ext == ".glb":
        _check_glb(p)
    elif ext == ".bvh":
        assert read_bvh(p).n_frames >= 1  # the reader checks 'Frames: N' against the rows
    elif ext == ".csv":
        text = p.read_text()
        header, vals = read_csv_table(p)
        assert text.endswith("\n") and len(header) > 1 and len(vals) >= 1, p
    elif ext == ".html":
        assert p.read_text(encoding="utf-8").endswith("</html>\n"), f"{p}: not a complete HTML file"
    elif ext == ".trc":
        lines = p.read_text(encoding="utf-8").splitlines()
        n_frames = int(lines[2].split("\t")[2])  # the values line under DataRate ... NumFrames
        assert lines[0].startswith("PathFileType") and len(lines) == 6 + n_frames, f"{p}: not a complete TRC"
    elif ext == ".c3d":
        import c3d

        with open(p, "rb") as fh:
            reader = c3d.Reader(fh)
            n = sum(1 for _ in reader.read_frames())
        assert n == reader.last_frame - reader.first_frame + 1 and n >= 1, f"{p}: not a complete C3D"
    else:
        raise AssertionError(f"{p}: an output this test does not know how to check")


def check_folder(out: Path) -> dict:
    """Check every file under ``out``; returns {"outputs": [...], "temps": [...]} (relative paths)."""
    outputs, temps = [], []
    for p in sorted(out.rglob("*")):
        if not p.is_file():
            continue
        rel = str(p.relative_to(out))
        if p.name == LOCK_NAME:
            continue  # a killed run's lock: the kernel released it, the next run takes it over
        if p.name.startswith("."):
            # a killed writer's temporary file: hidden, named so no reader takes it for an output
            assert TEMP_NAME.match(p.name), f"{rel}: a hidden file that is not an atomic-write temporary"
            temps.append(rel)
            continue
        try:
            check_file(p)
        except Exception as exc:  # noqa: BLE001 - report which file, whatever the reader raised
            raise AssertionError(f"{rel} is not a complete file after the kill: {type(exc).__name__}: {exc}") from exc
        outputs.append(rel)
    return {"outputs": outputs, "temps": temps}


def _stats(out: Path) -> dict[str, tuple[int, int, int]]:
    """(inode, size, mtime) of every file, taken while the run is still writing."""
    st = {}
    for p in out.rglob("*"):
        try:
            s = p.stat()
        except FileNotFoundError:  # a temporary file renamed away meanwhile
            continue
        if not p.is_dir():
            st[str(p.relative_to(out))] = (s.st_ino, s.st_size, s.st_mtime_ns)
    return st


# ----------------------------------------------------------------------------- the runs

@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The take, the config, and an uninterrupted run (its wall time and write log)."""
    root = tmp_path_factory.mktemp("faults")
    take = synthesize(demo_clip_path(), root / "take", frames=(0, N_FRAMES), fps=30, rig="ring8", seed=0).out
    config = root / "small.toml"
    config.write_text(config_toml(_small_config()))
    out = root / "reference"
    log = root / "reference.log"
    t0 = time.perf_counter()
    # also the warm-up: the kernels it compiles land in the numba cache the later runs load
    done = subprocess.run([sys.executable, str(FAULTRUN), "--watch", str(out), "--log", str(log), "--",
                           *_hullcap_args(take, out, config)], env=_env(), capture_output=True, timeout=600)
    wall = time.perf_counter() - t0
    assert done.returncode == 0, done.stderr.decode(errors="replace")[-3000:]
    run = json.loads((out / "run.json").read_text())
    return {"root": root, "take": take, "config": config, "out": out, "log": _parse_log(log), "wall": wall,
            "stages": run["pipeline_seconds"]}


def _check_write_log(reference) -> None:
    """The write log of the uninterrupted run: each file opened for writing under the run
    folder is a temporary file, renamed onto its output in the same folder, and every output
    there got there by such a rename (so no writer, Python or not, writes an output in place)."""
    out = reference["out"]
    opened = [Path(e[1]) for e in reference["log"] if e[0] == "open"]
    renames = [(Path(e[1]), Path(e[2])) for e in reference["log"] if e[0] == "rename"]
    assert opened and renames
    # the lock and the write probe are the folder's control files, not outputs (hullcap.folders)
    bad = [str(p.relative_to(out)) for p in opened
           if not TEMP_NAME.match(p.name) and p.name != LOCK_NAME and not p.name.startswith(PROBE_PREFIX)]
    assert not bad, f"opened for writing in place (not atomic): {bad}"
    for src, dst in renames:
        m = TEMP_NAME.match(src.name)
        assert m and src.parent == dst.parent and m["target"] == dst.name, (src, dst)
    produced = {str(d.relative_to(out)) for _, d in renames}
    files = check_folder(out)
    assert not files["temps"]
    assert set(files["outputs"]) <= produced, set(files["outputs"]) - produced
    for name in ("run.json", "joints.npz", "poses.npz", "tracking.npz", "motion.bvh", "checkpoint.npz",
                 "surfaces/surfaces.npz", "surfaces/000004.ply", "surfaces/frames/000004.npz",
                 "template/template.npz", "template/template.ply", "metrics.json", "surface_metrics.json",
                 "joints.csv", "metrics.csv", "animation.glb", "report.html", "joints.trc", "joints.c3d"):
        assert name in files["outputs"], name


def _phase(out: Path) -> str:
    """How far the folder got (for the record only: no assertion depends on it)."""
    ck = out / "checkpoint.npz"
    if not ck.is_file():
        return "template"
    with np.load(ck, allow_pickle=False) as z:
        n = len(z["frames"])
    if n < N_FRAMES:
        return f"tracking ({n}/{N_FRAMES} frames)"
    k = len(list((out / "surfaces" / "frames").glob("[!.]*.npz")))
    if k < N_FRAMES:
        return f"surfaces ({k}/{N_FRAMES} frames)"
    return "exports/report" if not (out / "report.html").is_file() else "outputs complete"


class _Ledger:
    """What the killed runs had finished, to check later runs never recompute it: per tracked
    frame the per-stage seconds the checkpoint recorded (a recomputed frame never has the same
    timings to the bit), per surface frame file its inode and mtime (save_npz replaces the inode)."""

    def __init__(self) -> None:
        self.seconds: dict[int, np.ndarray] = {}
        self.surface: dict[str, tuple[int, int]] = {}

    def update(self, out: Path) -> int:
        """Check the folder against what was recorded, record what is new; returns the number of
        checkpointed frames."""
        n = 0
        ck = out / "checkpoint.npz"
        if ck.is_file():
            with np.load(ck, allow_pickle=False) as z:
                frames, sec = [int(f) for f in z["frames"]], z["seconds"].copy()
            n = len(frames)
            for f, s in zip(frames, sec):
                if f in self.seconds:
                    assert np.array_equal(self.seconds[f], s), f"tracked frame {f} was computed again"
                self.seconds[f] = s
            assert set(self.seconds) == set(frames), "checkpointed frames were lost"
        for p in (out / "surfaces" / "frames").glob("[!.]*.npz"):  # pathlib's * matches hidden names
            st = p.stat()
            key = (st.st_ino, st.st_mtime_ns)
            if p.name in self.surface:
                assert self.surface[p.name] == key, f"surface frame {p.name} was computed again"
            self.surface[p.name] = key
        return n


def _assert_same_outputs(out: Path, ref: Path) -> None:
    """The resumed folder holds what the uninterrupted run wrote (timings and paths aside)."""
    timing = {"seconds"}
    for name in ["joints.npz", "poses.npz", "tracking.npz", "checkpoint.npz", "joints_tracking.npz",
                 "poses_tracking.npz", "surfaces/surfaces.npz", "template/template.npz",
                 *[f"surfaces/frames/{f:06d}.npz" for f in range(N_FRAMES)]]:
        with np.load(out / name, allow_pickle=False) as a, np.load(ref / name, allow_pickle=False) as b:
            assert a.files == b.files, name
            for k in a.files:
                if k in timing or (name.startswith("template") and k == "info"):
                    continue
                assert np.array_equal(a[k], b[k]), f"{name}:{k} differs from the uninterrupted run"
    for name in ["motion.bvh", "joints.csv", "metrics.csv", "animation.glb", "template/template.ply",
                 *[f"surfaces/{f:06d}.ply" for f in range(N_FRAMES)]]:
        assert (out / name).read_bytes() == (ref / name).read_bytes(), f"{name} differs from the uninterrupted run"
    for name, skip in (("metrics.json", {"run", "surface_seconds"}), ("surface_metrics.json", {"surface_seconds"})):
        a, b = json.loads((out / name).read_text()), json.loads((ref / name).read_text())
        assert {k: v for k, v in a.items() if k not in skip} == {k: v for k, v in b.items() if k not in skip}, name


@pytest.mark.slow
def test_killed_runs_resume_to_the_uninterrupted_result(reference):
    # one test: with pytest-xdist a second test using the reference could run it again elsewhere
    _check_write_log(reference)
    take, config, ref = reference["take"], reference["config"], reference["out"]
    out = reference["root"] / "killed"
    log = reference["root"] / "killed.log"
    args = _hullcap_args(take, out, config)
    rng = np.random.default_rng(SEED)
    wall, stage = reference["wall"], reference["stages"]
    # what a resumed run of a finished folder costs: start-up, the exports and the report (the
    # tracking and surface stages only reload their results)
    rerun = wall - sum(stage.values()) + stage["metrics"] + stage["exports"] + stage["report"] + 1.0
    # in turn: a random time of a fresh run; just before a random surface frame's file (where random
    # times on resumed runs seldom land); a random time; just before one of the outputs written
    # after the surface stage, picked at random (every run rewrites them, so this kill always
    # lands); a random time
    dsts = [Path(e[2]).relative_to(ref) for e in reference["log"] if e[0] == "rename"]
    after_surface = [d for d in dsts[dsts.index(Path("surface_metrics.json")) + 1:] if d.name != "run.json"]
    plan = [("time", rng.uniform(0.1, 0.6) * wall),
            ("event", Path("surfaces/frames") / f"{int(rng.integers(0, N_FRAMES)):06d}.npz"),
            ("time", rng.uniform(0.2, 1.0) * rerun),
            ("event", after_surface[int(rng.integers(0, len(after_surface)))]),
            ("time", rng.uniform(0.2, 1.0) * rerun)]
    ledger = _Ledger()
    record = []
    for k, (kind, arg) in enumerate(plan):
        if kind == "time":
            delay = float(arg)
            errf = open(reference["root"] / f"killed-{k}.err", "w+b")
            proc = subprocess.Popen([sys.executable, "-m", "hullcap", *args], env=_env(),
                                    stdout=subprocess.DEVNULL, stderr=errf)
            try:
                proc.wait(timeout=delay)
            except subprocess.TimeoutExpired:
                before = _stats(out) if out.is_dir() else {}
                proc.send_signal(signal.SIGKILL)
            else:
                before = None
            rc = proc.wait(timeout=60)
            errf.seek(0)
            err = errf.read().decode(errors="replace")
            errf.close()
            how = f"SIGKILL at {delay:.2f} s"
        else:
            target = arg
            log.unlink(missing_ok=True)
            proc = subprocess.run([sys.executable, str(FAULTRUN), "--watch", str(out), "--log", str(log),
                                   "--kill-before", str(out / target), "--", *args], env=_env(),
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=600)
            rc, before, err = proc.returncode, None, proc.stderr.decode(errors="replace")
            how = f"SIGKILL before writing {target}"
        assert rc in (0, -signal.SIGKILL), f"run {k} failed (rc {rc}): {err[-2000:]}"
        files = check_folder(out) if out.is_dir() else {"outputs": [], "temps": []}
        if before is not None:
            # SIGKILL took nothing away: every output the folder had just before the kill is still
            # there (unchanged, or replaced whole by a newer complete version: check_folder)
            lost = [n for n in before if not Path(n).name.startswith(".") and not (out / n).is_file()]
            assert not lost, f"outputs gone after the kill: {lost}"
            replaced = sum(1 for n in files["outputs"] if n in before and before[n][0] != (out / n).stat().st_ino)
        else:
            replaced = None
        if kind == "event" and rc != 0:
            # the writer was killed between its complete temporary file and the rename
            src, dst = (Path(p) for p in _parse_log(log)[-2][1:3])
            assert _parse_log(log)[-1][0] == "killed" and dst == out / target
            assert src.is_file() and TEMP_NAME.match(src.name), src
            check_file(src)  # it keeps its output's suffix: check it as one
        n_prev = len(ledger.seconds)
        n_ckpt = ledger.update(out) if out.is_dir() else 0
        computed = None
        if n_ckpt > n_prev and (out / "run.json").is_file():
            rec = json.loads((out / "run.json").read_text())
            if rec["frames"]["count"] == n_ckpt:  # this run's record (not one from before its last checkpoint)
                computed = rec["frames_computed_this_run"]
                assert computed == n_ckpt - n_prev, (computed, n_ckpt, n_prev)
        record.append({"kill": how, "rc": rc, "phase": _phase(out) if out.is_dir() else "nothing yet",
                       "outputs": len(files["outputs"]), "temps": len(files["temps"]), "replaced_last": replaced,
                       "checkpointed": n_ckpt, "tracked_this_run": computed})
    print(f"\nreference run {wall:.1f} s (stages {sum(stage.values()):.1f} s), a re-run ~{rerun:.1f} s; kills:")
    for r in record:
        print("  ", r)
    assert any(r["rc"] != 0 for r in record), "no kill interrupted a run"

    n_before = ledger.update(out)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "hullcap", *args], env=_env(), capture_output=True, timeout=600)
    assert done.returncode == 0, done.stderr.decode()[-2000:]
    print(f"final resumed run {time.perf_counter() - t0:.1f} s from {n_before} checkpointed frames")
    files = check_folder(out)
    assert not files["temps"], f"temporary files left after the resumed run: {files['temps']}"
    assert set(files["outputs"]) == set(check_folder(ref)["outputs"])
    ledger.update(out)  # nothing finished before was computed again
    rec = json.loads((out / "run.json").read_text())
    assert rec["frames_computed_this_run"] == N_FRAMES - n_before
    assert len(ledger.surface) == N_FRAMES
    with np.load(out / "tracking.npz", allow_pickle=False) as z:
        for f, s in zip(z["frames"], z["seconds"]):
            assert np.array_equal(ledger.seconds[int(f)], s)
    _assert_same_outputs(out, ref)


# ----------------------------------------------------------------------------- io_utils

def test_atomic_writes_leave_old_or_new_and_sweep_dead_writers_temps(tmp_path):
    from hullcap import io_utils

    d = tmp_path / "out"
    d.mkdir()
    target = d / "a.json"
    target.write_text('{"old": 1}')
    # a writer that fails part-way: the target keeps the old content, no temporary file stays
    with pytest.raises(RuntimeError):
        with io_utils.atomic_path(target) as tmp:
            assert TEMP_NAME.match(tmp.name) and tmp.suffix == ".json" and tmp.name.startswith(".")
            tmp.write_text('{"ne')
            raise RuntimeError("killed")
    assert json.loads(target.read_text()) == {"old": 1} and sorted(p.name for p in d.iterdir()) == ["a.json"]

    # temporaries of a dead process of this host go at the first write into a folder (once per
    # folder and process: a fresh one here); a live process's and another host's stay
    d = tmp_path / "resumed"
    d.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = io_utils._HOST
    stale = d / f".b.npz.{host}.{dead.pid}.abc123_x.tmp.npz"
    mine = d / f".c.ply.{host}.{os.getpid()}.zz9.tmp.ply"
    other = d / f".d.csv.otherhost-1.{dead.pid}.q1.tmp.csv"
    for p in (stale, mine, other):
        p.write_bytes(b"partial")
        assert io_utils.is_temp_file(p)
    assert not io_utils.is_temp_file(d / "a.json") and not io_utils.is_temp_file(d / ".hidden")
    io_utils.write_text(d / "e.txt", "näive\n")
    assert not stale.exists() and mine.exists() and other.exists()
    assert (d / "e.txt").read_bytes() == "näive\n".encode("utf-8")
    io_utils.write_bytes(d / "f.bin", b"\x00\x01")
    assert (d / "f.bin").read_bytes() == b"\x00\x01"
    assert oct((d / "f.bin").stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
