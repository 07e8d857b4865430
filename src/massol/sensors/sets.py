"""The set sensor (eqs. 3.3, 4.2).

The observed set is the true set of the tile with probability ``p`` and
otherwise uniform over the other ``M - 1`` sets (eq. 4.2, the symmetric
channel of :mod:`massol.core.confusion`), so

    P(z = s | x) = p                 if S(x) = s
                 = (1 - p) / (M - 1)  otherwise.

With adjacent-tile sensing (section 5.8) every seen tile is an independent
set observation; :mod:`massol.sensors.adjacent` combines them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from massol.core import confusion
from massol.core.grid import N_HEADINGS
from massol.sensors.adjacent import adjacent_offsets, combine_indexed
from massol.sensors.base import ReadingChannel, SetObservation


def set_loglik_table(world: np.ndarray, sets: int, p: float) -> np.ndarray:
    """``log P(z = s | x)`` for every observed set ``s`` and tile ``x`` (eq. 4.2).

    Parameters
    ----------
    world : (..., H, W) int labels in ``0..sets-1``.
    p : float in (0, 1], sensor fidelity (eq. 3.3).

    Returns
    -------
    (..., sets, H, W) float; ``-inf`` where ``p = 1`` rules a tile out.
    """
    if not 0 < p <= 1:
        raise ValueError(f"sensor fidelity p must lie in (0, 1], got {p}")
    world = np.asarray(world)
    with np.errstate(divide="ignore"):
        log_c = np.log(confusion.confusion_matrix(sets, p))  # [observed, true]
    return np.moveaxis(log_c[:, world], 0, -3)


def observe_sets(true_sets: np.ndarray, sets: int, p: float, u_ok: np.ndarray, u_which: np.ndarray) -> np.ndarray:
    """Draw set observations (eq. 4.2) from uniforms ``u_ok``, ``u_which``."""
    return confusion.draw(true_sets, sets, p, u_ok, u_which)


def _per_batch_entry(table: np.ndarray, labels: np.ndarray):
    """A sensor table ``(..., M, H, W)`` and observed sets ``(..., n)`` over one flat batch axis.

    Returns the distinct worlds' tables ``(T, M, H, W)``, the world of each
    batch entry ``(B,)`` (the table's and the observations' leading axes
    broadcast together), the observed sets ``(B, n)`` int64 (negative where
    unseen) and the broadcast leading shape."""
    lead = np.broadcast_shapes(table.shape[:-3], labels.shape[:-1])
    B = int(np.prod(lead, dtype=np.int64))
    worlds = table.reshape((-1,) + table.shape[-3:])
    table_of = np.broadcast_to(np.arange(len(worlds)).reshape(table.shape[:-3]), lead).reshape(B)
    labels_b = np.broadcast_to(labels, lead + labels.shape[-1:]).reshape(B, labels.shape[-1]).astype(np.int64)
    return worlds, table_of, labels_b, lead


PRODUCT_FLOOR = 1e-280  # the smallest product of set probabilities the linear-scale likelihood forms


@dataclass(frozen=True)
class SetSensor:
    """The set sensor over a labelled map.

    ``labels`` ``(..., H, W)`` int: the map's set labels, with leading axes
    that broadcast against the observations' (one world per run in the
    simulator, none for a single agent).  ``log_table`` is
    :func:`set_loglik_table`, ``(..., M, H, W)``.
    """

    labels: np.ndarray
    sets: int
    p: float

    def __post_init__(self):
        # C-contiguous once, so the compiled likelihood reads it in place
        log_table = np.ascontiguousarray(set_loglik_table(self.labels, self.sets, self.p))
        object.__setattr__(self, "log_table", log_table)
        # eq. 4.2 on the linear scale, each observed set's map over its peak: exp(log P - max log P), the
        # very numbers the filter's update forms from a depth-0 log-likelihood (core._kernels.log_shift)
        peak = log_table.max(axis=(-2, -1), keepdims=True)
        object.__setattr__(self, "table", np.exp(log_table - np.where(peak == -np.inf, 0.0, peak)))
        # eq. 4.2 itself, P(z = s | x), for the adjacent tiles' product on the linear scale
        probability = np.ascontiguousarray(np.exp(log_table))
        object.__setattr__(self, "probability_table", probability)
        positive = probability[probability > 0]  # the smallest factor of that product (an off-map tile's 1 / M too)
        object.__setattr__(self, "smallest_factor",
                           min(float(positive.min()) if positive.size else 1.0, 1.0 / self.sets))

    @property
    def rows(self) -> int:
        return self.labels.shape[-2]

    @property
    def cols(self) -> int:
        return self.labels.shape[-1]

    def log_likelihood(self, observation: SetObservation, headings: int) -> np.ndarray:
        """``log P(z | x)`` of an own-tile plus adjacent-tile observation, ``(..., H, W, headings)``.

        The observations' table maps combined by
        :func:`massol.sensors.adjacent.combine_indexed` straight from the
        sensor's table (the observed set picks the map, so no gathered copy of
        ``n`` maps per batch entry); at depth 0 the own tile's table map, one gather.
        """
        labels, depth = self._checked(observation, headings)
        if depth == 0:  # the own tile's table map alone (one gather), the same for every heading
            worlds, table_of, labels_b, lead = _per_batch_entry(self.log_table, labels)
            own = worlds[table_of, np.maximum(labels_b[:, 0], 0)]  # (B, H, W)
            return np.ascontiguousarray(np.broadcast_to(own[..., None], own.shape + (headings,))).reshape(
                lead + own.shape[1:] + (headings,))
        # A hypothesis predicting an off-map tile: the chance 1/M of any particular label.
        return self._combined(self.log_table, labels, depth, headings, -np.log(self.sets), product=False)

    def linear_likelihood(self, observation: SetObservation, headings: int) -> np.ndarray | None:
        """``P(z | x)`` of an own-tile plus adjacent-tile observation on the linear scale, maximum one
        per batch element: ``(..., H, W, 1)`` at depth 0 (:meth:`tile_likelihood`), ``(..., H, W,
        headings)`` deeper; None where the product could leave the normal range of float64 (then
        :meth:`log_likelihood`).

        Deeper, the seen tiles' probabilities are multiplied per state
        (:func:`massol.sensors.adjacent.combine_indexed` with ``product``) and
        divided by their maximum: ``exp(log L - max log L)``, what
        :func:`massol.core.filter.update` forms from :meth:`log_likelihood`,
        to round-off (``tests/test_ch5_kernels.py`` holds it to 1e-12), without
        the logarithm, the shift and the exponential per state.
        """
        labels, depth = self._checked(observation, headings)
        if depth == 0:
            return self.tile_likelihood(observation)
        if labels.shape[-1] * np.log(self.smallest_factor) < np.log(PRODUCT_FLOOR):  # a product could underflow
            return None
        return self._combined(self.probability_table, labels, depth, headings, 1.0 / self.sets, product=True)

    def _checked(self, observation: SetObservation, headings: int) -> tuple[np.ndarray, int]:
        """The observation's labels ``(..., n)`` and depth, refused where they do not fit."""
        labels = np.asarray(observation.labels)
        depth = int(observation.depth)
        n = labels.shape[-1]
        if n != 1 + 3 * depth:
            raise ValueError(f"a depth-{depth} set observation has {1 + 3 * depth} slots, got {n}")
        if depth > 0 and headings != N_HEADINGS:
            raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
        adjacent_offsets(depth)  # validates the depth
        return labels, depth

    def _combined(self, table: np.ndarray, labels: np.ndarray, depth: int, headings: int, neutral: float,
                  product: bool) -> np.ndarray:
        """Figure 5-6 over ``table`` (``log_table`` summed, or ``probability_table`` multiplied),
        each slot's map picked by its observed set (unseen slots skipped), ``neutral`` off the map."""
        worlds, table_of, labels_b, lead = _per_batch_entry(table, labels)
        B, (M, H, W) = len(table_of), worlds.shape[-3:]
        index = table_of[:, None] * M + np.maximum(labels_b, 0)
        out = combine_indexed(worlds.reshape((-1, H, W, 1)), index, labels_b >= 0,
                              np.full((B, labels_b.shape[1]), neutral), depth, headings, product=product)
        return out.reshape(lead + (H, W, headings))

    def tile_likelihood(self, observation: SetObservation) -> np.ndarray | None:
        """``P(z | x)`` of an own-tile observation (depth 0) on the linear scale, ``(..., H, W, 1)``
        (the same for every heading), maximum one; None at depth > 0 (the adjacent tiles' product
        is :meth:`linear_likelihood`).

        The own tile's map of :attr:`table`, one gather: the likelihood
        :func:`massol.core.filter.update` would form from :meth:`log_likelihood`,
        without the logarithm, the shift and the exponential per state
        (:func:`massol.agent.steps.sense` takes it to
        :func:`massol.core.filter.update_linear`).
        """
        if int(observation.depth) != 0:
            return None
        labels = np.asarray(observation.labels)
        if labels.shape[-1] != 1:
            raise ValueError(f"a depth-0 set observation has 1 slot, got {labels.shape[-1]}")
        worlds, table_of, labels_b, lead = _per_batch_entry(self.table, labels)
        return worlds[table_of, np.maximum(labels_b[:, 0], 0)].reshape(lead + worlds.shape[-2:] + (1,))

    def reading_channel(self) -> ReadingChannel:
        """The set sensor as a channel from the seen tile to the observed set
        (eq. 4.2): ``P(z | tile) = C[z, S(tile)]``, ``(..., H * W, 1, M)``."""
        c = confusion.confusion_matrix(self.sets, self.p)  # [observed, true]
        labels = np.asarray(self.labels)
        flat = labels.reshape(labels.shape[:-2] + (-1,))
        return ReadingChannel.of(c.T[flat][..., None, :])
