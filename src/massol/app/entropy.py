"""``massol entropy``: the chapter-4 analysis of one set environment file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from massol.analysis.entropy import p_curves, read_environment, summarize_curves
from massol.errors import MassolError
from massol.files import write_json
from massol.sim.scenario import ConfigError


# Bounds of the p grid: the curves are computed one p at a time (about 3 ms per p on a 10x10 environment,
# 14 ms on 50x50, measured on a shared 2-core machine), so 10,000 points on 10x10 take about half a minute.
MAX_POINTS = 10_000
MAX_TILE_POINTS = 10**6


@dataclass(frozen=True)
class EntropyResult:
    """The p-curves of agent k alone and after agent h's message, their summary,
    and the JSON document (positions in it are 1-based, like the command line)."""

    path: Path
    labels: np.ndarray
    agent_k: tuple[int, int]
    agent_h: tuple[int, int]
    curves: dict[str, Any]
    summary: dict[str, Any]
    payload: dict[str, Any]

    @property
    def distance(self) -> float:
        """Distance between the agents' tiles, in tiles."""
        return float(np.hypot(self.agent_k[0] - self.agent_h[0], self.agent_k[1] - self.agent_h[1]))


def load_environment(path: str | Path) -> np.ndarray:
    """Read a text grid of set labels (one row per line, labels separated by spaces)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the environment file ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a text (UTF-8) environment file: {e.reason} at byte {e.start}") from None
    try:
        return read_environment(text, str(path))
    except MassolError:
        raise
    except ValueError as e:
        raise ConfigError(str(e)) from None


def entropy_analysis(env_file: str | Path, agent_k: tuple[int, int], agent_h: tuple[int, int], points: int = 100,
                     json_out: str | Path | None = None, plot: str | Path | None = None) -> EntropyResult:
    """Entropy of agent k (0-based ``(row, col)``) alone and after agent h's
    message over ``points`` values of p in (0.5, 1]; writes the JSON and the
    figure 4-2 / 4-4 style PNG when asked."""
    path = Path(env_file)
    labels = load_environment(path)
    H, W = labels.shape
    for name, (r, c) in (("k", agent_k), ("h", agent_h)):
        if not (0 <= r < H and 0 <= c < W):
            raise ConfigError(f"agent {name} at {r + 1},{c + 1} (1-based) is outside the {H}x{W} grid of {path}")
    if tuple(agent_k) == tuple(agent_h):
        raise ConfigError(f"agents k and h are both at {agent_k[0] + 1},{agent_k[1] + 1} (1-based); "
                          "the agents must be on different tiles")
    if points < 1:
        raise ConfigError(f"the grid of p needs at least 1 point, got {points}")
    if points > MAX_POINTS or points * H * W > MAX_TILE_POINTS:
        raise ConfigError(f"--points {points} on the {H}x{W} environment of {path} is too much work (the curve is "
                          f"computed one p at a time): at most {MAX_POINTS} points and points x tiles <= "
                          f"{MAX_TILE_POINTS:.0e}, here at most {min(MAX_POINTS, MAX_TILE_POINTS // (H * W))} points")
    ps = np.round(np.linspace(0.5, 1.0, points + 1)[1:], 10)
    curves = p_curves(labels, tuple(agent_k), tuple(agent_h), ps)
    summary = summarize_curves(curves)
    payload = {**curves, "summary": summary, "agent_k": [agent_k[0] + 1, agent_k[1] + 1],
               "agent_h": [agent_h[0] + 1, agent_h[1] + 1], "environment": labels.tolist()}
    if json_out is not None:
        write_json(json_out, payload)
    if plot is not None:
        from massol.report.plots import plot_entropy

        plot_entropy(curves, plot, title=path.stem)
    return EntropyResult(path, labels, tuple(agent_k), tuple(agent_h), curves, summary, payload)
