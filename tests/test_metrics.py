"""Calibration metrics against loop references."""

import numpy as np
import pytest

from massol.core.metrics import LOG_SCORE_CAP, expected_calibration_error
from massol.sim.metrics import LocalizationMetrics, calibration_summary, reliability_diagram


def _loop_reference(beliefs, truths):
    """beliefs (T, R, K, H, W, D), truths (T, R, K, 3): per (r, k) log score and
    confident-wrong rate, and the pooled ECE with 10 bins, by plain loops."""
    T, R, K, H, W, D = beliefs.shape
    ls = np.zeros((R, K))
    cw = np.zeros((R, K))
    bins = [[0, 0.0, 0.0] for _ in range(10)]
    for t in range(T):
        for r in range(R):
            for k in range(K):
                b = beliefs[t, r, k].ravel()
                row, col, h = truths[t, r, k]
                s_true = (row * W + col) * D + h
                s_map = int(np.argmax(b))
                p = b[s_true]
                ls[r, k] += min(-np.log2(p), LOG_SCORE_CAP) if p > 0 else LOG_SCORE_CAP
                ok = s_map == s_true
                cw[r, k] += (b[s_map] >= 0.9) and not ok
                j = min(int(b[s_map] * 10), 9)
                bins[j][0] += 1
                bins[j][1] += b[s_map]
                bins[j][2] += ok
    n = sum(c for c, _, _ in bins)
    ece = sum(abs(cs - a) for c, cs, a in bins) / n
    return ls / T, cw / T, ece


def test_calibration_metrics_equal_loop_references():
    rng = np.random.default_rng(0)
    T, R, K, H, W, D = 6, 3, 2, 3, 4, 2
    logits = rng.normal(size=(T, R, K, H, W, D)) * rng.choice([0.5, 4.0, 12.0], size=(T, R, K, 1, 1, 1))
    beliefs = np.exp(logits)
    beliefs /= beliefs.sum(axis=(-3, -2, -1), keepdims=True)
    beliefs[0, 0, 0] = 0.0
    beliefs[0, 0, 0, 0, 0, 0] = 1.0  # a certain belief, wrong unless the truth is state 0
    truths = np.stack([rng.integers(0, H, (T, R, K)), rng.integers(0, W, (T, R, K)), rng.integers(0, D, (T, R, K))], -1)
    truths[0, 0, 0] = (2, 3, 1)
    m = LocalizationMetrics(R, K, T, H, W, D)
    for t in range(T):
        m.add(t, beliefs[t], truths[t, ..., 0], truths[t, ..., 1], truths[t, ..., 2])
    ls, cw, ece = _loop_reference(beliefs, truths)
    got = m.per_agent()
    np.testing.assert_allclose(got["log_score"], ls, rtol=1e-12)
    np.testing.assert_allclose(got["confident_wrong"], cw, rtol=1e-12)
    pooled_ece, se = calibration_summary(m.pooled()["calibration_bins"])
    assert pooled_ece == pytest.approx(ece, rel=1e-12)
    assert se >= 0
    assert got["log_score"][0, 0] >= LOG_SCORE_CAP / T  # probability zero is capped, not infinite


def test_reliability_diagram_pools_runs_bin_by_bin():
    rng = np.random.default_rng(3)
    conf = np.concatenate([rng.uniform(0.0, 0.3, 50), rng.uniform(0.9, 1.0, 30)])  # bins 3-8 stay empty
    ok = rng.random(80) < conf
    from massol.core.metrics import calibration_bins

    runs = np.stack([np.stack(calibration_bins(conf[i::2], ok[i::2])) for i in range(2)])  # (R, 3, bins)
    got = reliability_diagram(runs)
    for j in range(10):
        inside = np.minimum((conf * 10).astype(int), 9) == j
        assert got["count"][j] == inside.sum()
        if inside.any():
            assert got["confidence"][j] == pytest.approx(conf[inside].mean(), rel=1e-12)
            assert got["accuracy"][j] == pytest.approx(ok[inside].mean(), rel=1e-12)
        else:
            assert got["confidence"][j] is None and got["accuracy"][j] is None


def test_ece_of_a_calibrated_forecaster_is_small_and_of_an_overconfident_one_large():
    rng = np.random.default_rng(1)
    conf = rng.uniform(0, 1, 200000)
    calibrated = rng.random(200000) < conf
    from massol.core.metrics import calibration_bins

    assert expected_calibration_error(*calibration_bins(conf, calibrated)) < 0.01
    overconfident = rng.random(200000) < conf * 0.5
    assert expected_calibration_error(*calibration_bins(conf, overconfident)) > 0.2
