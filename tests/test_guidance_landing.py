"""Guidance fallback at the edge, planning channels (tempered, soft views) and the landing-aware policy."""

import numpy as np
import pytest

from massol.agent import guidance as g
from massol.core.motion import MotionModel
from massol.sensors.base import ReadingChannel
from massol.sensors.sets import SetSensor
from massol.sim.harness import simulate
from massol.sim.scenario import ConfigError, Scenario, validate_scenario


def test_a_forbidden_best_move_falls_back_to_every_legal_move_not_always_the_same():
    score = np.array([0.3, 0.2, 0.25, 0.0, 0.1, 0.1])  # the straight advance is best but the edge forbids it
    legal = np.array([True, True, True, False, False, False])
    u = np.linspace(0, 1, 300, endpoint=False)
    moves = g.choose_or_fall_back(np.broadcast_to(score, (300, 6)), np.broadcast_to(legal, (300, 6)), u)
    assert set(np.unique(moves)) == {0, 1, 2}  # uniform over the legal moves, like the random walk
    counts = np.bincount(moves, minlength=6)[:3]
    assert counts.min() > 80
    allowed = g.choose_or_fall_back(score, np.ones(6, bool), np.array(0.5))
    assert allowed == 3  # when the best move is legal it is flown


def test_tempered_channel_keeps_rows_normalised_and_loses_information():
    labels = np.random.default_rng(1).integers(0, 5, (4, 4))
    ch = SetSensor(labels, 5, 0.6).reading_channel()
    hot = g.tempered(ch, 0.3)
    np.testing.assert_allclose(hot.prob.sum(axis=-1), 1.0)
    assert (hot.entropy > ch.entropy - 1e-12).all()  # flatter rows
    assert g.tempered(ch, 1.0) is ch
    with pytest.raises(ValueError):
        g.planning_channel(SetSensor(labels, 5, 0.6), 0.0)


def test_soft_view_channel_is_the_filters_posterior_of_each_view():
    rng = np.random.default_rng(2)
    N, V, H, W, Dm = 6, 2, 2, 3, 1
    table = rng.normal(size=(N, V, 8, H, W, Dm)) * 3
    ch = g.soft_view_channel(table, 1.0)
    assert ch.prob.shape == (N, 8, N)
    np.testing.assert_allclose(ch.prob.sum(axis=-1), 1.0)
    n, c = 4, 5
    post = [np.exp(table[n, v, c].ravel()) / np.exp(table[n, v, c].ravel()).sum() for v in range(V)]
    np.testing.assert_allclose(ch.prob[n, c], np.mean(post, axis=0))
    flat = g.soft_view_channel(np.zeros_like(table), 1.0)  # a flat likelihood tells nothing
    np.testing.assert_allclose(flat.prob, 1.0 / N)
    assert g.soft_view_channel(table, 0.2).entropy.mean() > ch.entropy.mean()


def _policy(threshold=0.9, steps=30, goodness=None):
    model = MotionModel(6, 6, "nonholonomic")
    labels = np.zeros((6, 6), int)
    seek = g.InformationGain(model, SetSensor(labels, 2, 0.9).reading_channel())
    if goodness is None:
        goodness = np.zeros((6, 6))
        goodness[5, 5] = 1.0
    return g.LandingAware(seek, goodness, threshold, steps), model


def test_landing_policy_commits_to_the_best_reachable_site_once_localized():
    policy, model = _policy()
    b = np.full((1, 6, 6, 8), 1e-6)
    b[0, 1, 1, 2] = 1.0  # sure of (1, 1) facing east
    b /= b.sum()
    site, localized = policy.sites(b, step=0)
    assert localized[0] and site[0] == 5 * 6 + 5
    site, _ = policy.sites(b, step=27)  # two steps of glide left: (5, 5) is out of reach
    assert site[0] != 35 and np.hypot(*np.subtract(divmod(site[0], 6), (1, 1))) <= 2
    vague = np.full((1, 6, 6, 8), 1 / 288)
    site, localized = policy.sites(vague, step=0)
    assert not localized[0] and site[0] == -1
    u = np.array([0.3])
    legal = np.ones((1, model.n_moves), bool)
    moves, kept = policy.choose_committed(legal, u, vague, committed=np.array([35]))
    assert kept[0] == 35  # a committed site is kept even when the belief blurs


def test_landing_policy_flies_to_its_site_and_lands_on_it():
    policy, model = _policy(steps=40)
    r, c, h = 0, 0, 0
    site = np.array([-1])
    for t in range(30):  # the agent knows where it is (a point belief that follows it)
        b = np.full((1, 6, 6, 8), 1e-9)
        b[0, r, c, h] = 1.0
        b /= b.sum()
        legal = model.legal_table[r, c, h][None]
        m, site = policy.choose_committed(legal, np.array([0.5]), b, step=t, committed=site)
        from massol.core.motion import apply_moves
        r, c, h = (int(x[0]) for x in apply_moves(model, np.array([r]), np.array([c]), np.array([h]), m))
    assert site[0] == 35 and (r, c) == (5, 5)


def test_landing_scenario_reports_the_outcome_and_both_engines_agree():
    sc = validate_scenario(Scenario(p=0.8, agents=2, runs=3, steps=24, motion="nonholonomic", odometry_accuracy=0.9,
                                    adjacent_depth=2, broadcast="raw", guidance="landing",
                                    guidance_landing_threshold=0.5))
    a = simulate(sc)
    b = simulate(sc, engine="online")
    for key in ("landing_site_distance", "landing_site_goodness", "landing_goodness", "fraction_correct"):
        np.testing.assert_allclose(a.per_agent[key], b.per_agent[key], atol=1e-9, equal_nan=True)
    assert np.isfinite(a.per_agent["landing_goodness"]).all()
    assert (a.per_agent["landing_goodness"] >= 0).all() and (a.per_agent["landing_goodness"] <= 1).all()
    assert np.isfinite(a.per_agent["landing_site_distance"]).any()  # someone localized at p = 0.8


def test_guidance_keys_are_validated():
    for key, bad in (("guidance_temperature", 0.0), ("guidance_temperature", 1.5), ("guidance_view_channel", "x"),
                     ("guidance_landing_threshold", 1.0)):
        with pytest.raises(ConfigError):
            validate_scenario(Scenario(**{key: bad}))


def test_landing_guidance_from_the_command_line(tmp_path, capsys):
    import json

    from massol.cli.main import main

    out = tmp_path / "r.json"
    args = ["simulate", "--config", "ch5_synthetic", "--runs", "2", "--steps", "30", "--agents", "1", "--workers", "1",
            "--quiet", "--guidance", "landing", "--json", str(out)]
    assert main(args) == 0
    result = json.loads(out.read_text())["results"][0]
    assert 0 <= result["landing_goodness"] <= 1
    assert "landing_site_distance" in result and "landing_site_goodness" in result


def test_information_guidance_first_match_comes_sooner_than_the_walk():
    """Same worlds and starts (common random numbers), a short flight at
    constant depth 3: the guided agent's first match comes sooner than the
    walk's (the issue's target, docs/guidance.md; the old deterministic
    fallback did not: 6.70 against 6.67 steps)."""
    from dataclasses import replace

    base = validate_scenario(Scenario(p=0.6, agents=1, runs=60, steps=30, motion="nonholonomic",
                                      odometry_accuracy=0.9, adjacent_depth=3, adjacent_schedule="constant",
                                      world_kind="correlated", guidance="information", seed=0))
    new = simulate(base).per_run["steps_to_first_match"]
    walk = simulate(replace(base, guidance="random")).per_run["steps_to_first_match"]
    diff = walk - new
    assert diff.mean() > 2 * diff.std(ddof=1) / np.sqrt(len(diff))
