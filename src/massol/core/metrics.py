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

Calibration (is the belief's confidence earned?), over agent-steps:

* ``log_score``: mean of ``-log2 P(true state)`` in bits (a uniform belief
  scores ``log2(H W D)``; lower is better).  A true state given probability
  zero scores :data:`LOG_SCORE_CAP` bits rather than infinity.
* ``confident_wrong``: fraction of agent-steps whose MAP state has
  probability >= 0.9 and is wrong.
* ``calibration_error``: expected calibration error of the MAP probability
  against correctness, 10 equal-width bins (:func:`expected_calibration_error`),
  pooled over every agent-step of a sweep point.

Each is averaged over agents within a run; summaries report the mean over
runs and its standard error (the calibration error's by the jackknife over runs).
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
    "log_score",
    "confident_wrong",
    "calibration_error",
)
# -log2 of the smallest positive double: what a true state of probability zero scores.
LOG_SCORE_CAP = 1074.0
CONFIDENT = 0.9
CALIBRATION_BINS = 10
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


def log_score_bits(p_true: np.ndarray) -> np.ndarray:
    """``-log2 P(true state)`` in bits, capped at :data:`LOG_SCORE_CAP` for probability zero."""
    p = np.asarray(p_true, dtype=float)
    with np.errstate(divide="ignore"):
        return np.minimum(-np.log2(p), LOG_SCORE_CAP)


def calibration_bins(confidence: np.ndarray, correct: np.ndarray, bins: int = CALIBRATION_BINS):
    """Per-bin counts, summed confidence and summed correctness ``(..., bins)``
    of MAP probabilities ``confidence`` ``(..., n)`` in [0, 1] and ``correct`` ``(..., n)`` bool."""
    b = np.minimum((np.asarray(confidence) * bins).astype(np.int64), bins - 1)
    onehot = b[..., None] == np.arange(bins)
    return (onehot.sum(axis=-2).astype(float), (onehot * np.asarray(confidence)[..., None]).sum(axis=-2),
            (onehot * np.asarray(correct)[..., None]).sum(axis=-2).astype(float))


def expected_calibration_error(count: np.ndarray, confidence_sum: np.ndarray, correct_sum: np.ndarray) -> np.ndarray:
    """ECE ``sum_b (n_b / n) |mean confidence_b - accuracy_b|`` from bin sums ``(..., bins)``."""
    n = count.sum(axis=-1)
    gap = np.abs(confidence_sum - correct_sum)  # n_b |conf_b - acc_b|
    return np.divide(gap.sum(axis=-1), n, out=np.full(np.shape(n), np.nan), where=n > 0)
