"""The online Agent and the batched step: one implementation, two engines, equal results."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from massol import Agent
from massol.agent import steps
from massol.cooperation import BoundedRanging, GaussianRanging, RawBroadcast, RingGeometry, SetBroadcast, ring_weights
from massol.core.filter import credible_tiles, map_state, uniform_belief
from massol.core.motion import MotionModel
from massol.sensors.base import SetObservation
from massol.sensors.sets import SetSensor
from massol.sim import localization
from massol.sim.scenario import Scenario, Sweep
from massol.sim.streams import AgentStreams
from massol.sim.sweep import run_sweep
from massol.sim.worlds import DescriptorWorldModel, SetWorldModel

CASES = {
    "sets-drops-silent": Scenario(p=0.8, agents=3, runs=5, steps=25, seed=5, drop_rate=0.3, silent_agents=1,
                                  silent_after=0.5, late_agents=1, join_after=0.2),
    "chapter5-raw": Scenario(p=0.6, agents=3, runs=3, steps=30, motion="nonholonomic", odometry_accuracy=0.9,
                             adjacent_depth=3, broadcast="raw", world_kind="correlated", seed=3),
    "gaussian": Scenario(p=0.8, agents=2, runs=4, steps=25, ranging_noise="gaussian", sigma=0.7, seed=2),
    "edge-free-control": Scenario(p=1.0, agents=3, runs=3, steps=20, world_kind="homogeneous", sets=1, rows=12,
                                  cols=12, inner=(4, 4), seed=9),
    "exact-ranging-p1": Scenario(p=1.0, agents=4, runs=3, steps=20, epsilon=0.0, seed=4, on_conflict="keep"),
    "big-map-shift-rings": Scenario(p=0.7, agents=2, runs=2, steps=12, rows=18, cols=18, seed=6),
    "truth-mismatch-liar": Scenario(p=1.0, agents=4, runs=3, steps=20, epsilon=0.02, truth_ranging_noise="gaussian",
                                    truth_sigma=0.06, truth_outlier_rate=0.1, misleading_agents=1, seed=8),
    "exact-odometry": Scenario(p=0.6, agents=2, runs=3, steps=20, motion="nonholonomic", odometry_accuracy=0.8,
                               odometry_model="exact", adjacent_depth=1, broadcast="raw", seed=10),

    "guidance-information": Scenario(p=0.6, agents=2, runs=3, steps=16, motion="nonholonomic", odometry_accuracy=0.9,
                                     adjacent_depth=2, broadcast="raw", world_kind="correlated", seed=7,
                                     guidance="information"),
    "guidance-cooperative": Scenario(p=0.7, agents=3, runs=2, steps=14, seed=8, drop_rate=0.2, guidance="cooperative"),
}


def _assert_json_close(a, b, path="json"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_json_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_json_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert abs(a - b) <= 1e-9, f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize("name", sorted(CASES))
def test_online_engine_writes_the_batched_engines_json(name):
    """Every run through Agent, one agent and one step at a time, equals the batched harness to 1e-9."""
    sweep = Sweep(CASES[name])
    batched = run_sweep(sweep, workers=1).to_json()
    online = run_sweep(sweep, workers=1, engine="online").to_json()
    _assert_json_close(batched, online)


def _synthetic_world(rows=5, cols=5, cats=6, tau=0.005, seed=0):
    """A semantic map and a noisy in-flight query map, with a temperature so
    small that a linear-scale likelihood would underflow."""
    from massol.sensors.descriptor_world import build_descriptor_world
    from massol.world.semantic_map import SemanticMap

    rng = np.random.default_rng(seed)
    base = rng.dirichlet(np.full(cats, 0.3), size=(rows, cols))
    q = base + 0.3 * rng.dirichlet(np.ones(cats), size=(rows, cols))
    q /= q.sum(-1, keepdims=True)
    names = tuple(f"c{i}" for i in range(cats))

    def with_headings(p):
        return SemanticMap(probs=p, categories=names, classifier="synthetic",
                           heading_probs=np.repeat(p[:, :, None], 8, axis=2))

    return build_descriptor_world(with_headings(base), [with_headings(q)], "probs", "euclidean", "exponential",
                                  heading_aware=False, tau=tau)


def test_semantic_world_with_a_tiny_temperature_runs_in_both_engines():
    """Raw messages of a sharply peaked descriptor likelihood (tau = 0.005) no
    longer underflow to NaN, and the engines agree."""
    world = _synthetic_world()
    sc = Scenario(p=1.0, agents=2, runs=3, steps=20, rows=5, cols=5, world_kind="semantic", semantic_map="x.npz",
                  semantic_queries=("q.npz",), motion="nonholonomic", adjacent_depth=2, broadcast="raw",
                  odometry_accuracy=0.9, likelihood="exponential", tau=0.005, seed=1)
    model = DescriptorWorldModel(world)
    a = localization.run_batched(sc, np.arange(3), model)
    b = localization.run_online(sc, np.arange(3), model)
    for name in a.per_agent:
        np.testing.assert_allclose(a.per_agent[name], b.per_agent[name], rtol=0, atol=1e-9, equal_nan=True)
    assert all(np.isfinite(v[~np.isnan(v)]).all() for v in a.per_agent.values())
    assert np.isfinite(a.per_agent["fraction_correct"]).all()


def test_streams_do_not_depend_on_the_block_size():
    ids = np.array([3, 7])
    streams = [AgentStreams(11, ids, 2, 4, block=b) for b in (128, 1, 7)]
    np.testing.assert_array_equal(streams[0].start, streams[1].start)
    for t in range(40):
        draws = [s.at(t) for s in streams]
        for d in draws[1:]:
            for a, b in zip(draws[0], d):
                np.testing.assert_array_equal(a, b)
    assert not np.array_equal(draws[0].ranging, draws[0].loss)
    # an agent's flight draws do not depend on how many agents fly
    more = AgentStreams(11, ids, 4, 4, block=1)
    np.testing.assert_array_equal(more.start[:, :2], streams[0].start)
    with pytest.raises(ValueError, match="step by step"):
        streams[1].at(45)


def test_memory_does_not_grow_with_the_flight():
    """Random numbers come a block at a time: the peak memory of a chunk of
    1200 steps is that of 130 steps (pre-drawn streams would cost ~15 MB more)."""
    import tracemalloc

    base = Scenario(p=0.7, agents=3, runs=20, steps=130, motion="nonholonomic", adjacent_depth=3,
                    odometry_accuracy=0.9, broadcast="raw", seed=1)

    def peak(sc):
        world = SetWorldModel(sc)
        tracemalloc.start()
        localization.run_batched(sc, np.arange(sc.runs), world)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top

    short, long = peak(base), peak(replace(base, steps=1200))
    assert long < 1.2 * short + 2**20, (short, long)


def _agent(rows=4, cols=5, p=0.9, seed=0, broadcast="sets"):
    labels = np.random.default_rng(seed).integers(0, 3, (rows, cols))
    kind = SetBroadcast(labels, 3) if broadcast == "sets" else RawBroadcast()
    return Agent(MotionModel(rows, cols, "free"), SetSensor(labels, 3, p), kind, BoundedRanging(0.2)), labels


def test_agent_step_by_step_equals_the_batched_step_functions():
    agent, labels = _agent()
    model = agent.motion
    sensor = SetSensor(labels[None, None], 3, 0.9)
    b = uniform_belief((1, 1, 4, 5, 1))
    for z in [0, 2, 2, 1]:
        agent.predict()
        agent.observe(SetObservation(np.array([z]), 0))
        b = steps.predict(b, model)
        b = steps.sense(b, sensor, SetObservation(np.array([[[z]]]), 0)).posterior
    np.testing.assert_allclose(agent.belief, b[0, 0], rtol=1e-12)


def test_agent_receive_fuses_every_ring_in_one_update():
    agent, labels = _agent()
    other, _ = _agent()
    other.observe(SetObservation(np.array([1]), 0))
    agent.observe(SetObservation(np.array([0]), 0))
    msg = other.message()
    assert msg.set_probs.shape == (3,) and msg.set_probs.sum() == pytest.approx(1.0)
    before = agent.belief.copy()
    agent.receive(msg, 2.0)
    agent.receive(msg, 1.0)
    np.testing.assert_array_equal(agent.belief, before)  # queued, not yet fused
    est = agent.estimate()  # fuses first
    # Loop reference: brute-force rings, their ratio to an empty message's, the
    # outlier floor, the trust mixture (the prior: no sender id), one update.
    from massol.cooperation import dense_ring_weights

    q = SetBroadcast(labels, 3).tile_distribution(msg)
    u = np.full((4, 5), 1 / 20)
    expected = before[..., 0].copy()
    for d in (2.0, 1.0):
        w, wu = dense_ring_weights(q, d, 0.2), dense_ring_weights(u, d, 0.2)
        ratio = np.where(wu > 0, w / np.where(wu > 0, wu, 1), 0.0)
        evidence = (1 - 1e-3) * ratio + 1e-3
        expected = expected * (agent.trust_prior * evidence + 1 - agent.trust_prior)
    expected = (expected / expected.sum())[..., None]
    np.testing.assert_allclose(agent.belief, expected, rtol=1e-12)
    # the estimate reads the belief times each range's geometry relative to its mean, floored, in
    # the trust mixture, once
    position = expected[..., 0].copy()
    for d in (2.0, 1.0):
        wu = dense_ring_weights(u, d, 0.2)
        g = (1 - 1e-3) * wu / wu.mean() + 1e-3
        position = position * (agent.trust_prior * g + 1 - agent.trust_prior)
    position = (position / position.sum())[..., None]
    np.testing.assert_allclose(agent.position_belief, position, rtol=1e-12)
    assert (est.row, est.col) == np.unravel_index(np.argmax(position[..., 0]), (4, 5))
    assert est.probability == pytest.approx(position.max())
    assert est.credible_tiles.shape == (4, 5) and est.credible_size >= 1
    with pytest.raises(ValueError, match="read-only"):
        agent.belief[0, 0, 0] = 1.0


def test_agent_refuses_bad_use():
    agent, _ = _agent(broadcast="raw")
    with pytest.raises(ValueError, match="observation first"):
        agent.message()
    with pytest.raises(ValueError, match="finite"):
        agent.receive(None, float("nan"))
    with pytest.raises(ValueError, match="belief has shape"):
        Agent(agent.motion, agent.sensor, agent.broadcast, agent.ranging, belief=uniform_belief((3, 3, 1)))
    with pytest.raises(ValueError, match="sensor's map"):
        Agent(MotionModel(6, 6), agent.sensor, agent.broadcast, agent.ranging)
    with pytest.raises(ValueError, match="on_conflict"):
        Agent(agent.motion, agent.sensor, agent.broadcast, agent.ranging, on_conflict="ignore")


def test_gaussian_ranging_model_measures_and_weighs():
    from scipy import stats

    r = GaussianRanging(0.5, outlier=0.01)
    rng = np.random.default_rng(0)
    d = r.measure(np.full(20000, 3.0), rng.random(20000))
    assert stats.kstest((d - 3.0) / 0.5, "norm").pvalue > 1e-3
    assert np.isfinite(r.measure(np.zeros(2), np.array([0.0, 1.0 - 2**-53]))).all()
    b = BoundedRanging(0.2)
    u = b.measure(np.full(20000, 3.0), rng.random(20000))
    assert u.min() >= 2.8 and u.max() <= 3.2 and stats.kstest((u - 2.8) / 0.4, "uniform").pvalue > 1e-3
    with pytest.raises(ValueError, match="epsilon"):
        BoundedRanging(float("nan"))
    with pytest.raises(ValueError, match="sigma"):
        GaussianRanging(0.0)


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=2, max_size=9), st.floats(0.05, 1.0))
def test_credible_tiles_is_the_smallest_set_holding_the_mass(weights, mass):
    """Brute force over every subset of tiles."""
    from itertools import combinations

    w = np.array(weights) + 1e-3
    b = (w / w.sum()).reshape(1, -1, 1)
    keep = credible_tiles(b, mass)[0]
    assert b[0, keep, 0].sum() >= mass - 1e-12
    n = len(w)
    smallest = min(size for size in range(1, n + 1) for s in combinations(range(n), size)
                   if b[0, list(s), 0].sum() >= mass - 1e-12)
    assert keep.sum() == smallest


def test_map_ties_within_round_off_decode_the_same():
    b = np.full((1, 4, 1), 0.25)
    b2 = b.copy()
    b2[0, 3, 0] *= 1 + 1e-14  # round-off, not evidence
    assert map_state(b) == map_state(b2) == 0
    b3 = b.copy()
    b3[0, 3, 0] *= 1 + 1e-6
    assert map_state(b3) == 3


def test_auto_ring_method_is_chosen_per_message():
    """On a map past the table's size a message's ring does not depend on
    the other messages of the batch."""
    rng = np.random.default_rng(3)
    geometry = RingGeometry(20, 20)
    q = rng.random((6, 20, 20))
    q /= q.sum(axis=(1, 2), keepdims=True)
    d = np.array([0.5, 1.0, 3.0, 9.0, 14.0, 25.0])
    together = ring_weights(q, d, geometry, epsilon=0.3)
    for i in range(6):
        alone = ring_weights(q[i:i + 1], d[i:i + 1], geometry, epsilon=0.3)
        np.testing.assert_allclose(alone[0], together[i], rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(alone[0] == 0, together[i] == 0)


def test_live_descriptor_sensor_equals_the_precomputed_table():
    """An agent given the descriptors themselves (as a camera would produce
    them) computes the likelihood the simulator reads from its table."""
    from massol.sensors.base import DescriptorObservation, ViewObservation
    from massol.sensors.descriptor_world import DescriptorSensor, LiveDescriptorSensor, build_descriptor_world
    from massol.world.semantic_map import SemanticMap

    rng = np.random.default_rng(4)
    rows, cols, cats = 4, 5, 6
    base = rng.dirichlet(np.full(cats, 0.4), size=(rows, cols))
    hp = rng.dirichlet(np.full(cats, 0.4), size=(rows, cols, 8))
    names = tuple(f"c{i}" for i in range(cats))
    observed = np.ones((rows, cols), bool)
    observed[1, 2] = observed[2, 3] = False  # mostly-nodata map tiles: neutral in both sensors
    q = SemanticMap(probs=hp[:, :, 0], categories=names, classifier="t", heading_probs=hp[::-1, ::-1])
    for aware, mask in ((False, None), (True, None), (False, observed), (True, observed)):
        m = SemanticMap(probs=base, categories=names, classifier="t", heading_probs=hp, observed=mask)
        world = build_descriptor_world(m, [q], "probs", "hellinger", "exponential", heading_aware=aware, tau=0.05)
        live = LiveDescriptorSensor.of_map(m, "probs", "hellinger", "exponential", heading_aware=aware, tau=0.05)
        tiles = np.array([[7, 8, 2, 12]])  # own tile, then three adjacent tiles
        heading = 3
        view = world.view_index(tiles, 0, heading)
        seen = np.array([[True, True, False, True]])
        table_ll = DescriptorSensor(world).log_likelihood(ViewObservation(view, seen, 1), 8)
        desc = q.heading_probs.reshape(rows * cols, 8, cats)[tiles, heading]
        live_ll = live.log_likelihood(DescriptorObservation(desc, seen, 1), 8)
        np.testing.assert_allclose(live_ll, table_ll, rtol=1e-12, atol=1e-12)


def test_simulate_engine_online_from_the_command_line(tmp_path):
    """``massol simulate --engine online`` writes the batched engine's JSON (all but the timing)."""
    import json

    from massol.cli.main import main

    out = {}
    for engine in ("batched", "online"):
        path = tmp_path / f"{engine}.json"
        assert main(["simulate", "--config", "ch5_synthetic", "--runs", "3", "--steps", "24", "--agents", "1,2",
                     "--quiet", "--workers", "1", "--engine", engine, "--json", str(path)]) == 0
        out[engine] = json.loads(path.read_text())
        out[engine].pop("elapsed_s")
    _assert_json_close(out["batched"], out["online"])


def test_an_empty_message_says_nothing_and_a_liar_loses_trust():
    """Ring evidence is relative to a message that says nothing, so a set
    message of a 1-set world leaves the belief alone (section 3.6.2's
    control); a sender whose rings keep contradicting the listener's
    belief loses its trust, an agreeing one keeps it."""
    geometry = RingGeometry(6, 6)
    ranging = BoundedRanging(0.02)
    uniform = np.full((1, 6, 6), 1 / 36)
    for d in (0.0, 1.0, 2.2360679775, 5.0):
        ev = steps.ring_evidence(uniform, np.array([d]), ranging, geometry)
        wu = ring_weights(uniform, np.array([d]), geometry, epsilon=0.02)
        np.testing.assert_allclose(ev[wu > 0], 1.0)
    # the listener is sure it is at (0, 0); one sender is truly at distance 3
    # from it, the other claims a tile that no range from (0, 0) fits
    belief = np.zeros((2, 6, 6))
    belief[:, 0, 0] = 1.0
    q = np.zeros((2, 6, 6))
    q[0, 3, 0] = 1.0  # honest: 3 tiles south
    q[1, 5, 5] = 1.0  # liar: 7.07 away, but claims range 3
    trust = np.array([0.9, 0.9])
    for _ in range(5):
        ev = steps.ring_evidence(q, np.array([3.0, 3.0]), ranging, geometry)
        _, trust = steps.trusted_evidence(ev, belief, trust)
    assert trust[0] > 0.9 and trust[1] < 0.01


def test_a_message_heard_twice_counts_once_and_a_range_alone_never_piles_up():
    """Counted once: the same sender's message delivered twice before a fuse
    (a radio duplicate) changes nothing against one delivery; and the
    range-alone geometry of an empty message (the 1-set world) enters only
    the position belief, as the latest factor of its sender, never the
    filter's belief: after three steps it is one factor, not three."""
    agent, labels = _agent()
    once, _ = _agent()
    other, _ = _agent(seed=1)
    other.observe(SetObservation(np.array([1]), 0))
    msg = other.message()
    for a, times in ((agent, 2), (once, 1)):
        for _ in range(times):
            a.receive(msg, 2.0, sender=7)
        a.fuse()
    np.testing.assert_allclose(agent.belief, once.belief, rtol=1e-12)
    np.testing.assert_allclose(agent.position_belief, once.position_belief, rtol=1e-12)
    assert agent.trust == once.trust

    ones = np.zeros((6, 6), dtype=int)
    kind = SetBroadcast(ones, 1)
    ranging = BoundedRanging(0.02)
    listener = Agent(MotionModel(6, 6, "free"), SetSensor(ones, 1, 1.0), kind, ranging, trust=1.0)
    alone = Agent(MotionModel(6, 6, "free"), SetSensor(ones, 1, 1.0), kind, ranging)
    empty = kind.build(uniform_belief((6, 6, 1)))
    for d in (1.0, 2.0, 4.0):
        listener.predict()
        alone.predict()
        listener.receive(empty, d, sender=1)
        listener.fuse()
    factor = steps.scaled(steps.range_evidence(np.array([4.0]), ranging, RingGeometry(6, 6)))[0]
    np.testing.assert_allclose(listener.belief, alone.belief, rtol=1e-12)
    position = alone.belief[..., 0] * factor
    np.testing.assert_allclose(listener.position_belief[..., 0], position / position.sum(), rtol=1e-12)
    listener.predict()  # moved: the old range no longer constrains the position
    np.testing.assert_allclose(listener.position_belief, listener.belief, rtol=1e-12)


def test_with_every_message_lost_each_agent_flies_alone():
    """Cooperation never leaves an agent worse off than alone at 100 % loss:
    agent 0 of three scores exactly what it scores flying alone (common
    random numbers: its flight does not depend on the others), so no stale
    ring or range factor reaches its belief."""
    sc = Scenario(p=0.7, agents=3, runs=6, steps=25, seed=3, drop_rate=1.0, epsilon=0.02)
    lost = localization.run_batched(sc, np.arange(6), SetWorldModel(sc))
    alone = localization.run_batched(replace(sc, agents=1), np.arange(6), SetWorldModel(replace(sc, agents=1)))
    for key in ("fraction_correct", "distance_error", "log_score", "entropy_remaining"):
        np.testing.assert_allclose(lost.per_agent[key][:, 0], alone.per_agent[key][:, 0], rtol=1e-12)


def test_a_repeated_image_is_not_new_evidence():
    """discount_repeats against a loop: 'once' counts an image the first
    time only, 'harmonic' the n-th time 1/n; off-map entries count nothing."""
    from massol.sensors.base import ViewObservation

    rng = np.random.default_rng(5)
    views = 6
    obs = [ViewObservation(rng.integers(0, views, (2, 3, 4)), rng.random((2, 3, 4)) > 0.3, 1) for _ in range(5)]
    for rule in ("once", "harmonic", "full"):
        counts = np.zeros((2, 3, views), dtype=np.int64)
        ref_counts = np.zeros((2, 3, views), dtype=np.int64)
        for o in obs:
            weighted, counts = steps.discount_repeats(o, counts, rule)
            for r in range(2):
                for k in range(3):
                    for j in range(4):
                        n = ref_counts[r, k, o.view[r, k, j]]
                        want = {"once": float(n == 0), "harmonic": 1 / (n + 1), "full": 1.0}[rule]
                        assert weighted.weight[r, k, j] == pytest.approx(want)
                    for j in range(4):
                        ref_counts[r, k, o.view[r, k, j]] += o.seen[r, k, j]
            np.testing.assert_array_equal(counts, ref_counts)
    with pytest.raises(ValueError, match="repeat rule"):
        steps.discount_repeats(obs[0], counts, "twice")
