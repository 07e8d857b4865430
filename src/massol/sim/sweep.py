"""Run a sweep of scenarios and collect result rows (no printing, no files)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from massol.sim.scenario import Sweep
from massol.sim.harness import simulate_many
from massol.sim.metrics import reliability_diagram


@dataclass(frozen=True)
class SweepResult:
    """Rows (one per sweep point, each with the swept knobs' values, always
    ``agents``, every metric and its standard error) and the config."""

    config: dict[str, Any]
    swept: tuple[str, ...]
    rows: tuple[dict[str, Any], ...]
    series: tuple[dict[str, list[float]], ...]

    def to_json(self) -> dict[str, Any]:
        return {"config": self.config, "swept": list(self.swept), "results": list(self.rows),
                "series": list(self.series)}


def total_work(sweep: Sweep) -> int:
    """Run-steps in the whole sweep (for a progress bar)."""
    return sum(sc.runs * sc.steps for _, sc in sweep.points())


def run_sweep(sweep: Sweep, progress: Callable[[int], None] | None = None, workers: int | None = None,
              engine: str = "batched", dask: str | None = None) -> SweepResult:
    """Run every point of a sweep; ``workers`` processes (None = every core).

    ``engine`` is ``"batched"`` (runs and agents as leading array axes) or
    ``"online"`` (every run through :class:`massol.Agent`, one agent and one
    step at a time); both give the same results.  ``dask`` (``"local"`` or
    ``tcp://HOST:PORT``) runs the chunks as Dask tasks (same results)."""
    swept = tuple(k for k in sweep.axes if k != "agents")
    points = sweep.points()
    results = simulate_many([sc for _, sc in points], progress=progress, workers=workers, engine=engine,
                            dask=dask)
    rows, series = [], []
    for (values, sc), res in zip(points, results):
        summary = res.summary()
        row: dict[str, Any] = {k: v for k, v in values.items() if k != "agents"}
        row["agents"] = sc.agents
        row["steps"] = sc.steps
        for name in [*res.per_run, *(["calibration_error"] if "calibration_error" in summary else [])]:
            row[name] = summary[name]
            row[name + "_se"] = summary[name + "_se"]
        if "calibration_bins" in res.pooled:
            row["reliability"] = reliability_diagram(res.pooled["calibration_bins"])
        row.update(res.extras)
        row["runs"] = sc.runs
        row["conflicts"] = res.conflicts
        rows.append(row)
        series.append({**{k: v for k, v in row.items() if k in swept or k == "agents"},
                       **{k: [float(x) for x in v] for k, v in res.series.items()}})
    return SweepResult(config=sweep.config_dict(), swept=swept, rows=tuple(rows), series=tuple(series))
