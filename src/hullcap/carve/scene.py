"""The scene around the subject: the capture volume, the floor, one subject, static scenery.

Per frame (:func:`clip_volume`, :func:`keep_subject`, applied by :func:`hullcap.carve.carve`):

- the capture volume (``CarveOptions.volume``): voxels whose centre lies outside it are dropped;
- the floor: voxels whose centre lies more than ``floor_margin`` below the calibration's z = 0
  are dropped (the cones below a foot on the floor meet there too);
- one subject: the largest 26-connected component is the person every camera's silhouette
  supports; components farther than ``subject_gap`` from it are dropped (another person, a
  ghost where other silhouettes' cones cross).

Per take (:func:`find_static`, :func:`static_scene`): static scenery (a chair, a stand) is what
stays occupied in at least ``static_fraction`` of frames sampled across the take. A component
of that static set is scenery only when, in at least :data:`APART_FRACTION` of the sampled
frames, it is present and apart from the moving subject: the hull's components that hold it
hold at most :data:`ATTACHED_MAX` of the frame's moving voxels (those not static), and at least
:data:`MOVING_MIN_VOLUME` of moving volume lies elsewhere. A person who stands still has no
moving part apart from their still body (nothing is removed), and one who stands still for a
while is not occupied in most frames; a chair that a walker passes is apart whenever the walker
is elsewhere. A seated person who barely moves stays attached to the chair, which is then kept
(the report says so). The accepted voxels (:class:`StaticScene`, world lattice indices) are
removed from every frame's occupancy before blob removal (:func:`hullcap.carve.carve_frame`'s
``remove``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import HullcapError
from ..volume import VoxelGrid

__all__ = [
    "APART_FRACTION",
    "ATTACHED_MAX",
    "MOVING_MIN_VOLUME",
    "StaticScene",
    "checked_carve_options",
    "clip_volume",
    "find_static",
    "keep_subject",
    "lattice",
    "run_scene",
    "save_run_scene",
    "sample_frames",
    "scene_params",
    "static_scene",
]

#: A static component is scenery when apart from the moving subject in at least this fraction of
#: the sampled frames.
APART_FRACTION = 0.5
#: ...where "apart" allows the components that hold it this fraction of the frame's moving voxels
#: (the walker's foot brushing the chair's leg).
ATTACHED_MAX = 0.1
#: ...and needs this much moving volume elsewhere, cubic metres (a sixth of an adult body): a
#: subject that moves, not the flicker of a still one's outline.
MOVING_MIN_VOLUME = 0.01


def lattice(grid: VoxelGrid) -> np.ndarray:
    """(3,) int64 world lattice index of ``grid``'s voxel (0, 0, 0): grids snapped to multiples of
    the voxel size (:func:`hullcap.volume.grid_covering`) share one lattice."""
    return np.rint(grid.origin / grid.voxel_size).astype(np.int64)


# =========================================================================== per frame

def clip_volume(vol: np.ndarray, grid: VoxelGrid, volume: np.ndarray | None, floor_margin: float | None) -> int:
    """Drop in place the voxels of ``vol`` (X, Y, Z) whose centre lies outside ``volume`` ((2, 3)
    metres, None: none) or below ``-floor_margin`` metres (None: no floor). Returns the count dropped."""
    vs, o = grid.voxel_size, grid.origin
    lo = np.zeros(3, np.int64)
    hi = np.asarray(vol.shape, np.int64)
    if volume is not None:
        # voxel i's centre o + (i + 0.5) vs lies in [v0, v1] for ceil((v0 - o)/vs - 0.5) <= i <= floor((v1 - o)/vs - 0.5)
        lo = np.maximum(lo, np.ceil((volume[0] - o) / vs - 0.5 - 1e-9).astype(np.int64))
        hi = np.minimum(hi, np.floor((volume[1] - o) / vs - 0.5 + 1e-9).astype(np.int64) + 1)
    if floor_margin is not None:
        lo[2] = max(lo[2], int(np.ceil((-floor_margin - o[2]) / vs - 0.5 - 1e-9)))
    lo = np.minimum(lo, hi)
    if np.all(lo == 0) and np.all(hi == vol.shape):
        return 0
    before = int(np.count_nonzero(vol))
    keep = vol[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]].copy()
    vol[...] = False
    vol[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = keep
    return before - int(np.count_nonzero(keep))


def keep_subject(ijk: np.ndarray, labels: np.ndarray, grid: VoxelGrid, gap: float,
                 support=None) -> tuple[np.ndarray, dict, np.ndarray]:
    """The voxels of the subject: the largest component (or the best supported, below) and those
    within ``gap`` metres of it.

    Parameters
    ----------
    ijk : ndarray
        (N, 3) int64 kept voxels.
    labels : ndarray
        (N,) int64 component of each (any ids).
    grid : VoxelGrid
    gap : float
        Metres between voxel centres.
    support : callable, optional
        ``support(ijk of a component) -> float``: the subject is the component of most support
        (:meth:`StaticScene.support`, after scenery removal: the ghosts a large piece of scenery
        leaves where its cones cross the subject's can outgrow the subject), else the largest.

    Returns
    -------
    ijk : ndarray
        (M, 3) int64, a subsequence of ``ijk``.
    dropped : dict
        ``{"components": count, "voxels": count}`` dropped.
    gone : ndarray
        (K, 3) int64 the dropped voxels.
    """
    ids, inv, sizes = np.unique(labels, return_inverse=True, return_counts=True)
    if len(ids) <= 1:
        return ijk, {"components": 0, "voxels": 0}, ijk[:0]
    from scipy.spatial import cKDTree

    big = int(np.argmax(sizes))
    if support is not None:
        # the candidates: components of at least a quarter of the largest
        cand = np.flatnonzero(sizes >= 0.25 * sizes.max())
        if len(cand) > 1:
            big = int(cand[np.argmax([support(ijk[inv == c]) for c in cand])])
    tree = cKDTree(ijk[inv == big].astype(np.float64))
    keep_comp = np.zeros(len(ids), bool)
    keep_comp[big] = True
    r = gap / grid.voxel_size
    for c in np.flatnonzero(~keep_comp):
        pts = ijk[inv == c].astype(np.float64)
        d, _ = tree.query(pts[:: max(1, len(pts) // 2000)], distance_upper_bound=r + 1e-9)
        keep_comp[c] = bool(np.isfinite(d).any())
    keep = keep_comp[inv]
    return (ijk[keep], {"components": int(np.count_nonzero(~keep_comp)), "voxels": int(np.count_nonzero(~keep))},
            ijk[~keep])


# =========================================================================== static scenery

@dataclass
class StaticScene:
    """Static scenery found across a take: voxels to remove from every frame.

    Attributes
    ----------
    voxel_size : float
        Metres.
    world : ndarray
        (N, 3) int64 world lattice indices (:func:`lattice`) of the removed voxels.
    frames : list of int
        The sampled take frames.
    components : list of dict
        Every component of the static set: ``voxels``, ``apart`` (frames apart from the moving
        subject), ``removed`` (bool), ``bounds`` ((2, 3) metres).
    unexplained : dict
        Per camera name, the mean fraction of its silhouette that the cleaned hulls of the
        sampled frames and the scenery do not cover (another person or object seen by few views).
    """

    voxel_size: float
    world: np.ndarray
    frames: list = field(default_factory=list)
    components: list = field(default_factory=list)
    unexplained: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.world = np.asarray(self.world, np.int64).reshape(-1, 3)
        self._projections: dict = {}

    @property
    def n_voxels(self) -> int:
        return len(self.world)

    @property
    def centers(self) -> np.ndarray:
        """(N, 3) world centres of the removed voxels, metres."""
        return (self.world + 0.5) * self.voxel_size

    def remove_from(self, vol: np.ndarray, grid: VoxelGrid) -> int:
        """Clear the scene's voxels in ``vol`` (``grid``'s dense occupancy, in place); the count cleared."""
        if not len(self.world):
            return 0
        if abs(grid.voxel_size - self.voxel_size) > 1e-12:
            raise HullcapError(f"static scenery found at {self.voxel_size} m voxels cannot be removed from a "
                               f"{grid.voxel_size} m grid")
        ijk = self.world - lattice(grid)
        ijk = ijk[np.all((ijk >= 0) & (ijk < vol.shape), axis=1)]
        if not len(ijk):
            return 0
        idx = tuple(ijk.T)
        n = int(np.count_nonzero(vol[idx]))
        vol[idx] = False
        return n

    def joined(self, hull):
        """``hull`` with the scene's voxels inside its grid added (what the silhouettes show: the
        coverage checks measure this, not the cleaned hull)."""
        from .hull import Hull

        ijk = self.world - lattice(hull.grid)
        ijk = ijk[np.all((ijk >= 0) & (ijk < hull.grid.shape), axis=1)]
        if not len(ijk):
            return hull
        return Hull(hull.grid, np.unique(np.vstack([hull.ijk, ijk]), axis=0), hull.info)

    def support(self, grid: VoxelGrid, cameras, masks):
        """``support(ijk) -> float``: the silhouette pixels, summed over the cameras, that the voxels
        ``ijk`` of ``grid`` cover outside the scenery's projection (the evidence for a subject
        that the scenery cannot give; a ghost of the scenery's cones has little)."""
        from .hull import Hull
        from .render import render_hull_masks

        key = tuple(c.name for c in cameras)
        proj = self._projections.get(key)
        if proj is None:
            lo = self.world.min(0)
            own = VoxelGrid(lo * self.voxel_size, self.voxel_size, self.world.max(0) - lo + 1)
            proj = self._projections[key] = render_hull_masks(Hull(own, self.world - lo), cameras)
        free = [np.asarray(m, bool) & ~p for m, p in zip(masks, proj)]

        def count(ijk: np.ndarray) -> float:
            pts = grid.centers(ijk[:: max(1, len(ijk) // 20000)])
            n = 0
            for cam, fr in zip(cameras, free):
                uv = np.round(cam.project(pts)).astype(np.int64)
                ok = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
                px = np.unique(uv[ok, 1] * cam.width + uv[ok, 0])
                n += int(np.count_nonzero(fr.ravel()[px]))
            return float(n)

        return count

    def save_npz(self, path) -> None:
        """Write ``path`` atomically: ``format`` "hullcap-scene", ``voxel_size``, ``world`` (N, 3)
        int32, ``frames``, ``components`` and ``unexplained`` as JSON."""
        from ..io_utils import json_default, save_npz

        save_npz(path, format=np.array("hullcap-scene"), voxel_size=np.array(self.voxel_size),
                 world=self.world.astype(np.int32), frames=np.asarray(self.frames, np.int64),
                 components=np.array(json.dumps(self.components, default=json_default)),
                 unexplained=np.array(json.dumps(self.unexplained, default=json_default)))

    @classmethod
    def load_npz(cls, path) -> StaticScene:
        """Read a file of :meth:`save_npz` (:class:`HullcapError` naming it when it is not one)."""
        from ..io_utils import load_npz

        z = load_npz(Path(path), "static scenery file", ["format", "voxel_size", "world", "frames"],
                     optional=["components", "unexplained"])
        if str(z["format"]) != "hullcap-scene":
            raise HullcapError(f"{path}: not a hullcap scene file (format {str(z['format'])!r})")
        try:
            return cls(float(z["voxel_size"]), np.asarray(z["world"], np.int64), [int(f) for f in z["frames"]],
                       json.loads(str(z["components"])) if "components" in z else [],
                       json.loads(str(z["unexplained"])) if "unexplained" in z else {})
        except (TypeError, ValueError) as exc:
            raise HullcapError(f"{path}: cannot be read as a scene file ({exc})") from None


def _union_box(hulls) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """``(lo, shape, keys)``: the world lattice box of all ``hulls`` and each hull's voxels in it."""
    keys = [h.ijk + lattice(h.grid) for h in hulls]
    allk = np.vstack(keys)
    lo = allk.min(0)
    return lo, allk.max(0) - lo + 1, [k - lo for k in keys]


def find_static(hulls, *, fraction: float = 0.9, apart_fraction: float = APART_FRACTION,
                attached_max: float = ATTACHED_MAX, moving_min_volume: float = MOVING_MIN_VOLUME,
                frames=None) -> StaticScene:
    """The static scenery of a take from the hulls of frames sampled across it (see the module).

    Parameters
    ----------
    hulls : sequence of Hull
        K >= 2 hulls of one voxel size (snapped grids), spread across the take.
    fraction : float
        Static: occupied in at least ``ceil(fraction * K)`` of them.
    apart_fraction, attached_max, moving_min_volume : float
        The guard (:data:`APART_FRACTION`, :data:`ATTACHED_MAX`, :data:`MOVING_MIN_VOLUME`).
    frames : list of int, optional
        The hulls' frame numbers (recorded).

    Returns
    -------
    StaticScene
    """
    from scipy import ndimage

    vs = hulls[0].grid.voxel_size
    K = len(hulls)
    if K < 2 or any(abs(h.grid.voxel_size - vs) > 1e-12 for h in hulls):
        raise HullcapError("static scenery needs at least 2 hulls of one voxel size")
    lo, shape, keys = _union_box(hulls)
    count = np.zeros(tuple(shape), np.uint16)
    for k in keys:
        count[tuple(k.T)] += 1
    static = count >= int(np.ceil(fraction * K - 1e-9))
    lab, n = ndimage.label(static, np.ones((3, 3, 3), bool))
    scene = StaticScene(vs, np.zeros((0, 3), np.int64), list(frames or []))
    if n == 0:
        return scene
    size = np.bincount(lab.ravel(), minlength=n + 1)
    apart = np.zeros(n + 1, np.int64)
    min_moving = moving_min_volume / vs ** 3
    for k in keys:
        apart += _apart_in_frame(k, shape, static, lab, size, n, attached_max, min_moving)
    removed = apart >= apart_fraction * K
    removed[0] = False
    scene.world = np.argwhere(removed[lab]) + lo
    for c in range(1, n + 1):
        w = np.argwhere(lab == c)
        scene.components.append({"voxels": int(size[c]), "apart": int(apart[c]), "removed": bool(removed[c]),
                                 "bounds": [((w.min(0) + lo) * vs).round(4).tolist(),
                                            ((w.max(0) + lo + 1) * vs).round(4).tolist()]})
    return scene


def _apart_in_frame(k, shape, static, lab, size, n: int, attached_max: float, min_moving: float) -> np.ndarray:
    """(n + 1,) 1 for each static component present and apart from the moving subject in the frame
    of voxels ``k`` (union-box indices), else 0 (see the module)."""
    from scipy import ndimage

    occ = np.zeros(tuple(shape), bool)
    occ[tuple(k.T)] = True
    flab, m = ndimage.label(occ, np.ones((3, 3, 3), bool))
    moving = occ & ~static
    mov = np.bincount(flab[moving], minlength=m + 1)
    total = int(mov.sum())
    both = static & occ
    present = np.bincount(lab[both], minlength=n + 1) >= 0.5 * size
    # the frame components touching each static component, and their moving voxels
    pairs = np.unique(np.stack([lab[both], flab[both]], 1), axis=0)
    attached = np.zeros(n + 1, np.int64)
    np.add.at(attached, pairs[:, 0], mov[pairs[:, 1]])
    ok = present & (attached <= attached_max * total) & (total - attached >= min_moving)
    ok[0] = False
    return ok.astype(np.int64)


def sample_frames(frames, n: int) -> list[int]:
    """``n`` of ``frames`` spread evenly, the first and last included (all when fewer)."""
    frames = list(frames)
    if len(frames) <= n:
        return frames
    return sorted({frames[int(np.rint(i))] for i in np.linspace(0, len(frames) - 1, n)})


def static_scene(take, frames, options) -> StaticScene:
    """The static scenery of ``take`` over ``frames``: :func:`find_static` of the hulls of
    ``options.static_frames`` frames spread across them (carved with ``options``, every
    component kept, nothing removed), with the per-camera silhouette fractions the cleaned hulls leave unexplained.

    Parameters
    ----------
    take : hullcap.take.Take
    frames : sequence of int
        The take frames of the run.
    options : CarveOptions
        The run's carving (its ``static_fraction`` and ``static_frames``).

    Returns
    -------
    StaticScene
    """
    from .frame import carve_frame
    from .render import coverage_estimate

    pick = sample_frames(frames, options.static_frames)
    # every component: scenery apart from the subject, or larger than it, must be seen
    hulls = [carve_frame(take, f, options=options.replace(single_subject=False)) for f in pick]
    if len(hulls) < 2:
        return StaticScene(options.voxel_size, np.zeros((0, 3), np.int64), pick)
    scene = find_static(hulls, fraction=options.static_fraction, frames=pick)
    miss = {c.name: [] for c in take.cameras}
    for f in sample_frames(pick, 3):
        masks = take.masks(f)
        keep = [i for i, m in enumerate(masks) if m is not None]
        cams = [take.cameras[i] for i in keep]
        hull = carve_frame(take, f, masks=masks, options=options, remove=scene) if scene.n_voxels else \
            hulls[pick.index(f)]
        for c, v in zip(cams, coverage_estimate(scene.joined(hull), cams, [masks[i] for i in keep])):
            miss[c.name].append(1.0 - float(v))
    scene.unexplained = {k: round(float(np.mean(v)), 5) for k, v in miss.items() if v}
    return scene


# =========================================================================== a run's scene

def checked_carve_options(carve_options: dict | None, voxel_size: float, tolerance_px: float,
                          who: str = "track") -> dict:
    """A run's ``carve_options`` (CarveOptions fields beside its own voxels, tolerance and misses,
    which it refuses) over :data:`~hullcap.carve.options.SCENE_DEFAULTS`, checked."""
    from .options import SCENE_DEFAULTS, CarveOptions

    given = {**SCENE_DEFAULTS, **dict(carve_options or {})}
    own = sorted(set(given) & {"voxel_size", "tolerance_px", "max_misses"})
    if own:
        raise HullcapError(f"{who}: carve_options {own} are the run's own arguments")
    try:
        CarveOptions(voxel_size=voxel_size, tolerance_px=tolerance_px, **given)
    except TypeError as exc:
        raise HullcapError(f"{who}: carve_options: {exc}") from None
    return given


def run_scene(take, frames, carve_options: dict, voxel_size: float, tolerance_px: float,
              max_misses: int) -> StaticScene | None:
    """A run's static scenery (:func:`static_scene` over its ``frames``, carved as the run
    carves); None when ``static`` is off. Nothing is written here: :func:`save_run_scene` does
    that once the run's template stands, so a run that stops at its checks leaves no file."""
    from .options import CarveOptions

    opts = CarveOptions(voxel_size=voxel_size, tolerance_px=tolerance_px, max_misses=max_misses, **carve_options)
    return static_scene(take, frames, opts) if opts.static else None


def save_run_scene(out, scene: StaticScene | None) -> StaticScene | None:
    """``scene`` saved as the run folder ``out``'s ``scene.npz`` when it removes anything (with
    the components it kept, which the report shows beside them), a stale one removed otherwise;
    returns the scene when it removes voxels, else None."""
    from ..runfolder import RunFolder

    path = RunFolder(out).scene_path
    if scene is not None and scene.n_voxels:
        scene.save_npz(path)
        return scene
    path.unlink(missing_ok=True)
    return None


def scene_params(carve_options: dict, scene: StaticScene | None) -> dict:
    """What a run's parameters (its checkpoint's fingerprint) record of its scene: the
    ``carve_options`` that differ from the take-level defaults and a digest of the removed voxels;
    nothing for a default run that removed nothing (its record stays as before)."""
    import hashlib

    from .options import SCENE_DEFAULTS, CarveOptions

    default = CarveOptions(**SCENE_DEFAULTS)
    given = {k: v for k, v in carve_options.items() if v != getattr(default, k)}
    out: dict = {"carve": given} if given else {}
    if scene is not None:
        out["static_scene"] = hashlib.sha256(np.ascontiguousarray(scene.world).tobytes()).hexdigest()[:16]
    return out
