"""Set sensor and adjacent-tile sensing against loop references."""

import numpy as np
import pytest

from massol.core.grid import HEADING_STEPS, uniform_world
from massol.sensors import adjacent
from massol.sensors import sets as sensing
from massol.sensors.base import SetObservation


def test_loglik_table_is_eq_4_2():
    world = np.array([[0, 1], [2, 1]])
    t = np.exp(sensing.set_loglik_table(world, 3, 0.7))
    assert t[1, 0, 1] == pytest.approx(0.7) and t[1, 0, 0] == pytest.approx(0.15)
    np.testing.assert_allclose(t.sum(axis=0), 1.0)  # each tile's observation distribution sums to 1


def test_observed_sets_have_fidelity_p_and_uniform_errors():
    rng = np.random.default_rng(0)
    true = rng.integers(0, 5, 200000)
    obs = sensing.observe_sets(true, 5, 0.6, rng.random(200000), rng.random(200000))
    assert np.mean(obs == true) == pytest.approx(0.6, abs=0.005)
    err = (obs[obs != true] - true[obs != true]) % 5
    np.testing.assert_allclose(np.bincount(err, minlength=5)[1:] / len(err), 0.25, atol=0.01)


def test_adjacent_offsets_match_figure_5_6():
    off = adjacent.adjacent_offsets(3)
    north = {tuple(o) for o in off[0]}
    assert north == {(-k, dc) for k in (1, 2, 3) for dc in (-1, 0, 1)}
    # depth 1 is exactly the three tiles reachable next (headings h-1, h, h+1)
    for h in range(8):
        assert {tuple(o) for o in off[h, :3]} == {tuple(HEADING_STEPS[(h + d) % 8]) for d in (-1, 0, 1)}


def test_descending_schedule_quarters():
    s = adjacent.depth_schedule(400, 3)
    assert [int((s == d).sum()) for d in (3, 2, 1, 0)] == [100, 100, 100, 100]
    assert s[0] == 3 and s[-1] == 0 and np.all(np.diff(s) <= 0)


def test_set_sensor_loglik_equals_loop_reference():
    rng = np.random.default_rng(1)
    H, W, M, p, depth = 5, 6, 3, 0.7, 2
    world = uniform_world(H, W, M, rng)
    observed = rng.integers(-1, M, size=(1, 2, 1 + 3 * depth))
    observed[..., 0] = rng.integers(0, M, size=(1, 2))
    ll = sensing.SetSensor(world[None, None], M, p).log_likelihood(SetObservation(observed, depth), 8)
    ll = ll - ll.max(axis=(-3, -2, -1), keepdims=True)
    off = adjacent.adjacent_offsets(depth)
    refs = np.zeros((2, H, W, 8))
    for k in range(2):
        for r in range(H):
            for c in range(W):
                for h in range(8):
                    ref = np.log(p if world[r, c] == observed[0, k, 0] else (1 - p) / (M - 1))
                    for j in range(3 * depth):
                        z = observed[0, k, 1 + j]
                        if z < 0:
                            continue
                        r2, c2 = r + off[h, j, 0], c + off[h, j, 1]
                        if 0 <= r2 < H and 0 <= c2 < W:
                            ref += np.log(p if world[r2, c2] == z else (1 - p) / (M - 1))
                        else:
                            ref += np.log(1 / M)
                    refs[k, r, c, h] = ref
    np.testing.assert_allclose(ll, refs[None] - refs.max(axis=(1, 2, 3), keepdims=True)[None], rtol=1e-12, atol=1e-12)
    # one agent alone (no leading axes) computes the same
    single = sensing.SetSensor(world, M, p).log_likelihood(SetObservation(observed[0, 1], depth), 8)
    np.testing.assert_allclose(single - single.max(), ll[0, 1], rtol=0, atol=1e-12)


def test_seen_tiles_mark_off_map():
    r, c, on = adjacent.seen_tiles(4, 4, np.array([0]), np.array([0]), np.array([0]), 1)
    assert on.tolist() == [[True, False, False, False]]


def test_bad_sensing_arguments():
    with pytest.raises(ValueError, match="fidelity"):
        sensing.set_loglik_table(np.zeros((2, 2), int), 2, 1.2)
    with pytest.raises(ValueError, match="depth"):
        adjacent.adjacent_offsets(4)
    with pytest.raises(ValueError, match="schedule"):
        adjacent.depth_schedule(10, 2, "random")
    with pytest.raises(ValueError, match="8-heading"):
        sensing.SetSensor(np.zeros((3, 3), int), 2, 0.8).log_likelihood(SetObservation(np.zeros(4, int), 1), 1)


@pytest.mark.parametrize("Dm", [1, 8])
def test_combine_log_observations_equals_loop_reference(Dm):
    """Per-heading geometric constraints for descriptor maps (heading-free and heading-aware)."""
    rng = np.random.default_rng(Dm)
    R, K, depth, H, W = 2, 2, 2, 5, 6
    n = 1 + 3 * depth
    maps = rng.random((R, K, n, H, W, Dm))
    seen = rng.random((R, K, n)) > 0.3
    seen[..., 0] = True
    neutral = rng.random((R, K, n))
    out = np.exp(adjacent.combine_log_observations(np.log(maps), seen, np.log(neutral), depth, 8))
    off = adjacent.adjacent_offsets(depth)
    for r in range(R):
        for k in range(K):
            for y in range(H):
                for x in range(W):
                    for h in range(8):
                        d = h if Dm > 1 else 0
                        v = maps[r, k, 0, y, x, d]
                        for j in range(1, n):
                            if not seen[r, k, j]:
                                continue
                            yy, xx = y + off[h, j - 1, 0], x + off[h, j - 1, 1]
                            v *= maps[r, k, j, yy, xx, d] if (0 <= yy < H and 0 <= xx < W) else neutral[r, k, j]
                        assert out[r, k, y, x, h] == pytest.approx(v, rel=1e-12)
