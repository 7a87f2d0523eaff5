"""Tracking (paper sections 2.2-6): one module per concern.

- :mod:`.options`: :class:`~.options.TrackOptions`, the tracker's per-frame choices;
- :mod:`.labels`: the hull's voxels labelled by the posed template (section 2.2);
- :mod:`.likelihood`: the distance of a pose to the labelled hull (eqs. 5-7);
- :mod:`.collision`: the self-intersection test (section 4.2, eq. 4);
- :mod:`.apf`: the annealed particle filter with local memorization (section 5);
- :mod:`.icp`: the pose refined by ICP after the search; :mod:`.recover`: lost limbs searched
  against the hull alone; :mod:`.confidence`: the pose against the hull without labels;
- :mod:`.tracker`: :class:`~.tracker.Tracker`, one frame as its passes;
- :mod:`.backward`: the backward pass over low-confidence stretches;
- :mod:`.run`: :func:`~.run.track_take`, a take with its checkpoint and run record (``hullcap
  track``, :mod:`hullcap.cli.track`).
"""

from .likelihood import C1, C2, Likelihood, distances_reference, weights

__all__ = ["C1", "C2", "Likelihood", "distances_reference", "weights"]
