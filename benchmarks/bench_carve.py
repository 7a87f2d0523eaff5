"""Speed of the hierarchical visual hull carve (hullcap.carve.carve) against the dense numpy carve.

Subject: the MakeHuman body (``hullcap.body.load_body``, 1.67 m) rendered by
``hullcap.render.render_silhouettes`` when both exist, else an analytic figure of ellipsoids of
the same size. Eight ring cameras at 1000×1000, 3.5 m from the axis, two of them with lens
distortion. One frame, carved at 2 cm, 1 cm and 5 mm with the default rule (max_misses=0,
unseen="keep", automatic bounding box, blob removal). Prints one JSON line per measurement:

    {"bench": "carve", "subject": "makehuman", "voxel_size": 0.01, "threads": 2, "ms": ...,
     "cpu_ms": ..., "stages_ms": {...}, "voxels": ..., "grid": [...], "dense_ms": ...,
     "speedup_vs_dense": ..., "same_voxels": true}

``ms`` is the median wall-clock time of a whole ``carve`` call (mask tables, automatic box, carve,
components) after a warm-up, ``cpu_ms`` the median process CPU time (the steadier figure on a
machine shared with other jobs); ``stages_ms`` the median of each stage. ``dense_ms`` is
``carve_reference`` of the same frame on the same grid in the same run (``--dense-repeat``
runs, median), and ``same_voxels`` says whether both gave the same voxel set.
"""

from __future__ import annotations

import argparse
import json
import time

import numba
import numpy as np

from hullcap.cameras import Camera
from hullcap.carve import carve, carve_reference


def ring(n=8, size=1000, radius=3.5, f=1250.0):
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.2
        eye = [radius * np.cos(a), radius * np.sin(a), 1.2 + 0.9 * (k % 2)]
        dist = np.array([-0.12, 0.03, 0.0, 0.0, 0.0]) if k in (2, 5) else None
        cams.append(Camera.look_at(f"cam{k}", eye, [0, 0, 0.9], f=f, width=size, height=size, dist=dist))
    return cams


def ellipsoid_figure_masks(cameras):
    """An analytic adult (1.7 m) of ellipsoids, ray-cast through every pixel centre."""
    parts = [((0, 0, 1.58), (0.09, 0.10, 0.12)), ((0, 0, 1.22), (0.17, 0.11, 0.27)),
             ((0, 0, 0.93), (0.16, 0.11, 0.13))]
    for s in (-1, 1):
        parts += [((0.22 * s, 0, 1.1), (0.05, 0.05, 0.32)), ((0.1 * s, 0, 0.48), (0.07, 0.07, 0.42)),
                  ((0.1 * s, 0.05, 0.04), (0.05, 0.12, 0.04))]
    masks = []
    for cam in cameras:
        jj, ii = np.mgrid[0:cam.height, 0:cam.width]
        o, d = cam.rays(np.stack([ii.ravel(), jj.ravel()], 1).astype(float))
        hit = np.zeros(len(d), bool)
        for c, r in parts:
            oo = (o[0] - c) / r
            dd = d / r
            a = (dd * dd).sum(1)
            b = 2 * dd @ oo
            disc = b * b - 4 * a * (oo @ oo - 1)
            hit |= disc >= 0
        masks.append(hit.reshape(cam.height, cam.width))
    return masks


def subject(cameras):
    try:
        from hullcap.body import load_body
        from hullcap.render import render_silhouettes
    except ImportError:
        return "ellipsoids", ellipsoid_figure_masks(cameras)
    body = load_body()
    return "makehuman", [np.ascontiguousarray(m) for m in render_silhouettes(body.vertices, body.faces, cameras)]


def timed(fn, repeat):
    walls, cpus, out = [], [], None
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return out, float(np.median(walls)), float(np.median(cpus)), walls


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument("--dense-repeat", type=int, default=3)
    ap.add_argument("--sizes", default="0.02,0.01,0.005")
    ap.add_argument("--no-dense", action="store_true")
    args = ap.parse_args(argv)

    cams = ring()
    name, masks = subject(cams)
    full = numba.config.NUMBA_NUM_THREADS
    for vs in [float(v) for v in args.sizes.split(",")]:
        dense_ms = None
        same = None
        for threads in sorted({full, 1}, reverse=True):
            numba.set_num_threads(threads)
            carve(cams, masks, voxel_size=vs)  # warm-up (compilation is cached on disk)
            stages = []

            def run():
                h = carve(cams, masks, voxel_size=vs)
                stages.append(h.info["seconds"])
                return h

            hull, wall, cpu, _ = timed(run, args.repeat)
            if dense_ms is None and not args.no_dense:
                reps = args.dense_repeat if vs >= 0.01 else 1
                dense, dense_s, _, _ = timed(lambda: carve_reference(cams, masks, voxel_size=vs, bbox=hull.grid),
                                             reps)
                dense_ms = dense_s * 1e3
                same = bool(np.array_equal(dense.ijk, hull.ijk))
            rec = {
                "bench": "carve", "subject": name, "cameras": len(cams), "size": [cams[0].width, cams[0].height],
                "voxel_size": vs, "threads": threads, "ms": round(wall * 1e3, 2), "cpu_ms": round(cpu * 1e3, 2),
                "stages_ms": {k: round(float(np.median([s[k] for s in stages])) * 1e3, 2) for k in stages[0]},
                "voxels": hull.n_voxels, "grid": hull.grid.shape.tolist(),
                "single_voxel_tests": hull.info["levels"][-1]["cells"],
            }
            if dense_ms is not None:
                rec.update(dense_ms=round(dense_ms, 1), speedup_vs_dense=round(dense_ms / (wall * 1e3), 1),
                           same_voxels=same)
            print(json.dumps(rec), flush=True)
    numba.set_num_threads(full)


if __name__ == "__main__":
    main()
