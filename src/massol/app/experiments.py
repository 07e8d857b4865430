"""Scenarios in, result files and tables out: one sweep run end to end.

A task says which metrics its table shows (:data:`TASK_TABLES`), so nothing
here sniffs result keys.  Printing is left to the caller: an
:class:`Experiment` formats its own table.
"""

from __future__ import annotations

import sys
import time
import tomllib
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterator

import massol.sim.sweep as sim_sweep
from massol.files import write_json
from massol.sim.tasks import TASKS
from massol.report.plots import format_table, plot_metrics
from massol.sim.scenario import ConfigError, Sweep, load_sweep, parse_sweep

BUILTIN_CONFIGS = resources.files("massol") / "data" / "configs"
ENGINES = ("batched", "online")


@dataclass(frozen=True)
class TableSpec:
    """What the table of a task shows: its metrics, and whether ``steps``
    (flight length) is a row key of the table even when it is not swept."""

    metrics: tuple[str, ...]
    by_steps: bool = False


TASK_TABLES: dict[str, TableSpec] = {name: TableSpec(task.table_metrics, by_steps=name == "landing")
                                     for name, task in TASKS.items()}


def table_spec(task: str) -> TableSpec:
    """The table of scenario task ``task``."""
    try:
        return TASK_TABLES[task]
    except KeyError:
        raise ConfigError(f"task {task!r} has no result table; known tasks: {', '.join(TASK_TABLES)}") from None


def builtin_names() -> list[str]:
    """The built-in scenario names (file stems under massol/data/configs)."""
    return sorted(p.name[:-5] for p in BUILTIN_CONFIGS.iterdir() if p.name.endswith(".toml"))


def resolve_config(name: str | Path) -> Path:
    """A scenario file path, or a built-in scenario name (``fig3_3`` or ``fig3_3.toml``)."""
    path = Path(name)
    if path.exists():
        return path
    name = str(name)
    builtin = BUILTIN_CONFIGS / (name if name.endswith(".toml") else name + ".toml")
    if builtin.is_file():
        return Path(str(builtin))
    known = sorted(n + ".toml" for n in builtin_names())
    raise ConfigError(f"{name}: no such scenario file (built-in scenarios: {', '.join(known)})")


def load_scenario(name: str | Path, overrides: dict[str, Any] | None = None) -> Sweep:
    """Read a scenario file or built-in scenario; ``overrides`` (dotted keys) win."""
    return load_sweep(resolve_config(name), overrides)


def builtin_sweep(scenario: str, /, **top_level: Any) -> Sweep:
    """A built-in scenario with top-level keys replaced (``runs=4``, ``name=...``)."""
    raw = tomllib.loads(resolve_config(scenario).read_text())
    raw.update(top_level)
    return parse_sweep(raw)


@contextmanager
def progress_bar(total: int, title: str, quiet: bool) -> Iterator[Callable[[int], None]]:
    """A tqdm bar on stderr (off when ``quiet`` or stderr is not a terminal); yields its update.

    Without tqdm's monitor thread (it only caps the redraw interval), so that the sweep's
    workers can be forked from a process with one thread (:mod:`massol.sim.executors`)."""
    from tqdm import tqdm

    class Bar(tqdm):
        monitor_interval = 0

    with Bar(total=total, unit="run-step", unit_scale=True, disable=quiet or None, desc=title,
              file=sys.stderr, leave=False) as bar:
        yield bar.update


@dataclass(frozen=True)
class Experiment:
    """A finished sweep: the result rows, how long it took and how to tabulate it."""

    title: str
    sweep: Sweep
    result: sim_sweep.SweepResult
    elapsed_s: float
    table: TableSpec

    @property
    def payload(self) -> dict[str, Any]:
        """The JSON document ``massol simulate --json`` writes (SPEC: fixed interfaces)."""
        payload = self.result.to_json()
        payload["elapsed_s"] = self.elapsed_s
        return payload

    @property
    def rows(self) -> tuple[dict[str, Any], ...]:
        return self.result.rows

    @property
    def table_keys(self) -> tuple[str, ...]:
        """Row keys of the table besides ``agents``: the swept knobs, ``steps`` last."""
        keys = tuple(k for k in self.result.swept if k != "steps")
        if self.table.by_steps or "steps" in self.result.swept:
            keys += ("steps",)
        return keys

    def format_table(self, markdown: bool = False) -> str:
        return format_table(self.rows, self.table_keys, metrics=self.table.metrics, markdown=markdown)

    def headline(self) -> str:
        return f"{self.title} ({self.elapsed_s:.1f} s, mean ± standard error over runs)"

    def save(self, json_out: str | Path | None = None, plot_dir: str | Path | None = None) -> list[Path]:
        """Write the JSON results and one PNG per table metric; returns the files written."""
        written = []
        if json_out is not None:
            json_out = write_json(json_out, self.payload)
            written.append(json_out)
        if plot_dir is not None:
            written += plot_metrics(self.rows, self.table_keys, plot_dir, title=self.title, metrics=self.table.metrics)
        return written


def run_experiment(sweep: Sweep, title: str | None = None, workers: int | None = None, engine: str = "batched",
                   quiet: bool = True, dask: str | None = None) -> Experiment:
    """Run every point of ``sweep`` (``workers`` processes, None = every core) on
    ``engine`` (``"batched"`` or ``"online"``), with a progress bar unless ``quiet``;
    ``dask`` (``"local"`` or ``tcp://HOST:PORT``) runs its chunks as Dask tasks."""
    if engine not in ENGINES:
        raise ConfigError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers is not None and workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    title = title or sweep.base.name
    spec = table_spec(sweep.base.task)
    started = time.perf_counter()
    with progress_bar(sim_sweep.total_work(sweep), title, quiet) as update:
        extra = {"dask": dask} if dask else {}
        result = sim_sweep.run_sweep(sweep, progress=update, workers=workers, engine=engine, **extra)
    return Experiment(title, sweep, result, time.perf_counter() - started, spec)
