"""Speed of the mesh rasterizer (hullcap.render) against a cv2.fillConvexPoly loop.

Meshes: a 40 k-triangle capsule of human size (1.7 m tall, 0.3 m wide, feet at z = 0) and, if
``hullcap.body.load_body`` exists, the body mesh. Eight ring cameras at 1000×1000, 3.2 m from the
axis. Prints one JSON line per measurement (median of ``--repeat`` runs after a warm-up):

    {"bench": "render_silhouettes", "mesh": "capsule", "triangles": 39200, "cameras": 8,
     "size": [1000, 1000], "threads": 2, "ms": ..., "cpu_ms": ..., "ratio_vs_baseline": ...}

``ms`` is the median wall-clock time of a call (all cameras), ``cpu_ms`` the median process CPU
time (all threads: on a machine shared with other jobs it is the steadier figure). Each job runs
with numba's full thread count and with one thread. The baseline projects the vertices with
numpy (Camera.project) and fills each triangle with ``cv2.fillConvexPoly`` (shift = 8 subpixel
bits) in every camera; ``ratio_vs_baseline`` is baseline wall / ours wall.
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numba
import numpy as np
import trimesh

from hullcap.cameras import Camera
from hullcap.render import render_ids_many, render_silhouettes


def ring(n=8, size=1000, radius=3.2, f=1300.0):
    cams = []
    for k, a in enumerate(np.linspace(0, 2 * np.pi, n, endpoint=False)):
        eye = [radius * np.cos(a), radius * np.sin(a), 1.3 + 0.3 * (k % 2)]
        cams.append(Camera.look_at(f"cam{k}", eye, [0, 0, 0.85], f=f, width=size, height=size))
    return cams


def meshes():
    cap = trimesh.creation.capsule(height=1.4, radius=0.15, count=[140, 140])
    v = cap.vertices + [0.0, 0.0, 0.85]  # capsule spans z = -0.85..0.85 before
    out = [("capsule", np.asarray(v, float), np.asarray(cap.faces, np.int64))]
    try:
        from hullcap.body import load_body
    except ImportError:
        return out
    body = load_body()
    out.append(("body", np.asarray(body.vertices, float), np.asarray(body.faces, np.int64)))
    return out


def baseline(vertices, faces, cameras):
    masks = []
    for cam in cameras:
        uv = cam.project(vertices)
        pts = np.round(uv * 256).astype(np.int32)[faces]  # (F, 3, 2)
        m = np.zeros((cam.height, cam.width), np.uint8)
        for tri in pts:
            cv2.fillConvexPoly(m, tri, 1, lineType=cv2.LINE_8, shift=8)
        masks.append(m.astype(bool))
    return masks


def timeit(fn, repeat):
    """Median wall-clock and median process CPU time (all threads) in ms, after one warm-up call."""
    fn()  # warm-up (compilation is cached on disk, but the first call loads it)
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--cameras", type=int, default=8)
    ap.add_argument("--size", type=int, default=1000)
    args = ap.parse_args()
    cams = ring(args.cameras, args.size)
    all_threads = numba.get_num_threads()
    for name, V, F in meshes():
        base = {"mesh": name, "triangles": len(F), "cameras": len(cams), "size": [args.size, args.size]}
        cover = float(np.mean([m.mean() for m in render_silhouettes(V, F, cams)]))
        ms_cv, cpu_cv = timeit(lambda V=V, F=F: baseline(V, F, cams), max(1, args.repeat // 3))
        print(json.dumps({"bench": "baseline_cv2_fillConvexPoly", **base, "ms": round(ms_cv, 2),
                          "cpu_ms": round(cpu_cv, 2), "coverage": round(cover, 4)}))
        jobs = [("render_silhouettes", lambda V=V, F=F: render_silhouettes(V, F, cams)),
                ("render_silhouettes_closed", lambda V=V, F=F: render_silhouettes(V, F, cams, closed=True)),
                ("render_ids", lambda V=V, F=F: render_ids_many(V, F, cams)),
                ("render_ids_barycentric", lambda V=V, F=F: render_ids_many(V, F, cams, barycentric=True))]
        for threads in sorted({1, all_threads}, reverse=True):
            numba.set_num_threads(threads)
            for bench, fn in jobs:
                ms, cpu = timeit(fn, args.repeat)
                row = {"bench": bench, **base, "threads": threads, "ms": round(ms, 2), "cpu_ms": round(cpu, 2)}
                if bench.startswith("render_silhouettes"):
                    row["ratio_vs_baseline"] = round(ms_cv / ms, 2)
                print(json.dumps(row))
        numba.set_num_threads(all_threads)


if __name__ == "__main__":
    main()
