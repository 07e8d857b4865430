"""Localization metrics (SPEC part 7; tables 5.1, 5.2; figures 3-3..3-7, 5-7..5-12).

Per run and agent, over the steps of a flight:

* ``fraction_correct``: fraction of steps whose MAP state is the true one
  (tile, and heading when ``D = 8``); ``fraction_correct_tile`` ignores heading.
* ``distance_error``: mean distance between MAP tile and true tile, divided
  by the map's largest tile distance (figure 3-4).
* ``heading_error``: mean circular heading error of the MAP state divided by
  the number of headings (figure 5-10); undefined (None) when ``D = 1``.
* ``steps_to_first_match``: first step whose MAP state is correct, as a
  fraction of the flight; 1.0 when it never happens (figure 5-8).
* ``entropy_remaining``: entropy of the final belief over the entropy of the
  uniform starting belief, ``log2(H W D)`` (figure 5-12).
* ``map_confidence``: mean of ``P(MAP) - P(second best)`` over steps
  (figure 5-11); ``map_confidence_correct`` averages it over correct steps only.

Each is averaged over agents within a run; summaries report the mean over
runs and its standard error.
"""

from __future__ import annotations

import numpy as np

METRIC_NAMES = (
    "fraction_correct",
    "fraction_correct_tile",
    "distance_error",
    "heading_error",
    "steps_to_first_match",
    "entropy_remaining",
    "map_confidence",
    "map_confidence_correct",
)
# SPEC's required keys, in table order.
TABLE_METRICS = (
    "fraction_correct",
    "distance_error",
    "heading_error",
    "steps_to_first_match",
    "entropy_remaining",
    "map_confidence",
)


def entropy_bits(belief: np.ndarray, axes: tuple[int, ...] | None = (-3, -2, -1)) -> np.ndarray:
    """Shannon entropy in bits over ``axes`` (eq. 4.6, log base 2; None: every
    axis); 0 log 0 = 0."""
    b = np.asarray(belief, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(b > 0, -b * np.log2(np.where(b > 0, b, 1.0)), 0.0)
    return terms.sum(axis=axes)
