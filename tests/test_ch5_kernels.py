"""The chapter-5 step's compiled kernels (session 6, issue 14) against plain loop references.

Session 6 changed, in ``core/_kernels.py``: the prediction multiplies each
source by its reciprocal normaliser ``1 / s(x)`` (computed once per distinct
odometry row of a call, a cache that wraps after ``_NORMALISERS`` rows)
instead of dividing every state, sums two moves a pass, and the fused
prediction and product (``predict_bayes``) reads the eight-heading prediction
where it lies (the posterior is still divided by its total, so a posterior of
exactly 1/2 or 1 stays exact: reliability bins do not flip); the log shift of
contiguous elements is one flat run (``log_shift_flat``).  In
``sensors/_kernels.py`` the adjacent-tile combination works on grids padded
with the neutral factor.  ``filter.predict_update_linear`` fuses the depth-0
table likelihood with the prediction.

The references here are loops over states (the prediction move by move, the
figure 5-6 sum state by state): the reciprocal normalisers equal them to
1e-12 relative (round-off), the combination and the log shift bitwise (the
same additions, an exact maximum), the fused kernels the two-step route
bitwise.  Edge cases: one-tile and non-square maps, one and eight headings,
more distinct odometry rows than the cache holds, stuck states (exact
odometry), no odometry, conflicts and all-zero likelihoods under each
policy, NaN and ``+inf`` refused, read-only inputs.
"""

from __future__ import annotations

import numpy as np
import pytest

from massol.agent import steps
from massol.core import _kernels, motion
from massol.core import filter as belief_filter
from massol.sensors import _kernels as sensor_kernels
from massol.sensors import adjacent
from massol.sensors.base import SetObservation
from massol.sensors.sets import PRODUCT_FLOOR, SetSensor

MODELS = [("nonholonomic", 10, 10, "unicycle6"), ("nonholonomic", 3, 5, "dissertation8"),
          ("nonholonomic", 1, 1, "unicycle6"), ("nonholonomic", 1, 4, "unicycle6"), ("free", 4, 6, "unicycle6"),
          ("free", 1, 1, "unicycle6")]


def _readonly(*arrays):
    for a in arrays:
        a.flags.writeable = False
    return arrays


def _destinations(model):
    """``[(state, move, destination)]`` of every legal move, by a loop over states."""
    H, W, D = model.shape
    legal = model.legal_table
    out = []
    for r in range(H):
        for c in range(W):
            for h in range(D):
                for m in range(model.n_moves):
                    if legal[r, c, h, m]:
                        dr, dc = model.move_offset(m, h)
                        h2 = (h + model.move_turn(m)) % D if D > 1 else 0
                        out.append(((r * W + c) * D + h, m, ((r + dr) * W + (c + dc)) * D + h2))
    return out


def loop_predict(belief, model, odometry, exact=False):
    """Eq. 3.7 element by element, move by move: section 5.6's reweighting ``P(m_obs | m) / s(x)``
    over the legal moves (uniform where ``s(x) = 0``); exact: ``P(m_obs | m) / n(x)``, normalised
    over states (the uniform prior where the report rules out all)."""
    H, W, D = model.shape
    S = H * W * D
    flat = belief.reshape(-1, S)
    odo = np.ones((len(flat), model.n_moves)) if odometry is None else np.broadcast_to(
        odometry, belief.shape[:-3] + (model.n_moves,)).reshape(len(flat), -1)
    moves = _destinations(model)
    count = np.zeros(S)
    for i, m, _ in moves:
        count[i] += 1
    out = np.zeros_like(flat)
    for b in range(len(flat)):
        s = np.zeros(S)
        for i, m, _ in moves:
            s[i] += odo[b, m]
        x = np.zeros(S)
        uniform = np.zeros(S)
        for i, m, j in moves:
            uniform[j] += flat[b, i] / count[i]
            if exact:
                x[j] += flat[b, i] * odo[b, m] / count[i]
            elif s[i] > 0:
                x[j] += flat[b, i] * odo[b, m] / s[i]
            else:
                x[j] += flat[b, i] / count[i]
        if exact:
            x = x / x.sum() if x.sum() > 0 else uniform
        out[b] = x
    return out.reshape(belief.shape)


@pytest.mark.parametrize("kind,H,W,moves", MODELS)
def test_prediction_equals_the_dense_transition(kind, H, W, moves):
    rng = np.random.default_rng(60)
    model = motion.MotionModel(H, W, kind, motion.MOVE_SETS[moves])
    lead = (6, 3)  # 18 odometry rows: more distinct rows than the normaliser cache holds
    b = rng.dirichlet(np.full(int(np.prod(model.shape)), 0.4), size=lead).reshape(lead + model.shape)
    b[0, 0] = 0.0
    b[0, 0, -1, -1, -1] = 1.0  # all the mass in a corner
    for odometry in (None, rng.dirichlet(np.ones(model.n_moves), size=lead),
                     motion.odometry_likelihood(rng.integers(0, model.n_moves, lead), model.n_moves, 0.8),
                     motion.odometry_likelihood(rng.integers(0, model.n_moves, lead), model.n_moves, 1.0)):
        for exact in (False, True):
            expected = loop_predict(b, model, odometry, exact)
            fast = motion.predict(*_readonly(b.copy()), model, None if odometry is None else _readonly(odometry.copy())[0],
                                  exact=exact)
            np.testing.assert_allclose(fast, expected, rtol=1e-12, atol=1e-300)
            np.testing.assert_allclose(fast.sum(axis=(-3, -2, -1)), 1.0, rtol=1e-12)
    # one odometry row shared by the batch, and one agent without batch axes
    row = motion.odometry_likelihood(np.array(2 % model.n_moves), model.n_moves, 0.7)
    np.testing.assert_allclose(motion.predict(b, model, row), loop_predict(b, model, np.broadcast_to(row, lead + row.shape)),
                               rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(motion.predict(b[1, 2], model, row), loop_predict(b[1, 2][None], model, row[None])[0],
                               rtol=1e-12, atol=1e-300)


def test_the_normaliser_cache_wraps_and_repeats():
    """Rows seen again after the cache wrapped, in any order, give each element its own normaliser."""
    rng = np.random.default_rng(61)
    model = motion.MotionModel(4, 3, "nonholonomic")
    rows = rng.dirichlet(np.ones(model.n_moves), size=_kernels._NORMALISERS + 5)
    order = np.concatenate([np.arange(len(rows)), rng.integers(0, len(rows), 40), np.arange(len(rows))[::-1]])
    odometry = rows[order]
    b = rng.dirichlet(np.ones(4 * 3 * 8), size=len(order)).reshape((len(order),) + model.shape)
    np.testing.assert_allclose(motion.predict(b, model, odometry), loop_predict(b, model, odometry), rtol=1e-12,
                               atol=1e-300)


def _kernel_tables(model):
    legal, count, dr, dc, source = model._gather_tables
    return legal, count, dr, dc, source


@pytest.mark.parametrize("kind,H,W,moves", [m for m in MODELS if m[0] == "nonholonomic"] +
                         [("free", 4, 6, "unicycle6")])
@pytest.mark.parametrize("Dl", ["tiles", "states"])
def test_fused_prediction_and_product_is_the_two_kernels_bitwise(kind, H, W, moves, Dl):
    """predict_bayes against predict_moves then bayes_linear (the eight-heading path reads the
    sums where they lie, the others go through the prediction), every mode, a floor that
    leaves some products undivided, zero likelihoods, read-only inputs."""
    rng = np.random.default_rng(62)
    model = motion.MotionModel(H, W, kind, motion.MOVE_SETS[moves])
    D, S = model.headings, H * W * model.headings
    B = 9
    b = rng.dirichlet(np.full(S, 0.5), size=B).reshape((B, H, W, D))
    lik = rng.random((B, H * W, 1 if Dl == "tiles" else D))
    lik[0] = 0.0  # rules out everything
    lik[1, ::2] = 0.0
    tables = _kernel_tables(model)
    for mode, odometry in ((_kernels.UNIFORM, np.ones((1, model.n_moves))),
                           (_kernels.REWEIGHT, motion.odometry_likelihood(rng.integers(0, model.n_moves, B), model.n_moves,
                                                                          0.85)),
                           (_kernels.REWEIGHT, motion.odometry_likelihood(rng.integers(0, model.n_moves, B), model.n_moves,
                                                                          1.0)),
                           (_kernels.EXACT, rng.dirichlet(np.ones(model.n_moves), size=B))):
        for floor in (1e-10, 0.05):
            args = _readonly(b.copy(), odometry.copy(), *[t.copy() for t in tables])
            prior = np.empty((B, H, W, D))
            _kernels.predict_moves(*args, mode, prior)
            post2, tot2 = np.empty((B, H * W, D)), np.empty(B)
            _kernels.bayes_linear(prior.reshape(B, H * W, D), lik, floor, post2, tot2)
            post, tot = np.empty((B, H * W, D)), np.empty(B)
            _kernels.predict_bayes(*args, mode, *_readonly(lik.copy()), floor, post, tot)
            assert np.array_equal(post, post2) and np.array_equal(tot, tot2)
            # and the product against numpy: divided where the total reaches the floor
            full = prior.reshape(B, H * W, D) * lik
            total = full.sum(axis=(1, 2))
            np.testing.assert_allclose(tot, total, rtol=1e-12, atol=1e-300)
            divided = (total >= floor)[:, None, None]
            np.testing.assert_allclose(post, np.where(divided, full / np.where(divided, total[:, None, None], 1.0), full),
                                       rtol=1e-12, atol=1e-300)


def test_log_shift_flat_is_the_log_shift_bitwise():
    rng = np.random.default_rng(63)
    for shape in ((5, 10, 10, 8), (3, 1, 1, 1), (4, 3, 5, 1), (2, 1, 7, 8)):
        x = rng.normal(0, 30, shape)
        x[0].reshape(-1)[::3] = -np.inf
        x[-1] = -np.inf  # all ruled out: shift 0
        B, n = shape[0], int(np.prod(shape[1:]))
        y0, s0 = np.empty(shape), np.empty(B)
        assert _kernels.log_shift(x, y0, s0) == 0
        y1, s1 = np.empty((B, n)), np.empty(B)
        assert _kernels.log_shift_flat(*_readonly(x.reshape(B, n).copy()), y1, s1) == 0
        assert np.array_equal(y1, y0.reshape(B, n), equal_nan=True) and np.array_equal(s1, s0)
        peak = x.reshape(B, n).max(axis=1)
        assert s1[-1] == 0.0 and np.array_equal(s1, np.where(peak == -np.inf, 0.0, peak))
        for bad in (np.nan, np.inf):
            z = x.reshape(B, n).copy()
            z[B // 2, n // 2] = bad
            assert _kernels.log_shift_flat(z, np.empty((B, n)), np.empty(B)) == 1
    # the filter takes a view of a larger array where it lies (the 4-D kernel) and a contiguous one flat
    big = rng.normal(0, 3, (4, 6, 5, 8))
    view = big[:, :, :, ::2]
    lik, shift = belief_filter._shifted_likelihood(view)
    np.testing.assert_array_equal(lik, np.exp(view - view.max(axis=(1, 2, 3), keepdims=True)))
    lik2, shift2 = belief_filter._shifted_likelihood(np.ascontiguousarray(view))
    assert np.array_equal(lik, lik2) and np.array_equal(shift, shift2)


def loop_combine(maps, index, seen, log_neutral, offsets, D, product=False):
    """Figure 5-6 state by state: the own tile's map plus each seen slot's map at the tile the
    heading predicts (its neutral factor off the map), added in slot order; with ``product``
    multiplied instead, and each batch element then divided by its maximum (where positive)."""
    S, H, W, Dm = maps.shape
    B, n = index.shape
    out = np.empty((B, H, W, D))
    for b in range(B):
        for r in range(H):
            for c in range(W):
                for h in range(D):
                    k = h if Dm > 1 else 0
                    t = maps[index[b, 0], r, c, k]
                    for j in range(1, n):
                        if not seen[b, j]:
                            continue
                        rr, cc = r + offsets[h, j - 1, 0], c + offsets[h, j - 1, 1]
                        v = maps[index[b, j], rr, cc, k] if 0 <= rr < H and 0 <= cc < W else log_neutral[b, j]
                        t = t * v if product else t + v
                    out[b, r, c, h] = t
        if product and out[b].max() > 0:
            out[b] /= out[b].max()
    return out


@pytest.mark.parametrize("product", [False, True], ids=["log-sum", "product"])
@pytest.mark.parametrize("H,W", [(10, 10), (1, 1), (2, 5), (7, 3), (1, 9)])
@pytest.mark.parametrize("depth,Dm,D", [(0, 1, 1), (0, 1, 8), (0, 8, 8), (1, 1, 8), (2, 8, 8), (3, 1, 8), (3, 8, 8)])
def test_adjacent_combination_equals_the_state_loop_bitwise(H, W, depth, Dm, D, product):
    rng = np.random.default_rng(64)
    n, B = 1 + 3 * depth, 6
    maps = np.log(rng.random((11, H, W, Dm)))
    maps[3, 0, 0] = -np.inf  # a ruled-out tile
    index = rng.integers(0, 11, (B, n))
    seen = rng.random((B, n)) > 0.3
    seen[0] = False  # only the own tile (always added)
    neutral = np.log(rng.random((B, n)))
    if product:  # the same numbers on the linear scale
        maps, neutral = np.exp(maps), np.exp(neutral)
        maps[5] = 0.0  # a whole map ruled out: a batch element of zeros stays zero
        index[1] = 5
    offsets = adjacent._offset_table(depth, D)
    out = np.empty((B, H, W, D))
    sensor_kernels.combine_adjacent(*_readonly(maps.copy(), index.copy(), seen.copy(), neutral.copy()), offsets, out,
                                    product)
    assert np.array_equal(out, loop_combine(maps, index, seen, neutral, offsets, D, product))
    assert np.array_equal(adjacent.combine_indexed(maps, index, seen, neutral, depth, D, product), out)
    if product:
        assert not out[1].any() and all(out[b].max() in (0.0, 1.0) for b in range(B))


@pytest.mark.parametrize("H,W,depth,Dm,D", [(11, 700, 3, 1, 8), (9, 1500, 2, 8, 8), (13, 4100, 1, 1, 1)])
def test_adjacent_combination_in_bands_equals_the_state_loop_bitwise(H, W, depth, Dm, D):
    """A map wide enough that the kernel sums it a band of rows at a time (several bands, the
    last one short), against figure 5-6 state by state."""
    assert sensor_kernels.BAND_VALUES // (D * (W + 2 * depth)) < H  # more than one band
    rng = np.random.default_rng(67)
    n, B = 1 + 3 * depth, 2
    maps = np.log(rng.random((4, H, W, Dm)))
    index = rng.integers(0, 4, (B, n))
    seen = rng.random((B, n)) > 0.2
    neutral = np.log(rng.random((B, n)))
    offsets = adjacent._offset_table(depth, D)
    for product in (False, True):
        if product:
            maps, neutral = np.exp(maps), np.exp(neutral)
        out = np.empty((B, H, W, D))
        sensor_kernels.combine_adjacent(maps, index, seen, neutral, offsets, out, product)
        assert np.array_equal(out, loop_combine(maps, index, seen, neutral, offsets, D, product))


def test_set_sensor_likelihood_equals_the_state_loop():
    """The set sensor's adjacent likelihood (its table maps by index) against figure 5-6 state by state."""
    rng = np.random.default_rng(65)
    labels = rng.integers(0, 4, (3, 1, 5, 6))
    sensor = SetSensor(labels, 4, 0.7)
    obs = SetObservation(rng.integers(-1, 4, (3, 2, 10)), 3)
    got = sensor.log_likelihood(obs, 8)
    linear = sensor.linear_likelihood(obs, 8)
    log_c = np.log(np.where(np.eye(4, dtype=bool), 0.7, 0.1))
    maps = log_c[:, labels[:, 0]]  # (observed, run, H, W)
    offsets = adjacent.adjacent_offsets(3)
    for r_ in range(3):
        for k in range(2):
            lab = obs.labels[r_, k]
            m = np.moveaxis(maps[:, r_], 0, 0)[..., None]  # (observed, H, W, 1)
            ref = loop_combine(m, np.maximum(lab, 0)[None], (lab >= 0)[None], np.full((1, 10), -np.log(4)), offsets, 8)
            assert np.array_equal(got[r_, k], ref[0])
            lin = loop_combine(np.exp(m), np.maximum(lab, 0)[None], (lab >= 0)[None], np.full((1, 10), 0.25),
                               offsets, 8, product=True)
            assert np.array_equal(linear[r_, k], lin[0])


@pytest.mark.parametrize("p,sets", [(0.7, 4), (0.6, 5), (1.0, 5), (0.2, 5), (0.95, 12)])
@pytest.mark.parametrize("depth", [0, 1, 3])
def test_set_sensor_linear_likelihood_is_what_the_update_forms_from_the_log(p, sets, depth):
    """The linear-scale likelihood the filter takes from the set sensor (a product over the seen
    tiles, over its maximum) is exp(log L - max log L), the likelihood update() forms from the
    log-likelihood, to 1e-12 relative (exactly at depth 0), ruled-out states included; and the
    posterior the filter reaches from either is the same to 1e-12."""
    rng = np.random.default_rng(66 + depth)
    labels = rng.integers(0, sets, (4, 1, 6, 7))
    sensor = SetSensor(labels, sets, p)
    obs = SetObservation(rng.integers(-1, sets, (4, 3, 1 + 3 * depth)), depth)
    linear = sensor.linear_likelihood(obs, 8)
    ref, _ = belief_filter._shifted_likelihood(sensor.log_likelihood(obs, 8))
    if depth == 0:
        assert linear.shape == (4, 3, 6, 7, 1) and np.array_equal(linear, ref[..., :1])
    else:
        assert linear.shape == ref.shape
        np.testing.assert_allclose(linear, ref, rtol=1e-12, atol=0)
        assert np.array_equal(linear == 0, ref == 0)
    belief = rng.random((4, 3, 6, 7, 8))
    belief /= belief.sum(axis=(-3, -2, -1), keepdims=True)
    from_log = belief_filter.update(belief, sensor.log_likelihood(obs, 8)).posterior
    np.testing.assert_allclose(belief_filter.update_linear(belief, linear).posterior, from_log, rtol=1e-12, atol=1e-300)


def test_set_sensor_linear_likelihood_leaves_products_that_could_underflow_to_the_log():
    """So many small factors that their product could leave float64's normal range: None (the
    filter then takes the log-likelihood)."""
    labels = np.zeros((1, 4, 4), dtype=np.int64)
    sensor = SetSensor(labels, 5, 1e-20)  # ten factors of 1e-20: 1e-200, still normal
    obs = SetObservation(np.zeros((1, 1 + 3 * 3), dtype=np.int64), 3)
    assert 10 * np.log(sensor.smallest_factor) > np.log(PRODUCT_FLOOR)
    assert sensor.linear_likelihood(obs, 8) is not None
    deep = SetSensor(labels, 5, 1e-30)  # ten of 1e-30 could reach 1e-300
    assert 10 * np.log(deep.smallest_factor) < np.log(PRODUCT_FLOOR)
    assert deep.linear_likelihood(obs, 8) is None
    with pytest.raises(ValueError, match="8-heading"):
        sensor.linear_likelihood(obs, 1)


@pytest.mark.parametrize("kind,H,W", [("nonholonomic", 6, 7), ("nonholonomic", 1, 1), ("free", 3, 2),
                                      ("free", 10, 10), ("free", 1, 1), ("free", 1, 7)])
def test_the_linear_update_fused_with_the_prediction_is_the_two_steps(kind, H, W):
    """predict_update_linear against update_linear(predict(...)), bitwise: with and without
    odometry, exact odometry, tile and state likelihoods, an underflowing product, conflicts
    and an all-zero likelihood under each policy, NaN."""
    rng = np.random.default_rng(66)
    model = motion.MotionModel(H, W, kind)
    lead = (3, 4)
    b = rng.dirichlet(np.full(int(np.prod(model.shape)), 0.5), size=lead).reshape(lead + model.shape)
    b[0, 0] = 0.0
    b[0, 0, 0, 0, 0] = 1.0
    tiles = rng.random(lead + (H, W, 1))
    states = rng.random(lead + model.shape)
    small = tiles.copy()
    small[1, 1] *= 1e-300  # the product underflows: the log domain
    clash = np.where(rng.random(lead + (H, W, 1)) < 0.5, 0.0, 1.0)
    clash[0, 0] = 1.0
    clash[0, 0, 0, 0, 0] = 0.0  # zero where the only mass is: a conflict
    clash[2, 3] = 0.0  # rules out everything
    reports = rng.integers(0, model.n_moves, lead)
    for odometry, exact in ((None, False), (motion.odometry_likelihood(reports, model.n_moves, 0.8), False),
                            (motion.odometry_likelihood(reports, model.n_moves, 1.0), False),
                            (motion.odometry_likelihood(reports, model.n_moves, 0.8), True)):
        for case in (tiles, states, small, clash):
            for policy in ("reset", "keep"):
                fast = belief_filter.predict_update_linear(b, model, odometry, case, policy, exact)
                slow = belief_filter.update_linear(motion.predict(b, model, odometry, exact), case, policy)
                for f, s_ in zip(fast, slow):
                    assert np.array_equal(np.broadcast_to(f, np.shape(s_)), s_)
                assert np.isfinite(fast.posterior).all()
                np.testing.assert_allclose(fast.posterior.sum(axis=(-3, -2, -1)), 1.0, rtol=1e-12)
            if case is clash:
                with pytest.raises(belief_filter.BeliefConflictError):
                    belief_filter.predict_update_linear(b, model, odometry, case, "raise", exact)
    bad = tiles.copy()
    bad[1, 2, 0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        belief_filter.predict_update_linear(b, model, None, bad)


def test_the_free_walks_box_fused_with_the_update_is_the_two_kernels(monkeypatch):
    """predict_box_bayes is bitwise predict_box and then bayes_linear, and it is what
    predict_update_linear runs for the free walk without odometry (the box path is taken)."""
    rng = np.random.default_rng(68)
    model = motion.MotionModel(9, 11, "free")
    b = rng.dirichlet(np.full(99, 0.4), size=6).reshape(6, 9, 11)
    lik = rng.random((6, 99))
    count = model._gather_tables[1].reshape(9, 11)
    prior = np.empty((6, 9, 11))
    _kernels.predict_box(b, count, prior)
    post, total = np.empty((6, 99, 1)), np.empty(6)
    _kernels.bayes_linear(prior.reshape(6, 99, 1), lik.reshape(6, 99, 1), 1e-10, post, total)
    fused, fused_total = np.empty((6, 99)), np.empty(6)
    _kernels.predict_box_bayes(*_readonly(b, count, lik), 1e-10, fused, fused_total)
    assert np.array_equal(fused, post[..., 0]) and np.array_equal(fused_total, total)
    calls = []
    kernel = _kernels.predict_box_bayes
    monkeypatch.setattr(_kernels, "predict_box_bayes", lambda *a: (calls.append(1), kernel(*a))[1])
    got = belief_filter.predict_update_linear(b[..., None], model, None, lik.reshape(6, 9, 11, 1))
    assert calls and np.array_equal(got.posterior, fused.reshape(6, 9, 11, 1))


def test_predict_and_sense_at_depth_zero_is_predict_then_sense():
    """The step with the depth-0 table likelihood: bitwise predict then sense, one agent and a batch."""
    model = motion.MotionModel(5, 4, "nonholonomic")
    rng = np.random.default_rng(67)
    labels = rng.integers(0, 3, (2, 1, 5, 4))
    sensor = SetSensor(labels, 3, 0.8)
    b = rng.dirichlet(np.full(5 * 4 * 8, 0.3), size=(2, 3)).reshape((2, 3) + model.shape)
    obs = SetObservation(rng.integers(-1, 3, (2, 3, 1)), 0)
    for reports, accuracy in ((rng.integers(0, model.n_moves, (2, 3)), 0.9), (None, None)):
        fast = steps.predict_and_sense(b, model, reports, accuracy, "reweight", sensor, obs, "reset")
        slow = steps.sense(steps.predict(b, model, reports, accuracy, "reweight"), sensor, obs, "reset")
        for f, s_ in zip(fast, slow):
            assert np.array_equal(f, s_)
        assert fast.likelihood.shape == fast.posterior.shape
    one = SetSensor(labels[0, 0], 3, 0.8)
    o1 = SetObservation(obs.labels[0, 1], 0)
    fast = steps.predict_and_sense(b[0, 1], model, np.array(2), 0.9, "reweight", one, o1)
    slow = steps.sense(steps.predict(b[0, 1], model, np.array(2), 0.9, "reweight"), one, o1)
    for f, s_ in zip(fast, slow):
        assert np.array_equal(f, s_)


def test_log_shift_of_elements_lying_apart_is_the_flat_one_bitwise():
    """One step of a ``(runs, steps, H, W)`` table (each element contiguous, the elements apart) is read
    where it lies by ``log_shift_strided``: the same outputs as the flat kernel on a copy, NaN and +inf
    refused; what is not rows of one stride still goes to the 4-D kernel."""
    rng = np.random.default_rng(64)
    table = rng.normal(0, 20, (6, 9, 4, 5))
    table[2, 3] = -np.inf  # a run whose every state is ruled out at step 3: shift 0
    table[1, 3, 0, ::2] = -np.inf
    for t in (0, 3, 8):
        view = table[:, t, :, :, None]  # (6, 4, 5, 1), not C-contiguous
        assert not view.flags.c_contiguous
        rows = belief_filter._element_rows(view, 6, 20)
        assert rows is not None and np.shares_memory(rows, table)
        y, s = np.empty((6, 20)), np.empty(6)
        assert _kernels.log_shift_strided(rows, y, s) == 0
        y1, s1 = np.empty((6, 20)), np.empty(6)
        assert _kernels.log_shift_flat(*_readonly(np.ascontiguousarray(view).reshape(6, 20)), y1, s1) == 0
        assert np.array_equal(y, y1, equal_nan=True) and np.array_equal(s, s1)
        lik, shift = belief_filter._shifted_likelihood(view)
        lik2, shift2 = belief_filter._shifted_likelihood(np.ascontiguousarray(view))
        assert np.array_equal(lik, lik2) and np.array_equal(shift, shift2)
    for bad in (np.nan, np.inf):
        z = table.copy()
        z[4, 5, 1, 2] = bad
        assert _kernels.log_shift_strided(z[:, 5].reshape(6, 20), np.empty((6, 20)), np.empty(6)) == 1
        with pytest.raises(ValueError, match="NaN"):
            belief_filter._shifted_likelihood(z[:, 5, :, :, None])
    # runs in reverse order (a negative batch stride) are rows too; a strided state axis is not
    flipped = table[::-1, 4, :, :, None]
    rows = belief_filter._element_rows(flipped, 6, 20)
    assert rows is not None and np.shares_memory(rows, table) and np.array_equal(rows, flipped.reshape(6, 20))
    assert np.array_equal(belief_filter._shifted_likelihood(flipped)[0],
                          belief_filter._shifted_likelihood(np.ascontiguousarray(flipped))[0])
    assert belief_filter._element_rows(table[:, :, :, ::2], 54, 8) is None
    # rows of more than one stride (a transposed batch) are not one stride: no rows, the 4-D kernel
    assert belief_filter._element_rows(table[:, :2].transpose(1, 0, 2, 3), 12, 20) is None
    lik, _ = belief_filter._shifted_likelihood(table[:, :2].transpose(1, 0, 2, 3)[..., None])
    ref = table[:, :2].transpose(1, 0, 2, 3)[..., None]
    np.testing.assert_array_equal(lik, np.exp(ref - ref.max(axis=(2, 3, 4), keepdims=True)))
