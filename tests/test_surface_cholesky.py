"""The supernodal sparse Cholesky of eq. 11's normal matrix (hullcap.surface.cholesky).

Two matrices: a small random sparse SPD one (factor against numpy's dense Cholesky, solves
against scipy's sparse solver), and a template's: the MakeHuman body voxelized at 6 mm and
remeshed to 15 000 vertices as a run's template is (the same size and pattern density as a
tracked run's, about 300 k nonzeros), through :class:`SilhouetteDeformer` (the factor
reproduces ``P A Pᵀ``, the solves match SuperLU's). Tolerances are relative to the matrix's or
the solution's largest entry; the bi-Laplacian is ill-conditioned, so the solves are compared
at 1e-10 where the factor reproduces the matrix to about 1e-15.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.sparse.csgraph import reverse_cuthill_mckee

from hullcap.errors import HullcapError
from hullcap.surface import SilhouetteDeformer
from hullcap.surface.cholesky import SupernodalCholesky, cholesky_reference, solve_reference

RELAX = [{}, {"relax": (1, 1, 1), "zeros": (0.0, 0.0, 0.0)}, {"relax": (16, 48, 96), "zeros": (0.6, 0.1, 0.05)}]


def _random_spd(n=400, density=0.01, seed=0):
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=density, random_state=rng, format="csr")
    A = (M @ M.T + sp.diags(rng.uniform(0.5, 1.5, n))).tocsc()  # SPD, full diagonal, fill when factored
    return A, rng


@pytest.fixture(scope="module")
def body_deformer():
    from hullcap.body import load_body
    from hullcap.mesh.surface import mesh_from_occupancy, voxelize_mesh

    b = load_body()
    occ, origin = voxelize_mesh(np.asarray(b.vertices, float), np.asarray(b.faces, np.int64), 0.006)
    tv, tf = mesh_from_occupancy(occ, origin, 0.006, target_vertices=15000)
    return SilhouetteDeformer(tv, tf), SilhouetteDeformer(tv, tf, solver="superlu")


@pytest.mark.parametrize("relax", RELAX)
def test_factor_matches_dense_cholesky(relax):
    A, rng = _random_spd()
    order = reverse_cuthill_mckee(A.tocsr(), symmetric_mode=True)
    C = SupernodalCholesky(A, order, **relax)
    F = C.factorize(sp.csc_matrix(A).data)
    L = C.L(F).toarray()
    Lref = cholesky_reference(A, C.perm)
    assert np.abs(L - Lref).max() < 1e-12 * np.abs(Lref).max()
    assert np.array_equal(np.sort(C.perm), np.arange(A.shape[0]))
    # the postorder keeps the fill of the given ordering (random values: no exact cancellation)
    assert C.nnz_factor == np.count_nonzero(cholesky_reference(A, order))
    b = rng.normal(size=(A.shape[0], 3))
    x = C.solve(F, b)
    xr = solve_reference(A, b)
    assert np.abs(x - xr).max() < 1e-10 * np.abs(xr).max()
    x1 = F.solve(b[:, 0])  # one right-hand side, (n,)
    assert x1.shape == (A.shape[0],) and np.abs(x1 - xr[:, 0]).max() < 1e-10 * np.abs(xr).max()


def test_relaxed_supernodes_are_bigger_and_agree():
    A, rng = _random_spd(600, 0.006, seed=1)
    order = reverse_cuthill_mckee(A.tocsr(), symmetric_mode=True)
    plain = SupernodalCholesky(A, order, **RELAX[1])
    relaxed = SupernodalCholesky(A, order)
    assert relaxed.n_supernodes < plain.n_supernodes
    assert relaxed.nnz_factor == plain.nnz_factor  # the same true fill, explicit zeros aside
    b = rng.normal(size=(600, 3))
    xa = plain.solve(plain.factorize(A.data), b)
    xb = relaxed.solve(relaxed.factorize(A.data), b)
    assert np.abs(xa - xb).max() < 1e-12 * np.abs(xa).max()


def test_not_positive_definite_raises():
    A, _ = _random_spd(200, 0.02, seed=2)
    C = SupernodalCholesky(A)
    lam = sla.eigsh(A, k=1, which="LA", return_eigenvectors=False)[0]
    B = (A - sp.diags(np.full(200, 0.5 * lam))).tocsc()  # indefinite, same pattern
    B.sort_indices()
    assert np.array_equal(B.indices, C.indices)
    with pytest.raises(HullcapError, match="not symmetric positive definite.*column .* is not positive"):
        C.factorize(B.data)
    bad = A.data.copy()
    bad[0] = np.nan
    with pytest.raises(HullcapError, match="not finite"):
        C.factorize(bad)
    with pytest.raises(HullcapError, match="values for a pattern"):
        C.factorize(A.data[:-1])
    with pytest.raises(HullcapError, match="not a permutation"):
        SupernodalCholesky(A, np.zeros(200, np.int64))


def _diag(d, seed):
    rng = np.random.default_rng(seed)
    diag = np.full(d.n, d.eps)
    diag[rng.choice(d.n, 3000)] += d.alpha * rng.integers(1, 5, 3000)  # rim constraints
    return diag, rng


def test_template_factor_reproduces_the_matrix(body_deformer):
    d = body_deformer[0]
    diag, _ = _diag(d, 3)
    F = d.factorize(diag)
    C = d.cholesky
    L = C.L(F)
    A = (d.LtL + sp.diags(diag)).tocsc()
    PAP = A[C.perm][:, C.perm]
    R = L @ L.T - PAP
    assert L.nnz == C.nnz_factor  # every structural nonzero of the factor is a true one here
    assert abs(R).max() < 1e-12 * abs(PAP).max()
    assert sla.norm(R) < 1e-12 * sla.norm(PAP)


def test_template_solves_match_superlu(body_deformer):
    d, ref = body_deformer  # the same operator and ordering; SuperLU's LU the reference
    for seed in (4, 5):
        diag, rng = _diag(d, seed)
        rhs = rng.normal(size=(d.n, 3))
        x = d.solve(d.factorize(diag), rhs)
        xr = ref.solve(ref.factorize(diag), rhs)
        assert np.abs(x - xr).max() < 1e-10 * np.abs(xr).max()
        A = (d.LtL + sp.diags(diag)).tocsr()
        assert np.abs(A @ x - rhs).max() < 1e-10 * np.abs(rhs).max()


def test_factorizations_in_two_threads_agree(body_deformer):
    """The kernels release the GIL and share only the read-only analysis (the stage's two frames)."""
    d = body_deformer[0]
    diags = [_diag(d, s)[0] for s in (6, 7)]
    rhs = np.random.default_rng(8).normal(size=(d.n, 3))
    serial = [d.solve(d.factorize(g), rhs) for g in diags]
    out = [None, None]

    def work(i):
        for _ in range(3):
            out[i] = d.solve(d.factorize(diags[i]), rhs)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(out, serial):
        assert np.array_equal(a, b)


def test_solver_option():
    with pytest.raises(HullcapError, match="solver must be"):
        SilhouetteDeformer(np.zeros((4, 3)) + np.eye(4, 3), np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]),
                           solver="lu")
