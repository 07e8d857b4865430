"""Localization metrics accumulated over a flight (definitions in :mod:`massol.core.metrics`).

:class:`LocalizationMetrics` takes the beliefs and the true states of a
batch ``(R, K)`` after every step and returns per-agent metrics ``(R, K)``
and per-step series averaged over the batch.  Both engines feed it (the
online engine with a batch of one run), so a metric has one implementation.
"""

from __future__ import annotations

import numpy as np

from massol.core import grid
from massol.core.metrics import CALIBRATION_BINS, SCORE_SUMS, entropy_bits, expected_calibration_error, score_step


class LocalizationMetrics:
    """Running sums of the localization metrics of ``R`` runs x ``K`` agents over ``T`` steps."""

    def __init__(self, runs: int, agents: int, steps: int, rows: int, cols: int, headings: int):
        self.shape = (runs, agents)
        self.T, self.H, self.W, self.D = steps, rows, cols, headings
        self._dmax = grid.max_tile_distance(rows, cols)
        # running sums over steps, one row per metric (massol.core.metrics.SCORE_SUMS)
        self._sums = np.zeros((len(SCORE_SUMS),) + self.shape)
        self._acc = dict(zip(SCORE_SUMS, self._sums))
        # per-run reliability bins of the MAP probability: count, summed confidence, summed correctness
        self.bins = np.zeros((runs, 3, CALIBRATION_BINS))
        self._first = np.full(self.shape, np.nan)
        self.series = {name: np.zeros(steps) for name in ("fraction_correct", "distance_error", "map_confidence")}
        self._final = None

    def add(self, t: int, belief: np.ndarray, row: np.ndarray, col: np.ndarray, heading: np.ndarray,
            u_tie: np.ndarray | None = None) -> None:
        """Score step ``t``: ``belief`` ``(R, K, H, W, D)``, true state ``(R, K)``;
        MAP ties are broken by the uniforms ``u_tie`` ``(R, K)`` (lowest index when None)."""
        fraction_correct, distance_error, margin = score_step(self._sums, self.bins, self._first, t, belief, row,
                                                              col, heading, u_tie, self._dmax)
        self.series["fraction_correct"][t] = fraction_correct
        self.series["distance_error"][t] = distance_error
        self.series["map_confidence"][t] = margin
        self._final = belief

    def pooled(self) -> dict[str, np.ndarray]:
        """Statistics pooled over agent-steps, per run: ``calibration_bins`` ``(R, 3, bins)``."""
        return {"calibration_bins": self.bins.copy()}

    def per_agent(self, steps: int | None = None) -> dict[str, np.ndarray]:
        """Per-agent metrics ``(R, K)`` of the whole flight (the last belief gives the entropy).

        ``steps``: score only the first ``steps`` steps (those :meth:`add`
        was called for; a live agent that died early), default all ``T``.
        """
        T, acc = (self.T if steps is None else int(steps)), self._acc
        if not 1 <= T <= self.T:
            raise ValueError(f"steps must lie in 1..{self.T}, got {steps}")
        h_max = np.log2(self.H * self.W * self.D)
        entropy_final = entropy_bits(self._final) / h_max if h_max > 0 else np.zeros(self.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            margin_correct = acc["margin_correct"] / acc["correct"]
        return {
            "fraction_correct": acc["correct"] / T,
            "fraction_correct_tile": acc["correct_tile"] / T,
            "distance_error": acc["distance"] / T,
            "heading_error": acc["heading"] / T if self.D > 1 else np.full(self.shape, np.nan),
            "steps_to_first_match": np.where(np.isnan(self._first), 1.0, self._first / T),
            "entropy_remaining": entropy_final,
            "map_confidence": acc["margin"] / T,
            "map_confidence_correct": margin_correct,
            "log_score": acc["log_score"] / T,
            "confident_wrong": acc["confident_wrong"] / T,
        }


def reliability_diagram(bins: np.ndarray) -> dict[str, list]:
    """The reliability diagram of per-run bins ``(R, 3, bins)`` pooled over runs: per bin the
    count, the mean MAP probability and the fraction correct (None in an empty bin)."""
    count, conf, correct = np.asarray(bins, dtype=float).sum(axis=0)
    return {"count": count.tolist(),
            "confidence": [None if n == 0 else float(c / n) for n, c in zip(count, conf)],
            "accuracy": [None if n == 0 else float(a / n) for n, a in zip(count, correct)]}


def calibration_summary(bins: np.ndarray) -> tuple[float | None, float | None]:
    """Pooled expected calibration error of per-run bins ``(R, 3, bins)`` and
    its jackknife standard error over runs (None when undefined)."""
    total = bins.sum(axis=0)
    ece = expected_calibration_error(*total)
    R = len(bins)
    if not np.isfinite(ece):
        return None, None
    if R < 2:
        return float(ece), 0.0
    loo = expected_calibration_error(*np.moveaxis(total[None] - bins, 1, 0))  # leave one run out, (R,)
    loo = loo[np.isfinite(loo)]
    se = float(np.sqrt((len(loo) - 1) / len(loo) * np.sum((loo - loo.mean()) ** 2))) if len(loo) > 1 else 0.0
    return float(ece), se
