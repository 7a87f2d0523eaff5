"""The model side of the fit: the default MakeHuman body at a height, its named points and its
volumetric sample carried rigidly by the skeleton's segments.
"""

from __future__ import annotations

import numpy as np

from .hull import FIT_VOXEL


def _body_for_height(height: float):
    """The MakeHuman body whose height slider comes closest to ``height`` m (then exact scale)."""
    from ..body import load_body

    sliders = np.linspace(0.0, 1.0, 9)
    hs = np.array([load_body(height=float(s)).height for s in sliders])
    s = float(np.interp(height, hs, sliders))
    for _ in range(3):  # the slider -> height map is smooth: a few secant steps settle it
        b = load_body(height=s)
        i = int(np.clip(np.searchsorted(hs, b.height), 1, len(hs) - 1))
        slope = (hs[i] - hs[i - 1]) / (sliders[i] - sliders[i - 1])
        s = float(np.clip(s + (height - b.height) / slope, 0.0, 1.0))
    return load_body(height=s), s


def default_body_points(height: float = 1.7) -> np.ndarray:
    """The default skeleton's 20 points (rest pose, facing +y, soles at z = 0) for a subject
    ``height`` m tall: the MakeHuman body of that height (slider, then exact scale). (20, 3) m."""
    body, _ = _body_for_height(height)
    return body.points() * (height / body.height)


def model_sample(height: float, rng: np.random.Generator, n: int = 2500):
    """Default body of ``height`` m: rest points (20, 3), a volumetric sample: rest voxel
    centres (M, 3) and their segment labels (M,), and the body's volume (m^3, its voxels)."""
    from pykdtree.kdtree import KDTree

    from ..mesh.surface import voxelize_mesh

    body, _ = _body_for_height(height)
    k = height / body.height
    v = body.vertices * k
    occ, org = voxelize_mesh(v, body.faces, FIT_VOXEL)
    c = org + (np.argwhere(occ) + 0.5) * FIT_VOXEL
    _, i = KDTree(v).query(c, k=1)
    lab = body.labels[i.astype(np.int64)]
    # Stratified by segment so hands and feet keep enough points to be fitted.
    S = len(body.segment_names)
    counts = np.bincount(lab, minlength=S)
    want = np.maximum(np.minimum(counts, 40), np.round(n * counts / counts.sum()).astype(int))
    pick = np.concatenate([rng.choice(np.flatnonzero(lab == s), size=min(want[s], counts[s]), replace=False)
                           for s in range(S) if counts[s]])
    return body.points() * k, c[pick], lab[pick], float(len(c)) * FIT_VOXEL ** 3


class BodyModel:
    """The default skeleton and its volumetric sample, posed by rigid segments, with a scale.

    Parameters ``q`` (43,): ``chi`` with ``chi[:3]`` the translation, then the scale ``s``:
    ``y = s (T(θ) p - c) + c + t`` with ``T(θ)`` the segment transforms of the pose with zero
    translation and ``c`` the rest pelvis (the root's pivot).
    """

    def __init__(self, skel, pts: np.ndarray, lab: np.ndarray):
        self.skel = skel
        self.p = np.c_[pts, np.ones(len(pts))]
        self.lab = lab
        self.c = skel.joint_centres[skel.root].copy()
        self.rot = np.arange(3, skel.n_dofs)
        self.groups = [(s, np.flatnonzero(lab == s)) for s in range(len(skel.segment_names))]

    def _chi(self, q):
        chi = q[:42].copy()
        chi[:3] = 0.0
        return chi

    def pose(self, q):
        T, _ = self.skel.fk(self._chi(q))
        y0 = np.einsum("nij,nj->ni", T[self.lab, :3, :], self.p)
        return q[42] * (y0 - self.c) + self.c + q[:3], y0

    def points(self, q):
        P0 = self.skel.points(self._chi(q))
        return q[42] * (P0 - self.c) + self.c + q[:3]

    def jacobian(self, q, y0, cols: np.ndarray, eps: float = 1e-6):
        """(M, 3, len(cols)) d y / d q[cols] (finite differences of the segment transforms,
        which are cheap: one batched FK, then one small matrix product per segment)."""
        chi = self._chi(q)
        rot = cols[(cols >= 3) & (cols < 42)]
        batch = np.repeat(chi[None], len(rot) + 1, axis=0)
        batch[np.arange(1, len(rot) + 1), rot] += eps
        T, _ = self.skel.fk(batch)
        dT = (T[1:, :, :3, :] - T[0][None, :, :3, :]) * (q[42] / eps)  # (R, 15, 3, 4)
        J = np.zeros((len(self.p), 3, 43))
        if len(rot):
            for s, idx in self.groups:
                if len(idx):
                    m = dT[:, s].reshape(-1, 4)  # (R * 3, 4)
                    # einsum, not matmul: a 4-wide product gains nothing from threaded BLAS
                    J[np.ix_(idx, np.arange(3), rot)] = np.einsum("nb,kb->nk", self.p[idx], m).reshape(
                        len(idx), len(rot), 3).transpose(0, 2, 1)
        J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
        J[:, :, 42] = y0 - self.c
        return J[:, :, cols]

    def points_jacobian(self, q):
        """Named points (20, 3) and their Jacobian (20, 3, 43)."""
        P0, Jc = self.skel.jacobian(self._chi(q))
        J = np.zeros((len(P0), 3, 43))
        J[:, :, 3:42] = q[42] * Jc[:, :, 3:42]
        J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
        J[:, :, 42] = P0 - self.c
        return q[42] * (P0 - self.c) + self.c + q[:3], J
