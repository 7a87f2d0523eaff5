"""Surface estimation (paper section 6).

- :mod:`.weights`: skin weights by bone heat restricted by the segmentation (eq. 9);
- :mod:`.deform`: LBS by the tracked pose (eq. 10) and the silhouette-constrained Laplacian
  deformation (eq. 11), the silhouette mismatch metric and point-to-surface distances;
- :mod:`.rims`: the rim correspondences that constrain eq. 11 (contour vertices paired with the
  observed silhouette contours);
- :mod:`.reference`: per-segment rigid refinement (eq. 12, Kabsch + optional ICP) and the
  reference surface handed to the next frame.

Typical use for a take (template ``v, f`` with labels ``lab`` and skeleton ``sk`` at frame 0)::

    W = skin_weights(v, f, lab, skeleton_bones(sk))
    deformer = SilhouetteDeformer(v, f)                 # once per template
    for t in frames:
        T = sk.fk(chi[t])[0]                            # tracked pose
        v_skin = pose_template(v, W, T)
        v_def, info = deformer.deform(v_skin, cameras, take.masks(t))
        T_ref, v_ref = refine_pose(v, v_def, lab, W, T_init=T)
"""

from .deform import (DeformInfo, SilhouetteDeformer, deform_to_silhouettes, pose_template, silhouette_mismatch,
                     surface_distance)
from .rims import ContourField, Rims, rim_correspondences, rims_all, vertex_normals
from .reference import icp_segments, refine_pose, segment_transforms
from .weights import bone_distances, skeleton_bones, skin_weights, weight_difference

__all__ = [
    "ContourField",
    "DeformInfo",
    "Rims",
    "SilhouetteDeformer",
    "bone_distances",
    "deform_to_silhouettes",
    "icp_segments",
    "pose_template",
    "refine_pose",
    "rim_correspondences",
    "rims_all",
    "segment_transforms",
    "silhouette_mismatch",
    "skeleton_bones",
    "skin_weights",
    "surface_distance",
    "vertex_normals",
    "weight_difference",
]
