"""The segmented template of a take (paper sections 2 and 3).

:func:`build_template` makes, from one frame (the first by default):

1. the visual hull (:func:`hullcap.carve.carve`);
2. the template mesh: marching cubes of the hull, cleaned, smoothed and decimated
   (:func:`hullcap.mesh.surface.mesh_from_occupancy`), or a user's closed PLY/OBJ;
3. the skeleton's 20 named points: from a joints file (``hullcap.take.read_joints_json``
   format), the take's ground truth (``joints="groundtruth"``, synthetic takes), or the
   automatic fit of the default skeleton (``"auto"``, :mod:`hullcap.autofit`);
4. the 15-part segmentation of the mesh (:mod:`hullcap.mesh.segment`). ``segmentation="auto"``
   (the default) is :func:`hullcap.mesh.segment.segment_by_bones` (radius-normalized bone
   distance with soft cutting planes), the most accurate of the three methods against the rig's
   labels (``benchmarks/bench_segmentation.py``; figures: docs/design-notes/template.md);
5. the labelled hull voxels: nearest template vertex (:func:`hullcap.labelling.label_voxels`),
   then the extremity repair (:func:`hullcap.labelling.repair_extremities`);
6. the octree sample of about 2 % of the voxels, every segment non-empty
   (:func:`hullcap.sampling.octree_sample`).

:class:`Template` holds the result; ``save(dir)`` writes ``template.npz`` (all arrays and a JSON
``info``) and ``template.ply`` (the mesh, for viewing), each atomically; ``Template.load(dir)``
reads it back.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .errors import HullcapError
from .io_utils import load_npz

__all__ = ["Template", "build_template", "decide_max_misses", "make_template", "resolve_joints", "segment_mesh"]

TEMPLATE_FORMAT = "hullcap-template"
TEMPLATE_VERSION = 1


@dataclass
class Template:
    """A segmented template (all geometry float64 metres, world frame of the take).

    vertices (V, 3), faces (F, 3) int64, vertex_labels (V,) int64 segment per vertex;
    points (20, 3) the skeleton's named points (spec order); voxel_ijk (N, 3) int64 indices of
    the hull voxels in the grid (``grid_origin``, ``voxel_size``), voxel_labels (N,) int64;
    sample (M,) int64 sorted indices into the voxels (the tracking sample); frame: the take
    frame number; info: provenance and measurements (JSON-serializable).
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_labels: np.ndarray
    points: np.ndarray
    voxel_ijk: np.ndarray
    voxel_labels: np.ndarray
    sample: np.ndarray
    voxel_size: float
    grid_origin: np.ndarray
    frame: int = 0
    segment_names: list[str] = field(default_factory=list)
    point_names: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        self.vertex_labels = np.asarray(self.vertex_labels, dtype=np.int64).reshape(-1)
        self.points = np.asarray(self.points, dtype=np.float64).reshape(-1, 3)
        self.voxel_ijk = np.asarray(self.voxel_ijk, dtype=np.int64).reshape(-1, 3)
        self.voxel_labels = np.asarray(self.voxel_labels, dtype=np.int64).reshape(-1)
        self.sample = np.asarray(self.sample, dtype=np.int64).reshape(-1)
        self.grid_origin = np.asarray(self.grid_origin, dtype=np.float64).reshape(3)
        self.voxel_size = float(self.voxel_size)
        if len(self.vertex_labels) != len(self.vertices):
            raise HullcapError(f"template: {len(self.vertex_labels)} vertex labels for {len(self.vertices)} vertices")
        if len(self.voxel_labels) != len(self.voxel_ijk):
            raise HullcapError(f"template: {len(self.voxel_labels)} voxel labels for {len(self.voxel_ijk)} voxels")
        if len(self.sample) and (self.sample.min() < 0 or self.sample.max() >= len(self.voxel_ijk)):
            raise HullcapError("template: sample indices fall outside the voxels")
        if not self.segment_names:
            from .skeleton_spec import segment_names

            self.segment_names = segment_names()
        if not self.point_names:
            from .skeleton_spec import point_names

            self.point_names = point_names()

    # ------------------------------------------------------------------ views
    @property
    def voxel_centers(self) -> np.ndarray:
        """(N, 3) centres of the labelled hull voxels, m."""
        return self.grid_origin + (self.voxel_ijk + 0.5) * self.voxel_size

    @property
    def sample_centers(self) -> np.ndarray:
        """(M, 3) centres of the sampled voxels, m."""
        return self.voxel_centers[self.sample]

    @property
    def sample_labels(self) -> np.ndarray:
        """(M,) segment of each sampled voxel."""
        return self.voxel_labels[self.sample]

    def skeleton(self):
        """The :class:`hullcap.skeleton.Skeleton` whose rest configuration is :attr:`points`."""
        from .skeleton import Skeleton

        return Skeleton.from_points(self.points)

    # ------------------------------------------------------------------ IO
    def save(self, directory: str | Path) -> Path:
        """Write ``template.npz`` and ``template.ply`` into ``directory`` (each atomically)."""
        from .io_utils import json_default, save_npz
        from .mesh.surface import save_mesh

        d = Path(directory)
        if d.exists() and not d.is_dir():
            raise HullcapError(f"{d}: exists and is not a folder")
        d.mkdir(parents=True, exist_ok=True)
        save_npz(d / "template.npz", format=np.array(TEMPLATE_FORMAT), version=np.array(TEMPLATE_VERSION),
                 vertices=self.vertices, faces=self.faces.astype(np.int32), vertex_labels=self.vertex_labels.astype(np.int16),
                 points=self.points, point_names=np.array(self.point_names),
                 segment_names=np.array(self.segment_names),
                 voxel_ijk=self.voxel_ijk.astype(np.int32), voxel_labels=self.voxel_labels.astype(np.int16),
                 sample=self.sample.astype(np.int64), voxel_size=np.array(self.voxel_size),
                 grid_origin=self.grid_origin, frame=np.array(int(self.frame)),
                 info=np.array(json.dumps(self.info, default=json_default)))
        save_mesh(d / "template.ply", self.vertices, self.faces)
        return d

    @classmethod
    def load(cls, directory: str | Path) -> Template:
        """Read a template written by :meth:`save`; HullcapError naming the file when bad."""
        path = Path(directory)
        if path.is_dir():
            path = path / "template.npz"
        z = load_npz(path, "template file")
        if "format" not in z or str(z["format"]) != TEMPLATE_FORMAT:
            raise HullcapError(f"{path}: not a hullcap template (no format tag)")
        try:
            if int(z["version"]) > TEMPLATE_VERSION:
                raise HullcapError(f"{path}: template version {int(z['version'])} is newer than this hullcap")
            return cls(vertices=z["vertices"], faces=z["faces"], vertex_labels=z["vertex_labels"],
                       points=z["points"], voxel_ijk=z["voxel_ijk"], voxel_labels=z["voxel_labels"],
                       sample=z["sample"], voxel_size=float(z["voxel_size"]), grid_origin=z["grid_origin"],
                       frame=int(z["frame"]), segment_names=[str(s) for s in z["segment_names"]],
                       point_names=[str(s) for s in z["point_names"]], info=json.loads(str(z["info"])))
        except HullcapError:
            raise
        except Exception as exc:  # a missing or ill-typed array, nested JSON: a foreign or damaged file
            raise HullcapError(f"{path}: cannot be read as a template ({type(exc).__name__}: {exc})") from exc


# ============================================================================ pieces

def resolve_joints(joints, take, frame: int, hull=None, *, seed: int = 0,
                   check: bool = True, subject_height: float | None = None) -> tuple[np.ndarray, str]:
    """The 20 named points (spec order) for ``frame`` and where they came from.

    joints: ``None`` or ``"auto"`` (fit the default skeleton to ``hull``), ``"groundtruth"``
    (the take's ground-truth points of that frame), a path to a joints JSON file, a mapping
    name -> (3,), or a (20, 3) array. Raises HullcapError naming the file and the missing points.
    check: given joints (not ``"auto"``) are checked against ``hull`` when there is one
    (:func:`hullcap.initcheck.check_init_joints`: units, placement, left and right), since
    they fix the skeleton for the whole take; the automatic ones by their bone lengths against
    an adult's of the subject's height (:func:`hullcap.autofit.check_auto_skeleton`, an
    :class:`~hullcap.autofit.ImplausibleSkeletonError` saying what to pass instead).
    subject_height: the subject's standing height in m for the automatic fit (None or 0: the
    hull's height, which assumes the subject stands upright).
    """
    from .skeleton_spec import point_names
    from .take import read_joints_doc

    names = point_names()
    units = None
    if joints is None or (isinstance(joints, str) and joints == "auto"):
        from .autofit import check_auto_skeleton, fit_skeleton_to_hull

        if hull is None:
            raise HullcapError("automatic joints need the frame's hull")
        height = float(subject_height) if subject_height else None
        pts, info = fit_skeleton_to_hull(hull, height=height, rng=np.random.default_rng(seed), return_info=True)
        if check:
            where = f"{take.root} frame {frame}" if take is not None else f"frame {frame}"
            check_auto_skeleton(pts, height=info["height"], given=height is not None, where=where,
                                volume_ratio=info["volume_ratio"])
        return pts, "auto"
    if isinstance(joints, str) and joints == "groundtruth":
        gt_names, pos = take.groundtruth_joints()
        if frame not in take.frames:
            raise HullcapError(f"{take.root}: frame {frame} is not in the take")
        pos = pos[take.frames.index(frame)]
        missing = [n for n in names if n not in gt_names]
        if missing:
            raise HullcapError(f"{take.groundtruth_dir / 'joints.npz'}: ground truth lacks points {missing}")
        points, source = np.array([pos[gt_names.index(n)] for n in names]), "groundtruth"
        where = str(take.groundtruth_dir / "joints.npz")
    elif isinstance(joints, (str, Path)):
        doc = read_joints_doc(Path(joints), names)
        # a file naming another frame of this take is a mistake worth stopping for
        if doc.frame is not None and doc.frame != int(frame) and doc.frame in take.frames:
            raise HullcapError(f"{doc.path}: joints are for frame {doc.frame}, the template is built at frame {frame}")
        points, source, where, units = np.array([doc.points[n] for n in names]), str(doc.path), str(doc.path), doc.units
    elif isinstance(joints, dict):
        missing = [n for n in names if n not in joints]
        if missing:
            raise HullcapError(f"joints: missing points {missing}")
        points = np.array([np.asarray(joints[n], dtype=np.float64).reshape(3) for n in names])
        source, where = "given", "the given joints"
    else:
        arr = np.asarray(joints, dtype=np.float64)
        if arr.shape != (len(names), 3):
            raise HullcapError(f"joints: expected a ({len(names)}, 3) finite array, got {arr.shape}")
        points, source, where = arr.copy(), "given", "the given joints"
    if not np.all(np.isfinite(points)):
        raise HullcapError(f"{where}: non-finite joint coordinates")
    if check and hull is not None:
        from .initcheck import check_init_joints

        check_init_joints(points, hull, f"{where} (frame {frame})", names, units=units,
                          views=lambda: list(zip(take.cameras, take.masks(frame))))
    return points, source


def segment_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *,
                 method: str = "auto") -> tuple[np.ndarray, dict]:
    """Segment labels (V,) of a template mesh and a report ``{"method", ...}``.

    method: ``"auto"`` or ``"bones"`` (:func:`hullcap.mesh.segment.segment_by_bones`; the report
    adds the per-segment ``radius`` in m), ``"geodesic"`` (the paper's,
    :func:`hullcap.mesh.segment.segment_template`) or ``"planes"``
    (:func:`hullcap.mesh.segment.segment_by_planes`).
    """
    from .mesh.segment import segment_by_bones, segment_by_planes, segment_template

    if method not in ("auto", "bones", "geodesic", "planes"):
        raise HullcapError(f"segmentation method must be auto, bones, geodesic or planes, got {method!r}")
    if method == "planes":
        return segment_by_planes(vertices, faces, points), {"method": "planes"}
    if method == "geodesic":
        return segment_template(vertices, faces, points), {"method": "geodesic"}
    lab, info = segment_by_bones(vertices, faces, points, return_info=True)
    return lab, {"method": "bones", "radius": info["radius"]}


#: Segments that are not limbs: they keep every voxel the nearest-vertex rule gives them.
TRUNK = ("lower_torso", "upper_torso", "head")


def limb_voxels_by_bones(centers: np.ndarray, labels: np.ndarray, points: np.ndarray,
                         radius: dict) -> tuple[np.ndarray, int]:
    """Voxel labels ``(N,)`` where a limb keeps only the voxels its own bone claims.

    centers ``(N, 3)`` m, labels ``(N,)`` from the nearest template vertex, points ``(20, 3)`` the
    template frame's skeleton, radius ``{segment: m}`` the mesh segmentation's radii. A voxel
    labelled as a limb segment (not :data:`TRUNK`) whose lowest radius-normalized bone cost
    (:func:`hullcap.mesh.segment.bone_costs`) is another segment's takes that segment. Returns
    the labels and how many moved.

    Why: where an arm rests against the body at the template frame the hull fuses them, and
    the nearest surface vertex of a voxel inside the chest can be the arm's, which misleads the
    likelihood and the loss check (figures: docs/design-notes/template.md).
    Trunk voxels are left alone: the bone cost is no better than the nearest vertex at the
    shoulders and hips.
    """
    from .mesh.segment import bone_costs
    from .skeleton_spec import segment_names

    names = segment_names()
    r = np.array([float(radius[n]) for n in names])
    lab = np.asarray(labels, dtype=np.int64)
    best = np.argmin(bone_costs(centers, points, r), axis=1)
    limb = ~np.isin(np.array(names)[lab], TRUNK)
    move = limb & (best != lab)
    # a segment the bones would empty (a hand fused into the hip) keeps its voxels
    after = np.bincount(np.where(move, best, lab), minlength=len(names))
    move &= after[lab] > 0
    out = np.where(move, best, lab).astype(np.int64)
    return out, int(move.sum())


#: A left/right segment with fewer voxels than this fraction of its mirror's is reported.
LOPSIDED_BELOW = 0.3


def _warn_lopsided(counts: np.ndarray, where: str, tolerance_px: float) -> None:
    """Warn (:class:`~hullcap.errors.HullcapWarning`) when a left or right segment holds far fewer
    voxels than its mirror image: the template frame's hull lost part of that limb (holes or
    erosion in a mask, a calibration error) or, with few cameras, the mirror took in phantom
    volume, and every tracked frame would inherit it (cases: docs/design-notes/template.md)."""
    import warnings

    from .errors import HullcapWarning
    from .skeleton_spec import segment_names

    names = segment_names()
    for s, n in enumerate(names):
        if not n.startswith("left_"):
            continue
        m = names.index("right_" + n[5:])
        lo, hi = sorted((s, m), key=lambda k: counts[k])
        if counts[lo] < LOPSIDED_BELOW * counts[hi]:
            warnings.warn(f"{where}: the template's {names[lo]} has {int(counts[lo])} voxels against "
                          f"{int(counts[hi])} for {names[hi]}: the hull lost part of it (holes or erosion in a "
                          f"mask, or calibration off by more than the carving tolerance, {tolerance_px} px), "
                          f"or {names[hi]} took in volume that too few cameras could not carve away (a limb "
                          f"against the body with 4 cameras); tracking that limb will suffer. Check that "
                          f"frame's masks, raise the tolerance (--tolerance-px) or start at another frame "
                          f"(--frames)", HullcapWarning, stacklevel=4)


def _cropped_occupancy(hull) -> tuple[np.ndarray, np.ndarray]:
    """The hull as a dense volume over its own box (not the carve grid's): (occ, origin)."""
    occ, lo = hull.occupancy_box()
    return occ, hull.grid.origin + lo * hull.grid.voxel_size


def _template_mesh(hull, mesh, target_vertices: int) -> tuple[np.ndarray, np.ndarray, str]:
    """``(vertices (V, 3) m, faces (F, 3), source)``: the user's closed ``mesh`` (repaired when it
    is not a closed manifold), or marching cubes of ``hull`` decimated to ``target_vertices``."""
    from .mesh.surface import is_closed_manifold, load_mesh, mesh_from_occupancy, repair_mesh

    if mesh is not None:
        v, f = load_mesh(mesh)
        if not is_closed_manifold(f, v):
            v, f = repair_mesh(v, f)
            if not is_closed_manifold(f, v):
                raise HullcapError(f"{mesh}: the template mesh is not a closed manifold and could not be repaired")
        return v, f, str(mesh)
    occ, origin = _cropped_occupancy(hull)
    v, f = mesh_from_occupancy(occ, origin, hull.grid.voxel_size, target_vertices=target_vertices)
    return v, f, "hull"


def _hull_labels(centers: np.ndarray, v: np.ndarray, vlab: np.ndarray, points: np.ndarray, seg_info: dict,
                 repair: bool) -> tuple[np.ndarray, int, int]:
    """``(labels (N,), limb voxels moved, voxels the repair changed)`` of hull voxel ``centers``
    (N, 3): the nearest template vertex, limbs by their bones (:func:`limb_voxels_by_bones`, when
    the segmentation gave radii), then the extremity repair."""
    from .labelling import label_voxels, repair_extremities

    lab = label_voxels(centers, v, vlab)
    n_limb_moved = 0
    if "radius" in seg_info:
        lab, n_limb_moved = limb_voxels_by_bones(centers, lab, points, seg_info["radius"])
    changed = 0
    if repair:
        rep_lab = repair_extremities(centers, lab, points)
        changed = int(np.count_nonzero(rep_lab != lab))
        lab = rep_lab
    return lab, n_limb_moved, changed


def _check_segment_counts(counts: np.ndarray, where: str, tolerance_px: float) -> None:
    """HullcapError when a segment has no voxel (``counts`` (15,)); a warning when lopsided."""
    from .skeleton_spec import segment_names

    if np.any(counts == 0):
        empty = [segment_names()[s] for s in np.flatnonzero(counts == 0)]
        tol = tolerance_px
        raise HullcapError(f"{where}: no hull voxel took the labels {empty}; check the joints "
                           f"against the hull, and if a thin part (a hand, a foot) is missing from the hull "
                           f"itself, the calibration may be off by more than the carving tolerance ({tol} px): "
                           f"raise it (run.tolerance_px in the config, --tolerance-px for hullcap track)")
    _warn_lopsided(counts, where, tolerance_px)


def decide_max_misses(tk, frames: list[int], voxel_size: float, tolerance_px: float, max_misses):
    """``(max_misses, holes)``: the carving's misses for a take's ``frames`` (the template's and
    every tracked frame's alike). ``max_misses`` None: decided from the masks' holes
    (:func:`hullcap.carve.masks_with_holes`, with a :class:`~hullcap.errors.HullcapWarning` when
    one miss is allowed; ``holes`` its figures), else 0 or 1 as given (``holes`` None)."""
    holes = None
    if max_misses is None:
        from .carve import masks_with_holes

        holes = masks_with_holes(tk, frames, voxel_size=voxel_size, tolerance_px=tolerance_px)
        max_misses = holes["max_misses"]
        if max_misses:
            import warnings

            from .errors import HullcapWarning

            warnings.warn(f"{tk.root}: the strict hull leaves up to "
                          f"{100 * max(max(u) for u in holes['uncovered']):.1f} % of a silhouette's inside uncovered "
                          f"at frames {holes['frames']} (holes in the masks, or a calibration off by more than the "
                          f"{tolerance_px:g} px tolerance): carving every frame with one miss allowed", HullcapWarning,
                          stacklevel=3)
    elif max_misses not in (0, 1):
        raise HullcapError(f"track: max_misses must be 0, 1 or None (decide from the masks), got {max_misses!r}")
    return max_misses, holes


def _template_hull(tk, frame: int, voxel_size: float, max_misses, tolerance_px, carve_options, scene=None):
    """``(hull, options)`` of the template frame, carved by the run's rule (one for ``hullcap
    template`` and ``hullcap run``): its tolerance (None: the default) and misses (None: from the
    masks' holes over the frames from ``frame`` on), ``carve_options`` over them, ``scene``'s
    static scenery removed. carve_frame leaves out cameras whose mask is declared missing and
    names empty silhouettes."""
    from .carve import DEFAULT_TOLERANCE_PX, CarveOptions, carve_frame

    tol = DEFAULT_TOLERANCE_PX if tolerance_px is None else float(tolerance_px)
    if max_misses is None:
        max_misses, _ = decide_max_misses(tk, [f for f in tk.frames if f >= frame], voxel_size, tol, None)
    options = CarveOptions.resolve(None, carve_options, voxel_size=voxel_size, max_misses=max_misses,
                                   tolerance_px=tol)
    return carve_frame(tk, frame, options=options, remove=scene), options


def build_template(take, *, frame: int | None = None, voxel_size: float = 0.01, max_misses: int | None = 0,
                   joints=None, mesh=None, target_vertices: int = 15000, seed: int = 0,
                   segmentation: str = "auto", repair: bool = True, sample_rate: float = 0.02,
                   tolerance_px: float | None = None, subject_height: float = 0.0,
                   carve_options: Mapping | None = None, scene=None) -> Template:
    """Build the segmented template of ``take`` (the steps of the module docstring).

    Parameters
    ----------
    take : hullcap.take.Take or str or Path
        The take (or its folder).
    frame : int, optional
        Take frame number (default the first).
    voxel_size : float
        The carve's voxel edge, metres.
    max_misses : int or None
        Silhouettes a voxel may miss (the carve's); None: decided from the masks' holes as a run
        decides it (:func:`decide_max_misses` over the take's frames from ``frame`` on).
    joints : None, str, Path, mapping or ndarray
        None / ``"auto"``, ``"groundtruth"``, a joints JSON path, a mapping name -> (3,) or a
        (20, 3) array, metres (see :func:`resolve_joints`).
    mesh : str or Path, optional
        A user's closed PLY/OBJ template (metres, the take's world frame) instead of the hull's.
    target_vertices, seed : int
        The hull mesh's size after decimation; the auto-fit's and the sample's randomness.
    segmentation, repair : str, bool
        See :func:`segment_mesh`; apply :func:`hullcap.labelling.repair_extremities` to the voxel labels.
    sample_rate : float
        Fraction of the voxels in the octree sample (:func:`hullcap.sampling.octree_sample`).
    tolerance_px : float, optional
        The carving's silhouette tolerance in pixels (None: the run's,
        :data:`hullcap.carve.DEFAULT_TOLERANCE_PX`): ``hullcap template`` and ``hullcap run``
        carve the template frame alike, so both give the same automatic skeleton.
    subject_height : float
        The subject's standing height in m for the automatic fit and its plausibility check
        (0: the hull's height, which assumes the subject stands upright).
    carve_options : mapping, optional
        More :class:`hullcap.carve.CarveOptions` fields (e.g. ``{"unseen": "carve"}``) over
        these.
    scene : hullcap.carve.StaticScene, optional
        Static scenery removed from the hull (:func:`hullcap.carve.static_scene`).

    Returns
    -------
    Template
        Mesh (V vertices, F faces), labels, the 20 named points (20, 3) m, the N labelled hull
        voxels and the M-index sample; ``info`` the provenance, counts and seconds per step.

    Raises
    ------
    HullcapError
        A frame outside the take, a template mesh that is not a closed manifold, or a segment
        that no hull voxel takes.

    References
    ----------
    Paper section 2 (segmented template mesh, volumetric model, voxel labels by the nearest
    vertex) and section 3 (the octree sample, about 2 % of the voxels).
    """
    from .sampling import octree_sample
    from .skeleton_spec import segment_names
    from .take import Take, open_take

    t0 = time.perf_counter()
    tk = take if isinstance(take, Take) else open_take(take)
    frame = tk.frames[0] if frame is None else int(frame)
    if frame not in tk.frames:
        raise HullcapError(f"{tk.root}: frame {frame} is not in the take ({tk.frames[0]}..{tk.frames[-1]})")
    hull, options = _template_hull(tk, frame, voxel_size, max_misses, tolerance_px, carve_options, scene)
    t_carve = time.perf_counter()
    # the joints first: given ones are checked against the hull, and a bad file fails before meshing
    points, joints_source = resolve_joints(joints, tk, frame, hull, seed=seed, subject_height=subject_height)
    t_joints = time.perf_counter()
    v, f, mesh_source = _template_mesh(hull, mesh, target_vertices)
    t_mesh = time.perf_counter()
    vlab, seg_info = segment_mesh(v, f, points, method=segmentation)
    t_seg = time.perf_counter()
    lab, n_limb_moved, changed = _hull_labels(hull.centers, v, vlab, points, seg_info, repair)
    S = len(segment_names())
    counts = np.bincount(lab, minlength=S)
    _check_segment_counts(counts, f"{tk.root} frame {frame}", options.tolerance_px)
    rng = np.random.default_rng(seed)
    sample = octree_sample(hull.ijk, lab, rng, rate=sample_rate, n_segments=S)
    t_end = time.perf_counter()
    info = {
        "take": str(tk.root), "frame": frame, "voxel_size": hull.grid.voxel_size,
        "max_misses": hull.info.get("max_misses", max_misses), "tolerance_px": options.tolerance_px,
        **({"subject_height": float(subject_height)} if subject_height else {}),
        "joints": joints_source, "mesh": mesh_source, "segmentation": seg_info, "seed": seed,
        "n_vertices": len(v), "n_voxels": len(lab), "n_sample": len(sample),
        "voxels_per_segment": counts.tolist(), "sample_per_segment": np.bincount(lab[sample], minlength=S).tolist(),
        "repair_changed": changed, "limb_voxels_moved": n_limb_moved,
        "seconds": {"carve": t_carve - t0, "joints": t_joints - t_carve, "mesh": t_mesh - t_joints,
                    "segment": t_seg - t_mesh, "label_sample": t_end - t_seg, "total": t_end - t0},
    }
    return Template(vertices=v, faces=f, vertex_labels=vlab, points=points, voxel_ijk=hull.ijk,
                    voxel_labels=lab, sample=sample, voxel_size=hull.grid.voxel_size,
                    grid_origin=hull.grid.origin, frame=frame, info=info)


def make_template(take, out, *, joints=None, mesh=None, **build) -> Template:
    """``hullcap template``: :func:`build_template` saved into the folder ``out``, which is
    checked first (:func:`hullcap.folders.check_output_folder`: not the take, the joints file or
    the mesh, nor a folder of other files).

    Parameters
    ----------
    take, out : path
        The take folder and the template folder (``template.npz``, ``template.ply``).
    joints, mesh
        As :func:`build_template`'s (a joints path and the mesh are the folder check's inputs).
    **build
        The other keywords of :func:`build_template`.

    Returns
    -------
    Template
        The template written.
    """
    from .folders import check_output_folder

    given = [p for p in (joints, mesh) if isinstance(p, (str, Path)) and str(p) != "auto"]
    check_output_folder(out, inputs=[take, *given])
    tpl = build_template(take, joints=joints, mesh=mesh, **build)
    tpl.save(out)
    return tpl
