"""Experiments as registered tasks.

A task prepares what every chunk of runs needs (built once, in the parent
process, from the scenario) and runs a chunk of runs.  The harness looks a
scenario's ``task`` up in :data:`TASKS`; adding an experiment is adding an
entry, not a branch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from massol.core.metrics import TABLE_METRICS
from massol.sim import landing_task, localization
from massol.sim.scenario import Scenario
from massol.sim.worlds import world_model


@dataclass(frozen=True)
class Task:
    """An experiment: ``prepare(sc)`` builds the shared context,
    ``run_chunk(sc, run_ids, context, engine, ring_method)`` returns a
    :class:`~massol.sim.localization.ChunkResult`, ``extras(context)``
    adds keys to every result row, ``table_metrics`` are what its table shows."""

    name: str
    prepare: Callable[[Scenario], Any]
    run_chunk: Callable[..., localization.ChunkResult]
    extras: Callable[[Any], dict]
    table_metrics: tuple[str, ...]
    engines: tuple[str, ...]


def _run_localization(sc: Scenario, run_ids: np.ndarray, context, engine: str, ring_method: str):
    if engine == "online":
        return localization.run_online(sc, run_ids, context, ring_method)
    return localization.run_batched(sc, run_ids, context, ring_method)


def _run_landing(sc: Scenario, run_ids: np.ndarray, context, engine: str, ring_method: str):
    return landing_task.run_landing(sc, run_ids, context)


TASKS: dict[str, Task] = {
    "localization": Task("localization", world_model, _run_localization, lambda ctx: {},
                         TABLE_METRICS + ("log_score", "confident_wrong", "calibration_error"), localization.ENGINES),
    "landing": Task("landing", landing_task.landing_tables, _run_landing,
                    lambda tables: {"landing_distance_floor": tables.floor},
                    ("landing_distance", "landing_distance_floor", "landing_coverage"), ("batched",)),
}


def task_of(sc: Scenario) -> Task:
    """The registered task of a scenario."""
    return TASKS[sc.task]
