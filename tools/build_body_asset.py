#!/usr/bin/env python
"""Build ``src/hullcap/data/makehuman_body.npz`` from the MakeHuman (MPFB2) CC0 assets.

Usage::

    python tools/build_body_asset.py [--source ../shared/data/body/makehuman] [--out src/hullcap/data/makehuman_body.npz]

The package never reads the source folder at run time; it loads only the npz written here.

What the npz holds (all geometry in the hullcap world frame, metres, *not* centred: centring
depends on the shape and happens in :func:`hullcap.body.load_body`):

- ``vertices (N, 3) float64``: the 13,380 ``body`` vertices of ``base.obj`` first, then the
  vertices of every ``joint-*`` helper cube (their centroids are the rig's joint locations and
  they move with the shape targets, so joints follow the shape);
- ``obj_index (N,) int32``: each row's 0-based vertex index in ``base.obj``; ``n_body``;
- ``faces (F, 3) int32``: the body quads split along their shorter diagonal (rows < n_body),
  wound counter-clockwise seen from outside;
- ``cube_names (C,)``, ``cube_offsets (C+1,)``, ``cube_rows``: rows of each helper cube;
- ``bone_names (J,)``, ``bone_parents (J,) int32`` (-1 root), ``bone_rolls (J,)`` (Blender
  roll, radians), ``bone_end_offsets (2J+1,)``, ``bone_end_rows``: bone ``j``'s head is the mean
  of rows ``bone_end_rows[off[2j]:off[2j+1]]`` and its tail the mean of the next slice (the
  rig's ``CUBE`` strategy is the centroid of the cube's vertices, ``MEAN`` the mean of listed
  vertices, ``VERTEX`` one vertex);
- ``weight_rows, weight_bones (K,) int32, weight_values (K,) float64``: sparse skin weights of
  the body vertices, each row normalised to sum to 1;
- ``target_names (T,)``: every target file stem found (``universal-…`` and ``…height``),
  ``target_slot (T,) int32``: index into ``target_deltas`` or -1 for an empty target;
  ``target_deltas (U, N, 3) float32``: the distinct non-empty targets as offsets (metres, world
  axes) on the rows of ``vertices`` (identical targets are stored once); the knee cubes' offsets
  are repaired to follow their skin (see ``SKIN_RING_CUBES``);
- ``macro_json``: the source's ``macro.json`` text, for reference.

Axes: MakeHuman's obj is decimetres, y up, the subject facing +z with its left side at +x.
hullcap's body frame has x = the subject's right, y = forward (the subject faces +y), z up. The
obj -> world map is the proper rotation ``(x, y, z) -> (-x, z, y)`` (det +1) and a 0.1 scale.
Blender (the rig's ``default_position`` and bone rolls) is z up with the subject facing -y and
its left at +x, so Blender -> world is a 180° turn about z: ``(x, y, z) -> (-x, -y, z)``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SOURCE = REPO.parent / "shared" / "data" / "body" / "makehuman"
DEFAULT_OUT = REPO / "src" / "hullcap" / "data" / "makehuman_body.npz"

# obj (dm, y up, facing +z, left +x) -> world (m, z up, facing +y, right +x): proper rotation.
OBJ_TO_WORLD = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]) * 0.1


def read_obj(path: Path) -> tuple[np.ndarray, dict[str, list[list[int]]]]:
    """Vertices (N, 3) and faces per group (0-based vertex indices) of an OBJ file."""
    verts: list[list[float]] = []
    groups: dict[str, list[list[int]]] = {}
    current = "default"
    with open(path) as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("g "):
                current = line.split(maxsplit=1)[1].strip()
                groups.setdefault(current, [])
            elif line.startswith("f "):
                groups.setdefault(current, []).append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
    return np.asarray(verts, dtype=np.float64), groups


def read_target(path: Path, n_vertices: int) -> np.ndarray | None:
    """Dense (n_vertices, 3) offsets in obj units of a gzipped ``index dx dy dz`` target, None if empty."""
    text = gzip.open(path, "rt").read().strip()
    if not text:
        return None
    rows = np.array([line.split() for line in text.splitlines() if line and not line.startswith("#")], dtype=np.float64)
    out = np.zeros((n_vertices, 3))
    out[rows[:, 0].astype(np.int64)] = rows[:, 1:4]
    return out


# MakeHuman's height targets move the knee cubes far less than the skin around them (at full
# minheight weight the cube moves 5.6 cm, its skin ring 12.2 cm, and linear interpolation
# between hip and ankle 11.6 cm), which would put the knee's bending centre 6-7 cm above the
# mesh's knee on short or tall bodies. These cubes get, in every target, the weighted mean
# offset of their skin ring instead (:func:`skin_ring`). The other limb joints' cubes agree with
# their rings within about 1.3 cm and keep MakeHuman's offsets.
SKIN_RING_CUBES = ("joint-l-knee", "joint-r-knee")


def skin_ring(weights: np.ndarray, parents: np.ndarray, bone: int, floor: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """The skin loop where LBS bends at ``bone``'s head: rows and normalised weights.

    A vertex's weight is ``down * (1 - down)`` with ``down`` its total skin weight on the bone's
    subtree: largest (0.25) where the limb's weight crosses over, the crease around the joint.
    weights: (V, J) dense skin weights; returns (rows (K,), w (K,) summing to 1) with w >= floor
    before normalisation.
    """
    sub = {bone}
    for j in range(len(parents)):  # parents come before children
        if parents[j] in sub:
            sub.add(j)
    down = weights[:, sorted(sub)].sum(1)
    w = down * (1 - down)
    rows = np.nonzero(w >= floor)[0]
    return rows, w[rows] / w[rows].sum()


def triangulate(quads: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Split each quad (a, b, c, d) along its shorter diagonal, keeping the winding."""
    a, b, c, d = quads.T
    ac = np.linalg.norm(verts[a] - verts[c], axis=1)
    bd = np.linalg.norm(verts[b] - verts[d], axis=1)
    use_ac = ac <= bd
    t1 = np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([t1, t2]).astype(np.int32)


def build(source: Path) -> dict[str, np.ndarray]:
    obj_verts, groups = read_obj(source / "base.obj")
    n_obj = len(obj_verts)
    body_faces = groups.get("body")
    if not body_faces:
        sys.exit(f"{source / 'base.obj'}: no 'body' group")
    lengths = {len(f) for f in body_faces}
    if lengths - {3, 4}:
        sys.exit(f"{source / 'base.obj'}: body faces with {sorted(lengths)} corners")
    body_idx = np.unique(np.concatenate([np.asarray(f) for f in body_faces]))
    n_body = len(body_idx)
    if not np.array_equal(body_idx, np.arange(n_body)):
        sys.exit("body vertices are expected to be the first vertices of base.obj")

    cube_names = sorted(g for g in groups if g.startswith("joint-"))
    cube_obj = [np.unique(np.concatenate([np.asarray(f) for f in groups[g]])) for g in cube_names]
    obj_index = np.concatenate([body_idx] + cube_obj).astype(np.int64)
    row_of = {int(o): r for r, o in enumerate(obj_index)}  # cube vertices are not shared
    if len(row_of) != len(obj_index):
        sys.exit("a helper cube shares vertices with the body or another cube")
    cube_offsets = np.cumsum([0] + [len(c) for c in cube_obj])
    cube_rows = np.arange(n_body, n_body + cube_offsets[-1])

    quads = np.asarray([f for f in body_faces if len(f) == 4], dtype=np.int64)
    faces = triangulate(quads, obj_verts)
    tri_only = np.asarray([f for f in body_faces if len(f) == 3], dtype=np.int32).reshape(-1, 3)
    faces = np.concatenate([faces, tri_only])

    # rig
    rig = json.loads((source / "rig.cmu_mb.json").read_text())
    names = list(rig)
    parents = np.array([names.index(rig[n]["parent"]) if rig[n]["parent"] else -1 for n in names], dtype=np.int32)
    # order bones parents-first: the package relies on it for forward kinematics
    order: list[int] = []
    while len(order) < len(names):
        for j in range(len(names)):
            if j not in order and (parents[j] == -1 or parents[j] in order):
                order.append(j)
    names = [names[j] for j in order]
    parents = np.array([names.index(rig[n]["parent"]) if rig[n]["parent"] else -1 for n in names], dtype=np.int32)
    rolls = np.array([float(rig[n].get("roll", 0.0)) for n in names])
    end_rows: list[np.ndarray] = []
    for n in names:
        for end in ("head", "tail"):
            spec = rig[n][end]
            strategy = spec["strategy"]
            if strategy == "CUBE":
                c = cube_names.index(spec["cube_name"])
                rows = cube_rows[cube_offsets[c]:cube_offsets[c + 1]]
            elif strategy in ("MEAN", "VERTEX"):
                ids = spec["vertex_indices"] if "vertex_indices" in spec else [spec["vertex_index"]]
                missing = [i for i in ids if int(i) not in row_of]
                if missing:
                    sys.exit(f"bone {n} {end}: vertices {missing} are neither body nor cube vertices")
                rows = np.array([row_of[int(i)] for i in ids])
            else:
                sys.exit(f"bone {n} {end}: unknown placement strategy {strategy!r}")
            end_rows.append(np.asarray(rows, dtype=np.int64))
    bone_end_offsets = np.cumsum([0] + [len(r) for r in end_rows])

    # weights (only body vertices matter; helpers are dropped)
    wsrc = json.loads((source / "weights.cmu_mb.json").read_text())["weights"]
    W = np.zeros((n_body, len(names)))
    for bname, pairs in wsrc.items():
        if bname not in names:
            sys.exit(f"weights name unknown bone {bname!r}")
        a = np.asarray(pairs, dtype=np.float64).reshape(-1, 2)
        idx = a[:, 0].astype(np.int64)
        keep = idx < n_body
        np.add.at(W[:, names.index(bname)], idx[keep], a[keep, 1])
    sums = W.sum(1)
    if (sums <= 0).any():
        sys.exit(f"{int((sums <= 0).sum())} body vertices have no skin weight")
    W /= sums[:, None]
    # 11 toe-tip, fingertip and knee vertices carry stray weights (<= 0.0051) on the other
    # side's bones, so one foot would tug at the other; off the midline no vertex needs them
    left = np.array([n.startswith(("Left", "LHip", "LThumb")) for n in names])
    right = np.array([n.startswith(("Right", "RHip", "RThumb")) for n in names])
    wl, wr = W[:, left].sum(1), W[:, right].sum(1)
    stray = (np.minimum(wl, wr) < 0.01) & (np.abs(obj_verts[:n_body, 0]) > 0.1)  # obj units: dm
    W[np.ix_(stray & (wr > wl), left)] = 0.0
    W[np.ix_(stray & (wl > wr), right)] = 0.0
    W /= W.sum(1, keepdims=True)
    wr, wb = np.nonzero(W)

    # skin rings of the repaired cubes (see SKIN_RING_CUBES)
    rings = {}
    for cube in SKIN_RING_CUBES:
        c = cube_names.index(cube)
        rows = set(cube_rows[cube_offsets[c]:cube_offsets[c + 1]].tolist())
        bones = [j for j in range(len(names)) if set(end_rows[2 * j].tolist()) == rows
                 and parents[j] >= 0 and set(end_rows[2 * parents[j] + 1].tolist()) == rows]
        if len(bones) != 1:
            sys.exit(f"{cube}: expected one bone whose head and parent's tail are this cube, got {bones}")
        rings[cube] = (np.arange(cube_offsets[c], cube_offsets[c + 1]) + n_body, *skin_ring(W, parents, bones[0]))

    # targets
    target_names, slots, unique = [], [], []
    for path in sorted((source / "targets").glob("*/*.target.gz")):
        d = read_target(path, n_obj)
        target_names.append(path.name[: -len(".target.gz")])
        if d is None:
            slots.append(-1)
            continue
        d = d[obj_index]
        for cube_rows_c, ring_rows, ring_w in rings.values():
            d[cube_rows_c] = ring_w @ d[ring_rows]
        d = (d @ OBJ_TO_WORLD.T).astype(np.float32)
        for k, u in enumerate(unique):
            if np.array_equal(u, d):
                slots.append(k)
                break
        else:
            slots.append(len(unique))
            unique.append(d)

    macro = source / "targets" / "macrodetails" / "macro.json"
    return {
        "vertices": obj_verts[obj_index] @ OBJ_TO_WORLD.T,
        "obj_index": obj_index.astype(np.int32),
        "n_body": np.int64(n_body),
        "faces": faces.astype(np.int32),
        "cube_names": np.array(cube_names),
        "cube_offsets": cube_offsets.astype(np.int32),
        "cube_rows": cube_rows.astype(np.int32),
        "bone_names": np.array(names),
        "bone_parents": parents,
        "bone_rolls": rolls,
        "bone_end_offsets": bone_end_offsets.astype(np.int32),
        "bone_end_rows": np.concatenate(end_rows).astype(np.int32),
        "weight_rows": wr.astype(np.int32),
        "weight_bones": wb.astype(np.int32),
        "weight_values": W[wr, wb],
        "target_names": np.array(target_names),
        "target_slot": np.array(slots, dtype=np.int32),
        "target_deltas": np.stack(unique) if unique else np.zeros((0, len(obj_index), 3), np.float32),
        "macro_json": np.array(macro.read_text() if macro.is_file() else "{}"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    arrays = build(args.source)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB): {int(arrays['n_body'])} body vertices, "
          f"{len(arrays['faces'])} triangles, {len(arrays['bone_names'])} bones, {len(arrays['cube_names'])} cubes, "
          f"{len(arrays['target_names'])} targets ({len(arrays['target_deltas'])} distinct non-empty)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
