"""How much memory a simulation point needs, estimated before it starts.

The estimate counts the arrays that grow with the scenario (float64):

* the belief batch and its working copies, ``chunk x K x N x D`` (``N = rows x cols``
  tiles, ``D`` headings, ``K`` agents, ``chunk`` runs batched at once), times
  :data:`BELIEF_COPIES`, plus one ring likelihood row per received message,
  ``chunk x K x K x N x D``; each worker process holds its own;
* a semantic world's descriptor table, ``N x V x 8 x N x Dm`` (``V`` query maps,
  ``Dm`` = 8 heading-aware, else 1), and the per-query maps built on the way
  (``N x 8 x N x Dm``); copied once more when workers share it.

It is an estimate (within a small factor), made to refuse runs that cannot fit,
not to budget the last megabyte.
"""

from __future__ import annotations

import os

from massol.checks import check_memory
from massol.sim.scenario import Scenario

BELIEF_COPIES = 8
FLOAT = 8  # bytes


def estimate_bytes(sc: Scenario, workers: int | None, chunk: int) -> int:
    """Estimated peak bytes of running the scenario point ``sc`` on ``workers``
    processes (None = every core), ``chunk`` runs batched at once."""
    n_workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    N, D, K = sc.rows * sc.cols, sc.headings, sc.agents
    chunk = max(1, min(int(chunk), sc.runs))
    n_workers = max(1, min(n_workers, -(-sc.runs // chunk)))
    per_chunk = chunk * K * N * D * FLOAT * (BELIEF_COPIES + max(K - 1, 0)) + chunk * N * FLOAT
    table = 0
    if sc.world_kind == "semantic":
        V = len(sc.semantic_queries or ()) or 1
        Dm = 8 if sc.heading_aware else 1
        table = N * V * 8 * N * Dm * FLOAT + N * 8 * N * Dm * FLOAT
        if n_workers > 1:
            table *= 2
    return int(per_chunk * n_workers + table)


def check_scenario_memory(sc: Scenario, workers: int | None, chunk: int) -> None:
    """Refuse (:class:`massol.checks.InputError`) a point whose estimate does not fit this machine."""
    check_memory(estimate_bytes(sc, workers, chunk),
                 f"scenario {sc.name!r} ({sc.rows}x{sc.cols} tiles, {sc.agents} agents, {sc.runs} runs"
                 + (", semantic descriptor table" if sc.world_kind == "semantic" else "") + ")")
