"""Localization metrics accumulated over a flight (definitions in :mod:`massol.core.metrics`).

:class:`LocalizationMetrics` takes the beliefs and the true states of a
batch ``(R, K)`` after every step and returns per-agent metrics ``(R, K)``
and per-step series averaged over the batch.  Both engines feed it (the
online engine with a batch of one run), so a metric has one implementation.
"""

from __future__ import annotations

import numpy as np

from massol.core import grid
from massol.core.filter import map_margin, map_state
from massol.core.metrics import entropy_bits


class LocalizationMetrics:
    """Running sums of the localization metrics of ``R`` runs x ``K`` agents over ``T`` steps."""

    def __init__(self, runs: int, agents: int, steps: int, rows: int, cols: int, headings: int):
        self.shape = (runs, agents)
        self.T, self.H, self.W, self.D = steps, rows, cols, headings
        self._dmax = grid.max_tile_distance(rows, cols)
        self._acc = {name: np.zeros(self.shape) for name in
                     ("correct", "correct_tile", "distance", "heading", "margin", "margin_correct")}
        self._first = np.full(self.shape, np.nan)
        self.series = {name: np.zeros(steps) for name in ("fraction_correct", "distance_error", "map_confidence")}
        self._final = None

    def add(self, t: int, belief: np.ndarray, row: np.ndarray, col: np.ndarray, heading: np.ndarray) -> None:
        """Score step ``t``: ``belief`` ``(R, K, H, W, D)``, true state ``(R, K)``."""
        D, W = self.D, self.W
        est_tile, est_head = np.divmod(map_state(belief), D)
        est_r, est_c = np.divmod(est_tile, W)
        tile_ok = (est_r == row) & (est_c == col)
        ok = tile_ok & (est_head == heading)
        dist = np.hypot(est_r - row, est_c - col) / self._dmax
        margin = map_margin(belief)
        acc = self._acc
        acc["correct"] += ok
        acc["correct_tile"] += tile_ok
        acc["distance"] += dist
        if D > 1:
            acc["heading"] += grid.heading_error(est_head, heading) / D
        acc["margin"] += margin
        acc["margin_correct"] += np.where(ok, margin, 0.0)
        self._first = np.where(np.isnan(self._first) & ok, t + 1, self._first)
        self.series["fraction_correct"][t] = ok.mean()
        self.series["distance_error"][t] = dist.mean()
        self.series["map_confidence"][t] = margin.mean()
        self._final = belief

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
        }
