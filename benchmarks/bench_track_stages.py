"""Per-call cost of the tracker's per-frame pieces, each beside its plain reference where it has one.

Uses the synthetic walk of ``bench_track.py`` (CMU 07_01, ring8, 1 cm; rendered once into
``--cache``), a template built from its first frame with the ground-truth joints, and frame 4's
hull labelled by the template pose. Prints one JSON line per piece with the best of ``--repeat``
calls (milliseconds) and numba's thread count:

- ``set_target``: the likelihood's per-frame target grids (dense 1 cm solids, 15 segments);
- ``collision``: the self-intersection scores of 100 particles, and ``collision_numpy`` its twin
  (same scores, checked);
- ``icp_register``: one segment-ICP registration, and ``icp_register_reference`` its Python twin;
- ``octree_sample``: the 2 % target sample; ``hull_fit``: the label-pose choice (3 poses);
  ``agreement``: the confidence check; ``masks``: reading the frame's 8 masks.

Run: ``python benchmarks/bench_track_stages.py`` (``NUMBA_NUM_THREADS=1`` for one thread).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numba
import numpy as np


def best_ms(fn, repeat: int) -> float:
    fn()  # compile / warm
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return round(1000.0 * min(out), 2)


def main() -> None:
    from hullcap.carve import carve_frame
    from hullcap.sampling import octree_sample
    from hullcap.synth import synthesize
    from hullcap.take import open_take
    from hullcap.template import build_template
    from hullcap.track.tracker import Tracker

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cache", default=str(Path(tempfile.gettempdir()) / "hullcap-bench-track"))
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    args = ap.parse_args()
    take = Path(args.cache) / "walk_07_01"
    if not (take / "take.json").is_file():
        synthesize(Path(args.data) / "motion" / "cmu" / "07_01.bvh", take, frames=(1, 1 + 4 * 11), fps=30.0,
                   rig="ring8")
    tk = open_take(take)
    tpl = build_template(tk, joints="groundtruth", carve_options={"tolerance_px": 1.0})
    tr = Tracker(tpl)
    sk = tr.sk
    hull = carve_frame(tk, tk.frames[4], voxel_size=0.01)
    c = hull.centers
    chi0 = np.zeros(sk.n_dofs)
    lab = tr.label(c, chi0)
    pick = octree_sample(hull.ijk, lab, np.random.default_rng(0), rate=0.02, n_segments=15)
    tr.likelihood.set_target(c[pick], lab[pick], (c, lab))
    rng = np.random.default_rng(1)
    T100 = sk.fk(sk.clip(rng.normal(0, 0.08, (100, sk.n_dofs))))[0]
    T0 = sk.fk(sk.clip(rng.normal(0, 0.03, sk.n_dofs)))[0]
    # the references run once (the collision twin takes seconds); pieces an older checkout
    # lacks are skipped, so the same script times the code before a change (PYTHONPATH=old/src)
    once = {"collision_numpy", "icp_register_reference"}
    pieces = {
        "set_target": lambda: tr.likelihood.set_target(c[pick], lab[pick], (c, lab)),
        "collision": lambda: tr.collision.scores(T100),
        "collision_numpy": lambda: tr.collision.reference(T100),
        "icp_register": lambda: tr.icp.register(T0, tr.likelihood, c, lab),
        "icp_register_reference": lambda: tr.icp.register_reference(T0, tr.likelihood, c, lab),
        "octree_sample": lambda: octree_sample(hull.ijk, lab, np.random.default_rng(0), rate=0.02, n_segments=15),
        "hull_fit": lambda: tr.hull_fit(hull, np.zeros((3, sk.n_dofs))),
        "agreement": lambda: tr.agreement(hull, chi0),
        "masks": lambda: tk.masks(tk.frames[4]),
    }
    if hasattr(tr.collision, "reference"):
        assert np.array_equal(tr.collision.scores(T100)[0], tr.collision.reference(T100)[0])
    for name, fn in pieces.items():
        try:
            ms = best_ms(fn, 1 if name in once else args.repeat)
        except AttributeError:
            continue
        print(json.dumps({"bench": "track_stage", "piece": name, "ms": ms,
                          "threads": numba.get_num_threads(), "hull_voxels": int(hull.n_voxels)}), flush=True)


if __name__ == "__main__":
    main()
