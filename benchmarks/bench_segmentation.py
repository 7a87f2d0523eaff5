"""Accuracy and speed of the 15-part template segmentation on visual-hull templates.

For every case (clip x body shape x start frame x camera rig) a one-frame synthetic take is
rendered (``ring8`` unless named), its visual hull carved (:func:`hullcap.carve.carve_frame`), meshed
(:func:`hullcap.mesh.surface.mesh_from_occupancy`, 15k vertices) and segmented with the
ground-truth points of that frame. Each template vertex's truth is the part label of the nearest
vertex of the ground-truth body mesh; accuracy is the fraction of the template's surface area
(:func:`hullcap.mesh.surface.vertex_areas`) whose label agrees.

Prints one JSON line per case and method, e.g.

    {"case": "07_01/w0.8/f1", "method": "bones", "accuracy": 0.943, "seconds": 0.17,
     "n_vertices": 14990, "recall": {"lower_torso": 0.89, ...}}

and one summary line per method (cases, mean, min, count below 0.90, mean seconds, per-part mean
recall). Case sets: ``first`` (frame 1 of the 7 CMU clips x 3 shapes), ``mid`` (frame 100-200),
``late`` (frames 60-120, other shapes), ``neo`` (6 Neo clips), ``rigs`` (4-camera rigs),
``fresh`` (poses and shapes no parameter was chosen on). Templates are cached in ``--cache``
(one npz per case): building all 87 takes about 3 minutes, segmenting them all a few seconds
per method. Measured (``--cases all``): bones mean 0.937 (min 0.841; below 0.90: two 4-camera
takes and one breakdance pose in two shapes), planes 0.884, geodesic 0.819; about 0.17 s per
15k-vertex template.

    python benchmarks/bench_segmentation.py --cases all --methods bones,geodesic,planes
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

CMU = ["01_01", "07_01", "08_02", "09_11", "13_26", "49_08", "55_01"]
NEO = ["135_01_neo", "135_02_neo", "85_03_neo", "85_04_neo", "85_12_neo", "85_14_neo"]
SHAPES = {"s0": {}, "h0.3": {"height": 0.3}, "w0.8": {"weight": 0.8}, "g0.9m0.8": {"gender": 0.9, "muscle": 0.8},
          "g0.1w0.2": {"gender": 0.1, "weight": 0.2}, "g0.5m0.2w0.3": {"gender": 0.5, "muscle": 0.2, "weight": 0.3},
          "h0.9g0.2": {"height": 0.9, "gender": 0.2}}


def clip_path(data: Path, clip: str) -> Path:
    base = data / "motion" / "cmu"
    return base / "other-skeleton" / f"{clip}.bvh" if clip.endswith("_neo") else base / f"{clip}.bvh"


def case_list(which: str) -> list[tuple[str, str, int, str]]:
    """(clip, shape key, first clip frame, rig) of the named case set."""
    first = [(c, s, 1, "ring8") for c in CMU for s in ("s0", "h0.3", "w0.8")]
    mid = [(c, s, 100 if c == "09_11" else 200, "ring8") for c in CMU for s in ("s0", "w0.8")]  # 09_11: 166 frames
    late = [(c, "s0", 120, "ring8") for c in CMU] + [(c, "g0.9m0.8", 60, "ring8") for c in CMU]
    neo = [(c, s, 30, "ring8") for c in NEO for s in ("s0", "g0.1w0.2")]
    rigs = [(c, "s0", 1, r) for c in ("07_01", "13_26", "55_01", "49_08") for r in ("ring4", "corners4")]
    # poses and shapes that no parameter was chosen on
    fresh = [(c, s, f, "ring8") for (c, f) in (("01_01", 1500), ("13_26", 1000), ("55_01", 900), ("49_08", 400),
                                              ("85_03_neo", 300), ("135_02_neo", 200), ("85_12_neo", 400),
                                              ("07_01", 60), ("08_02", 280))
             for s in ("g0.5m0.2w0.3", "h0.9g0.2")]
    sets = {"first": first, "mid": mid, "late": late, "neo": neo, "rigs": rigs, "fresh": fresh}
    if which == "all":
        return first + mid + late + neo + rigs + fresh
    out = []
    for w in which.split(","):
        if w not in sets:
            raise SystemExit(f"unknown case set {w!r} (first, mid, late, neo, rigs, fresh, all)")
        out += sets[w]
    return out


def case_name(clip: str, shape: str, start: int, rig: str) -> str:
    return f"{clip}/{shape}/f{start}" + ("" if rig == "ring8" else f"/{rig}")


def build_case(data: Path, clip: str, shape: str, start: int, rig: str, cache: Path) -> dict | None:
    """Template mesh, points, per-vertex truth and areas of one case (cached npz)."""
    from pykdtree.kdtree import KDTree

    from hullcap.carve import carve_frame
    from hullcap.errors import HullcapError
    from hullcap.mesh.surface import mesh_from_occupancy, vertex_areas
    from hullcap.synth import synthesize
    from hullcap.take import open_take

    name = case_name(clip, shape, start, rig).replace("/", "_")
    path = cache / f"{name}.npz"
    if path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    step = 4 if not clip.endswith("_neo") else 1  # 120 fps CMU clips, 30 fps Neo clips
    with tempfile.TemporaryDirectory() as tmp:
        try:
            synthesize(clip_path(data, clip), tmp, frames=(start, start + step), fps=30, rig=rig,
                       shape=SHAPES[shape])
        except HullcapError as exc:  # a pose leaving the rig's views: skip the case
            print(json.dumps({"case": name, "skipped": f"{type(exc).__name__}: {exc}"}))
            return None
        take = open_take(tmp)
        t0 = time.perf_counter()
        hull = carve_frame(take, 0)
        v, f = mesh_from_occupancy(hull.dense(), hull.grid.origin, hull.grid.voxel_size)
        t_mesh = time.perf_counter() - t0
        names, pos = take.groundtruth_joints()
        with np.load(Path(tmp) / "groundtruth" / "meshes.npz") as z:
            gv = z["vertices"][0].astype(np.float64)
            glab = z["labels"].astype(np.int64)
    from hullcap.skeleton_spec import point_names

    pts = np.array([pos[0][names.index(n)] for n in point_names()])
    dist, nn = KDTree(gv).query(v, k=1)
    out = {"vertices": v, "faces": f.astype(np.int64), "points": pts, "gt": glab[nn.astype(np.int64)],
           "gt_dist": dist, "area": vertex_areas(v, f), "mesh_seconds": np.array(t_mesh)}
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)
    return out


def run_method(method: str, c: dict):
    from hullcap.mesh import segment as S
    from hullcap.template import segment_mesh

    v, f, p = c["vertices"], c["faces"], c["points"]
    if method == "bones":
        return S.segment_by_bones(v, f, p)
    if method == "geodesic":
        return S.segment_template(v, f, p)
    if method == "planes":
        return S.segment_by_planes(v, f, p)
    if method == "auto":
        return segment_mesh(v, f, p, method="auto")[0]
    raise SystemExit(f"unknown method {method!r}")


def main() -> None:
    from hullcap.skeleton_spec import segment_names

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/work/shared/data")
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "hullcap-segbench"))
    ap.add_argument("--cases", default="first", help="first, mid, late, neo, rigs, fresh (comma-joined) or all")
    ap.add_argument("--methods", default="bones,geodesic,planes", help="bones, geodesic, planes, auto")
    ap.add_argument("--only", default="", help="substring filter on the case names")
    args = ap.parse_args()
    seg = segment_names()
    methods = args.methods.split(",")
    res = {m: [] for m in methods}
    for clip, shape, start, rig in case_list(args.cases):
        name = case_name(clip, shape, start, rig)
        if args.only and args.only not in name:
            continue
        c = build_case(Path(args.data), clip, shape, start, rig, Path(args.cache))
        if c is None:
            continue
        a, gt = c["area"], c["gt"]
        for m in methods:
            t0 = time.perf_counter()
            lab = run_method(m, c)
            dt = time.perf_counter() - t0
            ok = lab == gt
            acc = float(a[ok].sum() / a.sum())
            tot = np.bincount(gt, weights=a, minlength=len(seg))
            hit = np.bincount(gt[ok], weights=a[ok], minlength=len(seg))
            rec = np.where(tot > 0, hit / np.maximum(tot, 1e-12), np.nan)
            res[m].append((acc, rec, dt))
            print(json.dumps({"case": name, "method": m, "accuracy": round(acc, 4), "seconds": round(dt, 2),
                              "n_vertices": len(c["vertices"]),
                              "recall": {s: round(float(r), 3) for s, r in zip(seg, rec)}}), flush=True)
    for m in methods:
        if not res[m]:
            continue
        accs = np.array([r[0] for r in res[m]])
        rec = np.nanmean(np.array([r[1] for r in res[m]]), axis=0)
        print(json.dumps({"summary": m, "cases": len(accs), "mean": round(float(accs.mean()), 4),
                          "min": round(float(accs.min()), 4), "below_0.9": int(np.sum(accs < 0.9)),
                          "mean_seconds": round(float(np.mean([r[2] for r in res[m]])), 2),
                          "recall": {s: round(float(r), 3) for s, r in zip(seg, rec)}}))


if __name__ == "__main__":
    main()
