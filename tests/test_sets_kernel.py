"""The set sensor's likelihood (its table combined by index, massol.sensors.adjacent.combine_indexed) against the
numpy route it replaced (gather each slot's map, then combine_log_observations)."""

import numpy as np
import pytest

from massol.sensors.adjacent import combine_log_observations
from massol.sensors.base import SetObservation
from massol.sensors.sets import SetSensor


def _numpy_log_likelihood(sensor: SetSensor, observation: SetObservation, headings: int) -> np.ndarray:
    """The numpy route of SetSensor.log_likelihood before the kernel (the reference)."""
    labels = np.asarray(observation.labels)
    seen = labels >= 0
    table = sensor.log_table
    lead = np.broadcast_shapes(table.shape[:-3], labels.shape[:-1])
    n = labels.shape[-1]
    table = np.broadcast_to(table, lead + table.shape[-3:])
    batch = tuple(np.arange(s).reshape((s,) + (1,) * (len(lead) - i)) for i, s in enumerate(lead))
    log_maps = table[batch + (np.broadcast_to(np.maximum(labels, 0), lead + (n,)),)]
    log_neutral = np.full(lead + (n,), -np.log(sensor.sets))
    return combine_log_observations(log_maps[..., None], np.broadcast_to(seen, lead + (n,)), log_neutral,
                                    observation.depth, headings)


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
    want = _numpy_log_likelihood(sensor, observation, D)
    assert got.shape == want.shape
    np.testing.assert_array_equal(got, want)  # the same additions in the same order: the same bits


def test_set_kernel_all_unseen_and_bad_input():
    world = np.zeros((4, 4), dtype=int)
    sensor = SetSensor(world, 3, 0.7)
    labels = np.full(10, -1)
    got = sensor.log_likelihood(SetObservation(labels, 3), 8)
    np.testing.assert_array_equal(got, _numpy_log_likelihood(sensor, SetObservation(labels, 3), 8))
    with pytest.raises(ValueError, match="8-heading"):
        sensor.log_likelihood(SetObservation(np.zeros(4, dtype=int), 1), 1)
    with pytest.raises(ValueError, match="slots"):
        sensor.log_likelihood(SetObservation(np.zeros(5, dtype=int), 1), 8)
