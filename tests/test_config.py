"""Scenario files: every shipped config parses; bad input is refused before any work."""

from pathlib import Path

import pytest

from massol.sim.scenario import ConfigError, load_sweep, parse_sweep

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BASE = {"p": 0.8, "agents": 2, "runs": 3, "steps": 5, "world": {"rows": 6, "cols": 6, "sets": 3}}


@pytest.mark.parametrize("name", ["fig3_3", "fig3_6", "fig3_7", "control_1set", "ch5_synthetic"])
def test_shipped_configs_parse(name):
    sweep = load_sweep(CONFIGS / f"{name}.toml")
    assert sweep.base.name == name
    assert sweep.points()


def test_fig3_3_sweeps_p_and_agents():
    sweep = load_sweep(CONFIGS / "fig3_3.toml")
    assert sweep.axes["p"] == (0.6, 0.8, 1.0) and sweep.axes["agents"] == (1, 2, 3, 4)
    assert len(sweep.points()) == 12
    assert sweep.base.runs == 1000 and sweep.base.steps == 100 and sweep.base.rows == 10 and sweep.base.sets == 5


def test_any_scalar_knob_can_be_swept_and_rows_carry_it():
    sweep = parse_sweep({**BASE, "cooperation": {"drop_rate": [0.0, 0.5]}})
    values = [v for v, _ in sweep.points()]
    assert values == [{"cooperation.drop_rate": 0.0}, {"cooperation.drop_rate": 0.5}]


def _bad(raw, *fragments):
    with pytest.raises(ConfigError) as e:
        parse_sweep(raw)
    for f in fragments:
        assert f in str(e.value), str(e.value)


def test_unknown_keys_name_the_key_and_the_allowed_ones():
    _bad({**BASE, "fidelity": 0.9}, "'fidelity'", "allowed keys", "p, agents")
    _bad({**BASE, "world": {"rows": 5, "colour": "red"}}, "'world.colour'", "world.rows")
    _bad({**BASE, "weather": {"wind": 3}}, "[weather]", "allowed sections")


@pytest.mark.parametrize("raw,fragments", [
    ({**BASE, "p": 0.0}, ["'p'", "(0, 1]"]),
    ({**BASE, "p": 1.5}, ["'p'", "(0, 1]"]),
    ({**BASE, "p": [0.6, 1.2]}, ["'p'", "1.2"]),
    ({**BASE, "p": "high"}, ["'p'", "'high'"]),
    ({**BASE, "agents": 0}, ["'agents'", ">= 1"]),
    ({**BASE, "agents": [1, 0]}, ["'agents'"]),
    ({**BASE, "runs": 0}, ["'runs'"]),
    ({**BASE, "cooperation": {"epsilon": -0.1}}, ["'cooperation.epsilon'", ">= 0"]),
    ({**BASE, "world": {"rows": 10, "cols": 10, "inner": [12, 4]}}, ["'world.inner'", "does not fit"]),
    ({**BASE, "world": {"rows": 4, "cols": 4, "sets": 17}}, ["'world.sets'"]),
    ({**BASE, "world": {"kind": "lunar"}}, ["'world.kind'", "uniform"]),
    ({**BASE, "motion": {"model": "free", "odometry_accuracy": 0.9}}, ["'motion.odometry_accuracy'", "nonholonomic"]),
    ({**BASE, "motion": {"model": "nonholonomic", "moves": "zigzag"}}, ["'motion.moves'", "unicycle6"]),
    ({**BASE, "sensing": {"adjacent_depth": 4}}, ["'sensing.adjacent_depth'", "0..3"]),
    ({**BASE, "sensing": {"adjacent_depth": 2}}, ["'sensing.adjacent_depth'", "nonholonomic"]),
    ({**BASE, "cooperation": {"broadcast": "everything"}}, ["'cooperation.broadcast'", "sets", "raw"]),
    ({**BASE, "cooperation": {"drop_rate": 1.5}}, ["'cooperation.drop_rate'"]),
    ({**BASE, "cooperation": {"silent_agents": 3}}, ["'cooperation.silent_agents'", "0..agents"]),
    ({**BASE, "cooperation": {"sigma": 0}}, ["'cooperation.sigma'"]),
    ({**BASE, "filter": {"on_conflict": "pray"}}, ["'filter.on_conflict'", "reset"]),
    ({**BASE, "p": []}, ["'p'", "empty"]),
    ({**BASE, "guidance": {"policy": "greedy"}}, ["'guidance.policy'", "information"]),  # simulate and swarm
    ({**BASE, "guidance": {"policy": ["random", "Information"]}}, ["'guidance.policy'"]),
    ({**BASE, "guidance": {"temperature": 0.0}}, ["'guidance.temperature'"]),
    ({**BASE, "guidance": {"view_channel": "fuzzy"}}, ["'guidance.view_channel'"]),
])
def test_bad_values_are_refused(raw, fragments):
    _bad(raw, *fragments)


def test_bad_files(tmp_path):
    with pytest.raises(ConfigError, match="no such scenario file"):
        load_sweep(tmp_path / "missing.toml")
    (tmp_path / "broken.toml").write_text("p = [0.6,\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_sweep(tmp_path / "broken.toml")
