"""``massol fly``: a flight over real imagery with a fresh camera view every step, localized in metres.

Runs :func:`massol.flight.run.fly` and writes what was asked for: the JSON results (rows per team
size, per-step series), the GIF of the largest team in run 1, the GeoJSON of its true and estimated
tracks (WGS84) and the plot of the error in metres against time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from massol.flight.config import FlyConfig, load_fly
from massol.flight.run import FlyData, FlyResult, fly, load_fly_data
from massol.sim.scenario import ConfigError

TABLE = ("error_m_median", "error_m_late_median", "error_m_final", "fraction_within_tile", "distinct_view_fraction",
         "log_score", "confident_wrong", "calibration_error")
GIF_EVERY = 5


MAX_FLY_STEPS = 100_000  # a day of flight at 1 s steps
MAX_FLY_RUNS = 10_000


def fly_config(config: str | Path, agents: list[int] | None = None, runs: int | None = None,
               steps: int | None = None, seed: int | None = None, guidance: str | None = None) -> FlyConfig:
    """The scenario ``config`` (file or built-in name) with the command line's overrides
    (``guidance`` overrides ``[guidance] policy``)."""
    for name, v in (("--runs", runs), ("--steps", steps)):
        if v is not None and v < 1:
            raise ConfigError(f"{name} must be >= 1, got {v}")
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {seed}")
    cfg = load_fly(config, {"agents": agents, "runs": runs, "steps": steps, "seed": seed},
                   {"policy": guidance} if guidance is not None else None)
    # A descent of a few minutes is hundreds of steps; far beyond that is a typo, and its tracks alone
    # (steps x agents x runs poses) would not fit in memory.
    for name, v, most in (("steps", cfg.steps, MAX_FLY_STEPS), ("runs", cfg.runs, MAX_FLY_RUNS)):
        if v > most:
            raise ConfigError(f"{config}: {name} = {v} is more than a flight simulation takes (at most {most})")
    return cfg


def run_fly(cfg: FlyConfig, json_out: str | Path | None = None, gif: str | Path | None = None,
            geojson: str | Path | None = None, plot: str | Path | None = None, quiet: bool = True,
            data: FlyData | None = None) -> tuple[FlyResult, list[Path]]:
    """Fly ``cfg`` and write the files asked for; returns the result and the files written."""
    from massol.app.experiments import progress_bar
    from massol.report.flight import plot_error_series, write_json

    data = data or load_fly_data(cfg)
    keep = 1 if (gif or geojson) else 0
    with progress_bar(cfg.runs * cfg.steps, cfg.name, quiet) as update:
        res = fly(cfg, data, keep=keep, progress=update, keep_frames=GIF_EVERY if gif else 0)
    written = []
    if json_out:
        written.append(write_json(json_out, res.to_json()))
    if plot:
        written.append(plot_error_series(res.series, plot, cfg.dt_s, title=f"{cfg.name}: error in metres"))
    if gif:
        written.append(write_gif(res, data, gif))
    if geojson:
        written.append(write_geojson(res, data, geojson))
    return res, written


def _to_tile_units(xy: np.ndarray, bounds, rows: int, cols: int) -> np.ndarray:
    """(x, y) metres -> (column, row) in tile units with tile centres at integers."""
    left, bottom, right, top = bounds
    return np.stack([(xy[..., 0] - left) / (right - left) * cols - 0.5, (top - xy[..., 1]) / (top - bottom) * rows - 0.5],
                    axis=-1)


def write_gif(res: FlyResult, data: FlyData, path: str | Path) -> Path:
    """The animation of run 1's largest team (:func:`massol.report.flight.flight_animation`)."""
    from massol.report.flight import flight_animation

    cfg, tr = res.config, res.traces[0]
    n = max(cfg.agents)
    team = tr.teams[n]
    steps = sorted(tr.frames)
    frames = np.stack([tr.frames[t][:n] for t in steps])
    sel = np.array(steps)
    true_px = _to_tile_units(tr.true_xy[:, :n], data.flight_bounds, cfg.rows, cfg.cols)
    est_px = _to_tile_units(team.est_xy, data.flight_bounds, cfg.rows, cfg.cols)
    background = data.map_rgb if data.map_rgb is not None else np.zeros((8, 8, 3), np.uint8)
    # animation step i shows flight step sel[i]; the tracks are sampled at the same steps
    return flight_animation(frames, team.belief[sel], true_px[sel], est_px[sel], background, path, every=1,
                            title=f"{cfg.name}, {n} agent{'s' if n > 1 else ''}, run 1")


def write_geojson(res: FlyResult, data: FlyData, path: str | Path) -> Path:
    """True and estimated (MAP tile centre) tracks of run 1, every team, in WGS84."""
    from massol.report.flight import tracks_geojson, write_json

    cfg, tr = res.config, res.traces[0]
    crs = data.world_map.crs
    if not crs:
        raise ConfigError("the map has no CRS; GeoJSON needs a georeferenced map")
    tracks: dict[str, np.ndarray] = {}
    props: dict[str, dict[str, Any]] = {}
    for k in range(max(cfg.agents)):
        name = f"agent {k + 1} true"
        tracks[name] = tr.true_xy[:, k]
        props[name] = {"agent": k + 1, "kind": "true", "altitude_m": tr.altitude[:, k].round(1).tolist()}
    for n, team in tr.teams.items():
        for k in range(team.est_xy.shape[1]):
            if team.true_xy is not None and n != max(cfg.agents):  # guided: each team size flew its own flights
                name = f"agent {k + 1} true (teams of {n})"
                tracks[name] = team.true_xy[:, k]
                props[name] = {"agent": k + 1, "kind": "true", "team": n}
            name = f"agent {k + 1} estimate (teams of {n})"
            tracks[name] = team.est_xy[:, k]
            props[name] = {"agent": k + 1, "kind": "estimate", "team": n}
    payload = tracks_geojson(tracks, crs, props)
    payload["properties"] = {"scenario": cfg.name, "run": 1, "source_crs": crs}
    return write_json(path, payload)


def format_fly_table(res: FlyResult, markdown: bool = False) -> str:
    """Rows per team size, metric ± standard error over runs."""
    from massol.report.plots import format_table

    return format_table(list(res.rows), (), metrics=TABLE, markdown=markdown)

