"""The speed work of issue 14 changes no result beyond round-off.

Each fast path is checked against a frozen copy of the code it replaced
(main at 87e9694, kept here as plain reference functions): bitwise where
the arithmetic is the same operations in the same order (prediction, class
ranks, grouping, products, MAP margin), to 1e-12 relative where it is the
same formula with its operations regrouped (the ring's message factor
``w * ((1 - o) / w_u) + o`` for ``(1 - o) w / w_u + o``, the scaled trust
mixture).  Then whole sweep points (figure 3-3, chapter 5, figure 3-6,
with message loss and a liar) are run with every reference swapped in and
compared with the fast code: every number of the JSON to 1e-9 (absolute or
relative), the tolerance of the online-versus-batched test.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from massol.agent import steps
from massol.cooperation import BoundedRanging, GaussianRanging, RingGeometry
from massol.cooperation import rings
from massol.core import filter as belief_filter
from massol.core import motion
from massol.core.grid import HEADING_STEPS, add_shifted, heading_error
from massol.core.metrics import calibration_bins, is_confident, log_score_bits
from massol.sensors import adjacent, sets
from massol.cooperation import messages
from massol.sim import localization, metrics
from massol.sim.scenario import Scenario, Sweep, load_sweep
from massol.sim.sweep import run_sweep

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


# ---- frozen reference: the code of main before the speed work ---------------------------------------

def ref_ring_bounds(geometry, distance, epsilon):
    d = np.asarray(distance, dtype=float)
    lo = np.searchsorted(geometry.class_distance, d - epsilon - rings.DIST_TOL, side="left")
    hi = np.searchsorted(geometry.class_distance, d + epsilon + rings.DIST_TOL, side="right")
    return lo, np.maximum(hi, lo)


def ref_empty_ring(distance, ranging, geometry, method):
    H, W = geometry.rows, geometry.cols
    if ranging.noise == "bounded":
        lo, hi = ref_ring_bounds(geometry, np.asarray(distance, dtype=float), ranging.epsilon)
        return geometry.ring_counts(lo, hi) / (H * W)
    ranges, inverse = np.unique(np.asarray(distance, dtype=float), return_inverse=True)
    return ranging.ring_weights(np.full((1, H, W), 1.0 / (H * W)), ranges, geometry, method=method,
                                source=np.zeros(len(ranges), dtype=np.int64))[inverse.reshape(-1)]


def ref_relative_to_mean(w_u, outlier):
    mean = w_u.mean(axis=(-2, -1), keepdims=True)
    return (1.0 - outlier) * w_u / np.where(mean > 1e-300, mean, 1.0) + outlier


def ref_ring_factors(q, distance, ranging, geometry, method="auto", source=None):
    w = ranging.ring_weights(q, distance, geometry, method=method, source=source)
    w_u = ref_empty_ring(distance, ranging, geometry, method)
    o = ranging.outlier
    ratio = np.divide(w, w_u, out=np.ones_like(w), where=w_u > 1e-300)
    return steps.RingFactors((1.0 - o) * ratio + o, ref_relative_to_mean(w_u, o))


def ref_scaled(evidence):
    peak = evidence.max(axis=(-2, -1), keepdims=True)
    return evidence / np.where(peak > 0, peak, 1.0)


class RefTrustedRing(NamedTuple):
    message: np.ndarray
    range: np.ndarray
    trust: np.ndarray


def ref_trusted_ring(factors, tile_belief, trust, scale=False):
    """steps.trusted_ring before the kernel (session 5 folded it into steps.received_rings)."""
    agreement = (tile_belief * factors.message * factors.range).sum(axis=(-2, -1))
    posterior = trust * agreement / (trust * agreement + (1.0 - trust))
    t = trust[:, None, None]
    message, ring_range = t * factors.message + (1.0 - t), t * factors.range + (1.0 - t)
    if scale:
        message, ring_range = ref_scaled(message), ref_scaled(ring_range)
    return RefTrustedRing(message, ring_range, posterior)


def ref_product_per_listener(factors, listener, listeners):
    out = np.ones((listeners,) + factors.shape[1:])
    for b, k in enumerate(listener):  # in message order, as the per-pair product over senders
        out[k] = out[k] * factors[b]
    return out


def ref_received_rings(q, distance, ranging, geometry, tile_belief, listener, trust, method="auto", source=None,
                       keep_ranges=False):
    """The message pipeline before the fused kernel: ring factors, scaled trust mixtures, products."""
    factors = ref_ring_factors(q, distance, ranging, geometry, method, source)
    listener = np.asarray(listener)
    trusted = ref_trusted_ring(factors, np.asarray(tile_belief)[listener], trust, scale=True)
    L = len(tile_belief)
    return steps.ReceivedRings(ref_product_per_listener(trusted.message, listener, L),
                               ref_product_per_listener(trusted.range, listener, L), trusted.trust,
                               trusted.range if keep_ranges else None)


def ref_map_margin(belief):
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    if flat.shape[-1] < 2:
        return np.ones(flat.shape[:-1])
    n = flat.shape[-1]
    top2 = np.partition(flat, n - 2, axis=-1)[..., n - 2:]
    return top2[..., 1] - top2[..., 0]


def ref_map_state(belief, u=None, rtol=belief_filter.MAP_TIE_RTOL):
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    top = np.argmax(flat, axis=-1)
    peak = np.take_along_axis(flat, top[..., None], axis=-1)
    ties = flat >= peak * (1.0 - rtol)
    n_ties = ties.sum(axis=-1)
    if u is None:
        return np.argmax(ties, axis=-1)
    tied = n_ties > 1
    if not tied.any():
        return top
    rank = np.cumsum(ties[tied], axis=-1)
    pick = np.minimum((np.broadcast_to(np.asarray(u), tied.shape)[tied] * n_ties[tied]).astype(np.int64),
                      n_ties[tied] - 1)
    out = top.copy()
    out[tied] = np.argmax(rank > pick[..., None], axis=-1)
    return out



def ref_metrics_add(m, t, belief, row, col, heading, u_tie=None,
                    decode=lambda b, u=None: (ref_map_state(b, u), ref_map_margin(b))):
    """LocalizationMetrics.add before the compiled scoring (main at 2e18732) on ``m``'s running sums;
    ``decode`` gives the MAP state and margin."""
    D, W = m.D, m.W
    flat = belief.reshape(belief.shape[:-3] + (-1,))
    est, margin = decode(belief, u_tie)
    est_tile, est_head = np.divmod(est, D)
    est_r, est_c = np.divmod(est_tile, W)
    tile_ok = (est_r == row) & (est_c == col)
    ok = tile_ok & (est_head == heading)
    dist = np.hypot(est_r - row, est_c - col) / m._dmax
    acc = m._acc
    acc["correct"] += ok
    acc["correct_tile"] += tile_ok
    acc["distance"] += dist
    if D > 1:
        acc["heading"] += heading_error(est_head, heading) / D
    acc["margin"] += margin
    acc["margin_correct"] += np.where(ok, margin, 0.0)
    true_state = (row * W + col) * D + heading
    p_true = np.take_along_axis(flat, true_state[..., None], axis=-1)[..., 0]
    p_map = np.take_along_axis(flat, est[..., None], axis=-1)[..., 0]
    acc["log_score"] += log_score_bits(p_true)
    acc["confident_wrong"] += is_confident(p_map) & ~ok  # 0.9 within EDGE_RTOL counts as confident
    m.bins += np.stack(calibration_bins(p_map, ok), axis=1)  # agents pooled within a run
    m._first[...] = np.where(np.isnan(m._first) & ok, t + 1, m._first)
    m.series["fraction_correct"][t] = ok.mean()
    m.series["distance_error"][t] = dist.mean()
    m.series["map_confidence"][t] = margin.mean()
    m._final = belief

def ref_apply_moves(scaled, model, odometry):
    H, W, D = model.shape
    if model.kind == "free" and odometry is not None:
        src = np.moveaxis(scaled, -1, -3)
        lead = np.broadcast_shapes(src.shape[:-3], odometry.shape[:-1])
        out = np.zeros(lead + src.shape[-3:])
        for m, (dr, dc) in enumerate(motion.FREE_STEPS):
            add_shifted(out, src * odometry[..., m, None, None, None], int(dr), int(dc))
        return np.moveaxis(out, -3, -1)
    if model.kind == "free":
        src = np.moveaxis(scaled, -1, -3)
        rows = src.copy()
        add_shifted(rows, src, 1, 0)
        add_shifted(rows, src, -1, 0)
        out = rows.copy()
        add_shifted(out, rows, 0, 1)
        add_shifted(out, rows, 0, -1)
        return np.moveaxis(out, -3, -1)
    mix = np.zeros((() if odometry is None else odometry.shape[:-1]) + (D, 2 * D))
    h = np.arange(D)
    for m, (turn, adv) in enumerate(model.moves):
        weight = 1.0 if odometry is None else odometry[..., m, None]
        mix[..., h, adv * D + (h + turn) % D] += weight
    lead = np.broadcast_shapes(scaled.shape[:-3], mix.shape[:-2])
    moved = np.matmul(np.broadcast_to(scaled, lead + (H, W, D)).reshape(lead + (H * W, D)), mix)
    moved = moved.reshape(lead + (H, W, 2 * D))
    stay = np.ascontiguousarray(moved[..., :D])
    out = np.moveaxis(stay, -1, -3)
    adv_view = np.moveaxis(moved[..., D:], -1, -3)
    for hh in range(D):
        dr, dc = HEADING_STEPS[hh]
        add_shifted(out[..., hh, :, :], adv_view[..., hh, :, :], int(dr), int(dc))
    return stay


def ref_predict(belief, model, odometry=None, exact=False):
    """motion.predict of main at 1336722 (before the compiled kernel), on ref_apply_moves."""
    H, W, D = model.shape
    belief = np.asarray(belief, dtype=float)
    if odometry is None:
        return ref_apply_moves(belief / model.legal_count, model, None)
    odometry = np.asarray(odometry, dtype=float)
    if exact:
        out = ref_apply_moves(belief / model.legal_count, model, odometry)
        total = out.sum(axis=(-3, -2, -1), keepdims=True)
        if (total > 0).all():
            return out / total
        fallback = ref_apply_moves(belief / model.legal_count, model, None)
        return np.where(total > 0, out / np.where(total > 0, total, 1.0), fallback)
    legal_flat = model.legal_table.reshape(-1, model.n_moves).astype(float)
    s = (odometry @ legal_flat.T).reshape(odometry.shape[:-1] + (H, W, D))
    stuck = s <= 0.0
    if not stuck.any():
        return ref_apply_moves(belief / s, model, odometry)
    out = ref_apply_moves(belief / np.where(stuck, 1.0, s) * ~stuck, model, odometry)
    return out + ref_apply_moves(belief * stuck / model.legal_count, model, None)


# main at 1336722: the set sensor gathered each slot's table map, then combined them

def ref_set_log_likelihood(self, observation, headings: int) -> np.ndarray:
    labels = np.asarray(observation.labels)
    seen = labels >= 0
    table = self.log_table
    lead = np.broadcast_shapes(table.shape[:-3], labels.shape[:-1])
    n = labels.shape[-1]
    table = np.broadcast_to(table, lead + table.shape[-3:])
    batch = tuple(np.arange(s).reshape((s,) + (1,) * (len(lead) - i)) for i, s in enumerate(lead))
    log_maps = table[batch + (np.broadcast_to(np.maximum(labels, 0), lead + (n,)),)]
    log_neutral = np.full(lead + (n,), -np.log(self.sets))
    return ref_combine_log_observations(log_maps[..., None], np.broadcast_to(seen, lead + (n,)), log_neutral,
                                        observation.depth, headings)


# main at 1336722: adjacent sensing and the Bayes update before the compiled kernels

def ref_combine_log_observations(log_maps: np.ndarray, seen: np.ndarray, log_neutral: np.ndarray, depth: int,
                              headings: int, weight: np.ndarray | None = None) -> np.ndarray:
    *lead, n, H, W, Dm = log_maps.shape
    lead = tuple(lead)
    if weight is not None:
        weight = np.asarray(weight, dtype=float)
        log_maps = log_maps * weight[..., None, None, None]
        log_neutral = log_neutral * weight
    if depth > 0 and headings != adjacent.N_HEADINGS:
        raise ValueError("adjacent-tile sensing needs the 8-heading (nonholonomic) state")
    if depth > 0 and Dm == 1 and lead:
        return ref_combine_batch_last(log_maps[..., 0], seen, log_neutral, depth, headings)
    own = np.moveaxis(log_maps[..., 0, :, :, :], -1, -3)  # (..., Dm, H, W)
    out = np.array(np.broadcast_to(own, lead + (headings, H, W)))  # heading-major
    if depth == 0:
        return np.moveaxis(out, -3, -1)
    # Heading-major, so each adjacent tile is one slice-add per heading, read
    # from the observation maps padded with their neutral value (all
    # observations padded in one go); an unseen tile adds nothing.
    pad = depth
    offsets = adjacent.adjacent_offsets(depth)
    padded = np.empty(lead + (n - 1, H + 2 * pad, W + 2 * pad, Dm))
    padded[:] = log_neutral[..., 1:, None, None, None]
    padded[..., pad:pad + H, pad:pad + W, :] = log_maps[..., 1:, :, :, :]
    padded[~seen[..., 1:]] = 0.0
    if Dm == 1:
        padded = padded[..., 0]
    for j in range(n - 1):
        if not seen[..., 1 + j].any():
            continue
        pj = padded[..., j, :, :] if Dm == 1 else padded[..., j, :, :, :]
        for h in range(headings):
            dr, dc = offsets[h, j]
            # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
            if Dm == 1:
                out[..., h, :, :] += pj[..., pad + dr:pad + dr + H, pad + dc:pad + dc + W]
            else:
                out[..., h, :, :] += pj[..., pad + dr:pad + dr + H, pad + dc:pad + dc + W, h]
    return np.moveaxis(out, -3, -1)


def ref_combine_batch_last(log_maps: np.ndarray, seen: np.ndarray, log_neutral: np.ndarray, depth: int,
                        headings: int) -> np.ndarray:
    *lead, n, H, W = log_maps.shape
    lead = tuple(lead)
    B = int(np.prod(lead))
    pad = depth
    maps = log_maps.reshape((B, n, H, W))
    seen_t = np.ascontiguousarray(np.broadcast_to(seen, lead + (n,)).reshape(B, n)[:, 1:].T)  # (n - 1, B)
    neutral_t = np.broadcast_to(log_neutral, lead + (n,)).reshape(B, n)[:, 1:].T
    # the neutral value around the map, the observation maps inside; an unseen tile adds nothing
    padded = np.empty((n - 1, H + 2 * pad, W + 2 * pad, B))
    padded[:] = np.where(seen_t, neutral_t, 0.0)[:, None, None, :]
    np.copyto(padded[:, pad:pad + H, pad:pad + W, :], np.moveaxis(maps[:, 1:], 0, -1), where=seen_t[:, None, None, :])
    out = np.empty((headings, H, W, B))
    out[:] = np.moveaxis(maps[:, 0], 0, -1)
    offsets = adjacent.adjacent_offsets(depth)
    for j in range(n - 1):
        if not seen_t[j].any():
            continue
        pj = padded[j]
        for h in range(headings):
            dr, dc = offsets[h, j]
            # value at the tile (r + dr, c + dc) predicted by hypothesis (r, c, h)
            out[h] += pj[pad + dr:pad + dr + H, pad + dc:pad + dc + W]
    return np.ascontiguousarray(np.transpose(out, (3, 1, 2, 0))).reshape(lead + (H, W, headings))


def ref_update(belief: np.ndarray, log_likelihood: np.ndarray, on_conflict: str = "reset") -> UpdateResult:
    if on_conflict not in belief_filter.CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {belief_filter.CONFLICT_POLICIES}, got {on_conflict!r}")
    belief = np.asarray(belief, dtype=float)
    log_likelihood = np.asarray(log_likelihood, dtype=float)
    shift = np.max(log_likelihood, axis=belief_filter.STATE_AXES, keepdims=True)
    if np.isnan(shift).any() or np.isposinf(shift).any():  # max propagates NaN and +inf
        raise ValueError("log-likelihood contains NaN or +inf")
    finite_shift = np.where(np.isfinite(shift), shift, 0.0)
    likelihood = np.subtract(log_likelihood, finite_shift)
    np.exp(likelihood, out=likelihood)  # max one per batch element
    return ref_bayes(belief, likelihood, finite_shift, lambda: log_likelihood, on_conflict)


def ref_update_linear(belief: np.ndarray, likelihood: np.ndarray, on_conflict: str = "reset") -> UpdateResult:
    if on_conflict not in belief_filter.CONFLICT_POLICIES:
        raise ValueError(f"on_conflict must be one of {belief_filter.CONFLICT_POLICIES}, got {on_conflict!r}")
    belief = np.asarray(belief, dtype=float)
    likelihood = np.asarray(likelihood, dtype=float)

    def log_likelihood():
        if (likelihood < 0).any():
            raise ValueError("likelihood has negative entries")
        with np.errstate(divide="ignore"):
            return np.log(likelihood)

    return ref_bayes(belief, likelihood, np.zeros(likelihood.shape[:-3] + (1, 1, 1)), log_likelihood, on_conflict)


def ref_bayes(belief: np.ndarray, likelihood: np.ndarray, shift: np.ndarray, log_likelihood, on_conflict: str) -> UpdateResult:
    if likelihood.shape[-1] == 1 < belief.shape[-1] and likelihood.shape[:-1] == belief.shape[:-1]:
        # a likelihood over tiles: repeated over headings first (the same products;
        # one contiguous product is faster than a broadcast over a short last axis)
        product = belief * np.repeat(likelihood, belief.shape[-1], axis=-1)
    else:
        product = belief * likelihood
    total = product.sum(axis=belief_filter.STATE_AXES, keepdims=True)
    if not np.isfinite(total).all():
        raise ValueError("belief or likelihood contains NaN or infinite values")
    with np.errstate(divide="ignore"):
        log_evidence = np.log(total) + shift
    small = total < belief_filter._LINEAR_FLOOR
    if not small.any():
        product /= total
        return belief_filter.UpdateResult(product, log_evidence[..., 0, 0, 0], np.zeros(total.shape[:-3], dtype=bool), likelihood)
    # The product underflows for some batch elements: redo those in the log
    # domain, shifting by the maximum of log prior + log likelihood (eq. 3.6).
    shape = np.broadcast_shapes(belief.shape, likelihood.shape)
    lead = shape[:-3]
    small = np.broadcast_to(small[..., 0, 0, 0], lead)
    log_lik = np.broadcast_to(log_likelihood(), shape)
    with np.errstate(divide="ignore"):
        log_joint = np.log(np.broadcast_to(belief, shape)[small]) + log_lik[small]
    m = np.max(log_joint, axis=belief_filter.STATE_AXES, keepdims=True)
    conflict_small = ~np.isfinite(m)  # -inf: zero evidence on the whole support of the prior
    m = np.where(conflict_small, 0.0, m)
    joint = np.exp(log_joint - m)
    joint_total = joint.sum(axis=belief_filter.STATE_AXES, keepdims=True)
    posterior = np.array(np.broadcast_to(product, shape))
    posterior[~small] /= np.broadcast_to(total, lead + (1, 1, 1))[~small]
    posterior[small] = joint / np.where(conflict_small, 1.0, joint_total)
    log_ev = np.array(np.broadcast_to(log_evidence[..., 0, 0, 0], lead))
    with np.errstate(divide="ignore"):
        log_ev[small] = np.where(conflict_small, -np.inf, m + np.log(joint_total))[..., 0, 0, 0]
    conflict = np.zeros(lead, dtype=bool)
    conflict[small] = conflict_small[..., 0, 0, 0]
    if not conflict.any():
        return belief_filter.UpdateResult(posterior, log_ev, conflict, likelihood)
    if on_conflict == "raise":
        raise belief_filter.BeliefConflictError(f"evidence contradicts the belief in {int(conflict.sum())} batch element(s)")
    lik = np.broadcast_to(likelihood, shape)[conflict]
    lik_total = lik.sum(axis=belief_filter.STATE_AXES, keepdims=True)
    keep = (on_conflict == "keep") | (lik_total <= 0.0)
    posterior[conflict] = np.where(keep, np.broadcast_to(belief, shape)[conflict],
                                   lik / np.where(lik_total > 0, lik_total, 1.0))
    return belief_filter.UpdateResult(posterior, log_ev, conflict, likelihood)


def ref_predict_and_sense(belief, model, reported, accuracy, odometry_model, sensor, observation, on_conflict="reset"):
    # the two steps one after the other (their references swapped in below)
    return steps.sense(steps.predict(belief, model, reported, accuracy, odometry_model), sensor, observation,
                       on_conflict)


@pytest.fixture
def reference(monkeypatch):
    """Swap every fast path for its frozen reference."""
    monkeypatch.setattr(steps, "ring_factors", ref_ring_factors)
    monkeypatch.setattr(steps, "received_rings", ref_received_rings)
    monkeypatch.setattr(metrics.LocalizationMetrics, "add", ref_metrics_add)
    monkeypatch.setattr(motion, "predict", ref_predict)
    monkeypatch.setattr(steps, "update", ref_update)
    monkeypatch.setattr(steps, "update_linear", ref_update_linear)
    monkeypatch.setattr(steps, "predict_and_sense", ref_predict_and_sense)
    monkeypatch.setattr(localization, "tile_marginal", lambda b: b.sum(axis=-1))
    monkeypatch.setattr(messages, "tile_marginal", lambda b: np.asarray(b, dtype=float).sum(axis=-1))
    monkeypatch.setattr(sets.SetSensor, "log_likelihood", ref_set_log_likelihood)
    monkeypatch.setattr(RingGeometry, "ring_bounds", ref_ring_bounds)
    monkeypatch.setattr(RingGeometry, "class_rank", lambda self, x, side: pytest.fail("fast path used"))


# ---- unit checks --------------------------------------------------------------------------------------

@pytest.mark.parametrize("H,W", [(10, 10), (30, 30), (7, 13), (1, 1), (2, 1), (40, 40)])
def test_class_ranks_equal_a_binary_search(H, W):
    rng = np.random.default_rng(H * 100 + W)
    g = RingGeometry(H, W)
    cd = g.class_distance
    x = np.concatenate([rng.uniform(-1, cd[-1] + 2, 5000), cd, np.nextafter(cd, -1), np.nextafter(cd, 1e9),
                        cd + rings.DIST_TOL, cd - rings.DIST_TOL, [0.0, -0.0, 1e-300, -1e-300, 1e9]])
    x = np.concatenate([x, x - 0.02 - rings.DIST_TOL, x + 0.02 + rings.DIST_TOL])
    for side in ("left", "right"):
        assert np.array_equal(g.class_rank(x, side), np.searchsorted(cd, x, side=side))
    assert np.array_equal(g.class_rank(np.array([np.nan, 1.0]), "left"), np.searchsorted(cd, [np.nan, 1.0]))
    d = rng.uniform(0, cd[-1], 300)
    for a, b in zip(g.ring_bounds(d, 0.02), ref_ring_bounds(g, d, 0.02)):
        assert np.array_equal(a, b)


def test_ring_groups_are_the_distinct_intervals():
    rng = np.random.default_rng(0)
    for n, top in ((1, 3), (50, 5), (2000, 60), (300, 10**6)):  # the last one by np.unique
        lo = rng.integers(0, top, n)
        hi = lo + rng.integers(0, 3, n)
        u_lo, u_hi, inverse = rings.ring_groups(lo, hi)
        pairs = np.unique(np.stack([lo, hi], axis=1), axis=0)
        assert np.array_equal(np.stack([u_lo, u_hi], axis=1), pairs)
        assert np.array_equal(u_lo[inverse], lo) and np.array_equal(u_hi[inverse], hi)
        order, starts = rings.group_order(inverse, len(u_lo))
        assert np.array_equal(order, np.argsort(inverse, kind="stable"))
        assert np.array_equal(starts, np.searchsorted(inverse[order], np.arange(len(u_lo) + 1)))


@pytest.mark.parametrize("kind,H,W,moves", [("free", 10, 10, "unicycle6"), ("free", 1, 7, "unicycle6"),
                                            ("free", 5, 1, "unicycle6"), ("nonholonomic", 10, 10, "unicycle6"),
                                            ("nonholonomic", 3, 4, "dissertation8"),
                                            ("nonholonomic", 1, 1, "unicycle6")])
def test_prediction_equals_the_slice_add_prediction(kind, H, W, moves):
    """The compiled prediction against main's numpy code: the free random walk
    bitwise (the same additions in the same order), with odometry to 1e-12
    relative (the gather sums a state's moves in another order)."""
    rng = np.random.default_rng(3)
    model = motion.MotionModel(H, W, kind, motion.MOVE_SETS[moves])
    b = rng.random((6, 3) + model.shape)
    b /= b.sum(axis=(-3, -2, -1), keepdims=True)
    b[0, 0] = 0.0
    b[0, 0, 0, 0, 0] = 1.0  # all the mass in a corner
    reports = rng.integers(0, model.n_moves, (6, 3))
    for accuracy, exact in ((None, False), (0.8, False), (0.8, True), (1.0, False), (1.0, True)):
        odometry = None if accuracy is None else motion.odometry_likelihood(reports, model.n_moves, accuracy)
        fast = motion.predict(b, model, odometry, exact=exact)
        slow = ref_predict(b, model, odometry, exact=exact)
        assert fast.shape == slow.shape
        if odometry is None and kind == "free":
            assert np.array_equal(fast, slow)
        np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(fast.sum(axis=(-3, -2, -1)), 1.0, rtol=1e-12)
        # one agent without batch axes, and one odometry row for a batch
        one = motion.predict(b[1, 2], model, None if odometry is None else odometry[1, 2], exact=exact)
        np.testing.assert_allclose(one, slow[1, 2], rtol=1e-12, atol=1e-300)
        if odometry is not None:
            shared = motion.predict(b, model, odometry[1, 2], exact=exact)
            np.testing.assert_allclose(shared, ref_predict(b, model, odometry[1, 2], exact=exact), rtol=1e-12, atol=1e-300)


def test_prediction_of_stuck_states_takes_the_uniform_legal_moves():
    """Exact odometry naming a move that is illegal where the mass is: those
    states fall back to the uniform legal moves, the others are reweighted."""
    model = motion.MotionModel(4, 5, "nonholonomic")
    rng = np.random.default_rng(8)
    b = rng.random((3,) + model.shape)
    b /= b.sum(axis=(-3, -2, -1), keepdims=True)
    advance = [m for m, (turn, adv) in enumerate(model.moves) if adv == 1 and turn == 0][0]
    odometry = motion.odometry_likelihood(np.full(3, advance), model.n_moves, 1.0)
    fast = motion.predict(b, model, odometry)
    np.testing.assert_allclose(fast, ref_predict(b, model, odometry), rtol=1e-12, atol=1e-300)
    for i in range(3):
        dense = motion.dense_transition(model, odometry[i]) @ b[i].reshape(-1)
        np.testing.assert_allclose(fast[i].reshape(-1), dense, rtol=1e-12, atol=1e-300)



def _assert_update_equal(fast, slow):
    np.testing.assert_allclose(fast.posterior, slow.posterior, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(fast.log_evidence, slow.log_evidence, rtol=1e-12, atol=1e-12)
    assert np.array_equal(fast.conflict, slow.conflict)
    assert fast.posterior.shape == slow.posterior.shape and fast.log_evidence.shape == slow.log_evidence.shape
    np.testing.assert_array_equal(np.broadcast_to(fast.likelihood, fast.posterior.shape),
                                  np.broadcast_to(slow.likelihood, slow.posterior.shape))


@pytest.mark.parametrize("shape", [(6, 3, 4, 5, 8), (40, 10, 10, 1), (4, 5, 1), (2, 1, 1, 1), (3, 1, 1, 13)])
def test_the_compiled_bayes_product_equals_the_numpy_update(shape):
    """update and update_linear against main's numpy code (1e-12 relative: the
    total is summed in eight running sums, not pairwise), with tile
    likelihoods, broadcast batch axes, underflowing products, -inf, and every
    conflict policy."""
    rng = np.random.default_rng(9)
    b = rng.dirichlet(np.full(int(np.prod(shape[-3:])), 0.5), size=shape[:-3] or None).reshape(shape)
    lead, (H, W, D) = shape[:-3], shape[-3:]
    cases = [rng.normal(0, 3, shape), rng.normal(0, 3, lead + (H, W, 1)), rng.normal(0, 3, (H, W, D)),
             np.zeros(shape), np.full(shape, -800.0) + rng.normal(0, 1, shape)]
    ll = rng.normal(0, 3, shape)
    ll.reshape(-1)[:: 3] = -np.inf
    cases.append(ll)
    if lead:
        small = rng.normal(0, 1, shape)
        small[0] -= 700.0 + 40.0 * rng.random(shape[1:])  # an underflowing product in one batch element
        cases.append(small)
        clash = np.where(b > np.median(b), -np.inf, 0.0)
        clash[(0,) * len(lead)] = np.where(b[(0,) * len(lead)] > 0, -np.inf, 0.0)  # a conflict
        clash[(-1,) * len(lead)] = -np.inf  # evidence ruling out everything
        cases.append(clash)
    for case in cases:
        for policy in ("reset", "keep"):
            _assert_update_equal(belief_filter.update(b, case, policy), ref_update(b, case, policy))
            with np.errstate(invalid="ignore"):  # -inf - (-inf) where all is ruled out: likelihood 0
                lik = np.nan_to_num(np.exp(case - np.max(case, axis=(-3, -2, -1), keepdims=True)), nan=0.0)
            _assert_update_equal(belief_filter.update_linear(b, lik, policy), ref_update_linear(b, lik, policy))
    for bad in (np.nan, np.inf):
        case = np.zeros(shape)
        case.reshape(-1)[-1] = bad
        with pytest.raises(ValueError, match="NaN or \\+inf"):
            belief_filter.update(b, case)


@pytest.mark.parametrize("lead", [(), (5,), (4, 3)])
@pytest.mark.parametrize("depth,Dm,D", [(0, 1, 1), (0, 1, 8), (0, 8, 8), (1, 1, 8), (2, 8, 8), (3, 1, 8), (3, 8, 8)])
def test_compiled_adjacent_sensing_is_the_slice_add_sensing(lead, depth, Dm, D):
    """Bitwise (the same additions in the same order), on square, thin and
    one-tile maps, unseen tiles, and tempered observations."""
    rng = np.random.default_rng(10)
    n = 1 + 3 * depth
    for H, W in ((10, 10), (1, 1), (2, 5), (7, 3)):
        maps = np.log(rng.random(lead + (n, H, W, Dm)))
        seen = rng.random(lead + (n,)) > 0.3
        neutral = np.log(rng.random(lead + (n,)))
        for weight in (None, rng.random(lead + (n,))):
            fast = adjacent.combine_log_observations(maps, seen, neutral, depth, D, weight)
            slow = ref_combine_log_observations(maps, seen, neutral, depth, D, weight)
            assert fast.shape == slow.shape and np.array_equal(fast, slow)
        none_seen = np.zeros(lead + (n,), bool)
        assert np.array_equal(adjacent.combine_log_observations(maps, none_seen, neutral, depth, D),
                              ref_combine_log_observations(maps, none_seen, neutral, depth, D))
        if lead and Dm == 1:  # one observation pattern for the whole batch
            one = (0,) * len(lead)
            assert np.array_equal(adjacent.combine_log_observations(maps, seen[one], neutral[one], depth, D),
                                  ref_combine_log_observations(maps, seen[one], neutral[one], depth, D))

@pytest.mark.parametrize("ranging", [BoundedRanging(0.02), BoundedRanging(0.3, outlier=0.0), GaussianRanging(0.7)])
def test_ring_factors_and_scaled_trust_equal_the_reference(ranging):
    rng = np.random.default_rng(4)
    geometry = RingGeometry(9, 11)
    q = rng.dirichlet(np.full(99, 0.3), size=7).reshape(7, 9, 11)
    q[0] = 0.0
    q[0, 4, 5] = 1.0  # a point message
    source = rng.integers(0, 7, 40)
    d = np.concatenate([rng.uniform(0, 14, 38), [0.0, 20.0]])  # 20: beyond the map, no ring
    fast = steps.ring_factors(q, d, ranging, geometry, source=source)
    slow = ref_ring_factors(q, d, ranging, geometry, source=source)
    np.testing.assert_allclose(fast.message, slow.message, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(fast.range, slow.range)
    np.testing.assert_array_equal(steps.range_evidence(d, ranging, geometry), slow.range)
    tile = rng.dirichlet(np.ones(99), size=40).reshape(40, 9, 11)
    trust = np.concatenate([rng.uniform(0, 1, 38), [0.0, 0.999]])
    got = steps.received_rings(q, d, ranging, geometry, tile, np.arange(40), trust, source=source, keep_ranges=True)
    ref = ref_trusted_ring(slow, tile, trust, scale=True)
    for x, y in ((got.message, ref.message), (got.range, ref.range), (got.ranges, ref.range), (got.trust, ref.trust)):
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)
    unscaled = ref_trusted_ring(slow, tile, trust)
    np.testing.assert_allclose(got.message, steps.scaled(unscaled.message), rtol=1e-12, atol=0)


def test_received_rings_are_the_factors_mixtures_and_products_of_the_reference():
    rng = np.random.default_rng(5)
    geometry = RingGeometry(6, 7)
    q = rng.dirichlet(np.full(42, 0.5), size=5).reshape(5, 6, 7)
    d = rng.uniform(0, 9, 9)
    tile = rng.dirichlet(np.ones(42), size=6).reshape(6, 6, 7)
    trust = rng.uniform(0, 1, 9)
    source = rng.integers(0, 5, 9)
    for listener in (np.repeat(np.arange(3), 3), np.array([0, 0, 2, 2, 2, 3, 5, 5, 5]), np.zeros(9, int)):
        fast = steps.received_rings(q, d, BoundedRanging(0.1), geometry, tile, listener, trust, source=source,
                                    keep_ranges=True)
        slow = ref_received_rings(q, d, BoundedRanging(0.1), geometry, tile, listener, trust, source=source,
                                  keep_ranges=True)
        for x, y in zip(fast, slow):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)


def test_map_state_and_margin_are_the_partition_and_tie_ranking_decoding():
    rng = np.random.default_rng(6)
    for shape in ((5, 3, 2, 2, 1), (40, 4, 10, 10, 8), (7, 1, 1, 2, 1), (4, 1, 1, 1, 1)):
        b = rng.random(shape)
        b[1:3, ..., 0, 0, 0] = b[1:3].reshape((2,) + shape[1:-3] + (-1,)).max(axis=-1)  # a tie at the top
        b[3:4, ..., 0, 0, 0] = b[3:4].reshape((1,) + shape[1:-3] + (-1,)).max(axis=-1) * (1 - 1e-12)  # within rtol
        b[0] = 1.0 / np.prod(shape[-3:])  # everything tied
        u = rng.random(shape[:-3])
        assert np.array_equal(belief_filter.map_margin(b), ref_map_margin(b))
        for uu in (None, u):
            state, margin = belief_filter.map_state_and_margin(b, uu)
            assert np.array_equal(state, ref_map_state(b, uu)) and np.array_equal(margin, ref_map_margin(b))
            assert np.array_equal(belief_filter.map_state(b, uu), ref_map_state(b, uu))



def test_compiled_top_two_treats_nan_as_numpy_does():
    """A NaN is the maximum for np.argmax (its first occurrence) and makes the
    margin NaN, as in the numpy decoding; many exact ties decode as there."""
    rng = np.random.default_rng(11)
    b = np.round(rng.random((30, 2, 3, 4, 8)) * 3) / 3  # many exact ties
    for uu in (None, rng.random((30, 2))):
        state, margin = belief_filter.map_state_and_margin(b, uu)
        assert np.array_equal(state, ref_map_state(b, uu)) and np.array_equal(margin, ref_map_margin(b))
    b[0].reshape(-1)[0] = np.nan
    b[1, 1].reshape(-1)[7] = np.nan
    flat = b.reshape(30, 2, -1)
    assert np.array_equal(belief_filter._top_two(flat, 1e-9)[0], np.argmax(flat, axis=-1))
    assert np.array_equal(np.isnan(belief_filter.map_margin(b)), np.isnan(ref_map_margin(b)))

# ---- whole sweep points ---------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(3, 4, 5, 8), (2, 3, 4, 5, 1), (4, 5, 7), (6, 2, 2, 3), (1, 1, 8), (2, 3, 3, 13)])
def test_tile_marginal_is_numpys_heading_sum_bitwise(shape):
    """The compiled heading sum against ``sum(axis=-1)``: bitwise for 1..8
    headings (pairwise for 8, left to right below), on views and with NaN;
    more headings go to numpy."""
    rng = np.random.default_rng(21)
    b = rng.random(shape) ** 9  # spread exponents: an order of additions shows in the bits
    for x in (b, b[..., ::-1], np.where(b > 0.9, np.nan, b)):
        fast = belief_filter.tile_marginal(x)
        assert fast.shape == x.shape[:-1]
        np.testing.assert_array_equal(fast, x.sum(axis=-1))
        assert np.array_equal(fast, x.sum(axis=-1), equal_nan=True)


@pytest.mark.parametrize("kind,H,W,moves", [("nonholonomic", 10, 10, "unicycle6"), ("nonholonomic", 3, 4, "dissertation8"),
                                            ("nonholonomic", 1, 1, "unicycle6"), ("free", 4, 6, "unicycle6")])
def test_prediction_fused_with_the_update_equals_the_two_steps(kind, H, W, moves, monkeypatch):
    """predict_update against update(predict(...)), bitwise: reweighted and
    exact odometry, stuck states (exact reports), no odometry, likelihoods
    over states and over tiles, a likelihood shared by the batch, an
    underflowing product, a conflict under each policy, and NaN refused."""
    rng = np.random.default_rng(24)
    model = motion.MotionModel(H, W, kind, motion.MOVE_SETS[moves])
    lead = (4, 3)
    b = rng.dirichlet(np.full(int(np.prod(model.shape)), 0.5), size=lead).reshape(lead + model.shape)
    reports = rng.integers(0, model.n_moves, lead)
    ll = rng.normal(0, 3, lead + model.shape)
    small = ll.copy()
    small[1, 1] -= 760.0  # the product underflows in one element
    clash = np.where(rng.random(lead + model.shape) < 0.5, -np.inf, 0.0)
    clash[2, 0] = -np.inf  # rules out everything
    cases = [ll, rng.normal(0, 3, lead + model.shape[:2] + (1,)), rng.normal(0, 3, model.shape), small, clash]
    for accuracy, exact in ((None, False), (0.8, False), (1.0, False), (0.8, True)):
        odometry = None if accuracy is None else motion.odometry_likelihood(reports, model.n_moves, accuracy)
        for case in cases:
            for policy in ("reset", "keep"):
                fast = belief_filter.predict_update(b, model, odometry, case, policy, exact)
                slow = belief_filter.update(motion.predict(b, model, odometry, exact), case, policy)
                for f, s_ in zip(fast, slow):
                    assert np.array_equal(np.broadcast_to(f, np.shape(s_)), s_)
    # the usual case takes the fused kernel: no separate prediction
    odometry = motion.odometry_likelihood(reports, model.n_moves, 0.8)
    expected = belief_filter.update(motion.predict(b, model, odometry), ll)
    monkeypatch.setattr(motion, "predict", lambda *a, **k: pytest.fail("not fused"))
    assert np.array_equal(belief_filter.predict_update(b, model, odometry, ll).posterior, expected.posterior)
    monkeypatch.undo()
    with pytest.raises(ValueError, match="NaN or \\+inf"):
        bad = ll.copy()
        bad[3, 2, 0, 0, 0] = np.nan
        belief_filter.predict_update(b, model, None, bad)


def test_predict_and_sense_is_predict_then_sense():
    """The step's fused prediction and sensing: bitwise the two steps, with the set sensor at depth 3 and 0."""
    model = motion.MotionModel(6, 7, "nonholonomic")
    rng = np.random.default_rng(25)
    labels = rng.integers(0, 4, (2, 1, 6, 7))
    sensor = sets.SetSensor(labels, 4, 0.7)
    b = rng.dirichlet(np.full(6 * 7 * 8, 0.3), size=(2, 3)).reshape((2, 3) + model.shape)
    reports = rng.integers(0, model.n_moves, (2, 3))
    for depth in (3, 0):
        obs = sets.SetObservation(rng.integers(-1, 4, (2, 3, 1 + 3 * depth)), depth)
        fast = steps.predict_and_sense(b, model, reports, 0.9, "reweight", sensor, obs, "reset")
        slow = steps.sense(steps.predict(b, model, reports, 0.9, "reweight"), sensor, obs, "reset")
        for f, s_ in zip(fast, slow):
            assert np.array_equal(f, s_)


def _point(config, agents, runs, steps_, **changes):
    sweep = load_sweep(CONFIGS / f"{config}.toml", {"runs": runs, "steps": steps_})
    sc = [s for _, s in sweep.points() if s.agents == agents][-1]
    return dataclasses.replace(sc, **changes)


POINTS = {
    "fig3_3": _point("fig3_3", 4, 12, 25),
    "ch5_synthetic": _point("ch5_synthetic", 3, 4, 60),
    "fig3_6": _point("fig3_6", 3, 3, 15),
    "drops-liar": _point("fig3_3", 4, 6, 20, drop_rate=0.3, misleading_agents=1, p=0.8),
    "gaussian": Scenario(p=0.8, agents=3, runs=4, steps=20, ranging_noise="gaussian", sigma=0.7, seed=2),
}


def _close(a, b, path="json"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        if not (math.isnan(a) and math.isnan(b)):
            assert abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b)), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize("name", sorted(POINTS))
def test_a_sweep_point_equals_the_reference_code(name, request):
    fast = run_sweep(Sweep(POINTS[name]), workers=1).to_json()
    request.getfixturevalue("reference")
    slow = run_sweep(Sweep(POINTS[name]), workers=1).to_json()
    for out in (fast, slow):
        out.pop("elapsed_s", None)
    _close(fast, slow)
