"""The compiled message pipeline (cooperation/_kernels.py) against the numpy code it replaced.

Session 5 (issue 14) replaced the sparse-product and slice-add rings, the
interval ring counts and the numpy message pipeline (ring factors, trust
mixtures, products per listener) by numba kernels.  The replaced numpy
code lives on here as the reference: the rings and counts must be
bitwise equal to it (the same additions in the same order), the fused
pipeline equal to 1e-12 relative (its trust agreement is a running sum,
numpy's einsum a blocked one), also on the edge cases: no message, one
agent, all-zero and point messages, no outlier floor, NaN, non-square and
one-tile maps, several distance classes in one ring, Gaussian ranging and
the FFT and table routes.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings
from hypothesis import strategies as st

from massol.agent import steps
from massol.cooperation import BoundedRanging, GaussianRanging, RingGeometry, rings
from massol.cooperation import _kernels
from massol.cooperation.rings import dense_ring_weights, ring_weights

from test_speed_equivalence import ref_received_rings, ref_ring_factors


# ---- frozen reference: main at 1336722 (before the kernels) ------------------------------------------

def ref_sparse_ring(q, source, geometry, lo, hi):
    """The CSR ring of the class interval, one sparse product per distinct ring (rings._sparse_ring)."""
    H, W, N = geometry.rows, geometry.cols, geometry.n_tiles
    out = np.zeros((len(source), N))
    offsets, starts = geometry._offsets_by_class
    r, c = np.divmod(np.arange(N), W)
    for b in range(len(source)):
        off = offsets[starts[lo[b]]:starts[hi[b]]]
        r2, c2 = r[None, :] + off[:, 0:1], c[None, :] + off[:, 1:2]
        inside = (r2 >= 0) & (r2 < H) & (c2 >= 0) & (c2 < W)
        rows_ = np.broadcast_to(np.arange(N), inside.shape)[inside]
        m = scipy.sparse.csr_matrix((np.ones(len(rows_)), (rows_, (r2 * W + c2)[inside])), shape=(N, N))
        m.sort_indices()
        out[b] = m @ q[source[b]].reshape(N)
    return out.reshape(len(source), H, W)


def ref_isqrt(x):
    s = np.floor(np.sqrt(x.astype(float))).astype(np.int64)
    s -= s * s > x
    s += (s + 1) * (s + 1) <= x
    return s


def ref_interval_ring_counts(rows, cols, sq_lo, sq_hi):
    """rings._interval_ring_counts: tiles at squared distance in [sq_lo, sq_hi] by row intervals (numpy)."""
    H, W = rows, cols
    dr = np.arange(-(H - 1), H, dtype=np.int64)
    rest_hi, rest_lo = sq_hi - dr * dr, sq_lo - dr * dr
    b = np.where(rest_hi >= 0, ref_isqrt(np.maximum(rest_hi, 0)), -1)
    a = np.where(rest_lo > 0, ref_isqrt(np.maximum(rest_lo - 1, 0)) + 1, 0)
    b = np.minimum(b, W - 1)
    c = np.arange(W, dtype=np.int64)[None, :]
    a_, b_ = a[:, None], b[:, None]
    valid = b_ >= a_

    def overlap(lo_off, hi_off):
        return np.maximum(0, np.minimum(hi_off, W - 1 - c) - np.maximum(lo_off, -c) + 1)

    g = np.where(valid, overlap(a_, b_), 0)
    g += np.where(valid & (b_ >= np.maximum(a_, 1)), overlap(-b_, -np.maximum(a_, 1)), 0)
    prefix = np.zeros((2 * H, W), dtype=np.int64)
    np.cumsum(g, axis=0, out=prefix[1:])
    r = np.arange(H)
    return prefix[2 * H - 1 - r] - prefix[H - 1 - r]


def _messages(rng, n, H, W):
    q = rng.random((n, H, W)) ** 3
    return q / q.sum(axis=(1, 2), keepdims=True)


MAPS = [(10, 10), (1, 1), (2, 1), (1, 6), (7, 13), (13, 4), (30, 30)]


# ---- the ring ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("H,W", MAPS)
@pytest.mark.parametrize("eps", [0.0, 0.02, 0.6, 2.5])  # 0.6, 2.5: several distance classes in one ring
def test_offset_ring_is_bitwise_the_csr_ring_and_equals_brute_force(H, W, eps):
    rng = np.random.default_rng(H * 31 + W)
    g = RingGeometry(H, W)
    q = _messages(rng, 5, H, W)
    q[0] = 0.0  # an all-zero message
    q[1] = 0.0
    q[1, H // 2, W // 2] = 1.0  # a point message
    d = np.r_[0.0, 1.0, np.sqrt(2), rng.uniform(0, np.hypot(H, W) + 1, 9)]
    source = rng.integers(0, 5, len(d))
    lo, hi = g.ring_bounds(d, eps)
    for method in ("sparse", "shift"):
        fast = ring_weights(q, d, g, epsilon=eps, method=method, source=source)
        np.testing.assert_array_equal(fast, ref_sparse_ring(q, source, g, lo, hi))
    if H * W <= 100:
        ref = np.stack([dense_ring_weights(q[s], x, eps) for s, x in zip(source, d)])
        np.testing.assert_allclose(fast, ref, rtol=1e-13, atol=1e-15)


def test_ring_offset_table_is_each_ring_in_row_then_column_order():
    g = RingGeometry(9, 12)
    d = np.array([0.0, 3.0, 5.0, 7.7, 40.0])
    for eps in (0.02, 1.3):
        lo, hi = g.ring_bounds(d, eps)
        start, dr, dc = rings.ring_offset_table(g, lo, hi)
        for u in range(len(d)):
            got = np.stack([dr[start[u]:start[u + 1]], dc[start[u]:start[u + 1]]], axis=1)
            ref = np.concatenate([g.class_offsets(c) for c in range(lo[u], hi[u])] or [np.zeros((0, 2), int)])
            ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
            np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("H,W", [(1, 5), (6, 6), (7, 11), (13, 4), (50, 41)])
def test_compiled_interval_counts_equal_the_numpy_intervals(H, W):
    rng = np.random.default_rng(H + 7 * W)
    sq = np.unique(rng.integers(0, H * H + W * W + 5, 40))
    sq_lo = np.r_[0, 0, 1, sq[:-1]]
    sq_hi = np.r_[0, 1, 1, sq[1:]]
    out = np.empty((len(sq_lo), H * W))
    _kernels.interval_ring_counts(H, W, sq_lo.astype(np.int64), sq_hi.astype(np.int64), out)
    for u in range(len(sq_lo)):
        assert np.array_equal(out[u].reshape(H, W), ref_interval_ring_counts(H, W, int(sq_lo[u]), int(sq_hi[u])))
    empty = np.empty((1, H * W))
    _kernels.interval_ring_counts(H, W, np.array([5], np.int64), np.array([4], np.int64), empty)
    assert not empty.any()


# ---- the fused pipeline -----------------------------------------------------------------------------

RANGINGS = [BoundedRanging(0.02), BoundedRanging(0.3, outlier=0.0), BoundedRanging(1.5, outlier=0.05),
            GaussianRanging(0.7)]


def _close(fast, slow):
    for x, y in zip(fast, slow):
        if x is None or y is None:
            assert x is None and y is None
        else:
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=0)


@pytest.mark.parametrize("H,W", [(10, 10), (1, 1), (2, 1), (7, 13)])
@pytest.mark.parametrize("ranging", RANGINGS)
@pytest.mark.parametrize("method", ["auto", "table", "fft"])
def test_received_rings_equal_the_numpy_pipeline(H, W, ranging, method):
    rng = np.random.default_rng(H * 13 + W)
    g = RingGeometry(H, W)
    q = _messages(rng, 6, H, W)
    q[0] = 0.0
    q[0, 0, 0] = 1.0
    d = np.r_[0.0, 1.0, 2.0 * np.hypot(H, W), rng.uniform(0, np.hypot(H, W), 15)]  # one beyond the map
    B = len(d)
    source = rng.integers(0, 6, B)
    listener = np.sort(rng.integers(0, 5, B))
    tile = _messages(rng, 5, H, W)
    trust = np.r_[0.0, 0.999, 1.0, rng.uniform(0, 1, B - 3)]
    fast = steps.received_rings(q, d, ranging, g, tile, listener, trust, method, source, keep_ranges=True)
    slow = ref_received_rings(q, d, ranging, g, tile, listener, trust, method, source, keep_ranges=True)
    _close(fast, slow)
    assert fast.message.shape == (5, H, W) and fast.ranges.shape == (B, H, W)
    _close(steps.ring_factors(q, d, ranging, g, method, source), ref_ring_factors(q, d, ranging, g, method, source))
    np.testing.assert_array_equal(steps.range_evidence(d, ranging, g, method),
                                  ref_ring_factors(q, d, ranging, g, method, source).range)


@settings(max_examples=25, deadline=None)
@given(shape=st.sampled_from([(10, 10), (7, 13), (30, 30), (1, 6), (2, 1)]), seed=st.integers(0, 2**16),
       epsilon=st.sampled_from([0.0, 0.005, 0.02]), outlier=st.sampled_from([0.0, 1e-3, 0.05]),
       method=st.sampled_from(["auto", "sparse", "shift"]), miss=st.booleans())
def test_the_maps_class_tables_give_the_steps_own_tables_bitwise(shape, seed, epsilon, outlier, method, miss):
    """Ranges that each lie on one distance class (unambiguous rings) read the map's per-class tables
    (steps._class_plan); the result is bitwise what the step's own tables of its distinct rings give,
    for received_rings and ring_factors, and within 1e-12 of the numpy pipeline.  ``miss``: one range
    between two classes (no class within epsilon) sends the whole step to its own tables."""
    H, W = shape
    rng = np.random.default_rng(seed)
    g = RingGeometry(H, W)
    ranging = BoundedRanging(epsilon, outlier=outlier)
    B, L = 14, 4
    d = rng.choice(g.class_distance, B) + rng.uniform(-1, 1, B) * epsilon * 0.9
    if miss and len(g.class_distance) > 1:
        d[3] = 0.5 * (g.class_distance[0] + g.class_distance[1])  # no class within epsilon <= 0.02
    q, tile = _messages(rng, 5, H, W), _messages(rng, L, H, W)
    source, listener = rng.integers(0, 5, B), np.sort(rng.integers(0, L, B))
    trust = rng.uniform(0, 1, B)
    taken = steps._class_plan(d, ranging, g, method) is not None
    lo, hi = g.ring_bounds(d, epsilon)
    assert taken == bool((hi - lo == 1).all())  # epsilon 0.02 spans two classes on 30x30 (smallest gap 0.0144)
    assert taken or miss or epsilon > 0.005
    fast = steps.received_rings(q, d, ranging, g, tile, listener, trust, method, source, keep_ranges=True)
    factors = steps.ring_factors(q, d, ranging, g, method, source)
    plain = steps._class_plan
    try:
        steps._class_plan = lambda *args: None
        own = steps.received_rings(q, d, ranging, g, tile, listener, trust, method, source, keep_ranges=True)
        own_factors = steps.ring_factors(q, d, ranging, g, method, source)
    finally:
        steps._class_plan = plain
    for x, y in zip((*fast, *factors), (*own, *own_factors)):
        assert np.array_equal(x, y)
    _close(fast, ref_received_rings(q, d, ranging, g, tile, listener, trust, method, source, keep_ranges=True))


def test_the_class_tables_are_kept_per_map_and_outlier_only():
    """The per-class tables are built once per (map, outlier) and shared, never per step."""
    g = RingGeometry(9, 11)
    a = steps._class_tables(g, 1e-3)
    assert steps._class_tables(RingGeometry(9, 11), 1e-3) is a
    assert steps._class_tables(g, 0.05) is not a
    assert a[0].shape == (len(g.class_distance), 99) and a[2].shape == (len(g.class_distance),)
    assert steps._class_plan(np.ones(3), GaussianRanging(0.5), g, "auto") is None
    assert steps._class_plan(np.ones(3), BoundedRanging(0.02), g, "fft") is None
    assert steps._class_plan(np.ones(3), BoundedRanging(0.02), RingGeometry(60, 60), "auto") is None  # too big
    before = [t.copy() for t in a]  # a step reads the shared tables and never writes them
    rng = np.random.default_rng(3)
    d = g.class_distance[rng.integers(0, len(g.class_distance), 6)]
    steps.received_rings(_messages(rng, 6, 9, 11), d, BoundedRanging(0.0, outlier=1e-3), g, _messages(rng, 2, 9, 11),
                         np.array([0, 0, 0, 1, 1, 1]), rng.uniform(0, 1, 6), keep_ranges=True)
    assert all(np.array_equal(x, y) for x, y in zip(before, a))


def test_no_message_leaves_every_listener_at_one():
    g = RingGeometry(4, 5)
    for ranging in (BoundedRanging(0.1), GaussianRanging(0.5)):
        got = steps.received_rings(np.zeros((0, 4, 5)), np.zeros(0), ranging, g, np.full((3, 4, 5), 0.05),
                                   np.zeros(0, int), np.zeros(0), keep_ranges=True)
        assert np.array_equal(got.message, np.ones((3, 4, 5))) and np.array_equal(got.range, np.ones((3, 4, 5)))
        assert got.trust.shape == (0,) and got.ranges.shape == (0, 4, 5)
        assert steps.ring_factors(np.zeros((0, 4, 5)), np.zeros(0), ranging, g).message.shape == (0, 4, 5)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 9])
@pytest.mark.parametrize("held", ["every tile", "some tiles"])
def test_one_listener_multiplies_in_arrival_order_as_the_online_agent(n, held):
    """The product of one listener's rings is the running product over its messages in order
    (what the online agent multiplied one by one), bitwise; so are the trust posteriors, whose
    agreements the kernel sums for up to four messages side by side (blocks of 2, 3, 4 and a
    remainder), over every tile or over the tiles the belief holds."""
    rng = np.random.default_rng(8 + n)
    g = RingGeometry(6, 9)
    q = _messages(rng, n, 6, 9)
    d = rng.uniform(0, 8, n)
    tile = _messages(rng, 1, 6, 9)
    if held == "some tiles":
        tile[0, ::2] = 0.0
        tile /= tile.sum()
    trust = rng.uniform(0.2, 0.9, n)
    ranging = BoundedRanging(0.05)
    together = steps.received_rings(q, d, ranging, g, tile, np.zeros(n, int), trust, keep_ranges=True)
    product, ranges = np.ones((6, 9)), np.ones((6, 9))
    for b in range(n):
        alone = steps.received_rings(q[b:b + 1], d[b:b + 1], ranging, g, tile, np.zeros(1, int), trust[b:b + 1],
                                     keep_ranges=True)
        assert alone.trust[0] == together.trust[b]
        assert np.array_equal(alone.ranges[0], together.ranges[b])
        product, ranges = product * alone.message[0], ranges * alone.range[0]
    assert np.array_equal(product, together.message[0]) and np.array_equal(ranges, together.range[0])


def test_nan_in_a_message_is_not_hidden():
    """A NaN in a message reaches its listener's product (as in the numpy pipeline), never a silent number."""
    g = RingGeometry(5, 5)
    q = np.full((2, 5, 5), 1 / 25)
    q[1, 2, 2] = np.nan
    tile = np.full((2, 5, 5), 1 / 25)
    got = steps.received_rings(q, np.array([1.0, 1.0]), BoundedRanging(0.1), g, tile, np.array([0, 1]),
                               np.array([0.9, 0.9]))
    slow = ref_received_rings(q, np.array([1.0, 1.0]), BoundedRanging(0.1), g, tile, np.array([0, 1]),
                              np.array([0.9, 0.9]))
    assert np.isfinite(got.message[0]).all()
    assert np.array_equal(np.isnan(got.message), np.isnan(slow.message)) and np.isnan(got.message[1]).any()
    assert np.isnan(got.trust[1]) and np.isnan(slow.trust[1])


def test_bad_batches_are_refused():
    g = RingGeometry(4, 4)
    q = np.full((2, 4, 4), 1 / 16)
    tile = np.full((1, 4, 4), 1 / 16)
    r = BoundedRanging(0.1)
    with pytest.raises(ValueError, match="one range per message"):
        steps.received_rings(q, np.ones(3), r, g, tile, np.zeros(2, int), np.ones(2))
    with pytest.raises(ValueError, match="one listener and one trust"):
        steps.received_rings(q, np.ones(2), r, g, tile, np.zeros(3, int), np.ones(2))
    with pytest.raises(ValueError, match="listeners must index"):
        steps.received_rings(q, np.ones(2), r, g, tile, np.array([0, 1]), np.ones(2))
    with pytest.raises(ValueError, match="sources must index"):
        steps.received_rings(q, np.ones(2), r, g, tile, np.zeros(2, int), np.ones(2), source=np.array([0, 2]))
    with pytest.raises(ValueError, match="ring geometry"):
        steps.received_rings(np.full((2, 4, 5), 0.05), np.ones(2), r, g, tile, np.zeros(2, int), np.ones(2))
    with pytest.raises(ValueError, match="ring method"):
        steps.received_rings(q, np.ones(2), r, g, tile, np.zeros(2, int), np.ones(2), method="magic")


def test_read_only_and_strided_inputs_use_the_compiled_kernel_as_is():
    """Read-only or strided inputs (a live agent's views, broadcasts) give the same numbers and no
    second compiled specialisation (one signature per kernel)."""
    rng = np.random.default_rng(9)
    g = RingGeometry(5, 6)
    q = _messages(rng, 3, 5, 6)
    d = np.array([1.0, 2.0, 3.5])
    tile = np.broadcast_to(_messages(rng, 1, 5, 6), (2, 5, 6))  # read-only
    trust = np.full(6, 0.8)[::2]  # strided
    frozen = q.copy()
    frozen.flags.writeable = False
    a = steps.received_rings(frozen, d, BoundedRanging(0.1), g, tile, np.array([0, 0, 1]), trust)
    b = steps.received_rings(q, d, BoundedRanging(0.1), g, np.ascontiguousarray(tile), np.array([0, 0, 1]),
                             np.full(3, 0.8))
    for x, y in zip(a, b):
        if x is not None:
            np.testing.assert_array_equal(x, y)
    assert len(_kernels.message_rings.signatures) == 1


def test_listeners_in_any_order_and_silent_listeners_get_ones():
    """The kernel writes each listener's products (its first message's factors, then the running
    product in message order) and ones for a listener that heard nothing, whatever the order of
    the listeners (the caller hands it uninitialised buffers)."""
    rng = np.random.default_rng(21)
    H, W = 5, 7
    g = RingGeometry(H, W)
    q = _messages(rng, 4, H, W)
    d = rng.uniform(0, 7, 9)
    listener = np.array([3, 0, 3, 1, 0, 3, 1, 0, 3])  # listener 2 and 4 hear nothing
    tile = _messages(rng, 5, H, W)
    trust = rng.uniform(0.1, 1.0, 9)
    source = rng.integers(0, 4, 9)
    for ranging in (BoundedRanging(0.05), GaussianRanging(0.5)):
        fast = steps.received_rings(q, d, ranging, g, tile, listener, trust, source=source, keep_ranges=True)
        slow = ref_received_rings(q, d, ranging, g, tile, listener, trust, "auto", source, keep_ranges=True)
        _close(fast, slow)
        for k in (2, 4):
            assert np.array_equal(fast.message[k], np.ones((H, W))) and np.array_equal(fast.range[k], np.ones((H, W)))
        # the same messages sorted by listener (stably): the same products bitwise
        order = np.argsort(listener, kind="stable")
        sorted_ = steps.received_rings(q, d[order], ranging, g, tile, listener[order], trust[order],
                                       source=source[order], keep_ranges=True)
        assert np.array_equal(sorted_.message, fast.message) and np.array_equal(sorted_.range, fast.range)
        assert np.array_equal(sorted_.trust, fast.trust[order])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9, 100])
def test_four_lane_peak_is_numpys_max(n):
    rng = np.random.default_rng(n)
    x = rng.uniform(-1, 1, n)
    assert _kernels._peak4(x) == np.max(x)
    x[rng.integers(0, n)] = np.inf
    assert _kernels._peak4(x) == np.inf
    assert _kernels._peak4(np.full(n, -np.inf)) == -np.inf
    for at in {0, n // 2, n - 1}:
        y = x.copy()
        y[at] = np.nan
        assert np.isnan(_kernels._peak4(y)) and np.isnan(np.max(y))


@pytest.mark.parametrize("H,W", [(10, 10), (30, 30), (3, 8)])
def test_sparse_listener_beliefs_equal_the_numpy_pipeline(H, W):
    """The agreement skips the tiles a listener's belief leaves at zero (what a sharp sensor does to
    most of them): the same trust bitwise as the full running sum while the factors are finite, and
    a NaN or infinite factor on a zero-belief tile still reaches the trust (the full sum is used)."""
    rng = np.random.default_rng(H * W)
    g = RingGeometry(H, W)
    q = _messages(rng, 4, H, W)
    tile = _messages(rng, 3, H, W)
    tile[0][rng.uniform(size=(H, W)) < 0.85] = 0.0  # mostly zero
    tile[1] = 0.0
    tile[1, 0, 0] = 1.0  # a point belief
    tile[2][::2] = -0.0  # signed zeros
    d = rng.choice(g.class_distance[1:], 12)  # on a distance class: no ring is empty
    listener = np.repeat(np.arange(3), 4)
    source = np.tile(np.arange(4), 3)
    trust = rng.uniform(0.1, 1.0, 12)
    ranging = BoundedRanging(0.02)
    dense = tile.copy()
    dense[dense == 0] = 1e-300  # no zero left: the full sum
    for beliefs in (tile, dense):
        fast = steps.received_rings(q, d, ranging, g, beliefs, listener, trust, source=source, keep_ranges=True)
        slow = ref_received_rings(q, d, ranging, g, beliefs, listener, trust, "auto", source, keep_ranges=True)
        _close(fast, slow)
    # bitwise: the skipped tiles add zeros only
    one = [steps.received_rings(q, d[b:b + 1], ranging, g, tile, listener[b:b + 1], trust[b:b + 1],
                                source=source[b:b + 1]).trust[0] for b in range(12)]
    assert np.array_equal(np.array(one), steps.received_rings(q, d, ranging, g, tile, listener, trust,
                                                              source=source).trust)
    bad = q.copy()
    bad[0] = np.nan  # every ring of sender 0 is NaN, also on tiles no listener believes in
    fast = steps.received_rings(bad, d, ranging, g, tile, listener, trust, source=source)
    slow = ref_received_rings(bad, d, ranging, g, tile, listener, trust, "auto", source)
    assert np.array_equal(np.isnan(fast.trust), np.isnan(slow.trust)) and np.isnan(fast.trust[source == 0]).all()
