"""Person segmentation without a plate (hullcap.segment): IoU against exact or plate-subtracted
masks, and frames per second per camera.

Cases:

- ``synth``: synthetic composited takes (``hullcap synth --images --background``), 8 cameras
  (ring8, 1000 x 1000), motions 07_01 walk, 09_11 run, 55_01 dance, frames 1:161 of the 120 fps
  clip at 30 fps (40 frames), over two Utrecht plates (cam1's and cam4's background video);
  the reference is the exact masks;
- ``utrecht``: the shared Utrecht capture imported with its real plate (``hullcap import``,
  frames 0:400:10, 40 frames, 644 x 486); the reference is the plate-subtracted masks.

Methods: ``fused`` (:func:`hullcap.segment.person_masks`), ``learned`` (the learned prior alone),
``plate`` (:func:`hullcap.segment.plate_masks_of`, the temporal median alone). Takes are built
under ``--work`` once and reused. One JSON line per (case, take, method)::

    {"bench": "segment", "case": "utrecht", "take": "cam1", "method": "fused", "frames": 40,
     "iou_mean": ..., "iou_min": ..., "fps": ..., "size": [644, 486], "threads": 2, "machine": {...}}

then one ``"summary"`` line per (case, method) with the mean IoU over its takes. fps: frames
segmented per second of wall time for one camera (the reading and writing of files excluded).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from machine import cpu_shares, cpu_ticks

from hullcap.bgsub import clean_mask
from hullcap.segment import person_masks, plate_masks_of
from hullcap.segment.learned import PRIOR_THRESHOLD, person_probability
from hullcap.take import open_take

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
MOTIONS = ("07_01", "09_11", "55_01")
PLATES = ("cam1", "cam4")


def hullcap(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "hullcap", *args], check=True, stdout=subprocess.DEVNULL)


def synth_takes(work: Path, data: Path) -> list[tuple[str, Path]]:
    out = []
    for m in MOTIONS:
        for p in PLATES:
            take = work / f"synth_{m}_{p}"
            if not (take / "take.json").is_file():
                hullcap("synth", "--motion", str(data / "motion" / "cmu" / f"{m}.bvh"), "--frames", "1:161",
                        "--rig", "ring8", "--images", "--seed", "3", "--overwrite",
                        "--background", str(data / "real" / "utrecht-4cam" / p / "background.avi"), "--out", str(take))
            out.append((f"{m}/{p}", take))
    return out


def utrecht_take(work: Path, data: Path) -> Path:
    take = work / "utrecht"
    if not (take / "take.json").is_file():
        hullcap("import", str(data / "real" / "utrecht-4cam"), "--out", str(take), "--frames", "0:400:10")
    return take


def learned_only(frames):
    boxes = []
    for f in frames:
        p, boxes = person_probability(f, boxes)
        yield clean_mask(p > PRIOR_THRESHOLD)


METHODS = {"fused": person_masks, "learned": learned_only, "plate": plate_masks_of}


def iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.count_nonzero(a | b)
    return 1.0 if u == 0 else np.count_nonzero(a & b) / u


def measure(take_dir: Path, method: str, cameras: list[str] | None) -> tuple[list[float], float, tuple[int, int]]:
    take = open_take(take_dir)
    ious, seconds = [], 0.0
    size = (0, 0)
    for cam in take.cameras:
        if cameras and cam.name not in cameras:
            continue
        frames = [take.image(f, cam.name)[:, :, ::-1].copy() for f in take.frames]
        t0 = time.perf_counter()
        masks = list(METHODS[method](frames))
        seconds += time.perf_counter() - t0
        ious += [iou(m, take.mask(f, cam.name)) for m, f in zip(masks, take.frames)]
        size = (cam.width, cam.height)
    return ious, seconds, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="synth,utrecht")
    ap.add_argument("--methods", default="fused,learned,plate")
    ap.add_argument("--work", default="/tmp/bench_segment")
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--cameras", default=None, help="comma-separated camera names (default: all)")
    args = ap.parse_args()
    work, data = Path(args.work), Path(args.data)
    work.mkdir(parents=True, exist_ok=True)
    takes = []
    if "synth" in args.cases:
        takes += [("synth", n, t) for n, t in synth_takes(work, data)]
    if "utrecht" in args.cases:
        takes.append(("utrecht", "utrecht", utrecht_take(work, data)))
    cams = args.cameras.split(",") if args.cameras else None
    summary: dict[tuple[str, str], list[float]] = {}
    for method in args.methods.split(","):
        for case, name, take in takes:
            before = cpu_ticks()
            ious, seconds, size = measure(take, method, cams)
            summary.setdefault((case, method), []).append(float(np.mean(ious)))
            print(json.dumps({"bench": "segment", "case": case, "take": name, "method": method, "frames": len(ious),
                              "iou_mean": round(float(np.mean(ious)), 4), "iou_min": round(float(np.min(ious)), 4),
                              "fps": round(len(ious) / seconds, 2), "size": list(size), "threads": 2,
                              "machine": cpu_shares(before, cpu_ticks())}), flush=True)
    for (case, method), v in summary.items():
        print(json.dumps({"bench": "segment", "summary": True, "case": case, "method": method,
                          "takes": len(v), "iou_mean": round(float(np.mean(v)), 4)}), flush=True)


if __name__ == "__main__":
    main()
