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

A MAP probability within a relative :data:`EDGE_RTOL` below a bin edge or
the 0.9 threshold counts as on it (:func:`confidence_bin`, :func:`is_confident`):
exact ratios such as 1/2 must not change bin with their last bit.

Each is averaged over agents within a run; summaries report the mean over
runs and its standard error (the calibration error's by the jackknife over runs).
"""

from __future__ import annotations

import numpy as np

from massol.core import _metric_kernels
from massol.core._metric_kernels import EDGE_RTOL
from massol.core.filter import MAP_TIE_RTOL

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
# the running sums score_step adds to, in the row order of its ``sums`` (massol.core._metric_kernels.CORRECT ..)
SCORE_SUMS = ("correct", "correct_tile", "distance", "heading", "margin", "margin_correct", "log_score",
              "confident_wrong")
_NO_TIES = np.zeros(1)  # the tie uniforms passed when there are none (never read)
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


def confidence_bin(confidence: np.ndarray, bins: int = CALIBRATION_BINS) -> np.ndarray:
    """Index ``(...)`` int64 of the equal-width bin ``[j / bins, (j + 1) / bins)`` of each
    MAP probability ``confidence`` ``(...)`` in [0, 1] (1 in the last bin); a value within
    :data:`EDGE_RTOL` below an edge is on it."""
    return np.minimum((np.asarray(confidence) * bins * (1.0 + EDGE_RTOL)).astype(np.int64), bins - 1)


def is_confident(confidence: np.ndarray) -> np.ndarray:
    """``(...)`` bool: MAP probability ``confidence`` at least :data:`CONFIDENT` (within :data:`EDGE_RTOL`)."""
    return np.asarray(confidence) * (1.0 + EDGE_RTOL) >= CONFIDENT


def calibration_bins(confidence: np.ndarray, correct: np.ndarray, bins: int = CALIBRATION_BINS):
    """Per-bin counts, summed confidence and summed correctness ``(..., bins)``
    of MAP probabilities ``confidence`` ``(..., n)`` in [0, 1] and ``correct`` ``(..., n)`` bool
    (bins by :func:`confidence_bin`)."""
    b = confidence_bin(confidence, bins)
    onehot = b[..., None] == np.arange(bins)
    return (onehot.sum(axis=-2).astype(float), (onehot * np.asarray(confidence)[..., None]).sum(axis=-2),
            (onehot * np.asarray(correct)[..., None]).sum(axis=-2).astype(float))


def expected_calibration_error(count: np.ndarray, confidence_sum: np.ndarray, correct_sum: np.ndarray) -> np.ndarray:
    """ECE ``sum_b (n_b / n) |mean confidence_b - accuracy_b|`` from bin sums ``(..., bins)``."""
    n = count.sum(axis=-1)
    gap = np.abs(confidence_sum - correct_sum)  # n_b |conf_b - acc_b|
    return np.divide(gap.sum(axis=-1), n, out=np.full(np.shape(n), np.nan), where=n > 0)


def score_step(sums: np.ndarray, bins: np.ndarray, first: np.ndarray, step: int, belief: np.ndarray,
               row: np.ndarray, col: np.ndarray, heading: np.ndarray, u_tie: np.ndarray | None,
               dmax: float) -> np.ndarray:
    """Add the metrics of one step to running sums, in one pass over the belief; returns the
    step's batch means ``(3,)``: fraction correct, distance error, MAP confidence (margin).

    ``belief`` ``(R, K, H, W, D)``; true states ``row``, ``col``, ``heading``
    ``(R, K)``; MAP ties (within :data:`massol.core.filter.MAP_TIE_RTOL`) broken
    by the uniforms ``u_tie`` ``(R, K)`` as :func:`massol.core.filter.map_state_and_margin`
    does (lowest index when None); ``dmax``: the map's largest tile distance.
    Updated in place (C-contiguous float64): ``sums`` ``(8, R, K)``, rows
    :data:`SCORE_SUMS`: the summed correctness, tile correctness, distance error /
    ``dmax`` (figure 3-4), heading error / ``D`` (only when ``D > 1``; figure 5-10),
    margin (figure 5-11), margin where correct, :func:`log_score_bits`,
    confident-and-wrong;
    ``bins`` ``(R, 3, CALIBRATION_BINS)``, the :func:`calibration_bins` of the MAP
    probability with the agents of a run pooled; ``first`` ``(R, K)``, set to
    ``step + 1`` where still NaN and the MAP state is correct.
    """
    R, K, H, W, D = belief.shape
    flat = np.ascontiguousarray(belief, dtype=float).reshape(R * K, H * W * D)
    state = [np.ascontiguousarray(np.broadcast_to(a, (R, K)), dtype=np.int64).reshape(-1) for a in (row, col, heading)]
    use_u = u_tie is not None
    u = np.ascontiguousarray(np.broadcast_to(u_tie, (R, K)), dtype=float).reshape(-1) if use_u else _NO_TIES
    if not (sums.shape == (_metric_kernels.N_SUMS, R, K) and bins.shape == (R, 3, CALIBRATION_BINS)
            and first.shape == (R, K) and all(a.dtype == float and a.flags.c_contiguous for a in (sums, bins, first))):
        raise ValueError(f"running sums must be C-contiguous float64 arrays fitting a belief of shape {belief.shape}, "
                         f"got {sums.shape}, {bins.shape}, {first.shape}")
    series, scratch = np.empty(3), np.empty((3, R * K))
    _metric_kernels.score_step(flat, *state, u, use_u, K, W, D, MAP_TIE_RTOL, float(dmax), CONFIDENT,
                               float(step + 1), sums.reshape(_metric_kernels.N_SUMS, R * K), bins,
                               first.reshape(-1), scratch, series)
    sums[_metric_kernels.LOG_SCORE] += log_score_bits(scratch[2]).reshape(R, K)  # numpy's log2, bitwise
    return series
