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
from massol.core.grid import HEADING_STEPS, add_shifted
from massol.sim import metrics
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


@pytest.fixture
def reference(monkeypatch):
    """Swap every fast path for its frozen reference."""
    monkeypatch.setattr(steps, "ring_factors", ref_ring_factors)
    monkeypatch.setattr(steps, "received_rings", ref_received_rings)
    monkeypatch.setattr(metrics, "map_state_and_margin", lambda b, u=None: (ref_map_state(b, u), ref_map_margin(b)))
    monkeypatch.setattr(motion, "_apply_moves", ref_apply_moves)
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
def test_prediction_is_bitwise_the_slice_add_prediction(kind, H, W, moves):
    rng = np.random.default_rng(3)
    model = motion.MotionModel(H, W, kind, motion.MOVE_SETS[moves])
    b = rng.random((6, 3) + model.shape)
    b /= b.sum(axis=(-3, -2, -1), keepdims=True)
    for accuracy, exact in ((None, False), (0.8, False), (0.8, True), (1.0, False)):
        odometry = None if accuracy is None else motion.odometry_likelihood(
            rng.integers(0, model.n_moves, (6, 3)), model.n_moves, accuracy)
        fast = motion.predict(b, model, odometry, exact=exact)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(motion, "_apply_moves", ref_apply_moves)
            slow = motion.predict(b, model, odometry, exact=exact)
        assert np.array_equal(fast, slow)
    assert np.array_equal(motion._apply_moves(b[0, 0], model, None), ref_apply_moves(b[0, 0], model, None))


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


# ---- whole sweep points ---------------------------------------------------------------------------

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
