"""The scene around the subject on a real take: floor clip, static scenery, the hull's volume.

Issue 23's floor: on the shared Utrecht capture (a seated person on a chair, 4 cameras), after
static-object removal the hull's volume should be within 1.5x of the seated person's. The person's
volume is estimated from body mass: an adult of about 65 kg at the body's density of about
1 kg/l is 0.065 m³. Beside it, the same rig's hull of a synthetic standing body
(``hullcap synth`` with the take's own cameras, MakeHuman body, 07_01 frame 1) against that
body's voxelized volume says how fat any 4-camera hull is in this rig.

    hullcap import /work/shared/data/real/utrecht-4cam --out /tmp/utrecht --frames 0:426:6
    python benchmarks/bench_scene.py --take /tmp/utrecht

Prints JSON lines: ``{"bench": "scene", "what": ..., ...}``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from hullcap.carve import SCENE_DEFAULTS, CarveOptions, carve_frame, static_scene
from hullcap.take import open_take

#: an adult's volume, m³ (65 kg at about 1 kg/l)
PERSON_M3 = 0.065


def _rig_reference(take, motion: Path, vs: float) -> dict:
    """Hull and body volumes of a synthetic standing body in ``take``'s rig."""
    from hullcap.mesh.surface import voxelize_mesh
    from hullcap.synth import synthesize

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ref"
        synthesize(motion, out, frames=(1, 2), fps=30, rig=str(take.root / "cameras.json"), seed=0)
        ref = open_take(out)
        h = carve_frame(ref, ref.frames[0], options=CarveOptions(voxel_size=vs, tolerance_px=1.0))
        with np.load(out / "groundtruth/meshes.npz") as z:
            occ, _ = voxelize_mesh(z["vertices"][0].astype(float), z["faces"], vs, origin=h.grid.origin,
                                   shape=h.grid.shape)
    body = float(occ.sum()) * vs ** 3
    return {"hull_m3": round(h.volume, 4), "body_m3": round(body, 4), "ratio": round(h.volume / body, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--take", required=True, help="the imported take (see the module docstring)")
    ap.add_argument("--voxel-size", type=float, default=0.01)
    ap.add_argument("--motion", default="/work/shared/data/motion/cmu/07_01.bvh")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    tk = open_take(args.take)
    vs = args.voxel_size
    opts = CarveOptions(voxel_size=vs, tolerance_px=1.0, **SCENE_DEFAULTS)
    f = tk.frames[0]
    raw = carve_frame(tk, f, options=opts.replace(floor=False, single_subject=False))
    floored = carve_frame(tk, f, options=opts)
    t0 = time.perf_counter()
    scene = static_scene(tk, tk.frames, opts)
    t_scene = time.perf_counter() - t0
    final = carve_frame(tk, f, options=opts, remove=scene if scene.n_voxels else None)
    print(json.dumps({"bench": "scene", "what": "hull", "take": str(tk.root), "frame": f, "voxel_size": vs,
                      "raw_m3": round(raw.volume, 4), "raw_bounds": np.round(raw.bounds(), 3).tolist(),
                      "floor_m3": round(floored.volume, 4), "floor_dropped": floored.info.get("scene", {}),
                      "static_removed_voxels": scene.n_voxels, "static_seconds": round(t_scene, 1),
                      "static_components": [c for c in scene.components if c["voxels"] * vs ** 3 >= 0.001],
                      "final_m3": round(final.volume, 4), "person_m3": PERSON_M3,
                      "ratio_to_person": round(final.volume / PERSON_M3, 2)}))
    print(json.dumps({"bench": "scene", "what": "rig_reference", **_rig_reference(tk, Path(args.motion), vs)}))


if __name__ == "__main__":
    main()
