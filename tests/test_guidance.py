"""Guidance policies: the lookahead against brute force, legality, ties, scenarios and the command line."""

import json

import numpy as np
import pytest

from massol.agent import guidance as g
from massol.core import grid, motion
from massol.core.motion import MotionModel
from massol.sensors.adjacent import adjacent_offsets
from massol.sensors.sets import SetSensor
from massol.sim.scenario import ConfigError, Scenario, parse_sweep, validate_scenario


def _belief(rng, shape, sharp=4.0):
    b = rng.random(shape) ** sharp
    return b / b.sum(axis=(-3, -2, -1), keepdims=True)


def test_predict_moves_is_the_filter_predict_with_exact_odometry():
    rng = np.random.default_rng(0)
    for kind in ("free", "nonholonomic"):
        model = MotionModel(4, 5, kind)
        b = _belief(rng, (2,) + model.shape)
        pred = g.predict_moves(b, model)
        for m in range(model.n_moves):
            T = motion.dense_transition(model, motion.odometry_likelihood(np.array(m), model.n_moves, 1.0))
            ref = (T @ b.reshape(2, -1).T).T.reshape(b.shape)
            np.testing.assert_allclose(pred[:, m], ref, atol=1e-14)


def _brute_information(b, labels, sets, p, depth):
    """sum_j I(X; Z_j) by enumerating states and readings (loops)."""
    H, W, D = b.shape
    C = np.eye(sets) * p + (1 - np.eye(sets)) * (1 - p) / (sets - 1)  # [observed, true]
    offsets = adjacent_offsets(depth) if depth else np.zeros((8, 0, 2), int)
    total = 0.0
    for j in range(1 + 3 * depth):
        pz = np.zeros(sets)
        hz = 0.0
        for r in range(H):
            for c in range(W):
                for h in range(D):
                    dr, dc = (0, 0) if j == 0 else offsets[h, j - 1]
                    r2, c2 = r + dr, c + dc
                    row = C[:, labels[r2, c2]] if (0 <= r2 < H and 0 <= c2 < W) else np.full(sets, 1 / sets)
                    pz += b[r, c, h] * row
                    hz += b[r, c, h] * -(row * np.log(row)).sum()
        total += -(pz * np.log(pz)).sum() - hz
    return total


@pytest.mark.parametrize("depth", [0, 1, 2])
def test_reading_information_equals_enumeration(depth):
    rng = np.random.default_rng(depth)
    labels = grid.uniform_world(4, 5, 3, rng)
    sensor = SetSensor(labels, 3, 0.7)
    b = _belief(rng, (4, 5, 8))
    got = g.reading_information(b, sensor.reading_channel(), depth)
    assert got == pytest.approx(_brute_information(b, labels, 3, 0.7, depth), rel=1e-10)


def test_a_certain_belief_learns_nothing_and_a_uniform_one_learns_the_channel():
    labels = np.array([[0, 1], [1, 0]])
    sensor = SetSensor(labels, 2, 0.9)
    certain = np.zeros((2, 2, 1))
    certain[0, 1, 0] = 1.0
    assert g.reading_information(certain, sensor.reading_channel(), 0) == pytest.approx(0.0, abs=1e-15)
    uniform = np.full((2, 2, 1), 0.25)
    # I = H(Z) - H(Z | X) = log 2 - h(0.9) for a balanced binary map
    h = -(0.9 * np.log(0.9) + 0.1 * np.log(0.1))
    assert g.reading_information(uniform, sensor.reading_channel(), 0) == pytest.approx(np.log(2) - h)


def test_best_legal_never_flies_an_illegal_move_and_breaks_ties_by_the_draw():
    score = np.array([[0.0, 0.0, 5.0, 0.0]])
    legal = np.array([[False, True, True, True]])
    assert g.best_legal(score, legal, np.array([0.1]))[0] == 1  # best (move 0) is illegal: best legal ones tie
    assert g.best_legal(score, legal, np.array([0.9]))[0] == 3
    assert g.best_legal(score + np.array([[0, 1e-12, 0, 0]]), legal, np.array([0.1]))[0] == 1  # round-off ties
    assert g.best_legal(np.array([[3.0, 2.0, 1.0, 0.0]]), np.array([[True, True, True, False]]), np.array([0.5]))[0] == 2


def test_information_guidance_steers_toward_the_informative_side():
    """Belief split between two tiles that only an eastward look tells apart: the policy looks east."""
    labels = np.zeros((3, 3), int)
    labels[0, 2] = 1  # only the tile east of (0, 1) differs from the tile east of (2, 1)
    model = MotionModel(3, 3, "free")
    sensor = SetSensor(labels, 2, 0.9)
    b = np.zeros((3, 3, 1))
    b[0, 1, 0] = b[2, 1, 0] = 0.5
    pol = g.guidance_policy("information", model, sensor)
    scores = pol.scores(b)
    east = int(np.flatnonzero((motion.FREE_STEPS == (0, 1)).all(axis=1))[0])
    assert scores.argmin() == east
    assert scores[east] < scores.max() - 0.1


def test_cooperative_adds_ring_information_only_for_what_was_heard():
    rng = np.random.default_rng(3)
    labels = grid.uniform_world(6, 6, 3, rng)
    model = MotionModel(6, 6, "free")
    sensor = SetSensor(labels[None, None], 3, 0.8)
    pol = g.guidance_policy("cooperative", model, sensor)
    info = g.guidance_policy("information", model, sensor)
    b = _belief(rng, (1, 2) + model.shape)
    q = np.zeros((1, 2, 6, 6))
    q[0, 0, 1, 1] = q[0, 1, 4, 4] = 1.0
    nobody = g.Heard(q, np.zeros((1, 2, 2), bool))
    np.testing.assert_allclose(pol.scores(b, 0, nobody), info.scores(b))
    heard = g.Heard(q, ~np.eye(2, dtype=bool)[None])
    ring = info.scores(b) - pol.scores(b, 0, heard)
    assert (ring > 0).all()
    # a broadcaster known to one tile: the ring's information is the entropy of the binned distance
    pred = g.predict_moves(b, model)[0, 0].sum(axis=-1)  # (n, H, W)
    rr, cc = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    d = np.rint(np.hypot(rr - 4, cc - 4)).astype(int)
    ref = [-(p[p > 0] * np.log(p[p > 0])).sum() for p in (np.bincount(d.ravel(), m.ravel()) for m in pred)]
    np.testing.assert_allclose(ring[0, 0], ref, atol=1e-10)


def test_scenario_guidance_key_is_validated():
    assert parse_sweep({"guidance": {"policy": "information"}}).base.guidance == "information"
    assert Scenario().guidance == "random"
    with pytest.raises(ConfigError, match="guidance.policy"):
        parse_sweep({"guidance": {"policy": "greedy"}})
    with pytest.raises(ConfigError, match="needs task = 'localization'"):
        validate_scenario(Scenario(task="landing", world_kind="semantic", semantic_map="longmont", broadcast="raw",
                                   guidance="information"))
    with pytest.raises(ValueError, match="motion model and sensor"):
        g.guidance_policy("information")


def test_information_guidance_localizes_better_than_the_random_walk():
    """Same worlds and starts (common random numbers): the guided agents are right more often."""
    from massol.sim.harness import simulate

    base = Scenario(p=0.6, agents=1, runs=40, steps=40, motion="nonholonomic", odometry_accuracy=0.9,
                    adjacent_depth=1, adjacent_schedule="constant", world_kind="correlated", seed=11)
    walk = simulate(base).per_run["fraction_correct"]
    guided = simulate(Scenario(**{**base.__dict__, "guidance": "information"})).per_run["fraction_correct"]
    diff = guided - walk
    assert diff.mean() > 2 * diff.std(ddof=1) / np.sqrt(len(diff))


def test_simulate_guidance_from_the_command_line(tmp_path, capsys):
    from massol.cli.main import main

    out = tmp_path / "r.json"
    args = ["simulate", "--config", "ch5_synthetic", "--runs", "2", "--steps", "6", "--agents", "2", "--workers", "1",
            "--quiet"]
    assert main(args + ["--guidance", "cooperative", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["config"]["guidance.policy"] == "cooperative"
    assert main(args + ["--guidance", "sideways"]) == 2
    err = capsys.readouterr().err
    assert "massol: error:" in err and "guidance.policy" in err


def test_the_score_is_capped_at_zero_where_the_slots_credit_more_than_the_belief_holds():
    """A perfect sensor seen at depth 2: the sum over slots exceeds the belief's entropy (approximation 2),
    so uncapped the score ranks moves by how many uncertain tiles they show; capped, the moves that would
    settle the belief tie at 0 and the draw chooses among them."""
    H, W = 6, 6
    labels = np.arange(H * W).reshape(H, W)  # every tile its own set
    sensor = SetSensor(labels, H * W, 1.0 - 1e-9)
    model = MotionModel(H, W, "nonholonomic")
    b = _belief(np.random.default_rng(5), (H, W, 8), sharp=1.0)  # spread, not symmetric
    capped = g.guidance_policy("information", model, sensor)
    uncapped = g.guidance_policy("information", model, sensor, capped=False)
    assert capped.capped and not uncapped.capped
    raw, cut = uncapped.scores(b, depth=2), capped.scores(b, depth=2)
    assert raw.min() < -1.0  # the slots' sum credits more than the belief's entropy
    np.testing.assert_allclose(cut, np.maximum(raw, 0.0))
    legal = np.ones(model.n_moves, bool)
    tied = np.flatnonzero(cut <= 1e-9)
    assert len(tied) >= 2
    chosen = {int(capped.choose(legal, np.array(u), b, depth=2)) for u in np.linspace(0.01, 0.99, 25)}
    assert chosen == set(tied.tolist())
    assert len({int(uncapped.choose(legal, np.array(u), b, depth=2)) for u in np.linspace(0.01, 0.99, 25)}) == 1
    # where the slots credit less than the belief holds the cap changes nothing (a weak sensor)
    weak = SetSensor(labels % 3, 3, 0.6)
    np.testing.assert_allclose(g.guidance_policy("information", model, weak).scores(b, depth=2),
                               g.guidance_policy("information", model, weak, capped=False).scores(b, depth=2))
