"""The Monte Carlo harness (sections 3.6.2, 5.9): scenario points in, per-run metrics out.

Each scenario point's runs are cut into chunks (batched in one array, sized
to stay cache-friendly), the chunks run on an executor, and their metrics
are gathered into a :class:`SimulationResult`.  What a chunk computes is
the scenario's registered task (:mod:`massol.sim.tasks`); its shared
context (the world, the landing tables) is built once per point, here, and
passed to every chunk.  Results do not depend on the chunk size, the
worker count or the engine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from massol.sim import executors
from massol.sim.localization import ENGINES, run_batched
from massol.sim.metrics import calibration_summary
from massol.sim.scenario import ConfigError, Scenario
from massol.sim.tasks import task_of


@dataclass(frozen=True)
class SimulationResult:
    """Per-run metrics (each ``(runs,)``, averaged over agents and steps),
    per-agent metrics (``(runs, agents)``), per-step series averaged over runs
    and agents, the number of filter updates that hit the conflict policy,
    and the task's extra keys."""

    scenario: Scenario
    per_run: dict[str, np.ndarray]
    series: dict[str, np.ndarray] = field(default_factory=dict)
    per_agent: dict[str, np.ndarray] = field(default_factory=dict)
    conflicts: int = 0
    extras: dict = field(default_factory=dict)
    pooled: dict[str, np.ndarray] = field(default_factory=dict)

    def summary(self) -> dict[str, float | None]:
        """Mean over runs and its standard error for every metric (None when undefined)."""
        out: dict[str, float | None] = {}
        n = len(next(iter(self.per_run.values())))
        for name, values in self.per_run.items():
            finite = values[np.isfinite(values)]
            if len(finite) == 0:
                out[name] = None
                out[name + "_se"] = None
                continue
            out[name] = float(finite.mean())
            out[name + "_se"] = float(finite.std(ddof=1) / np.sqrt(len(finite))) if len(finite) > 1 else 0.0
        if "calibration_bins" in self.pooled:
            out["calibration_error"], out["calibration_error_se"] = calibration_summary(self.pooled["calibration_bins"])
        out["runs"] = n
        return out


def default_chunk(sc: Scenario) -> int:
    """Runs per chunk: keeps the belief batch around 2 MB."""
    states = sc.rows * sc.cols * sc.headings
    return int(max(1, min(sc.runs, 2.5e5 // (states * sc.agents))))


AGENT_STEP_COST = 100  # an agent-step's work beside its states, in states (streams, sensing, metrics)


def chunk_cost(sc: Scenario, runs: int) -> float:
    """Estimated work of a chunk of ``runs`` runs of ``sc``, in state-updates:
    run-steps x (``K (N D + AGENT_STEP_COST)`` for every agent's filter step
    plus ``K (K - 1) N`` for the rings of the messages it hears), ``N`` tiles,
    ``D`` headings, ``K`` agents.  Fitted on this machine's 4-agent and
    1-agent chunks of figure 3-3 (10x10) and chapter 5 (10x10x8): about
    11.5 ns a unit on one core, so a 625-run 4-agent figure 3-3 chunk is six
    times a 1000-run 1-agent one, as measured (an estimate without the rings
    had them nearly equal, and the executor started the cheap chunks first).
    The executors start the costliest first and Dask groups chunks by it."""
    N, D, K = sc.rows * sc.cols, sc.headings, sc.agents
    return float(runs) * sc.steps * (K * (N * D + AGENT_STEP_COST) + K * (K - 1) * N)


def simulate(sc: Scenario, chunk: int | None = None, progress: Callable[[int], None] | None = None,
             ring_method: str = "auto", workers: int = 1, engine: str = "batched") -> SimulationResult:
    """Run ``sc.runs`` Monte Carlo runs of one scenario point (see :func:`simulate_many`)."""
    return simulate_many([sc], chunk=chunk, progress=progress, ring_method=ring_method, workers=workers,
                         engine=engine)[0]


def simulate_many(scenarios: list[Scenario], chunk: int | None = None,
                  progress: Callable[[int], None] | None = None, ring_method: str = "auto",
                  workers: int | None = 1, engine: str = "batched", dask: str | None = None) -> list[SimulationResult]:
    """Run several scenario points, their run chunks spread over ``workers``
    processes (None = every core).

    ``chunk`` bounds how many runs are batched at once (default
    :func:`default_chunk`); ``engine`` is ``"batched"`` or ``"online"`` (every
    run through :class:`massol.Agent`).  ``progress(n)`` is called with the
    number of run-steps just completed.  ``dask`` (``"local"`` or
    ``tcp://HOST:PORT``) runs the chunks as Dask tasks instead
    (:mod:`massol.sim.dask_executor`); the results are the same.
    """
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {ENGINES}, got {engine!r}")
    from massol.sim.memory import check_scenario_memory

    for sc in scenarios:  # refuse, before any work, a point that would not fit in memory
        check_scenario_memory(sc, workers, chunk or default_chunk(sc))
    tasks = [task_of(sc) for sc in scenarios]
    for sc, task in zip(scenarios, tasks):
        if engine not in task.engines:
            raise ConfigError(f"task '{task.name}' runs on the engines {task.engines}, not {engine!r}")
    contexts = [task.prepare(sc) for sc, task in zip(scenarios, tasks)]
    chunks = []
    for i, sc in enumerate(scenarios):
        size = chunk or default_chunk(sc)
        for start in range(0, sc.runs, size):
            chunks.append((i, np.arange(start, min(sc.runs, start + size))))
    calls = [(tasks[i].run_chunk, (scenarios[i], ids, contexts[i], engine, ring_method)) for i, ids in chunks]
    collected: list[list] = [[] for _ in scenarios]
    costs = [chunk_cost(scenarios[i], len(ids)) for i, ids in chunks]
    for (i, ids), out in zip(chunks, executors.execute(calls, workers, dask=dask, costs=costs)):
        collected[i].append((len(ids), out))
        if progress is not None:
            progress(len(ids) * scenarios[i].steps)
    results = []
    for i, (sc, parts) in enumerate(zip(scenarios, collected)):
        per_agent = {name: np.concatenate([p.per_agent[name] for _, p in parts]) for name in parts[0][1].per_agent}
        series = {name: sum(n * p.series[name] for n, p in parts) / sc.runs for name in parts[0][1].series}
        results.append(SimulationResult(
            scenario=sc,
            per_run={name: _mean_over_agents(v) for name, v in per_agent.items()},
            series=series,
            per_agent=per_agent,
            conflicts=sum(p.conflicts for _, p in parts),
            extras=tasks[i].extras(contexts[i]),
            pooled={name: np.concatenate([p.pooled[name] for _, p in parts]) for name in (parts[0][1].pooled or {})},
        ))
    return results


def trace(sc: Scenario, run: int = 0, context=None) -> dict[str, np.ndarray]:
    """One run step by step, for pictures: ``belief`` ``(steps, agents, H, W)``
    tile marginals, ``position`` ``(steps, agents, 2)`` true (row, col) and
    ``heading`` ``(steps, agents)``.  Same streams as run ``run`` of
    :func:`simulate`; ``context`` is the task's prepared world (built here
    when None)."""
    task = task_of(sc)
    if task.name != "localization":
        raise ConfigError(f"a belief trace needs task = 'localization', not {task.name!r}")
    world = context if context is not None else task.prepare(sc)
    return run_batched(sc, np.array([run]), world, record=True).trace


def _mean_over_agents(v: np.ndarray) -> np.ndarray:
    """Mean over the agent axis ignoring NaN (undefined) entries; NaN where
    every agent is undefined."""
    n = np.isfinite(v).sum(axis=1)
    total = np.where(np.isfinite(v), v, 0.0).sum(axis=1)
    return np.where(n > 0, total / np.maximum(n, 1), np.nan)
