"""The compiled step scoring (core/_metric_kernels.py) against the numpy code it replaced.

``test_speed_equivalence.ref_metrics_add`` is :meth:`massol.sim.metrics.LocalizationMetrics.add`
as it was before the kernel (main at 2e18732), frozen; fed the MAP rule of
:func:`massol.core.filter.map_state_and_margin`, it must give the kernel's
running sums, bins, first-correct steps and series.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol.core import _metric_kernels
from massol.core.filter import MAP_TIE_RTOL, map_state_and_margin
from massol.core.metrics import CALIBRATION_BINS, SCORE_SUMS, score_step
from massol.sim.metrics import LocalizationMetrics
from test_speed_equivalence import ref_metrics_add

# Running sums and bins are sums of the same values in the same order as the reference: bitwise equal
# (the log score is numpy's own); the distance error within RTOL, as libm's hypot may differ from numpy's
# on other platforms (it is bitwise equal here).
RTOL = 1e-12


def _beliefs(rng, shape, ties):
    """Random normalised beliefs ``shape = (T, R, K, H, W, D)``: peaked, flat and, with ``ties``,
    exact ties at the peak, near ties within MAP_TIE_RTOL, just-outside ties, zeros and certain beliefs."""
    T, R, K, H, W, D = shape
    S = H * W * D
    b = np.exp(rng.normal(size=(T, R, K, S)) * rng.choice([0.1, 3.0, 30.0], size=(T, R, K, 1)))
    if ties and S > 1:
        for idx in np.ndindex(T, R, K):
            kind = rng.integers(0, 7)
            row = b[idx]
            peak = row.max()
            others = rng.choice(S, size=rng.integers(1, S + 1), replace=False)
            if kind == 1:
                row[others] = peak  # exact ties
            elif kind == 2:
                row[others] = peak * (1.0 - rng.uniform(0.0, MAP_TIE_RTOL, len(others)))  # near ties
            elif kind == 3:
                row[others] = peak * (1.0 - 3 * MAP_TIE_RTOL)  # just outside the tie tolerance
            elif kind == 4:
                row[:] = 1.0  # uniform
            elif kind == 5:
                row[:] = 0.0
                row[others[0]] = 1.0  # certain
            elif kind == 6:
                row[others] = 0.0  # probability zero (the true state may be one of them)
                if not row.any():
                    row[0] = 1.0
    b /= b.sum(axis=-1, keepdims=True)
    return b.reshape(shape)


def _truth(rng, shape):
    T, R, K, H, W, D = shape
    return rng.integers(0, H, (T, R, K)), rng.integers(0, W, (T, R, K)), rng.integers(0, D, (T, R, K))


def _score_both(beliefs, truth, u):
    T, R, K, H, W, D = beliefs.shape
    new, ref = LocalizationMetrics(R, K, T, H, W, D), LocalizationMetrics(R, K, T, H, W, D)
    for t in range(T):
        args = (t, beliefs[t], truth[0][t], truth[1][t], truth[2][t], None if u is None else u[t])
        new.add(*args)
        ref_metrics_add(ref, *args, decode=map_state_and_margin)
    return new, ref


def _assert_same(new, ref):
    for name, value in ref._acc.items():
        np.testing.assert_allclose(new._acc[name], value, rtol=RTOL, atol=0, err_msg=name)
    np.testing.assert_array_equal(new.bins[:, 0], ref.bins[:, 0])  # counts
    np.testing.assert_allclose(new.bins, ref.bins, rtol=RTOL, atol=0)
    np.testing.assert_array_equal(new._first, ref._first)
    for name, value in ref.series.items():
        np.testing.assert_allclose(new.series[name], value, rtol=RTOL, atol=0, err_msg=name)
    # everything but the hypot-derived sums is bitwise the reference's
    for name in ("correct", "correct_tile", "heading", "margin", "margin_correct", "log_score", "confident_wrong"):
        np.testing.assert_array_equal(new._acc[name], ref._acc[name], err_msg=name)
    np.testing.assert_array_equal(new.series["fraction_correct"], ref.series["fraction_correct"])
    np.testing.assert_array_equal(new.series["map_confidence"], ref.series["map_confidence"])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), T=st.integers(1, 4), R=st.integers(1, 5), K=st.integers(1, 4),
       H=st.integers(1, 5), W=st.integers(1, 5), D=st.sampled_from([1, 8]), tie_break=st.booleans(),
       ties=st.booleans())
def test_step_scoring_equals_the_numpy_reference(seed, T, R, K, H, W, D, tie_break, ties):
    rng = np.random.default_rng(seed)
    shape = (T, R, K, H, W, D)
    beliefs, truth = _beliefs(rng, shape, ties), _truth(rng, shape)
    u = rng.uniform(0.0, 1.0, (T, R, K)) if tie_break else None
    _assert_same(*_score_both(beliefs, truth, u))


@pytest.mark.parametrize("shape", [(3, 2, 4, 1, 1, 1), (3, 2, 3, 1, 1, 8), (3, 1, 1, 10, 10, 8), (2, 40, 4, 10, 10, 8),
                                   (2, 7, 20, 3, 5, 1), (2, 625, 4, 10, 10, 1)])
@pytest.mark.parametrize("tie_break", [False, True])
def test_step_scoring_edge_shapes(shape, tie_break):
    """1x1 maps, a single state, K = 1, many agents per run (bins pooled over 20), and batches past
    numpy's pairwise block (2500 agent-steps)."""
    rng = np.random.default_rng(sum(shape) + tie_break)
    beliefs, truth = _beliefs(rng, shape, ties=True), _truth(rng, shape)
    u = rng.uniform(0.0, 1.0, shape[:3]) if tie_break else None
    _assert_same(*_score_both(beliefs, truth, u))


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), S=st.integers(2, 40), n_tied=st.integers(1, 40), near=st.booleans(),
       tie_break=st.booleans())
def test_map_state_rule_equals_map_state_and_margin(seed, S, n_tied, near, tie_break):
    """The kernel's MAP rule (ties within MAP_TIE_RTOL, broken by u or to the lowest index) equals
    massol.core.filter.map_state_and_margin, read back through the correct/margin sums."""
    rng = np.random.default_rng(seed)
    B = 16
    flat = rng.random((B, S))
    for b in range(B):
        tied = rng.choice(S, size=min(n_tied, S), replace=False)
        peak = flat[b].max()
        flat[b, tied] = peak * (1.0 - rng.uniform(0, MAP_TIE_RTOL, len(tied))) if near else peak
    flat /= flat.sum(axis=-1, keepdims=True)
    u = rng.uniform(0.0, 1.0, B) if tie_break else None
    est, margin = map_state_and_margin(flat.reshape(B, 1, S, 1, 1)[:, 0], u)
    # score every state as the truth: the kernel's MAP state is the one it calls correct
    got = np.full(B, -1)
    for s in range(S):
        sums, bins, first = np.zeros((8, B, 1)), np.zeros((B, 3, CALIBRATION_BINS)), np.full((B, 1), np.nan)
        series = score_step(sums, bins, first, 0, flat.reshape(B, 1, 1, S, 1), np.zeros((B, 1), int),
                            np.full((B, 1), s), np.zeros((B, 1), int), None if u is None else u[:, None], 1.0)
        got[sums[_metric_kernels.CORRECT, :, 0] == 1.0] = s
        np.testing.assert_array_equal(sums[_metric_kernels.MARGIN, :, 0], margin)
        assert series[_metric_kernels.MAP_CONFIDENCE] == margin.mean()
    np.testing.assert_array_equal(got, est)


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 127, 128, 129, 135, 255, 256, 257, 1000, 2500, 4097, 100003])
def test_pairwise_sum_is_numpys_sum_bitwise(n):
    a = np.random.default_rng(n).normal(size=n) * 10.0 ** np.random.default_rng(n + 1).integers(-8, 8, n)
    assert _metric_kernels.pairwise_sum(a) == a.sum()
    if n % 4 == 0 and n:  # the series: the mean of an (R, K) array
        assert _metric_kernels.pairwise_sum(a) / n == a.reshape(-1, 4).mean()


def test_score_step_refuses_running_sums_that_do_not_fit():
    belief = np.full((2, 1, 1, 1, 1), 1.0)
    args = (0, belief, np.zeros((2, 1), int), np.zeros((2, 1), int), np.zeros((2, 1), int), None, 1.0)
    with pytest.raises(ValueError, match="running sums"):
        score_step(np.zeros((8, 3, 1)), np.zeros((2, 3, CALIBRATION_BINS)), np.full((2, 1), np.nan), *args)
    with pytest.raises(ValueError, match="running sums"):
        score_step(np.zeros((8, 2, 1))[:, ::-1], np.zeros((2, 3, CALIBRATION_BINS)), np.full((2, 1), np.nan), *args)


@pytest.mark.parametrize("tie_break", [False, True])
def test_nan_and_infinite_beliefs_score_as_the_reference(tie_break):
    """Not reachable from the filters (they never let a belief become NaN), but the rule is numpy's:
    a NaN is the MAP state for np.argmax (index 0 without tie uniforms), the margin NaN; +inf beside
    -inf is no NaN."""
    rng = np.random.default_rng(7)
    shape = (2, 3, 4, 3, 3, 8)
    beliefs, truth = _beliefs(rng, shape, ties=True), _truth(rng, shape)
    beliefs[0, 0, 0, 1, 2, 3] = np.nan
    beliefs[0, 1, 2, 0, 0, 0] = np.nan
    beliefs[1, 2, 3, 2, 2, 7] = np.nan
    beliefs[1, 0, 1, 0, 1, 0], beliefs[1, 0, 1, 2, 1, 5] = np.inf, -np.inf
    beliefs[1, 1, 1, 0, 1, 0] = np.inf
    u = rng.uniform(0.0, 1.0, shape[:3]) if tie_break else None
    with np.errstate(invalid="ignore"):
        _assert_same(*_score_both(beliefs, truth, u))


def test_the_running_sums_are_named_in_the_kernels_row_order():
    assert len(SCORE_SUMS) == _metric_kernels.N_SUMS
    for name in SCORE_SUMS:
        assert SCORE_SUMS.index(name) == getattr(_metric_kernels, name.upper())


@settings(max_examples=200, deadline=None)
@given(n=st.integers(1, 2000), data=st.data())
def test_an_exact_ratio_keeps_its_bin_and_its_confidence_whatever_its_last_bit(n, data):
    """P(MAP) of a set-sensing belief is often an exact ratio k / n (uniform over n consistent tiles,
    k of them merged); rounding leaves it an ulp either side of a bin edge or of 0.9.  Numpy's
    confidence_bin and the kernel both put it in the bin of the exact ratio, floor(10 k / n), and
    call it confident exactly when 10 k >= 9 n."""
    from massol.core.metrics import confidence_bin, is_confident

    k = data.draw(st.integers(1, n))
    exact_bin, exact_confident = min(10 * k // n, CALIBRATION_BINS - 1), 10 * k >= 9 * n
    p = k / n
    for v in (np.nextafter(p, 0.0), p, min(np.nextafter(p, 2.0), 1.0)):
        assert confidence_bin(np.array([v]))[0] == exact_bin, v
        assert bool(is_confident(np.array([v]))[0]) == exact_confident, v
        # the kernel: one agent whose belief puts v on state 0 and the rest on state 1 (or all on 0)
        flat = np.array([[v, 1.0 - v]]) if v < 1.0 else np.array([[1.0, 0.0]])
        if flat[0, 1] > flat[0, 0]:
            continue  # then state 1 is the MAP; its probability is another ratio, tested on its own draw
        sums, bins, first = np.zeros((8, 1, 1)), np.zeros((1, 3, CALIBRATION_BINS)), np.full((1, 1), np.nan)
        score_step(sums, bins, first, 0, flat.reshape(1, 1, 1, 2, 1), np.zeros((1, 1), int),
                   np.ones((1, 1), int), np.zeros((1, 1), int), None, 1.0)  # truth: state 1, so the MAP is wrong
        assert np.flatnonzero(bins[0, 0]).tolist() == [exact_bin], v
        assert sums[_metric_kernels.CONFIDENT_WRONG, 0, 0] == float(exact_confident), v
