"""One agent step as pure functions on batched arrays (eqs. 3.6, 3.7, 3.13, 3.14; section 5.6).

Every function takes arrays whose leading axes batch runs and agents (the
simulator: ``(R, K, ...)``) or has none (one live agent): the simulator, the
flight and :class:`massol.agent.Agent` call the same code, so there is one
implementation of each equation.

A step is

1. :func:`predict`: the motion model, reweighted by odometry (eq. 3.7, 5.6);
2. :func:`sense`: the sensor's log-likelihood of the observation and the
   Bayes update (eq. 3.6);
3. the broadcaster's message (:mod:`massol.cooperation.messages`);
4. :func:`ring_likelihood` for every message received, with the
   measured range (eq. 3.13);
5. :func:`fuse_rings`: the product of every received ring in one update
   (eq. 3.14).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.cooperation.ranging import Ranging
from massol.cooperation.rings import RingGeometry
from massol.core import motion as motion_model
from massol.core.filter import update, update_linear


def predict(belief: np.ndarray, model: motion_model.MotionModel, reported_move: np.ndarray | None = None,
            odometry_accuracy: float | None = None, odometry_model: str = "reweight") -> np.ndarray:
    """Prediction (eq. 3.7), with odometry when both ``reported_move`` and
    ``odometry_accuracy`` are given: section 5.6's reweighting
    (``odometry_model = "reweight"``) or full Bayes (``"exact"``).

    ``belief`` ``(..., H, W, D)``; ``reported_move`` ``(...)`` int body-frame
    move indices.  Returns ``(..., H, W, D)``.
    """
    odometry = None
    if reported_move is not None and odometry_accuracy is not None:
        odometry = motion_model.odometry_likelihood(reported_move, model.n_moves, odometry_accuracy)
    return motion_model.predict(belief, model, odometry, exact=odometry_model == "exact")


class SenseResult(NamedTuple):
    """Posterior ``(..., H, W, D)``, the observation's likelihood ``(..., H,
    W, D)`` scaled to maximum one (a raw message is built from it) and the
    conflict mask ``(...)``."""

    posterior: np.ndarray
    likelihood: np.ndarray
    conflict: np.ndarray


def sense(belief: np.ndarray, sensor, observation, on_conflict: str = "reset") -> SenseResult:
    """Measurement update with the sensor's log-likelihood (eq. 3.6)."""
    res = update(belief, sensor.log_likelihood(observation, belief.shape[-1]), on_conflict)
    return SenseResult(res.posterior, res.likelihood, res.conflict)


def ring_likelihood(q: np.ndarray, distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
                    method: str = "auto", source: np.ndarray | None = None) -> np.ndarray:
    """Ring weights of eq. 3.13 for ``(B,)`` messages, each divided by its peak, ``(B, H, W)`` in [0, 1].

    ``q`` ``(Bq, H, W)`` broadcaster tile distributions and ``source`` ``(B,)``
    the row of ``q`` each message reads (None: one row per message).  Zero
    where the ring rules a tile out; a ring that rules out every tile is all
    zero (the filter then keeps its prior).  The weights are sums of
    probabilities (a convolution), so they stay on a linear scale.
    """
    w = ranging.ring_weights(q, distance, geometry, method=method, source=source)
    peak = w.max(axis=(-2, -1), keepdims=True)
    return w / np.where(peak > 0, peak, 1.0)


def fuse_rings(belief: np.ndarray, ring_product: np.ndarray, on_conflict: str = "reset"):
    """Eq. 3.14: one update with the product of every received ring.

    ``ring_product`` ``(..., H, W)`` is the product of the received rings'
    :func:`ring_likelihood` per listener (one where nothing was received).
    Returns the filter's :class:`~massol.core.filter.UpdateResult`.
    """
    return update_linear(belief, ring_product[..., None], on_conflict)
