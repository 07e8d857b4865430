"""The discrete Bayes update: exactness, invariants, numerical safety, conflict policy."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from massol.core.filter import BeliefConflictError, check_belief, map_margin, map_state, uniform_belief, update
from massol.core.motion import MotionModel, predict

beliefs = arrays(np.float64, (2, 3, 1), elements=st.floats(0.01, 1.0)).map(lambda a: a / a.sum())
logliks = arrays(np.float64, (2, 3, 1), elements=st.floats(-50, 0))


def test_update_is_bayes_rule():
    rng = np.random.default_rng(0)
    b = rng.random((4, 3, 2)); b /= b.sum()
    lik = rng.random((4, 3, 2))
    res = update(b, np.log(lik))
    np.testing.assert_allclose(res.posterior, b * lik / (b * lik).sum(), rtol=1e-12)
    assert res.log_evidence == pytest.approx(np.log((b * lik).sum()))
    assert not res.conflict


@settings(max_examples=60, deadline=None)
@given(beliefs, st.floats(-1e3, 1e3))
def test_uniform_likelihood_changes_nothing(b, c):
    np.testing.assert_allclose(update(b, np.full(b.shape, c)).posterior, b, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(beliefs, logliks, logliks)
def test_order_of_independent_updates_does_not_matter(b, l1, l2):
    a = update(update(b, l1).posterior, l2).posterior
    c = update(update(b, l2).posterior, l1).posterior
    np.testing.assert_allclose(a, c, rtol=1e-9, atol=1e-300)


@settings(max_examples=60, deadline=None)
@given(beliefs, logliks)
def test_posterior_is_a_distribution(b, ll):
    post = update(b, ll).posterior
    check_belief(post)


def test_thousands_of_sharply_peaked_steps_stay_finite():
    """A likelihood ratio of e^-700 per step would underflow a naive product
    in one step; the shifted update keeps the belief a distribution."""
    rng = np.random.default_rng(1)
    model = MotionModel(6, 6, "free")
    b = uniform_belief((3, 6, 6, 1))
    for _ in range(3000):
        b = predict(b, model)
        ll = np.where(rng.random((3, 6, 6, 1)) < 0.5, 0.0, -700.0) - 1e4
        b = update(b, ll).posterior
    assert np.isfinite(b).all()
    check_belief(b)


def test_conflict_policies():
    b = np.zeros((2, 2, 1)); b[0, 0, 0] = 1.0
    ll = np.full((2, 2, 1), -np.inf); ll[1, 1, 0] = 0.0  # evidence only where the belief has nothing
    reset = update(b, ll, "reset")
    assert reset.conflict and reset.posterior[1, 1, 0] == 1.0
    keep = update(b, ll, "keep")
    assert keep.conflict and np.array_equal(keep.posterior, b)
    with pytest.raises(BeliefConflictError):
        update(b, ll, "raise")
    # evidence that rules out every state: nothing to reset to, the prior is kept
    none = update(b, np.full((2, 2, 1), -np.inf), "reset")
    assert none.conflict and np.array_equal(none.posterior, b)


def test_conflict_is_per_batch_element():
    b = uniform_belief((2, 2, 2, 1)).copy()
    b[0] = 0.0; b[0, 0, 0, 0] = 1.0
    ll = np.zeros((2, 2, 2, 1)); ll[:, 0, 0, 0] = -np.inf
    res = update(b, ll)
    assert res.conflict.tolist() == [True, False]
    np.testing.assert_allclose(res.posterior[1].sum(), 1.0)
    assert res.posterior[1, 0, 0, 0] == 0.0


def test_bad_inputs_are_refused():
    b = uniform_belief((2, 2, 1))
    with pytest.raises(ValueError, match="NaN"):
        update(b, np.full((2, 2, 1), np.nan))
    with pytest.raises(ValueError, match=r"\+inf"):
        update(b, np.full((2, 2, 1), np.inf))
    with pytest.raises(ValueError, match="NaN"):
        update(np.full((2, 2, 1), np.nan), np.zeros((2, 2, 1)))
    with pytest.raises(ValueError, match="on_conflict"):
        update(b, np.zeros((2, 2, 1)), "ignore")
    with pytest.raises(ValueError, match="negative"):
        check_belief(np.array([[[1.5]], [[-0.5]]]))
    with pytest.raises(ValueError, match="sum to 1"):
        check_belief(np.full((2, 2, 1), 0.3))
    with pytest.raises(ValueError, match="shape"):
        check_belief(np.ones(4) / 4)


def test_map_state_and_margin():
    b = np.zeros((2, 2, 2)); b[1, 0, 1] = 0.5; b[0, 1, 0] = 0.3; b[0, 0, 0] = 0.2
    assert map_state(b) == (1 * 2 + 0) * 2 + 1
    assert map_margin(b) == pytest.approx(0.2)


def test_very_small_evidence_is_not_a_conflict():
    """Prior [1, 0] with log-likelihood [-746, 0]: the only state the prior
    allows keeps all the mass (exp(-746) underflows on a linear scale)."""
    res = update(np.array([1.0, 0.0]).reshape(1, 1, 2), np.array([-746.0, 0.0]).reshape(1, 1, 2))
    np.testing.assert_array_equal(res.posterior.ravel(), [1.0, 0.0])
    assert not res.conflict and res.log_evidence == pytest.approx(-746.0)


def test_conflict_only_when_evidence_is_zero_on_the_whole_support():
    b = np.array([[0.5, 0.5, 0.0], [0.5, 0.5, 0.0]]).reshape(2, 1, 1, 3)
    ll = np.array([[-1e5, -2e5, 0.0], [-np.inf, -np.inf, 0.0]]).reshape(2, 1, 1, 3)
    res = update(b, ll)
    assert res.conflict.tolist() == [False, True]
    np.testing.assert_allclose(res.posterior[0].ravel(), [1.0, 0.0, 0.0])  # e^-1e5 beats e^-2e5
    np.testing.assert_allclose(res.posterior[1].ravel(), [0.0, 0.0, 1.0])  # reset onto the evidence


log_priors = arrays(np.float64, (3, 2, 2, 1), elements=st.floats(-900, 0))
deep_logliks = arrays(np.float64, (3, 2, 2, 1), elements=st.floats(-900, 0))


@settings(max_examples=100, deadline=None)
@given(log_priors, deep_logliks)
def test_update_equals_log_domain_bayes_even_when_products_underflow(log_b, ll):
    """Reference: exp(log b + log L - logsumexp(log b + log L)), whatever
    mixture of linear and log-domain paths the batch takes.  Posterior
    entries below 1e-290 may pass through float64's subnormal range on the
    linear path and keep only a few digits (documented in the filter)."""
    from scipy.special import logsumexp

    log_b = log_b - logsumexp(log_b, axis=(1, 2, 3), keepdims=True)
    b = np.exp(log_b)
    b = b / b.sum(axis=(1, 2, 3), keepdims=True)
    joint = np.log(b) + ll
    ref = np.exp(joint - logsumexp(joint, axis=(1, 2, 3), keepdims=True))
    res = update(b, ll)
    assert not res.conflict.any()
    np.testing.assert_allclose(res.posterior, ref, rtol=1e-9, atol=1e-290)
    np.testing.assert_allclose(res.log_evidence, logsumexp(joint, axis=(1, 2, 3)), rtol=1e-12, atol=1e-12)


def test_map_state_ties_and_margin_equal_a_loop_over_states():
    """MAP decoding (ties within rtol broken by u among the tied states in index order) and the
    margin, batched, against a plain loop per batch element."""
    rng = np.random.default_rng(7)
    b = rng.random((40, 3, 4, 2)) ** 8
    b[:10, :2, :2] = 0.9  # 8 tied states
    b[10:15, 1, 1, 1] = b[10:15].reshape(5, -1).max(axis=1) * (1 - 1e-12)  # a tie within rtol
    b /= b.sum(axis=(1, 2, 3), keepdims=True)
    u = rng.random(40)
    got, margin = map_state(b, u), map_margin(b)
    for i in range(40):
        flat = b[i].ravel()
        tied = [j for j in range(len(flat)) if flat[j] >= flat.max() * (1 - 1e-9)]
        assert got[i] == tied[min(int(u[i] * len(tied)), len(tied) - 1)]
        assert map_state(b[i]) == tied[0]
        top = sorted(flat)[-2:]
        assert margin[i] == top[1] - top[0]
