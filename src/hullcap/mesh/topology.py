"""Connectivity of a triangle mesh: the edge graph, half-edges, edge keys, face components, corner fans.

Faces are ``(F, 3)`` vertex indices; the helpers work on indices only (no coordinates).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


__all__ = [
    "edge_graph",
    "half_edges",
    "edge_keys",
    "face_components",
    "corner_fans",
]


def edge_graph(vertices: np.ndarray, faces: np.ndarray, weighted: bool = True) -> sp.csr_matrix:
    """Symmetric ``(V, V)`` sparse adjacency of mesh edges, weights = edge lengths in m (or 1)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    n = len(vertices)
    if weighted:
        w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
        # csgraph treats explicit zeros as missing edges: keep coincident vertices connected.
        w = np.maximum(w, 1e-12)
    else:
        w = np.ones(len(e))
    g = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([e[:, 0], e[:, 1]]),
                                                 np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n))
    return g.tocsr()


def half_edges(faces: np.ndarray):
    """Directed half-edges ``(3F, 2)`` (a -> b in face order), their face and corner index."""
    f = np.asarray(faces, dtype=np.int64)
    he = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    face = np.tile(np.arange(len(f)), 3)
    corner = np.repeat(np.arange(3), len(f))  # corner of the half-edge's origin vertex
    return he, face, corner


def edge_keys(pairs: np.ndarray, n: int) -> np.ndarray:
    lo = np.minimum(pairs[:, 0], pairs[:, 1])
    hi = np.maximum(pairs[:, 0], pairs[:, 1])
    return lo * np.int64(n) + hi


def face_components(faces: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    """Connected components of faces through shared edges: (count, label per face)."""
    he, face, _ = half_edges(faces)
    key = edge_keys(he, max(n_vertices, 1))
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], face[order]
    same = ks[1:] == ks[:-1]
    a, b = fs[:-1][same], fs[1:][same]
    nf = len(faces)
    g = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(nf, nf))
    return connected_components(g, directed=False)


def corner_fans(faces: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Group the corners ``(face, k)`` into fans: corners of the same vertex linked across edges.

    Two corners of vertex ``a`` are linked when their faces share an edge incident to ``a`` that
    has exactly two faces. Returns (number of fans, fan label per corner as index ``k*F + face``).
    """
    f = np.asarray(faces, dtype=np.int64)
    nf = len(f)
    # Each undirected edge (a, b) of face fi contributes corner(fi, a) and corner(fi, b).
    links_a, links_b, keys = [], [], []
    for k0, k1 in ((0, 1), (1, 2), (2, 0)):
        a, b = f[:, k0], f[:, k1]
        keys.append(edge_keys(np.stack([a, b], 1), n))
        links_a.append(k0 * nf + np.arange(nf))
        links_b.append(k1 * nf + np.arange(nf))
    key = np.concatenate(keys)
    ca = np.concatenate(links_a)  # corner of the edge's first vertex in face order
    cb = np.concatenate(links_b)
    va = f.T.ravel()[ca]
    order = np.argsort(key, kind="stable")
    ks = key[order]
    uk, start, cnt = np.unique(ks, return_index=True, return_counts=True)
    pair = start[cnt == 2]
    i0, i1 = order[pair], order[pair + 1]
    # For the edge shared by half-edges i0 and i1, link the corners of equal vertices.
    ca0, cb0, ca1, cb1 = ca[i0], cb[i0], ca[i1], cb[i1]
    va0, va1 = va[i0], va[i1]
    same = va0 == va1  # both half-edges start at the same vertex (misoriented pair)
    src = np.concatenate([ca0, cb0])
    dst = np.concatenate([np.where(same, ca1, cb1), np.where(same, cb1, ca1)])
    nc = 3 * nf
    g = sp.coo_matrix((np.ones(len(src)), (src, dst)), shape=(nc, nc))
    return connected_components(g, directed=False)
