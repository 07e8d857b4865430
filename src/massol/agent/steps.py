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
4. :func:`ring_evidence` for every message received, with the measured
   range (eq. 3.13), weighed by the listener's trust in its sender
   (:func:`trusted_evidence`);
5. :func:`fuse_rings`: the product of every received ring in one update
   (eq. 3.14);
6. :func:`position_belief`: the belief the estimate reads, the filter's
   belief times each sender's latest range-alone factor
   (:func:`range_evidence`), counted once, never carried forward.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from massol.cooperation.ranging import Ranging
from massol.cooperation import _kernels
from massol.cooperation.rings import (COUNT_TABLE_MAX_ENTRIES, RING_METHODS, RingGeometry, by_offsets, ring_groups,
                                      ring_offset_table)
from massol.core import motion as motion_model
from massol.core.filter import predict_update, predict_update_linear, update, update_linear


def predict(belief: np.ndarray, model: motion_model.MotionModel, reported_move: np.ndarray | None = None,
            odometry_accuracy: float | None = None, odometry_model: str = "reweight",
            odometry_weights: np.ndarray | None = None) -> np.ndarray:
    """Prediction (eq. 3.7), with odometry when both ``reported_move`` and
    ``odometry_accuracy`` are given: section 5.6's reweighting
    (``odometry_model = "reweight"``) or full Bayes (``"exact"``).

    ``belief`` ``(..., H, W, D)``; ``reported_move`` ``(...)`` int body-frame
    move indices.  ``odometry_weights`` ``(..., n_moves)``, when given, is
    ``P(m_obs | m)`` itself (a report that names no single move, e.g. the
    flight's per-step dwell, :func:`massol.flight.truth.dwell_odometry`) and
    replaces ``reported_move``.  Returns ``(..., H, W, D)``.
    """
    odometry = None
    if odometry_weights is not None:
        odometry = np.asarray(odometry_weights, dtype=float)
    elif reported_move is not None and odometry_accuracy is not None:
        odometry = motion_model.odometry_likelihood(reported_move, model.n_moves, odometry_accuracy)
    return motion_model.predict(belief, model, odometry, exact=odometry_model == "exact")


REPEAT_RULES = ("once", "harmonic", "full")


def discount_repeats(observation, counts: np.ndarray, rule: str = "once"):
    """Weigh each seen image by how often the agent has seen that exact image.

    ``observation`` a :class:`~massol.sensors.base.ViewObservation` with
    leading axes ``(...)``; ``counts`` ``(..., views)`` int, how often each
    image was seen before.  ``rule``: ``"once"`` counts an image the first
    time only (a repeated image is not new evidence: its errors are the
    same), ``"harmonic"`` counts the n-th sighting 1/n, ``"full"`` counts
    every sighting (the dissertation's filter).  Returns the observation with
    its ``weight`` set, and the updated counts (a new array).
    """
    if rule not in REPEAT_RULES:
        raise ValueError(f"repeat rule must be one of {REPEAT_RULES}, got {rule!r}")
    view = np.asarray(observation.view)
    seen = np.asarray(observation.seen)
    before = np.take_along_axis(counts, view, axis=-1)
    weight = {"once": (before == 0).astype(float), "harmonic": 1.0 / (before + 1.0),
              "full": np.ones(view.shape)}[rule]
    counts = counts.copy()
    lead = np.indices(view.shape[:-1]) if view.ndim > 1 else ()
    index = tuple(np.broadcast_to(a[..., None], view.shape) for a in lead) + (view,)
    np.add.at(counts, index, seen.astype(counts.dtype))  # off-map entries (clipped views) add nothing
    return observation._replace(weight=weight), counts


class SenseResult(NamedTuple):
    """Posterior ``(..., H, W, D)``, the observation's likelihood ``(..., H,
    W, D)`` scaled to maximum one (a raw message is built from it) and the
    conflict mask ``(...)``."""

    posterior: np.ndarray
    likelihood: np.ndarray
    conflict: np.ndarray


def sense(belief: np.ndarray, sensor, observation, on_conflict: str = "reset") -> SenseResult:
    """Measurement update with the sensor's log-likelihood (eq. 3.6).

    A sensor that forms its likelihood of this observation without
    logarithms hands it on the linear scale (``linear_likelihood``, maximum
    one, or None): the numbers :func:`update`
    would form from the log-likelihood (to round-off: the set sensor's own
    tile exactly, its adjacent tiles' product to 1e-12), so it goes straight
    to :func:`update_linear`, the same posterior without a logarithm and an
    exponential per state."""
    likelihood = _linear_likelihood(sensor, observation, belief.shape[-1])
    if likelihood is None:
        res = update(belief, sensor.log_likelihood(observation, belief.shape[-1]), on_conflict)
        return SenseResult(res.posterior, res.likelihood, res.conflict)
    return _sense_linear(belief, likelihood, on_conflict)


def _linear_likelihood(sensor, observation, headings: int) -> np.ndarray | None:
    """The sensor's likelihood of ``observation`` on the linear scale where it
    forms one without logarithms (its ``linear_likelihood``: ``(..., H, W, 1)``
    or ``(..., H, W, headings)``, maximum one), else None."""
    linear_likelihood = getattr(sensor, "linear_likelihood", None)
    return None if linear_likelihood is None else linear_likelihood(observation, headings)


def _sense_linear(belief: np.ndarray, likelihood: np.ndarray, on_conflict: str) -> SenseResult:
    res = update_linear(belief, likelihood, on_conflict)
    return SenseResult(res.posterior, _over_states(likelihood, belief.shape[-1]), res.conflict)


def _over_states(likelihood: np.ndarray, D: int) -> np.ndarray:
    """A likelihood over tiles ``(..., H, W, 1)`` over the states ``(..., H, W, D)``, as
    :func:`update` returns it (a raw message sums it over headings)."""
    if D == 1:
        return likelihood
    if likelihood.shape[-1] == 1:
        return np.repeat(likelihood, D, axis=-1)
    return np.ascontiguousarray(np.broadcast_to(likelihood, likelihood.shape[:-1] + (D,)))


def predict_and_sense(belief: np.ndarray, model: motion_model.MotionModel, reported_move: np.ndarray | None,
                      odometry_accuracy: float | None, odometry_model: str, sensor, observation,
                      on_conflict: str = "reset") -> SenseResult:
    """:func:`predict` and then :func:`sense`, bitwise the two calls, each
    batch element's prediction multiplied by its likelihood while it is in
    cache (:func:`massol.core.filter.predict_update`); the predicted belief is
    not kept.  A sensor whose likelihood is formed on the linear scale (the
    set sensor) takes the linear update of :func:`sense`, fused the same way
    (:func:`massol.core.filter.predict_update_linear`).  ``reported_move`` and
    ``odometry_accuracy`` as in :func:`predict`."""
    odometry = None
    if reported_move is not None and odometry_accuracy is not None:
        odometry = motion_model.odometry_likelihood(reported_move, model.n_moves, odometry_accuracy)
    linear = _linear_likelihood(sensor, observation, belief.shape[-1])
    if linear is not None:  # on the linear scale: the linear update (no log, no exp per state)
        res = predict_update_linear(belief, model, odometry, linear, on_conflict, exact=odometry_model == "exact")
        return SenseResult(res.posterior, _over_states(res.likelihood, belief.shape[-1]), res.conflict)
    res = predict_update(belief, model, odometry, sensor.log_likelihood(observation, belief.shape[-1]), on_conflict,
                         exact=odometry_model == "exact")
    return SenseResult(res.posterior, res.likelihood, res.conflict)


def ring_evidence(q: np.ndarray, distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
                  method: str = "auto", source: np.ndarray | None = None) -> np.ndarray:
    """What a message says about the listener's tile beyond its range, ``(B, H, W)``.

    The likelihood ratio of eq. 3.13's ring against the ring of a message
    that says nothing (the broadcaster anywhere on the map, ``q`` uniform),
    floored by the ranging model's outlier weight ``o``:

        l(i) = (1 - o) w_q(i) / w_u(i) + o,

    with ``w_q(i) = sum_j K(d - dist(i, j)) q(j)``; ``l(i) = 1`` where no tile
    of the map lies at that range from ``i`` (the message adds nothing to
    what the range alone says there: the range factor is ``o``).  The plain ring is
    ``w_q = (w_q / w_u) w_u``: what the message says (this function), times
    what the range alone says about the map's geometry
    (:func:`range_evidence`).  The two are kept apart because they repeat
    differently: a new message carries the broadcaster's new evidence,
    while the range-alone factor is the same constraint (the broadcaster is
    somewhere on the map) every step, so it is used once, at its latest
    (:func:`position_belief`), never accumulated.  An empty message (the
    1-set control of section 3.6.2) gives ``l = 1``.  The floor is the
    probability that a range is unrelated to the model (noise beyond it, a
    bad message): no range ever rules a tile out.

    ``q`` ``(Bq, H, W)`` broadcaster tile distributions, ``distance`` ``(B,)``
    measured ranges (tiles), ``source`` ``(B,)`` the row of ``q`` each message
    reads (None: one row per message).
    """
    return ring_factors(q, distance, ranging, geometry, method, source).message


class RingFactors(NamedTuple):
    """A received ring split in two ``(B, H, W)`` factors: ``message``
    (:func:`ring_evidence`) and ``range`` (:func:`range_evidence`)."""

    message: np.ndarray
    range: np.ndarray


def ring_factors(q: np.ndarray, distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
                 method: str = "auto", source: np.ndarray | None = None) -> RingFactors:
    """:func:`ring_evidence` and :func:`range_evidence` of the same messages,
    sharing the empty-message ring ``w_u``.

    ``w_u`` and its mean depend on the measured range only through its
    ring, so they are computed once per distinct ring of the batch; the
    message factor is ``w * ((1 - o) / w_u) + o`` (one where ``w_u`` is
    zero), the same value as ``(1 - o) w / w_u + o`` to round-off.  One pass
    per message (:func:`massol.cooperation._kernels.message_rings`)."""
    plan = _ring_plan(q, distance, ranging, geometry, method, source)
    B, N = len(plan.source), geometry.n_tiles
    message, ring_range = np.empty((B, N)), np.empty((B, N))
    none = np.empty((0, N))
    _kernels.message_rings(*plan.kernel_args(geometry, ranging), np.zeros((1, N)), np.zeros(B, dtype=np.int64),
                           np.zeros(B), _kernels.FACTORS, none, none, message, ring_range, np.empty(B))
    shape = (B, geometry.rows, geometry.cols)
    return RingFactors(message.reshape(shape), ring_range.reshape(shape))


class ReceivedRings(NamedTuple):
    """:func:`received_rings`'s result: per listener ``(L, H, W)`` the
    product of the received rings' scaled message mixtures (``message``, for
    :func:`fuse_rings`) and of their scaled range mixtures (``range``, for
    :func:`position_belief`); the senders' posterior trust ``(B,)``; and, when
    asked for, each message's scaled range mixture ``(B, H, W)`` (else None)."""

    message: np.ndarray
    range: np.ndarray
    trust: np.ndarray
    ranges: np.ndarray | None


def received_rings(q: np.ndarray, distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
                   tile_belief: np.ndarray, listener: np.ndarray, trust: np.ndarray, method: str = "auto",
                   source: np.ndarray | None = None, keep_ranges: bool = False) -> ReceivedRings:
    """Every received message from the broadcaster's tile distribution to its
    listener's fused factors (eqs. 3.13, 3.14), one pass per message.

    Per message: :func:`ring_factors`; then the sender-trust mixture of
    the whole ring (a sender is honest, its message and its range following
    the model, with probability ``t``; otherwise its ring says nothing, both
    factors one): ``t l + 1 - t`` and ``t g + 1 - t``, each divided by its
    peak ``t max + 1 - t`` (at most one, as :func:`fuse_rings` and
    :func:`position_belief` take them); the posterior trust from the whole
    ring's agreement with the listener's belief, ``e = sum_i b(i) l(i) g(i)``,
    ``t' = t e / (t e + 1 - t)``, so ranges that keep missing what the
    listener sees (noise beyond the model) lose their say as a liar's
    messages do; then the product over the messages of each listener in
    message order (one where a listener heard nothing).  All in
    :func:`massol.cooperation._kernels.message_rings`, one pass per message.

    ``q`` ``(Bq, H, W)`` broadcaster tile distributions, ``distance`` ``(B,)``
    measured ranges (tiles), ``source`` ``(B,)`` the row of ``q`` each message
    reads (None: one row per message); ``tile_belief`` ``(L, H, W)`` the
    listeners' tile beliefs before this step's messages, ``listener``
    ``(B,)`` which of them hears each message, ``trust`` ``(B,)`` its trust in
    the sender.  ``keep_ranges`` also returns each message's scaled range
    mixture (the online agent keeps each sender's latest)."""
    plan = _ring_plan(q, distance, ranging, geometry, method, source)
    B, N = len(plan.source), geometry.n_tiles
    tile_belief = _kernels.kernel_array(tile_belief)
    L = len(tile_belief)
    tile_belief = tile_belief.reshape(L, N)
    listener = _kernels.kernel_array(np.reshape(listener, -1), np.int64)
    trust = _kernels.kernel_array(np.reshape(trust, -1))
    if listener.shape != (B,) or trust.shape != (B,):
        raise ValueError(f"need one listener and one trust per message: {B} messages, "
                         f"listeners of shape {listener.shape}, trust of shape {trust.shape}")
    if B and not (0 <= listener.min() and listener.max() < L):
        raise ValueError(f"listeners must index the {L} tile beliefs")
    message, ring_range = np.empty((L, N)), np.empty((L, N))  # written by the kernel (ones where nothing was heard)
    ranges = np.empty((B if keep_ranges else 0, N))
    posterior = np.empty(B)
    _kernels.message_rings(*plan.kernel_args(geometry, ranging), tile_belief, listener, trust, _kernels.TRUSTED,
                           message, ring_range, np.empty((0, N)), ranges, posterior)
    H, W = geometry.rows, geometry.cols
    return ReceivedRings(message.reshape(L, H, W), ring_range.reshape(L, H, W), posterior,
                         ranges.reshape(B, H, W) if keep_ranges else None)


class _RingPlan(NamedTuple):
    """What :func:`massol.cooperation._kernels.message_rings` reads, as contiguous arrays (see there)."""

    q: np.ndarray
    source: np.ndarray
    ring: np.ndarray
    off_start: np.ndarray
    off_dr: np.ndarray
    off_dc: np.ndarray
    w_given: np.ndarray
    given_row: np.ndarray
    scale: np.ndarray
    range_factor: np.ndarray
    range_peak: np.ndarray

    def kernel_args(self, geometry: RingGeometry, ranging: Ranging) -> tuple:
        """The kernel's arguments up to ``range_peak``, in its order."""
        return (self.q, self.source, self.ring, geometry.rows, geometry.cols, self.off_start, self.off_dr,
                self.off_dc, self.w_given, self.given_row, self.scale, float(ranging.outlier), self.range_factor,
                self.range_peak)


def _ring_plan(q: np.ndarray, distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
               method: str, source: np.ndarray | None) -> _RingPlan:
    """The distinct rings of a batch of messages: what their empty-message
    rings give every message on them (:func:`_empty_rings`), their tile
    offsets where the ring is a sum over them (bounded noise,
    :func:`massol.cooperation.rings.by_offsets`), else the ring weights of
    :meth:`Ranging.ring_weights` (Gaussian noise, FFT, table)."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 3 or q.shape[1:] != (geometry.rows, geometry.cols):
        raise ValueError(f"messages are {q.shape[1:]}, the ring geometry is {geometry.rows}x{geometry.cols}")
    N = geometry.n_tiles
    q = _kernels.kernel_array(q.reshape(len(q), N))
    source = (np.arange(len(q), dtype=np.int64) if source is None
              else _kernels.kernel_array(np.reshape(source, -1), np.int64))
    distance = np.asarray(distance, dtype=float)
    B = len(source)
    if distance.shape != (B,):
        raise ValueError(f"need one range per message: {B} messages, distances of shape {distance.shape}")
    if method not in RING_METHODS:
        raise ValueError(f"ring method must be one of {RING_METHODS}, got {method!r}")
    if B and not (0 <= source.min() and source.max() < len(q)):
        raise ValueError(f"message sources must index the {len(q)} tile distributions")
    given_row = np.full(B, -1, dtype=np.int64)
    w_given = np.zeros((0, N))
    bounds = geometry.ring_bounds(distance, ranging.epsilon) if ranging.noise == "bounded" else None
    by_class = _class_plan(distance, ranging, geometry, method, bounds)
    if by_class is not None:  # every range on one distance class: the map's tables, indexed by class
        ring, (scale, range_factor, range_peak), (start, dr, dc) = by_class
        return _RingPlan(q, source, ring, start, dr, dc, _kernels.kernel_array(w_given), given_row, scale,
                         range_factor, range_peak)
    empty = _empty_rings(distance, ranging, geometry, method, bounds)
    if ranging.noise == "bounded":
        offsets = by_offsets(geometry, empty.lo, empty.hi, method)
        start, dr, dc = ring_offset_table(geometry, np.where(offsets, empty.lo, 0), np.where(offsets, empty.hi, 0))
        other = ~offsets[empty.ring]
    else:
        start, dr, dc = np.zeros(len(empty.scale) + 1, dtype=np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64)
        other = np.ones(B, dtype=bool)
    if other.any():
        given_row[other] = np.arange(int(other.sum()))
        w_given = ranging.ring_weights(q.reshape((len(q),) + geometry.shape), distance[other], geometry,
                                       method=method, source=source[other]).reshape(-1, N)
    return _RingPlan(q, source, empty.ring, start, dr, dc, _kernels.kernel_array(w_given), given_row,
                     empty.scale, empty.range_factor, empty.range_peak)


class _EmptyRings(NamedTuple):
    """The distinct rings of a batch's ranges (their class intervals ``lo``,
    ``hi`` ``(U,)`` under bounded noise, else None), which one each range's is
    (``ring`` ``(B,)``) and per ring ``(U, N)`` what an empty message's ring
    ``w_u`` gives a message on it: ``scale`` ``(1 - o) / w_u`` (zero off the
    ring), ``range_factor`` and its peak ``(U,)``
    (:func:`massol.cooperation._kernels.ring_tables`)."""

    lo: np.ndarray | None
    hi: np.ndarray | None
    ring: np.ndarray
    scale: np.ndarray
    range_factor: np.ndarray
    range_peak: np.ndarray


def _empty_rings(distance: np.ndarray, ranging: Ranging, geometry: RingGeometry, method: str,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None) -> _EmptyRings:
    """:class:`_EmptyRings` of the measured ranges ``(B,)``: once per distinct ring, not per message.
    ``bounds``: their class intervals under bounded noise (``geometry.ring_bounds``), when known."""
    distance = np.asarray(distance, dtype=float)
    lo = hi = None
    if ranging.noise == "bounded":
        lo, hi, ring = ring_groups(*(geometry.ring_bounds(distance, ranging.epsilon) if bounds is None else bounds))
        scale, range_factor, range_peak = _bounded_tables(geometry, lo, hi, float(ranging.outlier))
    else:
        N = geometry.n_tiles
        ranges, ring = np.unique(distance, return_inverse=True)
        w_empty = ranging.ring_weights(np.full((1,) + geometry.shape, 1.0 / N), ranges, geometry, method=method,
                                       source=np.zeros(len(ranges), dtype=np.int64))
        scale, range_factor, range_peak = _tables(w_empty.reshape(len(w_empty), N), float(ranging.outlier))
    return _EmptyRings(lo, hi, _kernels.kernel_array(np.reshape(ring, -1), np.int64), scale, range_factor,
                       range_peak)


def _bounded_tables(geometry: RingGeometry, lo: np.ndarray, hi: np.ndarray, outlier: float) -> tuple:
    """:func:`_tables` of the hard rings on the class intervals ``[lo, hi)`` ``(U,)``: an empty
    message's ring is the share of the map's tiles on it (exact counts, any map size)."""
    return _tables(geometry.ring_counts(lo, hi).reshape(len(lo), geometry.n_tiles) / geometry.n_tiles, outlier)


def _tables(w_empty: np.ndarray, outlier: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From empty-message rings ``w_empty`` ``(U, N)``: ``scale``, ``range_factor`` ``(U, N)`` and
    ``range_peak`` ``(U,)`` (:func:`massol.cooperation._kernels.ring_tables`).  Row by row: a row's
    values do not depend on the other rows (its mean is numpy's pairwise sum of that row)."""
    w_empty = _kernels.kernel_array(w_empty)
    scale, range_factor, range_peak = np.empty_like(w_empty), np.empty_like(w_empty), np.empty(len(w_empty))
    _kernels.ring_tables(w_empty, w_empty.mean(axis=1), outlier, scale, range_factor, range_peak)
    return scale, range_factor, range_peak


def _class_plan(distance: np.ndarray, ranging: Ranging, geometry: RingGeometry, method: str,
                bounds: tuple[np.ndarray, np.ndarray] | None = None):
    """Where every bounded range lies on exactly one distance class (unambiguous rings, section
    3.6.1: the chapter-3 setups) and the map is small: ``(ring, tables, offsets)`` with ``ring``
    ``(B,)`` each message's class and the map's per-class tables of :func:`_class_tables`, so a
    step builds no table of its own; else None.  The same values, bitwise, as the tables of the
    step's distinct rings (:func:`_empty_rings`, :func:`ring_offset_table`): each row is computed
    from its class alone.  ``bounds`` as :func:`_empty_rings` takes them."""
    if ranging.noise != "bounded" or method not in ("auto", "sparse", "shift"):
        return None
    n_classes = len(geometry.class_distance)
    if geometry.n_tiles * (n_classes + 1) > COUNT_TABLE_MAX_ENTRIES or not by_offsets(geometry, [0], [1], method)[0]:
        return None
    lo, hi = geometry.ring_bounds(distance, ranging.epsilon) if bounds is None else bounds
    if len(lo) and not (hi - lo == 1).all():
        return None
    return (_kernels.kernel_array(lo, np.int64), _class_tables(geometry, float(ranging.outlier)),
            _class_offsets(geometry))


# one entry per map size and outlier weight in use (a 40x40 map's: 2 x 8 MB); shared by every step and
# never written (left writeable: a read-only array would compile the kernel again)
@lru_cache(maxsize=4)
def _class_tables(geometry: RingGeometry, outlier: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_bounded_tables` of every distance class ``[c, c + 1)`` of the map, ``(n_classes, N)``."""
    lo = np.arange(len(geometry.class_distance), dtype=np.int64)
    return _bounded_tables(geometry, lo, lo + 1, outlier)


@lru_cache(maxsize=4)
def _class_offsets(geometry: RingGeometry) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`ring_offset_table` of every distance class of the map."""
    lo = np.arange(len(geometry.class_distance), dtype=np.int64)
    return ring_offset_table(geometry, lo, lo + 1)


def range_evidence(distance: np.ndarray, ranging: Ranging, geometry: RingGeometry,
                   method: str = "auto") -> np.ndarray:
    """What a measured range alone says about the listener's tile, ``(B, H, W)``.

    The ring of a message that says nothing (eq. 3.13 with ``q`` uniform over
    the map), relative to its mean over the map and floored:

        g(i) = (1 - o) w_u(i) / mean_j w_u(j) + o.

    On a finite map a range says something by itself: a tile near an edge
    has fewer partners at a long range.  That constraint is the same every
    step (the broadcaster is somewhere on the map), so it is true once and
    false when multiplied in afresh each step (it piles up on the map's
    centre: the 1-set control claimed 7.8 bits and paid 13.7).
    :func:`position_belief` uses each sender's latest one only.

    ``distance`` ``(B,)`` measured ranges (tiles).
    """
    empty = _empty_rings(distance, ranging, geometry, method)
    return empty.range_factor[empty.ring].reshape((len(empty.ring),) + geometry.shape)


def trusted_evidence(evidence: np.ndarray, tile_belief: np.ndarray, trust: np.ndarray):
    """A sender is honest with probability ``trust``; otherwise its message
    says nothing.  Returns the mixture evidence and the posterior trust.

    ``evidence`` ``(B, H, W)`` from :func:`ring_evidence`, ``tile_belief``
    ``(B, H, W)`` the listener's belief over tiles before this step's
    messages, ``trust`` ``(B,)``.  The mixture is ``trust * l + (1 - trust)``;
    the posterior trust weighs how well the message agrees with the
    listener's own belief, ``e = sum_i b(i) l(i)`` (the Bayes factor of
    "honest" against "says nothing"): ``trust' = trust e / (trust e + 1 - trust)``.
    A sender whose messages keep disagreeing with what the listener sees
    loses its say.
    """
    agreement = (tile_belief * evidence).sum(axis=(-2, -1))
    posterior = trust * agreement / (trust * agreement + (1.0 - trust))
    mixture = trust[:, None, None] * evidence + (1.0 - trust)[:, None, None]
    return mixture, posterior


def forget_trust(trust: np.ndarray, prior: float, forgetting: float) -> np.ndarray:
    """One step of forgetting toward the prior, so trust can recover and never locks at 0 or 1."""
    return (1.0 - forgetting) * trust + forgetting * prior


def scaled(evidence: np.ndarray) -> np.ndarray:
    """Evidence ``(B, H, W)`` divided by its peak (at most one, for :func:`fuse_rings`)."""
    peak = evidence.max(axis=(-2, -1), keepdims=True)
    return evidence / np.where(peak > 0, peak, 1.0)


def position_belief(belief: np.ndarray, range_product: np.ndarray) -> np.ndarray:
    """The belief an estimate reads: the filter's belief times the latest
    range-alone factor of each sender heard this step (:func:`range_evidence`).

    ``belief`` ``(..., H, W, D)``, ``range_product`` ``(..., H, W)`` the product
    of this step's :func:`scaled` range factors (one where nothing was heard).
    The product is not carried to the next step: it is read, never folded
    into the filter, so each range-alone constraint counts once.  Returns
    ``(..., H, W, D)``; the filter's belief where the product would leave
    nothing (``keep``).
    """
    return update_linear(belief, range_product[..., None], "keep").posterior


def fuse_rings(belief: np.ndarray, ring_product: np.ndarray, on_conflict: str = "reset"):
    """Eq. 3.14: one update with the product of every received ring.

    ``ring_product`` ``(..., H, W)`` is the product of the received
    messages' :func:`scaled` evidence per listener (one where nothing was
    received).
    Returns the filter's :class:`~massol.core.filter.UpdateResult`.
    """
    return update_linear(belief, ring_product[..., None], on_conflict)

