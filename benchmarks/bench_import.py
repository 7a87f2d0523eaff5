"""The issue-23 import floor: a folder of 4 portrait videos + a Pose2Sim ``Calib.toml`` imports with
one command, and its hull covers each camera's person mask.

Two rigs: a synthetic ring of 4 portrait 1080x1920 cameras, and the Pose2Sim demo's 4 Qualisys
cameras (1088x1920, ``calibration-samples/pose2sim_session_2024/Calib_qualisys.toml``, its world
moved under the rig's centre so that a clip starting at the origin stays in view). A synthetic take
is rendered in each rig; its masks are composited over a smooth coloured room and written as mp4v
videos, with a 5-frame plate video per camera; ``hullcap import SRC --out TAKE --background PLATES``
is run through the CLI. Printed per rig (one JSON line): the import's seconds, each camera's IoU of
the imported masks against the exact ones, the strict hull's coverage of each camera's mask
(1 cm voxels), the largest reprojection difference of the true joints (px), and the largest
fraction of a second person's pixels left in a mask (a copy of the subject's silhouette beside it,
in two of the four views: the import's multi-view support check must drop it).

    PYTHONPATH=src python benchmarks/bench_import.py [--frames 1:31]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_shares, cpu_ticks  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
BODY_BGR = (40, 60, 220)


def plate(w: int, h: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(60, 190, (max(2, h // 60), max(2, w // 60), 3)).astype(np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def write_video(path: Path, frames, fps: float = 30.0) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()


def rigs(root: Path) -> dict[str, Path]:
    from hullcap.calibration import load_cameras, similarity_transform, transform_world, write_calib_toml
    from hullcap.cameras import Camera

    ring = []
    for i in range(4):
        a = np.deg2rad(90.0 * i + 20.0)
        eye = [5.5 * np.cos(a), 5.5 * np.sin(a), 1.6 + 0.6 * (i % 2)]
        ring.append(Camera.look_at(f"cam{i + 1:02d}", eye, [0, 0, 0.95], f=2400.0, width=1080, height=1920))
    demo = load_cameras(DATA / "calibration-samples/pose2sim_session_2024/Calib_qualisys.toml")
    demo = transform_world(demo, similarity_transform(translation=[0.94, 0.02, 0.0]))
    out = {"ring4-1080x1920": root / "ring.toml", "pose2sim-demo-1088x1920": root / "demo.toml"}
    write_calib_toml(out["ring4-1080x1920"], ring)
    write_calib_toml(out["pose2sim-demo-1088x1920"], demo)
    return out


def one(name: str, rig: Path, root: Path, frames: tuple[int, int]) -> dict:
    from hullcap.carve import carve, silhouette_coverage
    from hullcap.cli import main
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    take = open_take(synthesize(DATA / "motion/cmu/07_01.bvh", root / f"{name}-truth", frames=frames, fps=30,
                                rig=str(rig)).out)
    src = root / f"{name}-capture"
    others: dict = {}
    (src / "plates").mkdir(parents=True)
    (src / "Calib.toml").write_bytes(rig.read_bytes())
    for i, c in enumerate(take.cameras):
        room = plate(c.width, c.height, 10 + i)
        write_video(src / "plates" / f"{c.name}.mp4", [room] * 5)
        frames_c = []
        for f in take.frames:
            m = take.mask(f, c.name)
            if i in (1, 2):  # a second person beside the subject, seen by these two cameras only
                cols = np.flatnonzero(m.any(0))
                shift = cols.max() - cols.min() + 60
                shift = shift if cols.max() + shift < c.width else -shift
                other = np.roll(m, shift, axis=1)
                others[c.name, f] = other & ~m
                m = m | other
            img = room.copy()
            img[m] = BODY_BGR
            frames_c.append(img)
        write_video(src / f"{c.name}.mp4", frames_c)
    t0, ticks = time.perf_counter(), cpu_ticks()
    rc = main(["import", str(src), "--out", str(root / f"{name}-take"), "--background", str(src / "plates"),
               "--no-images"])
    secs = time.perf_counter() - t0
    imp = open_take(root / f"{name}-take")
    ious = {c.name: [] for c in imp.cameras}
    covs = {c.name: [] for c in imp.cameras}
    left: list[float] = []
    for f0, f1 in zip(take.frames, imp.frames):
        masks = imp.masks(f1)
        cov = silhouette_coverage(carve(imp.cameras, masks, voxel_size=0.01, max_misses=0), imp.cameras, masks)
        for c, c0, m, v in zip(imp.cameras, take.cameras, masks, cov):
            t = take.mask(f0, c0.name)
            ious[c.name].append(np.count_nonzero(t & m) / max(1, np.count_nonzero(t | m)))
            if (c0.name, f0) in others:
                o = others[c0.name, f0]
                left.append(np.count_nonzero(m & o) / max(1, np.count_nonzero(o)))
            covs[c.name].append(float(v))
    _, P = take.groundtruth_joints()
    px = max(float(np.abs(a.project(P.reshape(-1, 3)) - b.project(P.reshape(-1, 3))).max())
             for a, b in zip(take.cameras, imp.cameras))
    return {"rig": name, "rc": rc, "frames": len(imp.frames), "import_s": round(secs, 2),
            "iou_mean": {k: round(float(np.mean(v)), 4) for k, v in ious.items()},
            "coverage_min": {k: round(float(np.min(v)), 4) for k, v in covs.items()},
            "reprojection_px_max": px, "second_person_left_max": round(float(max(left)), 4), "cpu": cpu_shares(ticks, cpu_ticks())}


def main_() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", default="1:31", help="clip frames START:STOP (120 fps clip, 30 fps take)")
    a, b = (int(v) for v in ap.parse_args().frames.split(":"))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for name, rig in rigs(root).items():
            print(json.dumps(one(name, rig, root, (a, b))), flush=True)


if __name__ == "__main__":
    main_()
