"""Supernodal sparse Cholesky for a fixed pattern: eq. 11's normal matrix, refactorized per iteration.

The surface stage factorizes ``A = LᵀL + diag(d)`` (symmetric positive definite) eight times a
frame; the pattern is the template's and never changes, only the values (the diagonal). So the
work splits in two (the measurements behind it: docs/design-notes/surface.md):

- **Symbolic analysis, once per pattern** (:class:`SupernodalCholesky`). Given a fill-reducing
  ordering (the deformer's minimum degree), the elimination tree is computed (Liu's algorithm)
  and postordered (an equivalent ordering: the same fill), the column counts of the factor come
  from the row subtrees, and the columns are grouped into *fundamental supernodes* (consecutive
  columns of a chain in the tree with nested structure, whose factor columns form one dense
  trapezoid). *Relaxed amalgamation* then merges a supernode into the following one (its parent)
  while the merged block stays small or its explicit zeros stay a bounded share (CHOLMOD's rule:
  always up to ``relax[0]`` columns, up to ``relax[1]`` columns within ``zeros[0]`` of zeros, up
  to ``relax[2]`` within ``zeros[1]``, any size within ``zeros[2]``), so the dense loops run on
  bigger blocks. The row structure of every block, where each value of ``A`` goes in the factor,
  and the index maps and stack places of the multifrontal updates are all computed here.
- **Numeric factorization per call** (:meth:`SupernodalCholesky.factorize`), multifrontal in
  postorder: a block's columns get ``A``'s values and its children's update matrices
  (extend-add), are factorized densely (Cholesky of the diagonal block and the triangular solve
  of the rows below, column by column), and the block leaves its update for the ancestors
  (what its children passed on below its columns, minus ``L₂₁ L₂₁ᵀ``; lower triangle) on a
  stack for its parent. The dense loops are plain numba loops
  with reassociation allowed (vectorized dot products): the blocks are small (tens of columns),
  where a BLAS call costs more than it saves and a threaded BLAS stalls on a busy machine.
  The kernels release the GIL (the stage deforms two frames on two threads).
- **Solve** (:meth:`SupernodalCholesky.solve`): forward and back substitution by blocks, any
  number of right-hand sides.

A pivot that is not positive (the matrix is not positive definite) raises :class:`HullcapError`
naming the column, rather than giving NaNs. Only the lower triangle of ``A`` is read (``A`` is
symmetric). The plain twins :func:`cholesky_reference` and :func:`solve_reference` (dense numpy,
scipy's sparse solver) are what the tests compare against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from ..errors import HullcapError

__all__ = ["CholeskyFactor", "SupernodalCholesky", "cholesky_reference", "solve_reference"]

_FM = {"reassoc", "contract"}  # reassociated sums vectorize; no finite-math assumptions (pivot checks)


# ------------------------------------------------------------------------------ symbolic
@njit(cache=True)
def _etree_kernel(n, indptr, indices):
    """Parent of each column in the elimination tree (−1: a root) of a symmetric CSC pattern."""
    parent = np.full(n, -1, np.int64)
    anc = np.full(n, -1, np.int64)
    for k in range(n):
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            while i != -1 and i < k:
                nxt = anc[i]
                anc[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    return parent


@njit(cache=True)
def _postorder_kernel(parent):
    """A depth-first postorder of the forest (children in increasing order): post[new] = old."""
    n = len(parent)
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for j in range(n - 1, -1, -1):
        if parent[j] != -1:
            nxt[j] = head[parent[j]]
            head[parent[j]] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for r in range(n):
        if parent[r] != -1:
            continue
        top = 0
        stack[0] = r
        while top >= 0:
            p = stack[top]
            c = head[p]
            if c == -1:
                top -= 1
                post[k] = p
                k += 1
            else:
                head[p] = nxt[c]
                top += 1
                stack[top] = c
    return post


@njit(cache=True)
def _colcount_kernel(n, indptr, indices, parent):
    """Column counts of L, diagonal included: row k of L is the union of the tree paths from
    each i < k with A[i, k] != 0 up to k (its row subtree)."""
    cc = np.ones(n, np.int64)
    mark = np.full(n, -1, np.int64)
    for k in range(n):
        mark[k] = k
        for p in range(indptr[k], indptr[k + 1]):
            i = indices[p]
            while i < k and mark[i] != k:
                mark[i] = k
                cc[i] += 1
                i = parent[i]
    return cc


@njit(cache=True)
def _supernodes_kernel(parent, cc, relax, zeros):
    """First column of each relaxed supernode (and n at the end), from the postordered tree.

    Fundamental supernodes first (column j joins j − 1 when it is j − 1's parent, its only
    child, with one row fewer); then, from the last to the first, supernode s is merged with the
    block that follows it when that block holds the parent of s's last column and the merged
    block passes the size / explicit-zero rule (module docstring)."""
    n = len(parent)
    nchild = np.zeros(n, np.int64)
    for j in range(n):
        if parent[j] != -1:
            nchild[parent[j]] += 1
    fs = np.empty(n + 1, np.int64)
    nf = 0
    for j in range(n):
        if j == 0 or not (parent[j - 1] == j and cc[j - 1] == cc[j] + 1 and nchild[j] == 1):
            fs[nf] = j
            nf += 1
    fs[nf] = n
    col2f = np.empty(n, np.int64)
    bk = np.empty(nf, np.int64)  # columns of the block headed by s
    bm = np.empty(nf, np.int64)  # rows of its first column, diagonal included
    bnz = np.zeros(nf, np.int64)  # the true nonzeros of its columns
    for s in range(nf):
        bk[s] = fs[s + 1] - fs[s]
        bm[s] = cc[fs[s]]
        for j in range(fs[s], fs[s + 1]):
            col2f[j] = s
            bnz[s] += cc[j]
    head = np.arange(nf)  # the block a supernode was merged into (its first supernode)
    alive = np.ones(nf, np.bool_)
    for s in range(nf - 2, -1, -1):
        p = parent[fs[s + 1] - 1]
        if p == -1:
            continue
        b = col2f[p]
        while head[b] != b:
            b = head[b]
        if b != s + 1:
            continue
        k = bk[s] + bk[b]
        m = bk[s] + bm[b]
        stored = k * m - k * (k - 1) // 2
        frac = (stored - bnz[s] - bnz[b]) / stored
        if (k <= relax[0] or (k <= relax[1] and frac < zeros[0]) or (k <= relax[2] and frac < zeros[1])
                or frac < zeros[2]):
            head[b] = s
            alive[b] = False
            bk[s], bm[s], bnz[s] = k, m, bnz[s] + bnz[b]
    out = np.empty(n + 1, np.int64)
    c = 0
    for s in range(nf):
        if alive[s]:
            out[c] = fs[s]
            c += 1
    out[c] = n
    return out[:c + 1].copy()


@njit(cache=True)
def _structure_kernel(n, indptr, indices, sup):
    """Row structure of each supernode (its columns, then the rows below in increasing order),
    its parent supernode, and the positions of its update rows in the parent's rows.

    rows(s) = cols(s) ∪ {i > last(s): A[i, j] != 0, j in s} ∪ ⋃ children c {i in rows(c): i > last(s)}.
    Returns (rowptr, rows, sparent, rel) with rel aligned to each supernode's rows below its
    columns."""
    ns = len(sup) - 1
    col2s = np.empty(n, np.int64)
    for s in range(ns):
        col2s[sup[s]:sup[s + 1]] = s
    cap = 16 * n + 16
    rows = np.empty(cap, np.int64)
    rowptr = np.zeros(ns + 1, np.int64)
    sparent = np.full(ns, -1, np.int64)
    chead = np.full(ns, -1, np.int64)
    cnext = np.full(ns, -1, np.int64)
    mark = np.full(n, -1, np.int64)
    tmp = np.empty(n, np.int64)
    for s in range(ns):
        c0, c1 = sup[s], sup[s + 1]
        t = 0
        for j in range(c0, c1):
            for p in range(indptr[j], indptr[j + 1]):
                i = indices[p]
                if i >= c1 and mark[i] != s:
                    mark[i] = s
                    tmp[t] = i
                    t += 1
        c = chead[s]
        while c != -1:
            for q in range(rowptr[c] + sup[c + 1] - sup[c], rowptr[c + 1]):
                i = rows[q]
                if i >= c1 and mark[i] != s:
                    mark[i] = s
                    tmp[t] = i
                    t += 1
            c = cnext[c]
        below = np.sort(tmp[:t])
        m = c1 - c0 + t
        while rowptr[s] + m > len(rows):
            rows = np.concatenate((rows, np.empty(len(rows), np.int64)))
        b = rowptr[s]
        for j in range(c0, c1):
            rows[b + j - c0] = j
        rows[b + c1 - c0:b + m] = below
        rowptr[s + 1] = b + m
        if t > 0:
            sp_ = col2s[below[0]]
            sparent[s] = sp_
            cnext[s] = chead[sp_]  # children listed last-first; order is fixed below
            chead[sp_] = s
    rows = rows[:rowptr[ns]].copy()
    rel = np.full(len(rows), -1, np.int64)
    pos = np.full(n, -1, np.int64)
    for s in range(ns):
        for q in range(rowptr[s], rowptr[s + 1]):
            pos[rows[q]] = q - rowptr[s]
        c = chead[s]
        while c != -1:
            for q in range(rowptr[c] + sup[c + 1] - sup[c], rowptr[c + 1]):
                rel[q] = pos[rows[q]]
            c = cnext[c]
    return rowptr, rows, sparent, rel


@njit(cache=True)
def _layout_kernel(n, indptr, indices, origin, sup, rowptr, rows, sparent, nnz):
    """Where everything goes: lxptr (ns + 1) offsets of the row-major (m, k) blocks in the factor's
    values, apos (nnz) the place of each value of A (−1: upper triangle, not read), ustart (ns)
    the stack offset of each block's (u, u) update matrix (postorder: a block's children are the
    top of the stack when it is reached) and the stack's peak size."""
    ns = len(sup) - 1
    lxptr = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        k = sup[s + 1] - sup[s]
        lxptr[s + 1] = lxptr[s] + k * (rowptr[s + 1] - rowptr[s])
    apos = np.full(nnz, -1, np.int64)
    pos = np.full(n, -1, np.int64)
    for s in range(ns):
        k = sup[s + 1] - sup[s]
        for q in range(rowptr[s], rowptr[s + 1]):
            pos[rows[q]] = q - rowptr[s]
        for j in range(sup[s], sup[s + 1]):
            for p in range(indptr[j], indptr[j + 1]):
                i = indices[p]
                if i >= j:
                    apos[origin[p]] = lxptr[s] + pos[i] * k + j - sup[s]
    first_child = np.full(ns, -1, np.int64)
    for s in range(ns - 1, -1, -1):
        if sparent[s] != -1:
            first_child[sparent[s]] = s
    ustart = np.zeros(ns, np.int64)
    top = 0
    peak = 0
    for s in range(ns):
        if first_child[s] != -1:
            top = ustart[first_child[s]]
        u = rowptr[s + 1] - rowptr[s] - (sup[s + 1] - sup[s])
        ustart[s] = top
        top += u * u
        peak = max(peak, top)
    return lxptr, apos, ustart, peak


# ------------------------------------------------------------------------------ numeric
@njit(cache=True, nogil=True, fastmath=_FM)
def _extend_add(blk, W, k, r, Uc):
    """Add a child's update Uc (uc, uc) (lower triangle) to the block (m, k) and the front's
    update part W (u, u): child row i is row r[i] of the parent's rows (increasing)."""
    uc = len(r)
    nk = 0
    while nk < uc and r[nk] < k:
        nk += 1
    for i in range(uc):
        ri = r[i]
        for j in range(min(i + 1, nk)):
            blk[ri, r[j]] += Uc[i, j]
        for j in range(nk, i + 1):
            W[ri - k, r[j] - k] += Uc[i, j]


@njit(cache=True, nogil=True, fastmath=_FM)
def _dense_block(blk, k):
    """Cholesky of the block's top (k, k) and the triangular solve of the rows below, in place,
    column by column (rows four at a time: one load of the pivot row serves four dot products).
    Returns −1, or the first column whose pivot is not positive (−2 − column: not finite)."""
    m = blk.shape[0]
    for j in range(k):
        bj = blk[j]
        d = bj[j]
        for p in range(j):
            d -= bj[p] * bj[p]
        if not d > 0.0:
            return j if d <= 0.0 else -2 - j
        d = np.sqrt(d)
        bj[j] = d
        inv = 1.0 / d
        i = j + 1
        while i + 4 <= m:
            b0, b1, b2, b3 = blk[i], blk[i + 1], blk[i + 2], blk[i + 3]
            t0, t1, t2, t3 = b0[j], b1[j], b2[j], b3[j]
            for p in range(j):
                q = bj[p]
                t0 -= b0[p] * q
                t1 -= b1[p] * q
                t2 -= b2[p] * q
                t3 -= b3[p] * q
            b0[j], b1[j], b2[j], b3[j] = t0 * inv, t1 * inv, t2 * inv, t3 * inv
            i += 4
        for ii in range(i, m):
            bi = blk[ii]
            t = bi[j]
            for p in range(j):
                t -= bi[p] * bj[p]
            bi[j] = t * inv
    return -1


@njit(cache=True, nogil=True, fastmath=_FM)
def _update(blk, k, W, U):
    """U = W − L21 L21ᵀ (lower triangle; L21 the block's rows below k), two rows by four columns
    at a time (each row loaded serves several dot products)."""
    u = U.shape[0]
    for i in range(0, u - 1, 2):
        a0, a1 = blk[k + i], blk[k + i + 1]
        U0, U1, W0, W1 = U[i], U[i + 1], W[i], W[i + 1]
        j = 0
        while j + 4 <= i + 1:
            b0, b1, b2, b3 = blk[k + j], blk[k + j + 1], blk[k + j + 2], blk[k + j + 3]
            t0, t1, t2, t3 = W0[j], W0[j + 1], W0[j + 2], W0[j + 3]
            s0, s1, s2, s3 = W1[j], W1[j + 1], W1[j + 2], W1[j + 3]
            for p in range(k):
                q, r = a0[p], a1[p]
                t0 -= q * b0[p]
                t1 -= q * b1[p]
                t2 -= q * b2[p]
                t3 -= q * b3[p]
                s0 -= r * b0[p]
                s1 -= r * b1[p]
                s2 -= r * b2[p]
                s3 -= r * b3[p]
            U0[j], U0[j + 1], U0[j + 2], U0[j + 3] = t0, t1, t2, t3
            U1[j], U1[j + 1], U1[j + 2], U1[j + 3] = s0, s1, s2, s3
            j += 4
        for jj in range(j, i + 1):
            b = blk[k + jj]
            t, t1 = W0[jj], W1[jj]
            for p in range(k):
                t -= a0[p] * b[p]
                t1 -= a1[p] * b[p]
            U0[jj], U1[jj] = t, t1
        t = W1[i + 1]
        for p in range(k):
            t -= a1[p] * a1[p]
        U1[i + 1] = t
    if u % 2 == 1:
        i = u - 1
        a, Ui, Wi = blk[k + i], U[i], W[i]
        for jj in range(i + 1):
            b = blk[k + jj]
            t = Wi[jj]
            for p in range(k):
                t -= a[p] * b[p]
            Ui[jj] = t


@njit(cache=True, nogil=True, fastmath=_FM)
def _factor_kernel(data, apos, sup, rowptr, rel, lxptr, cptr, child, ustart, stack, w, lx):
    """Multifrontal numeric Cholesky into lx (the blocks of :func:`_layout_kernel`); stack and
    w are scratch (the peak stack and the largest (u, u) front). Returns −1, or the (permuted)
    column whose pivot is not positive, or −2 − column when it is not finite.

    Blocks are indexed as 2D views with loop indices only (no offset arithmetic in the inner
    loops), which lets the dot products vectorize."""
    lx[:] = 0.0
    for p in range(len(data)):
        if apos[p] >= 0:
            lx[apos[p]] += data[p]
    for s in range(len(sup) - 1):
        c0, k, m = sup[s], sup[s + 1] - sup[s], rowptr[s + 1] - rowptr[s]
        u = m - k
        blk = lx[lxptr[s]:lxptr[s + 1]].reshape((m, k))
        W = w[:u * u].reshape((u, u))
        for i in range(u):
            for j in range(i + 1):
                W[i, j] = 0.0
        for cc in range(cptr[s], cptr[s + 1]):
            c = child[cc]
            kc = sup[c + 1] - sup[c]
            uc = rowptr[c + 1] - rowptr[c] - kc
            _extend_add(blk, W, k, rel[rowptr[c] + kc:rowptr[c + 1]],
                        stack[ustart[c]:ustart[c] + uc * uc].reshape((uc, uc)))
        bad = _dense_block(blk, k)
        if bad != -1:
            return c0 + bad if bad >= 0 else -2 - (c0 - 2 - bad)
        _update(blk, k, W, stack[ustart[s]:ustart[s] + u * u].reshape((u, u)))
    return -1


@njit(cache=True, nogil=True, fastmath=_FM)
def _solve_kernel(sup, rowptr, rows, lxptr, lx, x):
    """In place, x (r, n) in the factor's order: x ← L⁻ᵀ L⁻¹ x (forward, then back substitution).

    All right-hand sides per block row, so the factor is read once each way (it is larger than
    the caches; the solve is bound by reading it)."""
    ns = len(sup) - 1
    nr = x.shape[0]
    for s in range(ns):
        c0, k, m = sup[s], sup[s + 1] - sup[s], rowptr[s + 1] - rowptr[s]
        blk = lx[lxptr[s]:lxptr[s + 1]].reshape((m, k))
        rs = rows[rowptr[s]:rowptr[s + 1]]
        for j in range(k):
            bj = blk[j]
            for q in range(nr):
                y = x[q, c0:c0 + k]
                t = y[j]
                for p in range(j):
                    t -= bj[p] * y[p]
                y[j] = t / bj[j]
        for i in range(k, m):
            bi = blk[i]
            for q in range(nr):
                y = x[q, c0:c0 + k]
                t = 0.0
                for p in range(k):
                    t += bi[p] * y[p]
                x[q, rs[i]] -= t
    for s in range(ns - 1, -1, -1):
        c0, k, m = sup[s], sup[s + 1] - sup[s], rowptr[s + 1] - rowptr[s]
        blk = lx[lxptr[s]:lxptr[s + 1]].reshape((m, k))
        rs = rows[rowptr[s]:rowptr[s + 1]]
        for i in range(k, m):
            bi = blk[i]
            for q in range(nr):
                y = x[q, c0:c0 + k]
                xi = x[q, rs[i]]
                for p in range(k):
                    y[p] -= bi[p] * xi
        for i in range(k - 1, -1, -1):
            bi = blk[i]
            for q in range(nr):
                y = x[q, c0:c0 + k]
                xi = y[i] / bi[i]
                y[i] = xi
                for p in range(i):
                    y[p] -= bi[p] * xi


# ------------------------------------------------------------------------------ API
@dataclass
class CholeskyFactor:
    """A numeric factor ``P A Pᵀ = L Lᵀ`` of :class:`SupernodalCholesky`'s pattern.

    lx: the supernodal blocks' values (row-major (m, k) trapezoids, :meth:`SupernodalCholesky.L`
    expands them); solve with :meth:`solve` (or the analysis' :meth:`SupernodalCholesky.solve`)."""

    analysis: SupernodalCholesky
    lx: np.ndarray

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self.analysis.solve(self, rhs)


class SupernodalCholesky:
    """Symbolic analysis of a symmetric positive definite pattern, reused for every factorization.

    Parameters
    ----------
    A : (n, n) sparse matrix
        The pattern (both triangles, the full diagonal stored); its values are not used here.
        :meth:`factorize` takes values in this matrix's CSC order (``sp.csc_matrix(A)`` with
        sorted indices, as :attr:`indptr` and :attr:`indices` are kept).
    order : (n,) int array, optional
        A fill-reducing ordering, new position → original index (identity if None); it is
        refined by the elimination tree's postorder (the same fill). :attr:`perm` is the final
        one: ``P A Pᵀ = A[perm][:, perm]``.
    relax, zeros : 3 ints, 3 floats
        The amalgamation rule (module docstring; CHOLMOD's defaults).
    """

    def __init__(self, A, order: np.ndarray | None = None, *, relax=(4, 16, 48), zeros=(0.8, 0.1, 0.05)):
        A = sp.csc_matrix(A)
        A.sort_indices()
        n = A.shape[0]
        if A.shape != (n, n):
            raise HullcapError(f"sparse Cholesky: the matrix must be square, got shape {A.shape}")
        order = np.arange(n) if order is None else np.asarray(order, np.int64)
        if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
            raise HullcapError(f"sparse Cholesky: the ordering is not a permutation of {n} columns")
        self.n, self.indptr, self.indices = n, A.indptr.copy(), A.indices.copy()
        P = sp.csc_matrix((np.ones(A.nnz), A.indices, A.indptr), shape=A.shape)
        B = P[order][:, order].tocsc()
        parent = _etree_kernel(n, B.indptr.astype(np.int64), B.indices.astype(np.int64))
        self.perm = order[_postorder_kernel(parent)]
        # the values' origin travels with the permutation (int data: exact)
        B = sp.csc_matrix((np.arange(A.nnz, dtype=np.int64), A.indices, A.indptr), shape=A.shape)
        B = B[self.perm][:, self.perm].tocsc()
        B.sort_indices()
        bp, bi = B.indptr.astype(np.int64), B.indices.astype(np.int64)
        parent = _etree_kernel(n, bp, bi)
        cc = _colcount_kernel(n, bp, bi, parent)
        self.sup = _supernodes_kernel(parent, cc, np.asarray(relax, np.int64), np.asarray(zeros, np.float64))
        self.rowptr, self.rows, self.sparent, self.rel = _structure_kernel(n, bp, bi, self.sup)
        self.lxptr, self.apos, self.ustart, self.stack_size = _layout_kernel(
            n, bp, bi, B.data.astype(np.int64), self.sup, self.rowptr, self.rows, self.sparent, A.nnz)
        ns = len(self.sup) - 1
        kids = np.flatnonzero(self.sparent >= 0)
        self.child = kids[np.argsort(self.sparent[kids], kind="stable")]
        self.cptr = np.concatenate(([0], np.cumsum(np.bincount(self.sparent[kids], minlength=ns))))
        u = np.diff(self.rowptr) - np.diff(self.sup)
        self.w_size = int((u * u).max()) if ns else 0
        self.nnz_factor = int(cc.sum())  # the true nonzeros of L (explicit zeros not counted)

    @property
    def n_supernodes(self) -> int:
        return len(self.sup) - 1

    def factorize(self, data: np.ndarray) -> CholeskyFactor:
        """Numeric factor of the matrix with these values (A.data, the pattern's CSC order)."""
        data = np.ascontiguousarray(data, dtype=np.float64)
        if data.shape != (len(self.indices),):
            raise HullcapError(f"sparse Cholesky: {data.shape} values for a pattern of {len(self.indices)}")
        lx = np.empty(int(self.lxptr[-1]))
        bad = _factor_kernel(data, self.apos, self.sup, self.rowptr, self.rel, self.lxptr, self.cptr, self.child,
                             self.ustart, np.empty(max(int(self.stack_size), 1)), np.empty(max(self.w_size, 1)), lx)
        if bad != -1:
            col = bad if bad >= 0 else -2 - bad
            why = "is not positive" if bad >= 0 else "is not finite (NaN or infinite values)"
            raise HullcapError(f"sparse Cholesky: the matrix is not symmetric positive definite: the pivot of "
                               f"column {int(self.perm[col])} (step {col} of {self.n}) {why}")
        return CholeskyFactor(self, lx)

    def solve(self, factor: CholeskyFactor, rhs: np.ndarray) -> np.ndarray:
        """``A⁻¹ rhs`` for rhs (n,) or (n, r)."""
        b = np.asarray(rhs, dtype=np.float64)
        if b.shape[:1] != (self.n,) or b.ndim > 2:
            raise HullcapError(f"sparse Cholesky: right-hand side of shape {b.shape}, expected ({self.n},) or ({self.n}, r)")
        x = np.ascontiguousarray(b.reshape(self.n, -1)[self.perm].T)
        _solve_kernel(self.sup, self.rowptr, self.rows, self.lxptr, factor.lx, x)
        out = np.empty((self.n, x.shape[0]))
        out[self.perm] = x.T
        return out.reshape(b.shape)

    def L(self, factor: CholeskyFactor) -> sp.csc_matrix:
        """The factor as a sparse lower-triangular matrix (n, n) in the permuted order (explicit
        zeros of the relaxed blocks dropped)."""
        ii, jj, vv = [], [], []
        for s in range(self.n_supernodes):
            c0, k = self.sup[s], self.sup[s + 1] - self.sup[s]
            r = self.rows[self.rowptr[s]:self.rowptr[s + 1]]
            blk = factor.lx[self.lxptr[s]:self.lxptr[s + 1]].reshape(len(r), k)
            i, j = np.nonzero(r[:, None] >= c0 + np.arange(k))  # the diagonal block's lower triangle
            ii.append(r[i]), jj.append(c0 + j), vv.append(blk[i, j])
        L = sp.csc_matrix((np.concatenate(vv), (np.concatenate(ii), np.concatenate(jj))), shape=(self.n, self.n))
        L.eliminate_zeros()
        return L


def cholesky_reference(A, perm: np.ndarray) -> np.ndarray:
    """Dense twin: the lower Cholesky factor (n, n) of ``A[perm][:, perm]`` by numpy (small n)."""
    M = np.asarray(sp.csc_matrix(A)[perm][:, perm].todense())
    try:
        return np.linalg.cholesky(M)
    except np.linalg.LinAlgError as e:
        raise HullcapError(f"sparse Cholesky (reference): the matrix is not positive definite ({e})") from None


def solve_reference(A, rhs: np.ndarray) -> np.ndarray:
    """Sparse twin of the solve: scipy's direct solver on ``A X = rhs``."""
    import scipy.sparse.linalg as sla

    return sla.spsolve(sp.csc_matrix(A), rhs)
