"""One agent step on a sparse belief, for maps of up to millions of tiles (eqs. 3.6, 3.7, 3.13, 3.14).

The same step as :mod:`massol.agent.steps` (predict with odometry, sense,
build the message, fold in the rings of the messages received), for one
agent whose belief is a :class:`massol.core.sparse.SparseBelief`: only the
states holding all but ``delta`` of the mass are kept after each update, and
the ring weights are evaluated at the kept tiles only
(:func:`massol.cooperation.rings.ring_sums_at`, a compiled pass that also
counts the empty message's ring), as the evidence of
:func:`massol.agent.steps.ring_evidence` (against an empty message, with the
outlier floor) and, optionally, the sender-trust mixture.  The dense step's
range-alone factor (:func:`massol.agent.steps.position_belief`, read by the
estimate, never folded into the filter) is not applied here: a sparse
agent's estimate reads its filter's belief, and its trust weighs the
message factor only.  Memory and work are
linear in the map (the sensor's likelihood map, a message) and in the kept
states times the ring, never ``N x N``; the equations are those of the
dense step (``tests/test_sparse.py`` checks both against each other, and the
truncated filter against its bound).

Ranging: bounded noise (the dissertation's hard ring) only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.agent import steps
from massol.cooperation.ranging import BoundedRanging
from massol.cooperation.rings import RingGeometry, ring_sums_at
from massol.core import motion as motion_model
from massol.core import sparse
from massol.core.sparse import SparseBelief

DEFAULT_DELTA = 1e-9
_SLICE = 1 << 16  # states per slice of the likelihood map's exponential (512 KB, in cache)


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
    res = sparse.update_log(sb, log_lik.reshape(-1)[sb.index], log_scale=top, on_conflict=on_conflict, delta=delta)
    # exp(log L - top), one map-sized array, in slices that stay in cache between the two passes
    likelihood = np.empty(log_lik.shape)
    src, dst = log_lik.reshape(-1), likelihood.reshape(-1)
    for a in range(0, len(dst), _SLICE):
        part = dst[a:a + _SLICE]
        np.subtract(src[a:a + _SLICE], top, out=part)
        np.exp(part, out=part)
    return SparseSense(res.belief, likelihood, res.conflict)


class TileEvidence(NamedTuple):
    """A message's evidence at the kept tiles: ``evidence`` ``(n_tiles,)``,
    ``upper`` a bound on it over *every* tile of the map, ``inverse`` ``(n,)``
    the tile of each kept state and ``tile_belief`` ``(n_tiles,)`` the belief's
    tile marginal there."""

    evidence: np.ndarray
    upper: float
    inverse: np.ndarray
    tile_belief: np.ndarray

    def at_states(self) -> np.ndarray:
        """``(n,)`` the evidence of each kept state divided by ``upper`` (at most one on every state)."""
        return (self.evidence / self.upper)[self.inverse]  # the same quotients, one per tile


def ring_evidence(sb: SparseBelief, q: np.ndarray, distance: float, ranging: BoundedRanging,
                  geometry: RingGeometry | None = None) -> TileEvidence:
    """:func:`massol.agent.steps.ring_evidence` at the kept tiles: ``l(i) = (1 - o)
    w_q(i) / w_u(i) + o``, the ring of ``q`` against the ring of an empty
    (uniform) message, floored by the ranging model's outlier weight ``o``.

    ``upper = (1 - o) H W max(q) + o`` bounds ``l`` on every tile (``w_q(i) <=
    max(q) n_i`` and ``w_u(i) = n_i / (H W)`` for the ``n_i`` tiles on the ring),
    as the bound of :mod:`massol.core.sparse` needs.  Bounded ranging only;
    ``geometry``, when given, must be the map's (checked; the ring is
    gathered at the kept tiles by :func:`massol.cooperation.rings.ring_sums_at`,
    which needs no geometry tables).
    """
    if not isinstance(ranging, BoundedRanging):
        raise ValueError(f"the sparse step supports bounded ranging noise only, got {type(ranging).__name__}")
    H, W, D = sb.shape
    q = np.asarray(q, dtype=float)
    if geometry is not None and (geometry.rows, geometry.cols) != (H, W):
        raise ValueError(f"ring geometry is for a {geometry.rows} x {geometry.cols} map, the belief's is {H} x {W}")
    tiles, inverse, tile_belief = sparse.tile_marginal(sb)
    d, eps, o = float(distance), ranging.epsilon, ranging.outlier
    # the ring of q and, from the same pass, the empty message's ring: the share of the map's tiles on it
    w, on_ring = ring_sums_at(q, *np.divmod(tiles, W), d, eps)
    w_u = on_ring / (H * W)
    ratio = np.divide(w, w_u, out=np.ones_like(w), where=w_u > 1e-300)  # no ring: the range alone says so
    evidence = (1.0 - o) * ratio + o
    return TileEvidence(evidence, (1.0 - o) * H * W * float(q.max()) + o, inverse, tile_belief)


def trusted(ev: TileEvidence, trust: float) -> tuple[TileEvidence, float]:
    """:func:`massol.agent.steps.trusted_evidence` at the kept tiles: the mixture
    ``trust l + (1 - trust)`` and the sender's posterior trust."""
    mixture, posterior = steps.trusted_evidence(ev.evidence[None, None, :], ev.tile_belief[None, None, :],
                                                np.array([float(trust)]))
    return ev._replace(evidence=mixture[0, 0], upper=trust * ev.upper + (1.0 - trust)), float(posterior[0])


def fuse_rings(sb: SparseBelief, ring_product: np.ndarray, on_conflict: str = "reset",
               delta: float = DEFAULT_DELTA) -> tuple[SparseBelief, bool]:
    """Eq. 3.14: one update with the product ``(n,)`` of every received message's
    :meth:`TileEvidence.at_states` (each at most one on every state),
    then truncation; returns the belief and whether it hit the conflict policy."""
    res = sparse.update_weights(sb, ring_product, on_conflict, delta=delta)
    return res.belief, res.conflict
