"""Sweeps on Dask: the same JSON as the default executor, on a small LocalCluster (127.0.0.1, bounded)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from massol.cli.main import main
from massol.sim import dask_executor
from massol.sim.dask_executor import group_calls
from massol.sim.harness import simulate_many
from massol.sim.scenario import Scenario

distributed = pytest.importorskip("distributed", reason="the dask extra (dask[distributed]) is not installed")

SMALL = Scenario(p=0.8, agents=2, runs=10, steps=12, seed=7)
CH5 = Scenario(p=0.6, agents=2, runs=6, steps=10, motion="nonholonomic", odometry_accuracy=0.9,
               adjacent_depth=3, broadcast="raw", world_kind="correlated", seed=3)


@pytest.fixture(scope="module")
def scheduler():
    """A two-process LocalCluster on loopback; its tcp:// address."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0", silence_logs=40)
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


@pytest.mark.parametrize("costs,workers,min_cost", [
    ([1.0] * 10, 2, 0.0), ([5.0, 1.0, 1.0, 9.0, 0.5], 1, 3.0), ([1.0] * 7, 100, 2.5), ([4.0], 3, 100.0),
    (list(np.random.default_rng(0).uniform(0, 3, 50)), 3, 1.0),
])
def test_group_calls_cover_every_call_in_order(costs, workers, min_cost):
    groups = group_calls(costs, workers, min_cost=min_cost, per_worker=2)
    assert [i for g in groups for i in g] == list(range(len(costs)))
    target = max(min_cost, sum(costs) / (workers * 2))
    # every group but the last holds at least the target; none holds a call more than it needs
    for g in groups[:-1]:
        work = [costs[i] for i in g]
        assert sum(work) >= target and sum(work[:-1]) < target
    assert len(groups) <= workers * 2 + 1


def test_dask_gives_the_default_executors_results(scheduler, monkeypatch):
    # small tasks here so that the chunks really spread over several tasks and both workers
    monkeypatch.setattr(dask_executor, "MIN_TASK_COST", 0.0)
    points = [SMALL, replace(SMALL, agents=1), CH5]
    here = simulate_many(points, chunk=3, workers=1)
    there = simulate_many(points, chunk=3, dask=scheduler)
    for a, b in zip(here, there):
        assert a.per_agent.keys() == b.per_agent.keys() and a.series.keys() == b.series.keys()
        for name in a.per_agent:
            np.testing.assert_array_equal(a.per_agent[name], b.per_agent[name])
        for name in a.series:
            np.testing.assert_array_equal(a.series[name], b.series[name])
        assert a.conflicts == b.conflicts


def _payload(path):
    out = json.loads(path.read_text())
    out.pop("elapsed_s")
    return out


@pytest.mark.parametrize("where", ["local", "scheduler"])
def test_cli_dask_json_equals_default(where, scheduler, tmp_path):
    argv = ["simulate", "--config", "fig3_3", "--runs", "6", "--steps", "8", "--agents", "1,2", "--quiet"]
    assert main(argv + ["--workers", "1", "--json", str(tmp_path / "a.json")]) == 0
    address = "local" if where == "local" else scheduler
    assert main(argv + ["--dask", address, "--json", str(tmp_path / "b.json")]) == 0
    assert _payload(tmp_path / "a.json") == _payload(tmp_path / "b.json")


def test_bad_dask_address_is_a_user_error(capsys):
    assert main(["simulate", "--config", "fig3_3", "--runs", "2", "--steps", "2", "--quiet", "--dask", "nowhere"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("massol: error: ") and "tcp://HOST:PORT" in err[0]
