"""One agent step on a sparse belief, for maps of up to millions of tiles (eqs. 3.6, 3.7, 3.13, 3.14).

The same step as :mod:`massol.agent.steps` (predict with odometry, sense,
build the message, fold in the rings of the messages received), for one
agent whose belief is a :class:`massol.core.sparse.SparseBelief`: only the
states holding all but ``delta`` of the mass are kept after each update, and
the ring weights are evaluated at the kept tiles only
(:func:`massol.cooperation.rings.ring_weights_at`).  Memory and work are
linear in the map (the sensor's likelihood map, a message) and in the kept
states times the ring, never ``N x N``; the equations are those of the
dense step (``tests/test_sparse.py`` checks both against each other, and the
truncated filter against its bound).

Ranging: bounded noise (the dissertation's hard ring) only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.cooperation.ranging import BoundedRanging
from massol.cooperation.rings import RingGeometry, ring_offsets, ring_weights, ring_weights_at
from massol.core import motion as motion_model
from massol.core import sparse
from massol.core.sparse import SparseBelief

DEFAULT_DELTA = 1e-9
# The FFT ring is taken once gathering at the kept tiles would read more than this many values per
# L1 L2 log2(L1 L2) of the FFT grid (a gathered value costs about 5 times an FFT operation here).
FFT_GATHER_RATIO = 0.2


def predict(sb: SparseBelief, model: motion_model.MotionModel, reported_move: int | None = None,
            odometry_accuracy: float | None = None) -> SparseBelief:
    """Prediction (eq. 3.7), with odometry when both ``reported_move`` and ``odometry_accuracy`` are given."""
    odometry = None
    if reported_move is not None and odometry_accuracy is not None:
        odometry = motion_model.odometry_likelihood(int(reported_move), model.n_moves, odometry_accuracy)
    return sparse.predict(sb, model, odometry)


class SparseSense(NamedTuple):
    """The truncated posterior, the observation's likelihood ``(H, W, D)``
    scaled to maximum one over the map (a raw message is built from it), and
    whether the update hit the conflict policy."""

    belief: SparseBelief
    likelihood: np.ndarray
    conflict: bool


def sense(sb: SparseBelief, sensor, observation, on_conflict: str = "reset", delta: float = DEFAULT_DELTA) -> SparseSense:
    """Measurement update (eq. 3.6) with the sensor's log-likelihood, then :func:`massol.core.sparse.truncate`.

    The sensor's log-likelihood map is computed once, ``(H, W, D)`` (linear in
    the map), and read at the kept states.
    """
    log_lik = np.asarray(sensor.log_likelihood(observation, sb.shape[2]), dtype=float)
    log_lik = np.broadcast_to(log_lik, tuple(sb.shape))
    top = float(log_lik.max())
    if not np.isfinite(top):
        raise ValueError("the observation's log-likelihood is -inf or NaN everywhere")
    res = sparse.update_log(sb, log_lik.reshape(-1)[sb.index], log_scale=top, on_conflict=on_conflict)
    likelihood = np.exp(log_lik - top)
    return SparseSense(sparse.truncate(res.belief, delta), likelihood, res.conflict)


def ring_likelihood(sb: SparseBelief, q: np.ndarray, distance: float, ranging: BoundedRanging,
                    geometry: RingGeometry | None = None) -> np.ndarray:
    """Ring weights of eq. 3.13 at the kept states, ``(n,)``, unscaled (a sum of
    ``q``'s probabilities, so at most one on every state, as the bound needs).

    Read at the kept tiles (:func:`massol.cooperation.rings.ring_weights_at`,
    kept tiles x ring offsets) unless the map-wide FFT ring
    (:func:`massol.cooperation.rings.ring_weights`, ``method="fft"``) costs
    less, as on a first step that still covers the map; ``geometry`` (of the
    map; made when None) serves the FFT.
    """
    if not isinstance(ranging, BoundedRanging):
        raise ValueError(f"the sparse step supports bounded ranging noise only, got {type(ranging).__name__}")
    H, W, D = sb.shape
    tiles, inverse = np.unique(sb.index // D, return_inverse=True)
    n_offsets = len(ring_offsets(float(distance), ranging.epsilon, H, W))
    geometry = geometry or RingGeometry(H, W)
    L1, L2 = geometry.fft_shape
    if len(tiles) * n_offsets > FFT_GATHER_RATIO * L1 * L2 * np.log2(L1 * L2):
        w = ring_weights(np.asarray(q, dtype=float)[None], np.array([float(distance)]), geometry, epsilon=ranging.epsilon,
                         method="fft")[0].ravel()[tiles]
    else:
        w = ring_weights_at(q, tiles // W, tiles % W, float(distance), ranging.epsilon)
    return w[inverse]


def fuse_rings(sb: SparseBelief, ring_product: np.ndarray, on_conflict: str = "reset",
               delta: float = DEFAULT_DELTA) -> tuple[SparseBelief, bool]:
    """Eq. 3.14: one update with the product ``(n,)`` of every received ring,
    then truncation; returns the belief and whether it hit the conflict policy."""
    res = sparse.update_weights(sb, ring_product, on_conflict)
    return sparse.truncate(res.belief, delta), res.conflict
