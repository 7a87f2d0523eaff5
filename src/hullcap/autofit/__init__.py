"""Automatic skeleton for frame 0: the default skeleton fitted to a visual hull.

The paper takes the first frame's skeleton "by hand or automatically" (section 2). The automatic
path here fits the MakeHuman body's 20 named points, with bone lengths scaled to the subject, to
the hull of a subject standing roughly upright (arms anywhere they do not merge with the body):

1. *coarse volume*: the hull at about 2 cm (a coarse voxel is occupied when at least half of its
   fine voxels are), its 26-neighbour voxel graph, the distance field of the outside;
2. *up and size*: up is world +z (the convention); the height is the hull's vertical extent
   (or ``height``); the default body is the MakeHuman body whose height slider gives that
   height, scaled exactly to it;
3. *extremities*: the root is the voxel deepest inside the body (largest inscribed ball) in the
   torso's height band; geodesic distance (Dijkstra on the voxel graph) from it; the tips of the
   limbs and head are found farthest-first, each one's branch being the voxels near a shortest
   path to it (a tip counts when its own branch is at least ``0.1 * height`` long). A branch
   whose path leaves the root downwards is a leg; of the upward ones the head is the thickest
   near its tip (largest inscribed ball within ``0.07 * height`` of the tip), the others are
   arms. An arm tip closer to the root than a hand can be is read as an
   elbow (the hand rests on the body, where the hull has no tip);
4. *heading*: forward is the ankle -> toe direction of the planted foot (lowest ankle, foot
   level; else the mean of the level feet), snapped to the normal of the torso's principal
   horizontal axis when the torso section is clearly wider than deep and the two agree within
   30 degrees; with no level foot the torso normal's sign comes from the knees (a knee bends
   forward of its hip-ankle line), else both signs are refined and the better fit wins;
   right = forward × up, and the side of a limb is that of its path near the root;
5. *initial pose*: joints along each shortest path from its tip by the default bone lengths
   (hand end → wrist → elbow, toe end → ankle → knee, head top → neck), moved to the centroid
   of the hull around them; the torso points of the default body turned to the heading at the
   root; :meth:`hullcap.skeleton.Skeleton.fit_points` turns these targets into a pose;
6. *refinement*: a volumetric sample of the default body (its voxels at 2 cm, each carried
   rigidly by its segment's transform) is matched to the hull both ways, a two-sided chamfer:
   the model points' distance outside the hull (distance field) and the hull points' distance
   to the nearest model point (ICP correspondences, re-found every iteration), over the 42
   DOFs plus a global scale, by Levenberg–Marquardt with the joint limits as bounds; first
   with the targets as soft constraints, then without. Arms are where it falls into local
   minima (a forearm merged with the chest, a hand on the hip), so each arm is then refitted
   alone from the other reading of its tip (hand <-> elbow) and from a few random in-limit
   starts, keeping the lowest cost, and everything is polished once more;
7. *polish*: the best heading's fit refined to convergence (no prior) under a chamfer whose hull
   side weighs a quarter and is capped at 5 cm: the hull holds phantom volume around the body,
   and pulling every hull voxel onto the model at full weight biases the optimum (a larger body,
   limbs and ends dragged into that volume), while the model-inside-hull side has no such bias.
   The arms' restarts are run once more under this chamfer, then basin hopping over the trunk
   and head (random turns of the lower torso, upper torso and head, everything refined, kept
   when the chamfer drops). The bone lengths stay the default body's at the fitted scale.

The result is the skeleton's 20 points for the fitted pose (its accuracy against ground truth:
docs/design-notes/template.md; tests/test_autofit.py holds the bounds). What it cannot see: a hand pressed
against the body is placed where the volume allows; a crouch is not "standing" (the height
from the hull is then too small; pass ``height``).

Modules: :mod:`.hull` (steps 1 and 3: coarse volume, graph, extremities), :mod:`.body` (the
default body and its sample), :mod:`.fit` (steps 2-5, 7 and the driver), :mod:`.refine` (steps 6-7),
:mod:`.plausible` (the result's bones against an adult's of the subject's height).
"""

from .body import default_body_points
from .fit import fit_skeleton_to_hull
from .hull import coarse_volume, find_extremities
from .plausible import ImplausibleSkeletonError, check_auto_skeleton, plausibility

__all__ = [
    "ImplausibleSkeletonError",
    "check_auto_skeleton",
    "coarse_volume",
    "default_body_points",
    "find_extremities",
    "fit_skeleton_to_hull",
    "plausibility",
]
