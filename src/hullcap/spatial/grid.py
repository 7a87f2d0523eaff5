"""Candidate grids: the ``K`` nearest points of every node of a grid around a point set.

:class:`KnnGrid` is one grid (records: :mod:`hullcap.spatial.records`; built by the sweep of
:mod:`hullcap.spatial.sweep` or, for solids, :mod:`hullcap.spatial.solid`); :class:`GridPack`
builds one grid per segment into a single record array, the form the lookup kernels take
(:mod:`hullcap.spatial.lookup`, the likelihood's kernel). A query goes to its nearest node and
returns its distance to the nearest of that node's candidates: the distance to a real point, so
never below the true nearest-point distance, and equal to it whenever the query's nearest point
is among its node's candidates (for solids: nearly always within the margin). Units: metres for
points, spacings and margins; *grid units* ``(p − origin) / spacing``.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

from ..errors import HullcapError
from ..volume import row_bounds
from .records import FINE_WORDS, K, LATTICE_MAX, LATTICE_WORDS, aligned_records, decode_records, record_scale
from .solid import balanced_bins, solid_from_points, solid_pack_kernel
from .sweep import knn_kernel

__all__ = ["DEFAULT_MARGIN", "DEFAULT_SPACING", "GridPack", "KnnGrid", "off_lattice"]

#: Node spacing (metres) of the candidate grids of sample sets (the likelihood's default).
DEFAULT_SPACING = 0.02
#: How far (metres) a grid reaches beyond its points (the likelihood's default for sample sets).
DEFAULT_MARGIN = 0.06
# Above this many points a set on the node lattice is treated as a solid (see solid_records).
_SOLID_MIN_POINTS = 256


@njit(cache=True)
def off_lattice(P, lo, h):
    """max over points P (M, 3) of |(P − lo)/h − rint((P − lo)/h)|: 0 for nodes of the lattice."""
    worst = 0.0
    for q in range(P.shape[0]):
        for e in range(3):
            u = (P[q, e] - lo[e]) / h
            worst = max(worst, abs(u - np.rint(u)))
    return worst


class KnnGrid:
    """The ``K`` (4) nearest points of every node of a grid around a point set.

    Parameters
    ----------
    points : (M, 3) ndarray
        The point set, metres (M ≥ 1).
    spacing : float
        Metres between nodes.
    margin : float
        Metres the grid reaches beyond the points' bounding box.
    records : (X·Y·Z, W) uint32 ndarray, optional
        Array to fill (a slice of a pack of grids; its W chooses the format, lattice only for a
        set on the lattice).

    Attributes
    ----------
    origin : (3,) ndarray
        Node (0, 0, 0), metres, on the lattice of spacing ``spacing`` through the first point.
    spacing : float
        Metres.
    shape : (3,) ndarray of int
        Node counts (each ≥ 2).
    records : (X·Y·Z, W) uint32 ndarray
        Row ``(i·Y + j)·Z + l`` holds the node's 4 nearest points in grid units
        ``(p − origin) / spacing`` (:meth:`candidates` decodes them), nearest first (a set of
        fewer than 4 points repeats its nearest).
    scale : float
        Record units per grid unit (1 for lattice records).

    Notes
    ----- Points on the node lattice
    (voxel centres) in a grid of up to 1024 nodes an axis get *lattice* records (W = 4, 16 bytes:
    integer node coordinates, ``scale`` 1); other sets *fine* records (W = 8, 32 bytes: uint16
    counts of 1/``scale`` grid units, :func:`~hullcap.spatial.records.store_record`; ``scale``
    :func:`~hullcap.spatial.records.record_scale`, 1024 for
    grids of up to 64 nodes an axis, halved for each doubling beyond). A set of more than 256
    points all on the node lattice is a *solid* (:func:`solid_records`): a node that is one of
    the points holds itself 4 times (the exact answer for every query nearest to it), any other
    node its nearest point and the nearest of its face neighbours' nearest points.
    """

    def __init__(self, points, spacing: float = DEFAULT_SPACING, margin: float = DEFAULT_MARGIN, *,
                 records: np.ndarray | None = None, _layout=None, _solid: bool | None = None,
                 _lattice: bool | None = None, _deferred: bool = False):
        # _layout / _solid / _lattice: what :class:`GridPack` already computed for this set;
        # _deferred: a solid whose records the pack fills (:func:`solid_pack_kernel`)
        P, h, lo, shape = self.layout(points, spacing, margin) if _layout is None else _layout
        self.origin, self.spacing, self.shape = lo, h, shape
        n_nodes = int(np.prod(shape))
        if _lattice is None:
            _lattice = self._on_lattice(P, lo, h)
        if records is None:
            records = aligned_records(n_nodes, words=self._words(_lattice, shape))
        elif (records.shape not in ((n_nodes, FINE_WORDS), (n_nodes, LATTICE_WORDS)) or records.dtype != np.uint32
              or (records.shape[1] == LATTICE_WORDS and self._words(_lattice, shape) != LATTICE_WORDS)):
            raise HullcapError(f"candidate grid: records must be ({n_nodes}, {FINE_WORDS}) uint32, or ({n_nodes}, "
                               f"{LATTICE_WORDS}) for points on the node lattice of a grid of at most {LATTICE_MAX} nodes an axis")
        self.records = records
        self.scale = 1.0 if records.shape[1] == LATTICE_WORDS else record_scale(shape)
        if _solid is None:
            _solid = self._is_solid(len(P), _lattice)
        if _solid and _deferred:
            return
        if _solid:
            solid_from_points(np.ascontiguousarray(P), np.asarray(lo, np.float64), float(h), int(shape[0]),
                               int(shape[1]), int(shape[2]), K, self.records)
            return
        q = ((P - lo) / h).astype(np.float32)
        q = q[np.argsort(q[:, 2], kind="stable")]
        knn_kernel(q[:, 0].copy(), q[:, 1].copy(), q[:, 2].copy(), int(shape[0]), int(shape[1]), int(shape[2]),
                    K, self.records)

    @staticmethod
    def _words(on_lattice: bool, shape) -> int:
        """Record width of a grid of ``shape`` nodes: lattice records (4 words) for points on
        its node lattice in at most 1024 nodes an axis, else fine ones (8)."""
        return LATTICE_WORDS if on_lattice and int(np.max(shape)) <= LATTICE_MAX else FINE_WORDS

    @staticmethod
    def _is_solid(n_points: int, on_lattice: bool) -> bool:
        """Whether a set is built as a solid: more than 256 points, all on the node lattice."""
        return on_lattice and n_points > _SOLID_MIN_POINTS

    @staticmethod
    def _on_lattice(P, lo, h) -> bool:
        """Whether points P all lie on the nodes of the lattice of origin lo and spacing h (voxel
        centres of that spacing)."""
        P = np.ascontiguousarray(P, dtype=np.float64).view()
        P.flags.writeable = False  # always read-only (hull points are): one kernel specialisation
        return off_lattice(P, np.asarray(lo, np.float64), float(h)) < 1e-4

    @staticmethod
    def layout(points, spacing: float, margin: float):
        """``(points (M, 3) float64, spacing, origin (3,), shape (3,))`` of the grid around
        ``points``: nodes on the lattice through the first point, so that points on a voxel
        lattice of this spacing (hull voxel centres) sit on nodes, where lookups are exact."""
        P = np.asarray(points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
            raise HullcapError(f"candidate grid: need (M ≥ 1, 3) points, got {P.shape}")
        if not (np.isfinite(spacing) and spacing > 0):
            raise HullcapError(f"candidate grid spacing {spacing!r} m must be positive")
        if not (np.isfinite(margin) and margin >= 0):
            raise HullcapError(f"candidate grid margin {margin!r} m must be ≥ 0")
        h = float(spacing)
        pmin, pmax = row_bounds(np.ascontiguousarray(P))
        lo = P[0] + np.floor((pmin - margin - P[0]) / h) * h
        shape = np.maximum(np.ceil((pmax + margin - lo) / h - 1e-9).astype(np.int64) + 1, 2)
        if shape.max() > 65536:  # the records' uint16 coordinates
            raise HullcapError(f"candidate grid of {shape.tolist()} nodes: at most 65536 an axis "
                               f"(points spread over {float((pmax - pmin).max()):.1f} m at {h} m spacing)")
        return P, h, lo, shape

    @property
    def n_nodes(self) -> int:
        return int(np.prod(self.shape))

    def query(self, x) -> np.ndarray:
        """Distance (M,) metres from each point ``x`` (M, 3) to the nearest of its nearest node's k
        points (the kernel's rule, in float64 numpy; nodes clamped to the grid)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        u = (x - self.origin) / self.spacing
        node = np.floor(np.clip(u, 0, self.shape - 1) + 0.5).astype(np.int64)
        g = (node[:, 0] * self.shape[1] + node[:, 1]) * self.shape[2] + node[:, 2]
        cand = self.candidates(g)
        return np.sqrt(((cand - u[:, None, :]) ** 2).sum(-1).min(1)) * self.spacing

    def candidates(self, nodes=None) -> np.ndarray:
        """The 4 candidates (n, 4, 3) float64 grid units of flat node indices ``nodes`` (n,)
        (None: every node), decoded from :attr:`records`."""
        r = self.records if nodes is None else self.records[np.asarray(nodes, dtype=np.int64)]
        return decode_records(r, self.scale)


class GridPack:
    """The segments' grids built into one record array, the form the lookup kernels take.

    Parameters
    ----------
    sets : list
        Per segment ``(points (M, 3) metres, spacing m, margin m)``, or None (a segment that is
        never looked up).
    spare : (n, W) uint32 ndarray, optional
        A record array no longer in use (the last frame's :attr:`buffer`), reused when large
        enough.
    lattice : bool
        Lattice records where every grid can hold them (False: fine records always).

    Attributes
    ----------
    grids : list of KnnGrid or None
        Per segment its grid (a view of :attr:`records`).
    records, flat : uint32 ndarray
        All records (nodes, W) and the same flat; :attr:`buffer` the whole allocation.
    words : int
        The record format's width (8 fine, 4 lattice).
    offset, shape, origin, spacing : ndarray
        Per segment its first record row (S,), node counts (S, 3), origin (S, 3) metres,
        spacing (S,) metres (placeholders for segments without a grid).
    """

    def __init__(self, sets: list, spare: np.ndarray | None = None, lattice: bool = True):
        # spare: a record array no longer in use (the last frame's); reused when large enough,
        # which spares the page faults of a fresh allocation of tens of MB per frame
        S = len(sets)
        self.shape = np.full((S, 3), 2, np.int64)
        self.origin = np.zeros((S, 3))
        self.spacing = np.ones(S)
        sizes = np.zeros(S, np.int64)
        solid = [False] * S
        on_lattice = [True] * S
        layouts = [None] * S
        for s, spec in enumerate(sets):
            if spec is not None:
                layouts[s] = KnnGrid.layout(*spec)
                P, self.spacing[s], self.origin[s], self.shape[s] = layouts[s]
                sizes[s] = int(np.prod(self.shape[s]))
                on_lattice[s] = KnnGrid._on_lattice(P, self.origin[s], self.spacing[s])
                solid[s] = KnnGrid._is_solid(len(P), on_lattice[s])
        # one record format for the pack: lattice records when every grid can hold them
        fits = all(KnnGrid._words(on_lattice[s], self.shape[s]) == LATTICE_WORDS for s in range(S) if sets[s] is not None)
        self.words = LATTICE_WORDS if lattice and fits else FINE_WORDS
        self.offset = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        if sizes.sum() * self.words >= 2**31:  # word offsets are int32 in the kernel
            raise HullcapError(f"likelihood grids too large ({int(sizes.sum())} nodes): use a coarser spacing")
        n = max(int(sizes.sum()), 1)
        if spare is not None and len(spare) >= n and spare.shape[1] == self.words:
            buf = spare  # every node's record is written below: no zeroing needed
        else:
            # room to grow: the next frame's hull is rarely much larger
            buf = aligned_records(n if spare is None else int(1.25 * n), zero=spare is None, words=self.words)
        self.buffer = buf  # the whole array, the next pack's spare
        self.records = buf[:n]
        # each grid fills its own slice of the pack (one copy of the records, none made); the
        # solids all in one parallel kernel, the few small point sets by the sweep
        self.grids = [None if sets[s] is None else
                      KnnGrid(*sets[s], records=self.records[self.offset[s]:self.offset[s] + sizes[s]],
                              _layout=layouts[s], _solid=solid[s], _lattice=on_lattice[s],
                              _deferred=True)
                      for s in range(S)]
        todo = [s for s in range(S) if solid[s]]
        if todo:
            pts = [np.ascontiguousarray(layouts[s][0], dtype=np.float64) for s in todo]
            start = np.concatenate([[0], np.cumsum([len(p) for p in pts])]).astype(np.int64)
            order, bin_start = balanced_bins(sizes[todo], min(numba.get_num_threads(), len(todo)))
            solid_pack_kernel(np.concatenate(pts), start, self.origin[todo].copy(), self.spacing[todo].copy(),
                               self.shape[todo].copy(), self.offset[todo].copy(), order, bin_start, K,
                               self.records)
        self.flat = self.records.reshape(-1)

    @property
    def n_nodes(self) -> int:
        return int(sum(g.n_nodes for g in self.grids if g is not None))

    @property
    def nbytes(self) -> int:
        return int(self.records.nbytes)
