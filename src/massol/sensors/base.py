"""What a sensor is to the filter: observations in, log-likelihoods over states out.

A sensor model holds what it needs to explain an observation (the map, its
fidelity) and maps an observation to ``log P(z | x)`` over the state grid
``(..., H, W, D)``.  Observations are small named tuples of arrays whose
leading axes batch runs and agents; a single agent's observation has no
leading axes.  The filter (:func:`massol.core.filter.update`) consumes the
log-likelihood; the raw-measurement message (section 5.7) is built from it.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np


class SetObservation(NamedTuple):
    """Set labels seen by the set sensor (eq. 3.3).

    ``labels`` ``(..., 1 + 3 * depth)`` int: the own tile's observed set,
    then each adjacent tile's in the order of
    :func:`massol.sensors.adjacent.adjacent_offsets`; ``-1`` where the seen
    tile lay off the map.  ``depth`` is the adjacent-sensing depth (0..3).
    """

    labels: np.ndarray
    depth: int


class ViewObservation(NamedTuple):
    """Images seen by the descriptor sensor, as rows of its precomputed view table.

    ``view`` ``(..., 1 + 3 * depth)`` int: index of each seen image (own
    tile first, then the adjacent tiles); ``seen`` ``(..., 1 + 3 * depth)``
    bool, False where the seen tile lay off the map; ``depth`` as in
    :class:`SetObservation`; ``weight`` ``(..., 1 + 3 * depth)`` or None: how
    much each image counts (its log-likelihood is multiplied by it; see
    :func:`massol.agent.steps.discount_repeats`).
    """

    view: np.ndarray
    seen: np.ndarray
    depth: int
    weight: np.ndarray | None = None


class DescriptorObservation(NamedTuple):
    """Descriptors computed in flight (category probabilities or embeddings
    of what the camera sees).

    ``descriptor`` ``(..., 1 + 3 * depth, E)``: own tile first, then the
    adjacent tiles; ``seen`` and ``depth`` as in :class:`ViewObservation`.
    """

    descriptor: np.ndarray
    seen: np.ndarray
    depth: int


class ReadingChannel(NamedTuple):
    """What one seen tile tells, as a discrete channel (for guidance lookahead).

    ``prob`` ``(..., H * W, Dc, Z)``: ``P(reading z | the seen tile, the
    camera heading)``, tile-major; ``Dc = 1`` when the reading does not
    depend on the heading, 8 when it does.  ``entropy`` ``(..., H * W, Dc)``:
    each row's entropy in nats.  Leading axes broadcast like the sensor's
    (one map per run in the simulator).
    """

    prob: np.ndarray
    entropy: np.ndarray

    @classmethod
    def of(cls, prob: np.ndarray) -> "ReadingChannel":
        """The channel with rows ``prob`` and their entropies (0 log 0 = 0)."""
        prob = np.asarray(prob, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(prob > 0, -prob * np.log(np.where(prob > 0, prob, 1.0)), 0.0)
        return cls(prob, terms.sum(axis=-1))


@runtime_checkable
class Sensor(Protocol):
    """A sensor model over an ``H x W`` map with ``D`` headings."""

    rows: int
    cols: int

    def log_likelihood(self, observation, headings: int) -> np.ndarray:
        """``log P(z | x)`` up to a constant per batch element, ``(..., H, W, headings)``."""
        ...
