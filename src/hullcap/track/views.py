"""Per-camera evidence for the tracker: which hull voxels the posed model leaves unexplained in
some camera's silhouette (:class:`ViewCoverage`).

A visual hull from few cameras holds **phantom volume**: voxels inside every camera's silhouette
cone that no body part occupies (with 4 cameras, whole lobes between and beside the limbs). A
hull voxel far from the posed model is then either phantom or a body part the model misses, and
the hull alone cannot tell which. The silhouettes can: a phantom voxel projects, in every
camera, onto pixels that the real body covers, so a model in the right pose covers its
projection everywhere; a missed limb's voxel projects, in at least one camera that sees the
limb apart from the body, onto mask pixels no part of the model covers. The rule, per voxel
``x`` and pose ``χ``:

    uncovered(x, χ) = OR over cameras c with a mask of [ M_c(π_c x) AND NOT S_c(χ)(π_c x) ]

where ``M_c`` is camera c's mask and ``S_c(χ)`` the posed model's silhouette in c, both on a
pooled pixel grid (``pool`` × ``pool`` pixels a cell, ``pool`` ≈ a voxel's footprint), the model's
rendered by splatting its posed template voxels and dilated by ``margin_cells`` so that the
model's own boundary error is not evidence. ``M_c`` is the pooled mask's majority, so that mask
noise of a pixel or two (erosion, specks) is not evidence either.

Used by the tracker (:class:`hullcap.track.tracker.Tracker`, ``[tracking] views``): to leave the
template's own phantom voxels out of the model (:func:`template_phantom`: voxels beyond their
segment's core that the core already covers in every camera of the template frame), for the
agreement behind the confidence and the recovery trigger, the recovery's coverage set
(:mod:`hullcap.track.recover`), the choice between a frame's hypotheses by the share of mask
cells they leave uncovered, and (``phantom``) to drop phantom voxels from the labelled target.
:func:`uncovered_reference` is the plain numpy twin of the numba kernel.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..cameras import camera_arrays, project_point_nb

__all__ = ["ViewCoverage", "cell_grid", "frame_views", "pool_mask", "pose_point_nb",
           "splat_posed_reference", "template_phantom", "template_views", "uncovered_reference",
           "without_phantom"]


@njit(cache=True)
def _splat(uv, pool, h, w, img):
    """img[v // pool, u // pool] = True for each finite pixel (u, v) of uv (N, 2) inside the image."""
    for i in range(uv.shape[0]):
        u, v = uv[i, 0], uv[i, 1]
        if not (u >= 0.0 and v >= 0.0):
            continue
        iu, iv = int(u) // pool, int(v) // pool
        if iu < w and iv < h:
            img[iv, iu] = True


@njit(cache=True)
def pose_point_nb(A, P, i):
    """(X, Y, Z): the rest point P[i] (P (N, 3)) moved by the rigid transform A (4, 4)."""
    X = A[0, 0] * P[i, 0] + A[0, 1] * P[i, 1] + A[0, 2] * P[i, 2] + A[0, 3]
    Y = A[1, 0] * P[i, 0] + A[1, 1] * P[i, 1] + A[1, 2] * P[i, 2] + A[1, 3]
    Z = A[2, 0] * P[i, 0] + A[2, 1] * P[i, 1] + A[2, 2] * P[i, 2] + A[2, 3]
    return X, Y, Z


@njit(cache=True, parallel=True)
def _splat_posed_kernel(T, lab, P, Rs, ts, Ks, ds, pool, img):
    """img[c, v // pool, u // pool] = True for each rest point P[i] (N, 3) posed by T[lab[i]]
    (S, 4, 4) and projected into camera c (Rs, ts, Ks, ds: (C, 3, 3), (C, 3), (C, 3, 3), (C, 5));
    points behind a camera are skipped. Parallel over the cameras (each writes its own plane)."""
    C, h, w = img.shape
    for c in prange(C):
        for i in range(P.shape[0]):
            X, Y, Z = pose_point_nb(T[lab[i]], P, i)
            u, v, zc = project_point_nb(X, Y, Z, Rs[c], ts[c], Ks[c], ds[c])
            if zc <= 0.0 or not (u >= 0.0 and v >= 0.0):
                continue
            iu, iv = int(u) // pool, int(v) // pool
            if iu < w and iv < h:
                img[c, iv, iu] = True


def splat_posed_reference(T, lab, P, cams, pool: int, h: int, w: int) -> np.ndarray:
    """Plain numpy twin of the posed splat: bool (C, h, w), the cells under the rest points P
    (N, 3) posed by T[lab] (S, 4, 4) in each camera of ``cams``."""
    from ..rigid import pose_points

    X = pose_points(T, lab, P)
    img = np.zeros((len(cams), h, w), np.bool_)
    for c, cam in enumerate(cams):
        _splat(np.ascontiguousarray(cam.project(X)), pool, h, w, img[c])
    return img


@njit(cache=True)
def _uncovered_kernel(uvs, pool, evidence, out):
    """out[i] |= evidence[c][v // pool, u // pool] over cameras c; uvs (C, N, 2), evidence (C, h, w)."""
    C, N = uvs.shape[0], uvs.shape[1]
    h, w = evidence.shape[1], evidence.shape[2]
    for c in range(C):
        for i in range(N):
            u, v = uvs[c, i, 0], uvs[c, i, 1]
            if not (u >= 0.0 and v >= 0.0):
                continue
            iu, iv = int(u) // pool, int(v) // pool
            if iu < w and iv < h and evidence[c, iv, iu]:
                out[i] = True


def uncovered_reference(uvs: np.ndarray, pool: int, evidence: np.ndarray) -> np.ndarray:
    """Plain numpy twin of the kernel: bool (N,), True where some camera's evidence cell under
    the point's pixel (uvs (C, N, 2)) is set (evidence (C, h, w) bool)."""
    C, N = uvs.shape[:2]
    h, w = evidence.shape[1:]
    out = np.zeros(N, bool)
    for c in range(C):
        uv = uvs[c]
        ok = (uv[:, 0] >= 0) & (uv[:, 1] >= 0)
        iu = np.zeros(N, np.int64)
        iv = np.zeros(N, np.int64)
        iu[ok] = uv[ok, 0].astype(np.int64) // pool
        iv[ok] = uv[ok, 1].astype(np.int64) // pool
        ok &= (iu < w) & (iv < h)
        out[ok] |= evidence[c, iv[ok], iu[ok]]
    return out


def pool_mask(mask: np.ndarray, pool: int, h: int, w: int) -> np.ndarray:
    """Majority of each pool × pool cell of a bool mask (H, W) -> bool (h, w) (a cell's mean × 255
    by area resampling, rounded: above 128 is above one half for any pool up to 11)."""
    import cv2

    H, W = mask.shape
    m = np.zeros((h * pool, w * pool), np.uint8)
    m[:H, :W] = np.asarray(mask, bool).view(np.uint8) * np.uint8(255)
    return cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA) > 128


def cell_grid(cams, cell_m: float, centre=None) -> tuple[int, int, int]:
    """``(pool, h, w)``: pixels per cell side such that a cell is about ``cell_m`` metres at the
    subject (``centre`` (3,), None: 3 m from the cameras; the median camera distance and focal
    length), and the cells that cover the largest of the cameras' images."""
    depth = 3.0 if centre is None else float(np.median(
        [np.linalg.norm(c.center - np.asarray(centre, dtype=np.float64)) for c in cams]))
    f = float(np.median([c.K[0, 0] for c in cams]))
    pool = max(1, round(f * cell_m / max(depth, 0.1)))
    return pool, max(int(np.ceil(c.height / pool)) for c in cams), max(int(np.ceil(c.width / pool)) for c in cams)


class ViewCoverage:
    """One frame's cameras and masks, and the posed model's per-camera coverage of them.

    Parameters
    ----------
    cameras : list of hullcap.cameras.Camera
    masks : list of (H, W) bool ndarray or None
        The frame's silhouettes in camera order (None: the camera has no mask this frame).
    voxel_size : float
        Metres: the pooled cell is about a voxel's footprint in the image (at least a pixel).
    centre : (3,) array_like, optional
        World point the cell size is measured at (the subject; None: 3 m from each camera).
    margin_cells : int
        Cells by which the model's silhouette is dilated before it counts as not covering.
    """

    def __init__(self, cameras, masks, voxel_size: float, centre=None, margin_cells: int = 2):
        import cv2

        self.cams = [c for c, m in zip(cameras, masks) if m is not None]
        self.cache: dict = {}  # the callers' evidence of poses already splatted this frame
        ms = [m for m in masks if m is not None]
        self.margin = int(margin_cells)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * self.margin + 1,) * 2)
        if not self.cams:
            self.pool, self.h, self.w, self._pooled = 1, 1, 1, np.zeros((0, 1, 1), bool)
            return
        # a voxel's footprint at the subject: coarser cells leave gaps between limbs uncounted
        self.pool, self.h, self.w = cell_grid(self.cams, voxel_size, centre)
        self._raw, self._pooled, self._rig = ms, None, None

    @property
    def n_cameras(self) -> int:
        return len(self.cams)

    @property
    def raw_masks(self) -> list:
        """The frame's masks (H, W) bool of the cameras with one, in camera order (as given)."""
        return list(self._raw) if self.cams else []

    @property
    def masks(self) -> np.ndarray:
        """bool (C, h, w): the pooled masks (pooled on first use: most frames of a dense rig need none)."""
        if self._pooled is None:
            self._pooled = np.stack([pool_mask(np.asarray(m, bool), self.pool, self.h, self.w) for m in self._raw])
        return self._pooled

    def project(self, X: np.ndarray) -> np.ndarray:
        """Pixels (C, N, 2) of world points X (N, 3) in each camera with a mask (NaN behind it)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        return np.stack([c.project(X) for c in self.cams]) if self.cams else np.zeros((0, len(X), 2))

    def evidence(self, model_points: np.ndarray) -> np.ndarray:
        """bool (C, h, w): mask cells that the model (posed template points (M, 3), world)
        does not cover in each camera, its silhouette dilated by ``margin_cells``."""
        import cv2

        uvs = self.project(model_points)
        ev = np.empty_like(self.masks)
        for c in range(len(self.cams)):
            img = np.zeros((self.h, self.w), np.bool_)
            _splat(np.ascontiguousarray(uvs[c]), self.pool, self.h, self.w, img)
            cover = cv2.dilate(img.view(np.uint8), self._kernel).astype(bool)
            ev[c] = self.masks[c] & ~cover
        return ev

    def evidence_posed(self, T: np.ndarray, labels: np.ndarray, points: np.ndarray) -> np.ndarray:
        """:meth:`evidence` of the rest points (N, 3) posed by segment transforms T (S, 4, 4)
        by their labels (N,), posed, projected and splatted in one kernel."""
        import cv2

        img = np.zeros((len(self.cams), self.h, self.w), np.bool_)
        if len(self.cams):
            if self._rig is None:
                self._rig = camera_arrays(self.cams)
            _splat_posed_kernel(np.ascontiguousarray(T, dtype=np.float64), np.ascontiguousarray(labels, dtype=np.int64),
                                np.ascontiguousarray(points, dtype=np.float64), *self._rig, self.pool, img)
        ev = np.empty_like(self.masks)
        for c in range(len(self.cams)):
            ev[c] = self.masks[c] & ~cv2.dilate(img[c].view(np.uint8), self._kernel).astype(bool)
        return ev

    def uncovered(self, points: np.ndarray, evidence: np.ndarray) -> np.ndarray:
        """bool (N,): points (N, 3) whose projection falls on an uncovered mask cell
        (``evidence``, :meth:`evidence`) in at least one camera."""
        out = np.zeros(len(points), np.bool_)
        if len(points) and len(self.cams):
            _uncovered_kernel(np.ascontiguousarray(self.project(points)), self.pool, evidence, out)
        return out


def frame_views(take, frame: int, hull, voxel_size: float, masks=None) -> ViewCoverage:
    """The :class:`ViewCoverage` of a take's frame (its number ``frame``) and hull, the cell size
    measured at the hull's centre (``masks``: the frame's, already read; None: read here)."""
    seen = take.masks(frame) if masks is None else masks
    centre = hull.centers.mean(axis=0) if len(hull.centers) else None
    return ViewCoverage(take.cameras, seen, voxel_size, centre=centre)


def template_phantom(template, views: ViewCoverage, core_factor: float = 1.2) -> np.ndarray:
    """bool (N,): the template's voxels taken for phantom volume of its own frame's hull.

    A voxel is phantom when it lies beyond ``core_factor`` × its segment's radius from its own
    bone (the segmentation's radius, else the segment's median bone distance) and, in every
    camera of ``views`` (the template frame's), falls on mask cells that the template's core
    voxels (those within that radius) already cover: nothing in any silhouette needs it. With
    few cameras whole lobes of the hull beside a hand or between the legs pass the carving, and
    the segmentation gives them to the nearest segment, which then lies outside later hulls at
    the true pose.
    """
    from ..mesh.segment import segment_geometry

    centres, labels = template.voxel_centers, template.voxel_labels
    names = list(template.segment_names)
    radius = (template.info.get("segmentation", {}) or {}).get("radius") or {}
    own = segment_geometry(template.points).bone_distance(centres)[np.arange(len(labels)), labels]
    r = np.zeros(len(names))
    for s, n in enumerate(names):
        mine = own[labels == s]
        r[s] = float(radius.get(n, np.median(mine) if len(mine) else 0.0))
    core = own <= core_factor * r[labels]
    phantom = ~core
    if phantom.any() and views.n_cameras:
        phantom[phantom] = ~views.uncovered(centres[phantom], views.evidence(centres[core]))
    return phantom


def without_phantom(template, phantom: np.ndarray):
    """``template`` without its voxels ``phantom`` (N,) bool (:func:`template_phantom`), its
    tracking sample remapped; the template itself when none is phantom."""
    from dataclasses import replace as dc_replace

    keep = ~np.asarray(phantom, bool)
    if keep.all():
        return template
    new_index = np.cumsum(keep) - 1
    sample = np.asarray(template.sample, dtype=np.int64)
    info = {**template.info, "phantom_voxels_dropped": int((~keep).sum())}
    return dc_replace(template, voxel_ijk=template.voxel_ijk[keep], voxel_labels=template.voxel_labels[keep],
                      sample=new_index[sample[keep[sample]]], info=info)


def template_views(take, template, voxel_size: float) -> ViewCoverage | None:
    """The template frame's :class:`ViewCoverage` (no margin: a model voxel covers its own cell),
    None when the template comes from a frame the take does not hold."""
    if template.frame not in set(take.frames):
        return None
    return ViewCoverage(take.cameras, take.masks(template.frame), voxel_size,
                        centre=template.voxel_centers.mean(axis=0), margin_cells=0)
