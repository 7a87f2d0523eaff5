"""LBS by the tracked pose and silhouette-constrained Laplacian deformation (paper eqs. 10, 11).

Eq. 10: :func:`pose_template` is linear blend skinning of the template by the 15 segment
transforms (rest world → posed world, as :meth:`hullcap.skeleton.Skeleton.fk` gives them).

Eq. 11: :func:`deform_to_silhouettes` solves, ``iterations`` times (the paper: 8),

    argmin_V ||L V − δ||² + α ||C V − q||²

with ``δ = L V_s`` the Laplacian coordinates of the skinned input mesh ``V_s`` and one constraint
row per rim correspondence. An iteration renders the current mesh into every camera, finds its
rim vertices (:func:`~hullcap.surface.rims.rim_correspondences`), pairs each with the observed
silhouette contour along its 2D normal and constrains it to the nearest point of the camera ray
through that contour point (Vlasic et al. 2008, Gall et al. 2009). Then the three coordinates are
solved (one matrix, 3 right-hand sides).

Choices where the paper is silent (the measurements behind them: docs/design-notes/surface.md):

- **Which Laplacian, and the scale of α.** ``L`` is the intrinsic-Delaunay cotan Laplacian of the
  template at rest (robust-laplacian), with its rows divided by their diagonal: row ``i`` of
  ``L V`` is ``v_i`` minus the cotan-weighted mean of its neighbours, in metres. Both terms of
  eq. 11 are then squared metres per row, so α is dimensionless: it means the same whatever the
  units or the size of the mesh. α is the weight of one (vertex, camera) rim constraint against
  one vertex's Laplacian row. The operator is the template's (fixed topology, computed once):
  ``δ`` comes from each frame's skinned mesh, so it carries the pose. The default α = 0.01 is
  the paper's.
- **Null space.** ``L`` annihilates translations; a tiny proximity term
  ``ε ||V − V_s||²`` (``ε = 1e-6 α`` per vertex) keeps the system definite when few rims match.
- **Solving.** ``C`` selects vertices, so ``CᵀC`` is diagonal (constraint counts) and only the
  diagonal of the normal equations ``(LᵀL + α CᵀC + ε I) V = Lᵀδ + α Cᵀq + ε V_s`` changes with
  the rims: the sparsity pattern never changes. :class:`SilhouetteDeformer` computes a
  fill-reducing ordering (SuperLU's symmetric minimum degree) and the symbolic analysis of a
  supernodal Cholesky factorization (:mod:`hullcap.surface.cholesky`) once; each iteration only
  adds the diagonal and refactorizes numerically (the matrix is symmetric positive definite),
  then solves the 3 right-hand sides. ``solver="superlu"`` keeps SuperLU's LU in the same
  ordering (numeric refactorization, diagonal pivots), the reference path.
- **Factorizations per frame.** A factorization is the stage's dominant cost, and between two
  iterations only the diagonal moves (the rims shift by a few vertices). With
  ``refactor_every = k > 1`` the system is factorized exactly at iterations ``0, k, 2k, …`` and
  the iterations between solve theirs by ``cg_steps`` steps of conjugate gradients started from
  the previous iteration's vertices and preconditioned by the last factorization
  (:func:`pcg_solve`: ``P⁻¹A − I`` has the rank of the diagonal change). That is faster but
  leaves the silhouettes a little less well fitted (the solves lag behind, the next rims follow),
  so the default, ``refactor_every = 1``, factorizes every iteration.

Also here: the silhouette mismatch metric and point-to-surface distances.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from numba import njit

from ..cameras import Camera
from ..errors import HullcapError
from ..render import render_silhouettes
from ..skinning import lbs
from .cholesky import CholeskyFactor, SupernodalCholesky
from .rims import Rims, as_field, rims_all

__all__ = [
    "pose_template",
    "DeformInfo",
    "SilhouetteDeformer",
    "deform_to_silhouettes",
    "pcg_solve",
    "silhouette_mismatch",
    "surface_distance",
    "closest_on_triangles_reference",
]


def pose_template(vertices: np.ndarray, W, T: np.ndarray) -> np.ndarray:
    """Linear blend skinning of the template: ``v*_j = Σ_i w_j^i T_i v_j``.

    Parameters
    ----------
    vertices : (V, 3) ndarray
        The template at rest, metres.
    W : (V, 15) ndarray or sparse matrix
        Skin weights (:func:`hullcap.surface.weights.skin_weights`), rows summing to 1.
    T : (15, 4, 4) or (F, 15, 4, 4) ndarray
        Segment transforms (rest world → posed world, :meth:`hullcap.skeleton.Skeleton.fk`).

    Returns
    -------
    (V, 3) or (F, V, 3) ndarray
        The skinned vertices, metres.

    References
    ----------
    Paper section 6.1, eq. 10.
    """
    return lbs(vertices, W, T)


# --------------------------------------------------------------------------------- solver
def _row_normalized_laplacian(vertices, faces):
    import robust_laplacian

    L, _ = robust_laplacian.mesh_laplacian(np.asarray(vertices, float), np.asarray(faces, np.int64))
    L = sp.csr_matrix(L)
    dg = L.diagonal()
    if np.any(dg <= 0):
        raise HullcapError("surface deformation: the mesh has isolated vertices (zero Laplacian rows)")
    return (sp.diags(1.0 / dg) @ L).tocsr()


@dataclass
class DeformInfo:
    """What one :meth:`SilhouetteDeformer.deform` did.

    constraints: per iteration, the (vertex, camera) constraint rows; mean_offset_px: their mean
    |offset| (px) before that iteration's solve; t_render, t_match, t_solve: seconds spent
    rendering silhouettes, finding correspondences (including the contour fields), and
    building, factorizing and solving the system; factorizations, cg_steps: how many of each;
    rendered_input: the input mesh's silhouettes (H, W) bool per camera, None where unused or
    with no iteration (rendered by the first iteration, closed: reusable for its mismatch).
    """

    constraints: list = field(default_factory=list)
    mean_offset_px: list = field(default_factory=list)
    t_render: float = 0.0
    t_match: float = 0.0
    t_solve: float = 0.0
    factorizations: int = 0
    cg_steps: int = 0
    rendered_input: list | None = None


class SilhouetteDeformer:
    """Eq. 11 for one template topology, reused frame after frame (:meth:`deform`).

    Parameters
    ----------
    vertices : (V, 3) ndarray
        The template at rest, metres (its cotan Laplacian, rows normalized, is the operator ``L``).
    faces : (F, 3) int ndarray
    alpha : float
        Eq. 11's α: weight of a silhouette constraint row against a Laplacian row (see the
        module docstring; the paper's 0.01).
    iterations : int
        Render → match → solve rounds per frame (the paper's 8).
    max_distance_px, step_px, min_slope : float
        The rim search (:func:`rim_correspondences`), pixels and unitless.
    closed : bool
        The mesh is closed and outward (the silhouettes render front faces only).
    kernel : str
        ``"numba"`` or ``"numpy"`` rim search.
    refactor_every, cg_steps : int
        Factorize the system every ``refactor_every`` iterations (1: every one) and solve the
        iterations between by ``cg_steps`` warm-started, preconditioned CG steps (module docstring).
    solver : str
        ``"cholesky"`` (supernodal, :mod:`hullcap.surface.cholesky`) or ``"superlu"`` (the
        reference): how :meth:`factorize` factorizes. :attr:`cholesky` holds the Cholesky's
        symbolic analysis (:class:`~hullcap.surface.cholesky.SupernodalCholesky`; None for SuperLU).

    References
    ----------
    Paper section 6.2, eq. 11 (rims after the paper's [1] Vlasic et al. and [2] Gall et al.).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, alpha: float = 0.01,
                 iterations: int = 8, max_distance_px: float = 12.0, step_px: float = 0.5,
                 min_slope: float = 0.3, closed: bool = True, kernel: str = "numba",
                 refactor_every: int = 1, cg_steps: int = 3, solver: str = "cholesky"):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise HullcapError(f"surface deformation: need vertices (V, 3) and faces (F, 3), got {v.shape}, {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise HullcapError("surface deformation: face indices out of range")
        if not alpha > 0:
            raise HullcapError(f"surface deformation: alpha must be positive, got {alpha}")
        if iterations < 0:
            raise HullcapError(f"surface deformation: iterations must be >= 0, got {iterations}")
        if not (max_distance_px > 0 and step_px > 0):
            raise HullcapError("surface deformation: max_distance_px and step_px must be positive")
        if kernel not in ("numba", "numpy"):
            raise HullcapError(f"surface deformation: kernel must be 'numba' or 'numpy', got {kernel!r}")
        if solver not in ("cholesky", "superlu"):
            raise HullcapError(f"surface deformation: solver must be 'cholesky' or 'superlu', got {solver!r}")
        self.solver = solver
        if int(refactor_every) < 1 or int(cg_steps) < 1:
            raise HullcapError(f"surface deformation: refactor_every and cg_steps must be >= 1, got "
                               f"{refactor_every}, {cg_steps}")
        self.refactor_every = int(refactor_every)
        self.cg_steps = int(cg_steps)
        self.faces = np.ascontiguousarray(f)
        self.n = len(v)
        self.alpha = float(alpha)
        self.iterations = int(iterations)
        self.max_distance_px = float(max_distance_px)
        self.step_px = float(step_px)
        self.min_slope = float(min_slope)
        self.closed = bool(closed)
        self.kernel = kernel
        self.eps = 1e-6 * self.alpha
        self.L = _row_normalized_laplacian(v, f)
        self.Lt = self.L.T.tocsr()
        # (LᵀL)_ii = Σ_k L_ki² ≥ 1 (unit diagonal of L): every diagonal entry is stored
        LtL = (self.Lt @ self.L).tocsc()
        self.LtL = LtL.tocsr()  # the products of the CG steps
        # the fill-reducing ordering depends on the pattern only: compute it once
        lu = sla.splu((LtL + sp.eye(self.n)).tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
        self.perm = np.argsort(lu.perm_c)
        Ap = LtL[self.perm][:, self.perm].tocsc()
        Ap.sort_indices()
        self._Ap = Ap
        # positions of the diagonal entries in Ap.data
        rows = Ap.indices
        cols = np.repeat(np.arange(self.n), np.diff(Ap.indptr))
        dpos = np.flatnonzero(rows == cols)
        if len(dpos) != self.n:
            raise HullcapError("surface deformation: Laplacian without a full diagonal")
        self._diag_pos = dpos[np.argsort(cols[dpos])]
        LtL.sort_indices()
        self._LtLc = LtL
        lcols = np.repeat(np.arange(self.n), np.diff(LtL.indptr))
        self._cdiag = np.flatnonzero(LtL.indices == lcols)  # the diagonal in LtL's own order, by column
        self.cholesky = SupernodalCholesky(LtL, self.perm) if solver == "cholesky" else None

    def factorize(self, diag: np.ndarray):
        """Factor of ``LᵀL + diag(diag)`` in the kept ordering (solve with :meth:`solve`)."""
        if self.cholesky is not None:
            data = self._LtLc.data.copy()
            data[self._cdiag] += diag
            return self.cholesky.factorize(data)
        data = self._Ap.data.copy()
        data[self._diag_pos] += diag[self.perm]
        A = sp.csc_matrix((data, self._Ap.indices, self._Ap.indptr), shape=self._Ap.shape)
        return sla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True, "Equil": False})

    def solve(self, lu, rhs: np.ndarray) -> np.ndarray:
        """``(LᵀL + diag)⁻¹ rhs`` (n, 3) by a factor of :meth:`factorize`."""
        if isinstance(lu, CholeskyFactor):
            return lu.solve(rhs)
        x = np.empty_like(rhs)
        x[self.perm] = lu.solve(np.ascontiguousarray(rhs[self.perm]))
        return x

    def contour_fields(self, cameras: Sequence[Camera], masks: Sequence) -> list:
        """Prepared :class:`ContourField` per camera (None stays None): reusable across calls."""
        out = []
        for cam, m in zip(cameras, masks):
            if m is not None:
                m = as_field(m, self.max_distance_px)
                if m.shape != (cam.height, cam.width):
                    raise HullcapError(f"camera {cam.name}: mask of shape {m.shape}, expected "
                                       f"({cam.height}, {cam.width})")
            out.append(m)
        return out

    def match(self, v: np.ndarray, cameras: Sequence[Camera], fields: Sequence,
              info: DeformInfo | None = None) -> list[Rims | None]:
        """Rim correspondences of the mesh ``v (V, 3)`` in every camera with a field (else None)."""
        info = info if info is not None else DeformInfo()
        used = [i for i, m in enumerate(fields) if m is not None]
        t0 = time.perf_counter()
        cams = [cameras[i] for i in used]
        rendered = render_silhouettes(v, self.faces, cams, closed=self.closed) if used else []
        t1 = time.perf_counter()
        rims = rims_all(v, self.faces, cams, [fields[i] for i in used], rendered,
                        max_distance_px=self.max_distance_px, step_px=self.step_px,
                        min_slope=self.min_slope, kernel=self.kernel)
        out: list[Rims | None] = [None] * len(cameras)
        for i, r in zip(used, rims):
            out[i] = r
        info.t_render += t1 - t0
        info.t_match += time.perf_counter() - t1
        if info.rendered_input is None:
            info.rendered_input = [None] * len(cameras)
            for i, r in zip(used, rendered):
                info.rendered_input[i] = r
        return out

    def deform(self, vertices: np.ndarray, cameras: Sequence[Camera], masks: Sequence,
               *, iterations: int | None = None) -> tuple[np.ndarray, DeformInfo]:
        """Deform the skinned mesh towards the silhouettes (eq. 11, ``iterations`` rounds).

        Parameters
        ----------
        vertices : (V, 3) ndarray
            The skinned mesh (eq. 10), metres: ``V_s``, whose Laplacian coordinates are ``δ``.
        cameras : sequence of Camera
            C cameras.
        masks : sequence
            C observed masks (H, W) bool (None: camera unused) or prepared
            :class:`ContourField` objects.
        iterations : int, optional
            Overrides the deformer's.

        Returns
        -------
        vertices : (V, 3) ndarray
            The deformed vertices, metres.
        info : DeformInfo

        References
        ----------
        Paper section 6.2, eq. 11.
        """
        vs = np.asarray(vertices, dtype=np.float64)
        if vs.shape != (self.n, 3):
            raise HullcapError(f"surface deformation: vertices of shape {vs.shape}, expected ({self.n}, 3)")
        cameras = list(cameras)
        if len(masks) != len(cameras):
            raise HullcapError(f"surface deformation: {len(masks)} masks for {len(cameras)} cameras")
        info = DeformInfo()
        t0 = time.perf_counter()
        fields = self.contour_fields(cameras, masks)
        info.t_match += time.perf_counter() - t0
        t0 = time.perf_counter()
        base_rhs = self.Lt @ (self.L @ vs) + self.eps * vs
        info.t_solve += time.perf_counter() - t0
        v, lu = vs.copy(), None
        for it in range(self.iterations if iterations is None else int(iterations)):
            rims = [r for r in self.match(v, cameras, fields, info) if r is not None]
            t0 = time.perf_counter()
            ids = np.concatenate([r.vertex_ids for r in rims] + [np.zeros(0, np.int64)])
            tg = np.concatenate([r.targets for r in rims] + [np.zeros((0, 3))])
            offs = np.concatenate([r.offset_px for r in rims] + [np.zeros(0)])
            info.constraints.append(int(len(ids)))
            info.mean_offset_px.append(float(np.abs(offs).mean()) if len(offs) else 0.0)
            diag = np.full(self.n, self.eps)
            diag += self.alpha * np.bincount(ids, minlength=self.n)
            rhs = base_rhs.copy()
            for k in range(3):
                rhs[:, k] += self.alpha * np.bincount(ids, weights=tg[:, k], minlength=self.n)
            if it % self.refactor_every == 0:
                lu = self.factorize(diag)
                v = self.solve(lu, rhs)
                info.factorizations += 1
            else:
                v = pcg_solve(self.LtL, diag, rhs, v, partial(self.solve, lu), self.cg_steps)
                info.cg_steps += self.cg_steps
            info.t_solve += time.perf_counter() - t0
        return v, info


def pcg_solve(M, diag: np.ndarray, rhs: np.ndarray, x0: np.ndarray, precondition, steps: int) -> np.ndarray:
    """``steps`` preconditioned conjugate-gradient steps on ``(M + diag(diag)) X = rhs`` from ``x0``.

    M (n, n) sparse symmetric, diag (n,), rhs and x0 (n, k): the k columns are independent
    systems run side by side (their own step lengths); precondition(r (n, k)) -> (n, k) applies
    an SPD approximation of the inverse (a factorization of a nearby matrix). A column whose
    residual vanishes stops where it is. Returns X (n, k).
    """
    x = np.array(x0, dtype=np.float64)
    d = diag[:, None]
    r = rhs - (M @ x + d * x)
    z = precondition(r)
    p = z.copy()
    rz = np.einsum("ij,ij->j", r, z)
    for _ in range(int(steps)):
        Ap = M @ p + d * p
        pAp = np.einsum("ij,ij->j", p, Ap)
        live = (pAp > 0) & (rz > 0)
        if not live.any():
            break
        a = np.where(live, rz / np.where(live, pAp, 1.0), 0.0)
        x += a * p
        r -= a * Ap
        z = precondition(r)
        rz_new = np.einsum("ij,ij->j", r, z)
        beta = np.where(live, rz_new / np.where(rz > 0, rz, 1.0), 0.0)
        p = z + beta * p
        rz = rz_new
    return x


def deform_to_silhouettes(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera],
                          masks: Sequence, *, alpha: float = 0.01, iterations: int = 8,
                          deformer: SilhouetteDeformer | None = None, return_info: bool = False,
                          **kw):
    """Deform a skinned mesh to match observed silhouettes.

    Parameters
    ----------
    vertices : (V, 3) ndarray
        The skinned mesh, metres.
    faces : (F, 3) int ndarray
    cameras : sequence of Camera
        C cameras.
    masks : sequence
        C masks (H, W) bool (None: unused camera).
    alpha, iterations, **kw
        Configure a deformer built on these vertices (see :class:`SilhouetteDeformer`).
    deformer : SilhouetteDeformer, optional
        Built once on the template, to reuse its Laplacian and ordering frame after frame (then
        its alpha and settings apply; ``iterations`` still does).
    return_info : bool
        Also return the :class:`DeformInfo`.

    Returns
    -------
    (V, 3) ndarray
        The deformed vertices, metres (and the :class:`DeformInfo` with ``return_info``).

    References
    ----------
    Paper section 6.2, eq. 11.
    """
    if deformer is None:
        deformer = SilhouetteDeformer(vertices, faces, alpha=alpha, iterations=iterations, **kw)
    elif not np.array_equal(deformer.faces, np.asarray(faces, dtype=np.int64)):
        raise HullcapError("surface deformation: the deformer was built for another mesh topology")
    v, info = deformer.deform(vertices, cameras, masks, iterations=iterations)
    return (v, info) if return_info else v


def silhouette_mismatch(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera],
                        masks: Sequence, *, closed: bool = False,
                        rendered: Sequence | None = None) -> tuple[np.ndarray, float]:
    """``|projected XOR observed| / |observed|`` per camera (C,) and their mean.

    vertices (V, 3) m, faces (F, 3); masks: C observed masks (H, W) bool; a camera whose mask is
    None (or empty) gets NaN and is left out of the mean. closed: see
    :func:`hullcap.render.render_silhouettes`. rendered: the mesh's silhouettes already rendered
    in these cameras (C masks, None where a mask is None; :attr:`DeformInfo.rendered_input`),
    used instead of rendering again.
    """
    cameras = list(cameras)
    if len(masks) != len(cameras):
        raise HullcapError(f"silhouette_mismatch: {len(masks)} masks for {len(cameras)} cameras")
    if rendered is None:
        rendered = render_silhouettes(vertices, faces, cameras, closed=closed)
    elif len(rendered) != len(cameras):
        raise HullcapError(f"silhouette_mismatch: {len(rendered)} rendered silhouettes for {len(cameras)} cameras")
    out = np.full(len(cameras), np.nan)
    for i, (cam, m, r) in enumerate(zip(cameras, masks, rendered)):
        if m is None:
            continue
        m = np.asarray(m, dtype=bool)
        if r is None or m.shape != r.shape:
            raise HullcapError(f"camera {cam.name}: mask of shape {m.shape}, expected {np.shape(r)}")
        area = int(np.count_nonzero(m))
        if area:
            out[i] = np.count_nonzero(m ^ r) / area
    valid = np.isfinite(out)
    return out, float(out[valid].mean()) if valid.any() else float("nan")


# --------------------------------------------------------------------------------- distances
def closest_on_triangles_reference(p, a, b, c):
    """Closest points (N, 3) on triangles (a, b, c) (N, 3 each) to points p (N, 3) (Ericson, RTCD 5.1.5).

    The numpy twin of :func:`_nearest_distance_kernel`: interior solution, then the edge cases
    ab, ac, bc, then the vertices a, b, c, a later case overriding an earlier one."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = va + vb + vc
        v = vb / den
        w = vc / den
        out = a + ab * v[:, None] + ac * w[:, None]  # interior
        # edges
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = d1 / (d1 - d3)
        out[m] = (a + t[:, None] * ab)[m]
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = d2 / (d2 - d6)
        out[m] = (a + t[:, None] * ac)[m]
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[m] = (b + t[:, None] * (c - b))[m]
    # vertices
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _nearest_distance_kernel(p, v, f, idx, best):
    """Numba twin of :func:`closest_on_triangles_reference` over candidate lists: ``best[i]`` is
    the least distance (m) from ``p[i]`` to the triangles ``f[idx[i, :]]`` of ``v``.

    The same expressions in the same order as the reference (which overrides the interior
    solution by the edge and vertex cases, in that order), so the distances agree to rounding;
    a degenerate triangle whose distance is NaN is passed over (the reference's minimum would
    be NaN).
    """
    n, k = idx.shape
    for i in range(n):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        bi = np.inf
        for j in range(k):
            t0, t1, t2 = f[idx[i, j], 0], f[idx[i, j], 1], f[idx[i, j], 2]
            ax, ay, az = v[t0, 0], v[t0, 1], v[t0, 2]
            bx, by, bz = v[t1, 0], v[t1, 1], v[t1, 2]
            cx, cy, cz = v[t2, 0], v[t2, 1], v[t2, 2]
            abx, aby, abz = bx - ax, by - ay, bz - az
            acx, acy, acz = cx - ax, cy - ay, cz - az
            d1 = abx * (px - ax) + aby * (py - ay) + abz * (pz - az)
            d2 = acx * (px - ax) + acy * (py - ay) + acz * (pz - az)
            d3 = abx * (px - bx) + aby * (py - by) + abz * (pz - bz)
            d4 = acx * (px - bx) + acy * (py - by) + acz * (pz - bz)
            d5 = abx * (px - cx) + aby * (py - cy) + abz * (pz - cz)
            d6 = acx * (px - cx) + acy * (py - cy) + acz * (pz - cz)
            va = d3 * d6 - d5 * d4
            vb = d5 * d2 - d1 * d6
            vc = d1 * d4 - d3 * d2
            den = va + vb + vc
            sv, sw = vb / den, vc / den
            qx, qy, qz = ax + abx * sv + acx * sw, ay + aby * sv + acy * sw, az + abz * sv + acz * sw
            if vc <= 0 and d1 >= 0 and d3 <= 0:
                t = d1 / (d1 - d3)
                qx, qy, qz = ax + t * abx, ay + t * aby, az + t * abz
            if vb <= 0 and d2 >= 0 and d6 <= 0:
                t = d2 / (d2 - d6)
                qx, qy, qz = ax + t * acx, ay + t * acy, az + t * acz
            if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
                t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
                qx, qy, qz = bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
            if d1 <= 0 and d2 <= 0:
                qx, qy, qz = ax, ay, az
            if d3 >= 0 and d4 <= d3:
                qx, qy, qz = bx, by, bz
            if d6 >= 0 and d5 <= d6:
                qx, qy, qz = cx, cy, cz
            ex, ey, ez = px - qx, py - qy, pz - qz
            dist = np.sqrt(ex * ex + ey * ey + ez * ez)
            bi = min(bi, dist)
        best[i] = bi


def surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, *, k: int = 16,
                     kernel: str = "numba") -> np.ndarray:
    """(N,) distance (m) from each point (N, 3) to a triangle mesh (V, 3) / (F, 3).

    Exact point–triangle distances to the ``k`` triangles with the nearest centroids (a k-d
    tree); exact whenever the nearest triangle is among them, which for a mesh of
    even-sized triangles (a body mesh) it is for any ``k`` above the valence. kernel:
    ``"numba"`` (:func:`_nearest_distance_kernel`) or ``"numpy"`` (the reference).
    """
    from pykdtree.kdtree import KDTree

    if kernel not in ("numba", "numpy"):
        raise HullcapError(f"surface_distance: kernel must be 'numba' or 'numpy', got {kernel!r}")
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    cen = np.ascontiguousarray(v[f].mean(axis=1))
    k = int(min(k, len(f)))
    _, idx = KDTree(cen).query(p, k=k)
    idx = np.ascontiguousarray(np.asarray(idx, dtype=np.int64).reshape(len(p), k))
    best = np.full(len(p), np.inf)
    if kernel == "numba":
        _nearest_distance_kernel(p, v, f, idx, best)
        return best
    for j in range(k):
        tri = f[idx[:, j]]
        q = closest_on_triangles_reference(p, v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        best = np.minimum(best, np.linalg.norm(p - q, axis=1))
    return best
