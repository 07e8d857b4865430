"""The set sensor's likelihood, set messages and the depth-0 set sensor on the linear scale against the
numpy code they replaced.

The set sensor combines its table maps by index (``adjacent.combine_indexed``)
instead of gathering each slot's map and combining the copies: bitwise equal
to main's route before session 5 (``ref_set_log_likelihood`` of
``tests/test_speed_equivalence.py``, the frozen reference).

Session 5, round 2 (issue 14): the set messages' one-hot matrix products
became two compiled passes (cooperation/_kernels.py: ``set_probabilities``,
``spread_sets``), and the set sensor at depth 0 hands its likelihood on the
linear scale (``SetSensor.tile_likelihood``) to ``update_linear`` instead of
a log-likelihood to ``update``.  The replaced code lives on here as the
reference.  The tile distribution and the sensing update must be bitwise
equal to it; the set probabilities (a running sum per set instead of a BLAS
product) equal to 1e-14 relative.  Edge cases: empty sets, labels outside
the sets, non-square and one-tile maps, maps past numpy's 128-value sum
block, eight headings, one agent without batch axes, a fully informative
sensor (p = 1) whose observed set is missing from the map (a conflict).
"""

from __future__ import annotations

import numpy as np
import pytest

from massol.agent import steps
from massol.cooperation import _kernels
from massol.cooperation.messages import SetBroadcast, set_message, spread_set_message
from massol.core.filter import update
from massol.sensors.base import SetObservation
from massol.sensors.sets import SetSensor
from test_speed_equivalence import ref_set_log_likelihood


# ---- frozen reference: main at 4077f89 ----------------------------------------------------------------

def ref_set_onehot(world, sets):
    H, W = world.shape[-2:]
    return (world[..., None] == np.arange(sets)).astype(float).reshape(world.shape[:-2] + (H * W, sets))


def ref_matmul_batched(a, b):
    lead_a, lead_b = a.shape[:-1], b.shape[:-2]
    if len(lead_a) == len(lead_b) and lead_b and lead_b[-1] == 1:
        return a @ b[..., 0, :, :]
    return (a[..., None, :] @ b)[..., 0, :]


def ref_set_message(belief, world, sets):
    tile = belief.sum(axis=-1)
    return ref_matmul_batched(tile.reshape(tile.shape[:-2] + (-1,)), ref_set_onehot(world, sets))


def ref_spread_set_message(set_probs, world, sets):
    H, W = world.shape[-2:]
    onehot_t = np.ascontiguousarray(np.swapaxes(ref_set_onehot(world, sets), -1, -2))
    sizes = onehot_t.sum(axis=-1)
    per_tile = np.divide(set_probs, sizes, out=np.zeros(np.broadcast_shapes(set_probs.shape, sizes.shape)),
                         where=sizes > 0)
    q = ref_matmul_batched(per_tile, onehot_t)
    total = q.sum(axis=-1, keepdims=True)
    q /= np.where(total > 0, total, 1.0)
    return q.reshape(q.shape[:-1] + (H, W))


def ref_sense(belief, sensor, observation, on_conflict="reset"):
    res = update(belief, sensor.log_likelihood(observation, belief.shape[-1]), on_conflict)
    return res.posterior, res.likelihood, res.conflict


# ---- cases ----------------------------------------------------------------------------------------------

def _worlds(rng, runs, rows, cols, sets, empty=True):
    world = rng.integers(0, sets, size=(runs, rows, cols))
    if empty and sets > 2:
        world[world == sets - 1] = 0  # the last set empty on every map
        world[0] = rng.integers(0, 2, size=(rows, cols))  # one map of two sets only
    return world


@pytest.mark.parametrize("rows, cols", [(10, 10), (3, 7), (1, 1), (30, 30), (13, 40)])
def test_spread_is_bitwise_the_onehot_product(rows, cols):
    rng = np.random.default_rng(rows * 100 + cols)
    R, K, M = 5, 3, 5
    world = _worlds(rng, R, rows, cols, M)
    probs = rng.dirichlet(np.ones(M), size=(R, K))
    probs[1, 0] = 0.0  # an all-zero message
    probs[2, 1] = np.eye(M)[M - 1]  # all its mass on the empty set: nothing left
    got = spread_set_message(probs, world[:, None], M)
    np.testing.assert_array_equal(got, ref_spread_set_message(probs, world[:, None], M))
    kind = SetBroadcast(world[:, None], M)
    np.testing.assert_array_equal(kind.tile_distribution(kind.build(np.ones((R, K, rows, cols, 1)))),
                                  ref_spread_set_message(ref_set_message(np.ones((R, K, rows, cols, 1)),
                                                                         world[:, None], M), world[:, None], M))
    # one map for every message, no batch axes on it
    np.testing.assert_array_equal(spread_set_message(probs, world[0], M), ref_spread_set_message(probs, world[0], M))
    # a single message, no batch axes at all
    np.testing.assert_array_equal(spread_set_message(probs[0, 0], world[0], M),
                                  ref_spread_set_message(probs[0, 0], world[0], M))


def test_labels_outside_the_sets_hold_nothing():
    rng = np.random.default_rng(3)
    world = rng.integers(-1, 5, size=(4, 6))  # -1 and 4 lie outside 4 sets
    probs = rng.dirichlet(np.ones(4), size=3)
    got = spread_set_message(probs, world, 4)
    np.testing.assert_array_equal(got, ref_spread_set_message(probs, world, 4))
    assert (got[:, (world < 0) | (world > 3)] == 0).all()
    belief = rng.dirichlet(np.ones(24), size=3).reshape(3, 4, 6, 1)
    np.testing.assert_allclose(set_message(belief, world, 4), ref_set_message(belief, world, 4), rtol=1e-14, atol=0)


@pytest.mark.parametrize("headings", [1, 8])
@pytest.mark.parametrize("rows, cols", [(10, 10), (2, 9), (1, 1), (30, 30)])
def test_set_probabilities_match_the_onehot_product(rows, cols, headings):
    rng = np.random.default_rng(rows + cols + headings)
    R, K, M = 4, 3, 5
    world = _worlds(rng, R, rows, cols, M)
    belief = rng.dirichlet(np.ones(rows * cols * headings), size=(R, K)).reshape(R, K, rows, cols, headings)
    belief[0, 0] = 0.0
    belief[0, 0, 0, 0, 0] = 1.0  # a point belief
    got = set_message(belief, world[:, None], M)
    ref = ref_set_message(belief, world[:, None], M)
    np.testing.assert_allclose(got, ref, rtol=1e-14, atol=1e-17)
    assert (got[..., M - 1] == 0).all()  # the empty set
    np.testing.assert_allclose(got.sum(axis=-1), 1.0, rtol=1e-13)
    # one agent, no batch axes
    np.testing.assert_allclose(set_message(belief[1, 2], world[1], M), ref_set_message(belief[1, 2], world[1], M),
                               rtol=1e-14, atol=1e-17)


def test_pairwise_sum_is_numpys():
    rng = np.random.default_rng(0)
    for n in list(range(0, 270)) + [900, 1024, 4001, 250_000]:
        x = rng.random((3, n)) * rng.choice([1e-3, 1.0, 1e5], size=(3, 1))
        np.testing.assert_array_equal([_kernels._pairwise_sum(r, 0, n) for r in x], x.sum(axis=-1))
    x = rng.random(1000)
    assert _kernels._pairwise_sum(x, 137, 500) == x[137:637].sum()


@pytest.mark.parametrize("p", [0.6, 0.8, 1.0])
@pytest.mark.parametrize("headings", [1, 8])
def test_depth0_linear_sensing_is_bitwise_the_log_domain_update(p, headings):
    rng = np.random.default_rng(int(p * 10) + headings)
    R, K, H, W, M = 6, 3, 7, 5, 4
    world = _worlds(rng, R, H, W, M)  # set 3 is missing from every map: observing it is a conflict at p = 1
    sensor = SetSensor(world[:, None], M, p)
    belief = rng.dirichlet(np.ones(H * W * headings), size=(R, K)).reshape(R, K, H, W, headings)
    belief[1, 1] = 0.0
    belief[1, 1, 2, 3] = 1.0 / headings  # a point belief: a conflict when its tile's set is not seen
    labels = rng.integers(0, M, size=(R, K, 1))
    labels[0, 0, 0] = M - 1
    labels[2, 2, 0] = -1  # off the map: read as set 0, as the log-likelihood does
    observation = SetObservation(labels, 0)
    for policy in ("reset", "keep"):
        got = steps.sense(belief, sensor, observation, policy)
        post, lik, conflict = ref_sense(belief, sensor, observation, policy)
        np.testing.assert_array_equal(got.posterior, post)
        np.testing.assert_array_equal(got.likelihood, lik)
        np.testing.assert_array_equal(got.conflict, conflict)
        assert got.likelihood.shape == lik.shape == (R, K, H, W, headings)
        if p == 1.0:
            assert got.conflict.any()
    # one agent, no batch axes
    one = SetSensor(world[2], M, p)
    obs = SetObservation(np.array([1]), 0)
    got = steps.sense(belief[2, 0], one, obs)
    post, lik, _ = ref_sense(belief[2, 0], one, obs)
    np.testing.assert_array_equal(got.posterior, post)
    np.testing.assert_array_equal(got.likelihood, lik)


def test_adjacent_sensing_keeps_the_log_domain():
    sensor = SetSensor(np.zeros((4, 4), dtype=np.int64), 3, 0.8)
    assert sensor.tile_likelihood(SetObservation(np.zeros(4, dtype=np.int64), 1)) is None
    with pytest.raises(ValueError, match="1 slot"):
        sensor.tile_likelihood(SetObservation(np.zeros(2, dtype=np.int64), 0))


# ---- the set sensor's likelihood at any depth -----------------------------------------------------------

@pytest.mark.parametrize("world_lead,obs_lead,H,W,depth,D,p", [
    ((), (), 7, 11, 3, 8, 0.7),  # one agent on one map (the sparse step, the online Agent)
    ((), (), 1, 1, 3, 8, 0.7),  # a one-tile map: every adjacent tile off the map
    ((3, 1), (3, 4), 5, 6, 2, 8, 0.8),  # the simulator: one world per run, K agents
    ((1, 1), (4, 2), 9, 4, 1, 8, 0.6),  # one world shared by every run
    ((2, 1), (2, 3), 6, 5, 0, 1, 0.9),  # heading-free, own tile only (fig3_3)
    ((), (), 6, 5, 0, 8, 0.9),
    ((), (5,), 8, 8, 3, 8, 1.0),  # p = 1: -inf rules tiles out
])
def test_set_kernel_equals_the_numpy_route(world_lead, obs_lead, H, W, depth, D, p):
    rng = np.random.default_rng(11)
    sets = 5
    world = rng.integers(0, sets, size=world_lead + (H, W))
    sensor = SetSensor(world, sets, p)
    labels = rng.integers(0, sets, size=obs_lead + (1 + 3 * depth,))
    labels[rng.random(labels.shape) < 0.3] = -1  # off-map slots, the own tile's included
    observation = SetObservation(labels, depth)
    got = sensor.log_likelihood(observation, D)
    want = ref_set_log_likelihood(sensor, observation, D)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)  # the same additions in the same order: the same bits


def test_set_kernel_all_unseen_and_bad_input():
    world = np.zeros((4, 4), dtype=int)
    sensor = SetSensor(world, 3, 0.7)
    labels = np.full(10, -1)
    got = sensor.log_likelihood(SetObservation(labels, 3), 8)
    np.testing.assert_array_equal(got, ref_set_log_likelihood(sensor, SetObservation(labels, 3), 8))
    with pytest.raises(ValueError, match="8-heading"):
        sensor.log_likelihood(SetObservation(np.zeros(4, dtype=int), 1), 1)
    with pytest.raises(ValueError, match="slots"):
        sensor.log_likelihood(SetObservation(np.zeros(5, dtype=int), 1), 8)
