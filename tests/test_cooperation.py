"""MASSOL ring weights and messages against brute force (eqs. 3.12, 3.13, 3.14)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol import cooperation
from massol.cooperation.rings import RingGeometry, dense_ring_weights, ring_weights
from massol.core.grid import uniform_world


def _messages(rng, n, H, W):
    q = rng.random((n, H, W)) ** 3
    return q / q.sum(axis=(1, 2), keepdims=True)


@pytest.mark.parametrize("H,W", [(1, 4), (3, 3), (4, 7), (9, 6)])
@pytest.mark.parametrize("method", ["table", "sparse", "shift", "fft"])
def test_ring_weights_equal_brute_force(H, W, method):
    rng = np.random.default_rng(H * 10 + W)
    q = _messages(rng, 8, H, W)
    d = rng.random(8) * np.hypot(H, W)
    d[:3] = [0.0, 1.0, np.sqrt(2)]  # exact grid distances
    for eps in (0.0, 0.15, 0.6):
        ref = np.stack([dense_ring_weights(q[b], d[b], eps) for b in range(8)])
        np.testing.assert_allclose(ring_weights(q, d, RingGeometry(H, W), epsilon=eps, method=method), ref, atol=1e-13)


def test_fft_without_precomputed_spectra_equals_table():
    rng = np.random.default_rng(0)
    q = _messages(rng, 5, 6, 8)
    d = rng.random(5) * 8
    g = RingGeometry(6, 8)
    a = ring_weights(q, d, g, epsilon=0.3, method="fft", max_spectra_bytes=0)
    np.testing.assert_allclose(a, ring_weights(q, d, g, epsilon=0.3, method="table"), atol=1e-13)


def test_hard_ring_zeros_stay_exactly_zero_with_fft():
    q = np.zeros((1, 12, 12)); q[0, 0, 0] = 1.0
    w = ring_weights(q, np.array([3.0]), RingGeometry(12, 12), epsilon=0.05, method="fft")
    ref = dense_ring_weights(q[0], 3.0, 0.05)
    assert np.array_equal(w[0] > 0, ref > 0)


def test_gaussian_ring_never_collapses():
    rng = np.random.default_rng(1)
    q = _messages(rng, 4, 15, 15)
    w = ring_weights(q, np.array([0.0, 3.0, 50.0, -4.0]), RingGeometry(15, 15), noise="gaussian", sigma=0.3, outlier=1e-3)
    assert (w > 0).all() and np.isfinite(w).all()
    # without outliers it is the Gaussian-weighted ring sum
    w0 = ring_weights(q[:1], np.array([3.0]), RingGeometry(15, 15), noise="gaussian", sigma=0.7, outlier=0.0)
    r, c = np.divmod(np.arange(225), 15)
    dist = np.hypot(r[:, None] - r[None], c[:, None] - c[None])
    ref = (np.exp(-0.5 * ((3.0 - dist) / 0.7) ** 2) / (0.7 * np.sqrt(2 * np.pi))) @ q[0].ravel()
    np.testing.assert_allclose(w0[0].ravel(), ref, atol=1e-12)


def test_set_message_and_spread_are_eqs_3_12_and_3_13():
    rng = np.random.default_rng(2)
    world = uniform_world(4, 5, 3, rng)
    b = rng.random((4, 5, 2)); b /= b.sum()
    probs = cooperation.set_message(b, world, 3)
    for m in range(3):
        assert probs[m] == pytest.approx(b.sum(axis=-1)[world == m].sum())
    q = cooperation.spread_set_message(probs, world, 3)
    for m in range(3):
        np.testing.assert_allclose(q[world == m], probs[m] / (world == m).sum())
    assert q.sum() == pytest.approx(1.0)


def _algorithm1_loop(prior, lik, world, sets, set_probs, d, eps):
    """Algorithm 1 as written: for every block, every set, every matching block."""
    H, W = world.shape
    post = np.zeros((H, W))
    sizes = [(world == m).sum() for m in range(sets)]
    for r in range(H):
        for c in range(W):
            w = 0.0
            for m in range(sets):
                for r2 in range(H):
                    for c2 in range(W):
                        if world[r2, c2] == m and abs(np.hypot(r - r2, c - c2) - d) <= eps + 1e-9:
                            w += set_probs[m] / sizes[m]
            post[r, c] = lik[r, c] * w * prior[r, c]
    return post / post.sum()


def test_vectorised_massol_update_equals_algorithm_1_loop():
    from massol.core.filter import update

    rng = np.random.default_rng(3)
    world = uniform_world(5, 5, 3, rng)
    prior = rng.random((5, 5)); prior /= prior.sum()
    lik = rng.random((5, 5))
    broadcaster = rng.random((5, 5, 1)); broadcaster /= broadcaster.sum()
    probs = cooperation.set_message(broadcaster, world, 3)
    q = cooperation.spread_set_message(probs, world, 3)
    w = ring_weights(q[None], np.array([2.2]), RingGeometry(5, 5), epsilon=0.3)[0]
    post = update(prior[..., None], (np.log(lik) + np.log(w))[..., None]).posterior[..., 0]
    np.testing.assert_allclose(post, _algorithm1_loop(prior, lik, world, 3, probs, 2.2, 0.3), rtol=1e-10)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.floats(0, 8), st.floats(0, 1), st.integers(0, 2**32 - 1))
def test_ring_weights_bounded_by_message_mass(H, W, d, eps, seed):
    rng = np.random.default_rng(seed)
    q = _messages(rng, 2, H, W)
    w = ring_weights(q, np.array([d, d]), RingGeometry(H, W), epsilon=eps)
    assert (w >= 0).all() and (w <= 1 + 1e-12).all()


def test_bad_ring_arguments():
    g = RingGeometry(3, 3)
    q = np.full((1, 3, 3), 1 / 9)
    with pytest.raises(ValueError, match="epsilon"):
        ring_weights(q, np.array([1.0]), g, epsilon=-0.1)
    with pytest.raises(ValueError, match="one range per message"):
        ring_weights(q, np.array([1.0, 2.0]), g)
    with pytest.raises(ValueError, match="ranging noise"):
        ring_weights(q, np.array([1.0]), g, noise="laplace")
    with pytest.raises(ValueError, match="sigma"):
        ring_weights(q, np.array([1.0]), g, noise="gaussian", sigma=0)
    with pytest.raises(ValueError, match="geometry"):
        ring_weights(np.full((1, 4, 4), 1 / 16), np.array([1.0]), g)


def test_ring_counts_are_the_ring_of_a_uniform_message():
    """The tabulated ring counts (used for the empty-message ring) equal eq. 3.13 with q uniform."""
    g = RingGeometry(7, 9)
    rng = np.random.default_rng(0)
    d = rng.uniform(0, 10, 50)
    lo, hi = g.ring_bounds(d, 0.05)
    uniform = np.full((1, 7, 9), 1 / 63)
    np.testing.assert_allclose(g.ring_counts(lo, hi) / 63,
                               ring_weights(uniform, d, g, epsilon=0.05, source=np.zeros(50, int)), rtol=1e-12)


@pytest.mark.parametrize("H,W", [(1, 5), (6, 6), (7, 11), (13, 4)])
def test_interval_ring_counts_equal_brute_force(H, W, monkeypatch):
    """Big maps count ring tiles by row intervals (no N x classes table): the same exact integers
    as eq. 3.13's brute-force ring of an all-ones message, for thin and wide rings."""
    from massol.cooperation import rings

    monkeypatch.setattr(rings, "COUNT_TABLE_MAX_ENTRIES", 0)
    g = RingGeometry(H, W)
    rng = np.random.default_rng(H * 100 + W)
    d = np.r_[0.0, 1.0, np.sqrt(2), rng.uniform(0, np.hypot(H, W) + 1, 12)]
    for eps in (0.0, 0.02, 0.6, 2.5):
        lo, hi = g.ring_bounds(d, eps)
        ones = np.ones((H, W))
        ref = np.stack([dense_ring_weights(ones, x, eps) for x in d])
        assert np.array_equal(g.ring_counts(lo, hi), ref)


def test_ring_evidence_on_a_big_map_divides_by_the_uniform_ring():
    """On a map past the tabulated counts, the empty-message ring from the exact counts equals
    eq. 3.13's ring of a uniform message (shift and FFT routes), to round-off (1e-9 relative)."""
    from massol.agent.steps import ring_evidence
    from massol.cooperation.ranging import BoundedRanging

    H, W = 45, 38
    g = RingGeometry(H, W)
    rng = np.random.default_rng(5)
    q = _messages(rng, 3, H, W)
    d = np.array([0.4, 7.3, 31.0, 52.2])
    source = np.array([0, 1, 2, 0])
    ranging = BoundedRanging(0.3, outlier=1e-3)
    got = ring_evidence(q, d, ranging, g, source=source)
    w = ring_weights(q, d, g, epsilon=0.3, source=source)
    w_u = ring_weights(np.full((1, H, W), 1.0 / (H * W)), d, g, epsilon=0.3, source=np.zeros(4, int))
    ratio = np.divide(w, w_u, out=np.ones_like(w), where=w_u > 1e-300)  # no ring: the range factor's job
    np.testing.assert_allclose(got, (1 - 1e-3) * ratio + 1e-3, rtol=1e-9)


@pytest.mark.parametrize("max_sparse_tiles", [4096, 0])
def test_a_message_ring_does_not_depend_on_its_batch(max_sparse_tiles):
    """The sparse ring (default on small maps) sums each tile's ring partners in one fixed order:
    a message's ring is bitwise the same alone and in a batch; past max_sparse_tiles, shift/FFT per message."""
    rng = np.random.default_rng(3)
    g = RingGeometry(20, 20)
    q = _messages(rng, 6, 20, 20)
    d = np.array([0.5, 1.0, 3.0, 9.0, 14.0, 25.0])
    source = np.array([0, 1, 2, 3, 4, 5, 0, 0, 1])
    dd = np.r_[d, 3.0, 9.0, 1.0]
    together = ring_weights(q, dd, g, epsilon=0.3, source=source, max_sparse_tiles=max_sparse_tiles)
    for i in range(len(dd)):
        alone = ring_weights(q[source[i]][None], dd[i:i + 1], g, epsilon=0.3, max_sparse_tiles=max_sparse_tiles)
        if max_sparse_tiles:
            np.testing.assert_array_equal(alone[0], together[i])
        else:
            np.testing.assert_allclose(alone[0], together[i], rtol=1e-12, atol=1e-15)
    ref = np.stack([dense_ring_weights(q[s], x, 0.3) for s, x in zip(source, dd)])
    np.testing.assert_allclose(together, ref, rtol=1e-12, atol=1e-15)
