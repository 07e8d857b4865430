"""The sparse belief (massol.core.sparse, massol.agent.sparse) against the dense step and its bound."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol.agent import sparse as sparse_step
from massol.agent import steps
from massol.cooperation import RawBroadcast, RingGeometry
from massol.cooperation.ranging import BoundedRanging
from massol.cooperation.rings import ring_offsets, ring_sums_at, ring_weights, ring_weights_at
from massol.core import motion, sparse
from massol.core.filter import uniform_belief
from massol.core.grid import correlated_world
from massol.sensors.base import SetObservation
from massol.sensors.sets import SetSensor


def _random_sparse(rng, shape, n):
    flat = np.zeros(int(np.prod(shape)))
    idx = rng.choice(flat.size, n, replace=False)
    flat[idx] = rng.random(n) ** 4
    return flat.reshape(shape) / flat.sum()


@pytest.mark.parametrize("kind,accuracy,n", [("nonholonomic", None, 60), ("nonholonomic", 0.8, 60),
                                             ("nonholonomic", 1.0, 60), ("free", None, 30),
                                             ("nonholonomic", 0.8, 700)])  # 700 of 1440 states: the dense route
def test_sparse_predict_equals_dense(kind, accuracy, n):
    rng = np.random.default_rng(3)
    model = motion.MotionModel(9, 20, kind)
    b = _random_sparse(rng, model.shape, min(n, int(np.prod(model.shape)) - 1))
    for reported in range(model.n_moves):
        odo = None if accuracy is None else motion.odometry_likelihood(reported, model.n_moves, accuracy)
        dense = motion.predict(b, model, odo)
        got = sparse.to_dense(sparse.predict(sparse.from_dense(b), model, odo))
        np.testing.assert_allclose(got, dense, rtol=1e-12, atol=1e-15)


def test_truncate_drops_at_most_delta_and_is_within_it():
    rng = np.random.default_rng(4)
    b = _random_sparse(rng, (6, 7, 8), 200)
    sb = sparse.from_dense(b)
    for delta in (0.0, 1e-6, 1e-3, 0.05, 0.3):
        t = sparse.truncate(sb, delta)
        # brute force: remove the smallest states one at a time while the removed total stays <= delta
        order = np.argsort(sb.mass, kind="stable")
        removed, total = [], 0.0
        for i in order:
            if total + sb.mass[i] > delta * (1 + 1e-12):
                break
            removed.append(i)
            total += sb.mass[i]
        assert len(sb.index) - len(t.index) == len(removed)
        tv = 0.5 * np.abs(sparse.to_dense(t) - b).sum()
        assert tv == pytest.approx(total, abs=1e-12) and tv <= delta + 1e-15
        assert t.bound == pytest.approx(total / (1 - total), abs=1e-12)
    with pytest.raises(ValueError, match="delta"):
        sparse.truncate(sb, 1.0)


def _sort_and_cut(mass, delta):
    """The loop reference of truncation: sort every state by mass (stable), drop while the total stays <= delta."""
    order = np.argsort(mass, kind="stable")
    dropped, total = [], 0.0
    for i in order:
        if mass[i] == 0:
            continue
        if total + mass[i] > delta:
            break
        dropped.append(i)
        total += mass[i]
    return np.array(sorted(dropped), dtype=np.int64)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3000), spread=st.floats(0.5, 40.0),
       ties=st.booleans(), delta=st.sampled_from([1e-12, 1e-9, 1e-6, 1e-3, 0.05, 0.5]))
def test_binned_truncation_drops_what_the_full_sort_drops(seed, n, spread, ties, delta):
    rng = np.random.default_rng(seed)
    mass = 2.0 ** (-spread * rng.random(n))  # masses over `spread` octaves
    if ties:
        mass = np.round(mass * 64) / 64 + (mass < 1 / 128) / 128.0  # many exact ties
    mass[rng.random(n) < 0.05] = 0.0
    if mass.sum() == 0:
        mass[0] = 1.0
    mass /= mass.sum()
    got = np.sort(sparse._smallest_within(mass, delta))
    ref = _sort_and_cut(mass, delta)
    assert float(mass[got].sum()) <= delta * (1 + 1e-12)
    # equal but for round-off in the running total: at most the one state at the budget's edge differs
    assert len(np.setxor1d(got, ref)) <= 1, (len(got), len(ref))


@given(values=st.lists(st.integers(0, 400), max_size=200), divisor=st.sampled_from([1, 3, 8]))
def test_sorted_groups_are_numpy_unique_and_bincount_on_sorted_input(values, divisor):
    from massol.core._sparse_kernels import sorted_groups

    v = np.sort(np.array(values, dtype=np.int64))
    weights = np.linspace(0.1, 1.0, len(v))
    want, want_inverse = np.unique(v // divisor, return_inverse=True)
    keys, inverse, sums = sorted_groups(v, weights, divisor)
    np.testing.assert_array_equal(keys, want)
    np.testing.assert_array_equal(inverse, want_inverse.ravel())
    np.testing.assert_array_equal(sums, np.bincount(want_inverse.ravel(), weights=weights, minlength=len(want)))


@pytest.mark.parametrize("d,eps", [(0.0, 0.0), (1.0, 0.0), (1.5, 0.1), (2.3, 0.5), (6.0, 0.1), (9.9, 1.5), (40.0, 0.1)])
def test_ring_offsets_and_weights_at_match_the_class_table(d, eps):
    g = RingGeometry(13, 17)
    lo, hi = g.ring_bounds(np.array([d]), eps)
    ref = [tuple(o) for c in range(lo[0], hi[0]) for o in g.class_offsets(c).tolist()]
    assert sorted(ref) == sorted(map(tuple, ring_offsets(d, eps, 13, 17).tolist()))
    q = np.random.default_rng(5).random((13, 17))
    q /= q.sum()
    rr, cc = np.divmod(np.arange(13 * 17), 17)
    w = ring_weights(q[None], np.array([d]), g, epsilon=eps, method="table")[0]
    np.testing.assert_allclose(ring_weights_at(q, rr, cc, d, eps), w.ravel(), rtol=1e-12, atol=1e-16)


def _numpy_ring_at(q, tile_rows, tile_cols, distance, epsilon, max_block=2**22):
    """The numpy gather ring_weights_at did before its kernel (the reference): tiles x ring offsets."""
    H, W = q.shape
    off = ring_offsets(distance, epsilon, H, W)
    out = np.zeros(len(tile_rows))
    count = np.zeros(len(tile_rows))
    if len(off) == 0 or len(tile_rows) == 0:
        return out, count
    flat = q.ravel()
    step = max(1, max_block // len(off))
    for a in range(0, len(tile_rows), step):
        r = tile_rows[a:a + step, None] + off[None, :, 0]
        c = tile_cols[a:a + step, None] + off[None, :, 1]
        inside = (r >= 0) & (r < H) & (c >= 0) & (c < W)
        out[a:a + step] = np.where(inside, flat[np.where(inside, r * W + c, 0)], 0.0).sum(axis=1)
        count[a:a + step] = inside.sum(axis=1)
    return out, count


@pytest.mark.parametrize("H,W,d,eps,n,order", [
    (13, 17, 4.2, 0.5, 100, "sorted"), (40, 9, 7.0, 0.1, 200, "sorted"), (9, 40, 12.5, 1.0, 360, "sorted"),
    (30, 30, 5.0, 0.3, 77, "shuffled"), (25, 31, 0.0, 0.0, 50, "sorted"), (25, 31, 60.0, 0.1, 50, "sorted"),
    (1, 50, 3.0, 0.2, 30, "sorted"), (50, 1, 3.0, 0.2, 30, "sorted"), (12, 12, 3.0, 0.5, 0, "sorted")])
def test_ring_sums_at_equal_the_numpy_gather_and_the_exact_counts(H, W, d, eps, n, order):
    rng = np.random.default_rng(int(H * W + n))
    q = rng.random((H, W)) ** 3
    q /= q.sum()
    flat = np.sort(rng.choice(H * W, size=min(n, H * W), replace=False))  # runs, gaps and map edges
    if order == "shuffled":
        rng.shuffle(flat)
    rr, cc = np.divmod(flat, W)
    w, count = ring_sums_at(q, rr, cc, d, eps)
    w_ref, count_ref = _numpy_ring_at(q, rr, cc, d, eps)
    np.testing.assert_allclose(w, w_ref, rtol=1e-12, atol=1e-17)
    np.testing.assert_array_equal(count, count_ref)
    if H * W <= 1600:  # the geometry's exact counts of the class interval
        g = RingGeometry(H, W)
        lo, hi = g.ring_bounds(np.array([d]), eps)
        np.testing.assert_array_equal(count, g.ring_counts(lo, hi)[0].ravel()[flat])
    np.testing.assert_array_equal(ring_weights_at(q, rr, cc, d, eps), w)


def test_ring_sums_at_do_not_depend_on_the_thread_count():
    import numba

    rng = np.random.default_rng(9)
    H, W = 300, 260
    q = rng.random((H, W))
    q /= q.sum()
    flat = np.flatnonzero(rng.random(H * W) < 0.3)
    rr, cc = np.divmod(flat, W)
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = ring_sums_at(q, rr, cc, 40.3, 0.5)
    finally:
        numba.set_num_threads(threads)
    many = ring_sums_at(q, rr, cc, 40.3, 0.5)
    np.testing.assert_array_equal(one[0], many[0])  # the same bits
    np.testing.assert_array_equal(one[1], many[1])


def test_tile_marginal_is_unique_and_bincount():
    rng = np.random.default_rng(2)
    sb = sparse.from_dense(_random_sparse(rng, (7, 9, 8), 150))
    tiles, inverse, marginal = sparse.tile_marginal(sb)
    want, want_inverse = np.unique(sb.index // 8, return_inverse=True)
    np.testing.assert_array_equal(tiles, want)
    np.testing.assert_array_equal(inverse, want_inverse.ravel())
    np.testing.assert_allclose(marginal, np.bincount(want_inverse.ravel(), weights=sb.mass), rtol=1e-15)


def test_sparse_predict_with_all_zero_odometry_falls_back_to_uniform_moves():
    rng = np.random.default_rng(6)
    model = motion.MotionModel(6, 5, "nonholonomic")
    b = _random_sparse(rng, model.shape, 40)
    odo = np.zeros(model.n_moves)
    got = sparse.to_dense(sparse.predict(sparse.from_dense(b), model, odo))
    np.testing.assert_allclose(got, motion.predict(b, model, odo), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got, motion.predict(b, model, None), rtol=1e-12, atol=1e-15)


def test_truncate_keeps_zero_free_states_and_delta_zero_drops_nothing_positive():
    mass = np.array([0.0, 0.5, 1e-12, 0.0, 0.5 - 1e-12])
    sb = sparse.SparseBelief(np.arange(5) * 3, mass, (1, 5, 3))
    t0 = sparse.truncate(sb, 0.0)
    np.testing.assert_array_equal(t0.index, [3, 6, 12])
    assert t0.bound == 0.0
    t = sparse.truncate(sb, 1e-9)
    np.testing.assert_array_equal(t.index, [3, 12])
    assert t.bound == pytest.approx(1e-12 / (1 - 1e-12), rel=1e-9)


def _flight(delta, steps_n=10, H=22, W=26, K=3, seed=8):
    """Dense batched step (massol.agent.steps) and the sparse step on the same inputs;
    yields per step the dense beliefs (K, H, W, D) and the sparse ones."""
    rng = np.random.default_rng(seed)
    world = correlated_world(H, W, 6, 2.0, rng)
    sensor_b = SetSensor(world[None, None], 6, 0.75)
    sensor_1 = SetSensor(world, 6, 0.75)
    model = motion.MotionModel(H, W, "nonholonomic")
    ranging = BoundedRanging(0.5)
    geometry = RingGeometry(H, W)
    broadcast = RawBroadcast()
    dense = uniform_belief((1, K, H, W, 8))
    sp = [sparse.from_dense(dense[0, k]) for k in range(K)]
    pos = rng.integers(3, min(H, W) - 3, size=(K, 2))
    kk, hh = np.nonzero(~np.eye(K, dtype=bool))
    for t in range(steps_n):
        reported = rng.integers(0, model.n_moves, size=(1, K))
        labels = rng.integers(0, 6, size=(1, K, 10))
        depth = 3 if t < steps_n // 2 else 1
        if depth == 1:
            labels = labels[..., :4]
        dense = steps.predict(dense, model, reported, 0.9)
        sensed = steps.sense(dense, sensor_b, SetObservation(labels, depth))
        dense = sensed.posterior
        q = broadcast.tile_distribution(broadcast.build(dense, sensed.likelihood))[0]
        d = np.hypot(*(pos[kk] - pos[hh]).T) + rng.uniform(-0.4, 0.4, len(kk))
        evidence = steps.ring_evidence(q, d, ranging, geometry, method="shift", source=hh)
        mixture, trust_dense = steps.trusted_evidence(evidence, dense[0, kk].sum(axis=-1), np.full(len(kk), 0.9))
        per_pair = np.ones((1, K, K, H, W))
        per_pair[0, kk, hh] = steps.scaled(mixture)
        dense = steps.fuse_rings(dense, per_pair.prod(axis=2)).posterior

        likes, qs = [], []
        for k in range(K):
            sp[k] = sparse_step.predict(sp[k], model, int(reported[0, k]), 0.9)
            res = sparse_step.sense(sp[k], sensor_1, SetObservation(labels[0, k], depth), delta=delta)
            sp[k] = res.belief
            qs.append(broadcast.tile_distribution(broadcast.build(None, res.likelihood)))
        trust_sparse = np.zeros(len(kk))
        for k in range(K):
            prod = np.ones(len(sp[k].index))
            for j in np.flatnonzero(kk == k):
                ev = sparse_step.ring_evidence(sp[k], qs[hh[j]], d[j], ranging, geometry)
                ev, trust_sparse[j] = sparse_step.trusted(ev, 0.9)
                assert ev.evidence.max() <= ev.upper
                prod *= ev.at_states()
            sp[k], _ = sparse_step.fuse_rings(sp[k], prod, delta=delta)
        if delta == 0:
            np.testing.assert_allclose(trust_sparse, trust_dense, rtol=1e-9)
        yield dense[0], sp


def test_sparse_step_without_truncation_is_the_dense_step():
    for dense, sp in _flight(delta=0.0):
        for k, sb in enumerate(sp):
            np.testing.assert_allclose(sparse.to_dense(sb), dense[k], rtol=1e-9, atol=1e-13)
            assert sb.bound == 0.0


def test_truncated_step_stays_within_its_bound():
    kept, bounds = [], []
    for dense, sp in _flight(delta=1e-3):
        for k, sb in enumerate(sp):
            tv = 0.5 * np.abs(sparse.to_dense(sb) - dense[k]).sum()
            assert tv <= sb.bound + 1e-12, (tv, sb.bound)
            kept.append(len(sb.index) / dense[k].size)
            bounds.append(sb.bound)
    assert max(bounds) > 0 and min(kept) < 0.5  # truncation did something


def test_sparse_step_refuses_gaussian_ranging():
    from massol.cooperation.ranging import GaussianRanging

    sb = sparse.from_dense(uniform_belief((4, 4, 8)))
    with pytest.raises(ValueError, match="bounded"):
        sparse_step.ring_evidence(sb, np.full((4, 4), 1 / 16), 1.0, GaussianRanging(0.5))


def test_sparse_ring_evidence_refuses_another_maps_geometry():
    sb = sparse.from_dense(uniform_belief((4, 5, 8)))
    with pytest.raises(ValueError, match="geometry"):
        sparse_step.ring_evidence(sb, np.full((4, 5), 1 / 20), 1.0, BoundedRanging(0.5), RingGeometry(5, 4))


def test_sparse_predict_workspace_is_zero_again_and_a_dirty_one_is_cleared():
    """The prediction's map-sized workspace is reused: after a prediction it is all zeros,
    and one left dirty (a call stopped half-way) is cleared before it is used."""
    rng = np.random.default_rng(5)
    model = motion.MotionModel(9, 20, "nonholonomic")
    b = sparse.from_dense(_random_sparse(rng, model.shape, 80))
    first = sparse.to_dense(sparse.predict(b, model))
    ws = sparse._WORKSPACE
    assert ws.clean and not ws.total.any() and not ws.reached.any()
    ws.total[:] = 1.0
    ws.reached[:] = 1
    ws.clean = False
    np.testing.assert_array_equal(sparse.to_dense(sparse.predict(b, model)), first)
