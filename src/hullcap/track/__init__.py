"""Tracking: the likelihood of a pose against a frame's labelled hull, and the particle filter."""

from .likelihood import C1, C2, Likelihood, reference_distances, weights

__all__ = ["C1", "C2", "Likelihood", "reference_distances", "weights"]
