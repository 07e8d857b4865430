"""Live agents on the loopback (``massol swarm``, ``massol agent``): options in, JSON out.

The work is in :mod:`massol.live`; this module reads the scenario, checks
the command's options, and writes the result file atomically.
"""

from __future__ import annotations

import asyncio
import json
import os
import tempfile
from pathlib import Path
from typing import Any, TextIO

from massol.app.experiments import load_scenario, resolve_config
from massol.live.agent_process import run_agent
from massol.live.radio import Attacks
from massol.live.swarm import AgentCommand, SwarmError, run_swarm
from massol.live.wire import read_key
from massol.sim.scenario import ConfigError, Scenario


def parse_kills(items: list[str] | None, agents: int) -> dict[int, float]:
    """``["4@0.5", ...]`` (1-based agent ids) -> {0-based index: fraction}."""
    out: dict[int, float] = {}
    for item in items or ():
        ident, sep, frac = item.partition("@")
        try:
            k, f = int(ident), float(frac)
        except ValueError:
            raise ConfigError(f"--kill takes ID@FRACTION (1-based agent id, fraction of the flight), got {item!r}") from None
        if not sep or not 1 <= k <= agents:
            raise ConfigError(f"--kill {item!r}: the agent id must lie in 1..{agents}")
        if not 0 <= f <= 1:
            raise ConfigError(f"--kill {item!r}: the fraction must lie in [0, 1]")
        out[k - 1] = f
    return out


def live_scenario(config: str, agents: int, steps: int | None = None, seed: int | None = None,
                  guidance: str | None = None) -> tuple[Scenario, dict]:
    """The single scenario point a swarm flies (``agents`` overrides the file's, ``guidance``
    its ``[guidance] policy``), and its config dict."""
    if agents < 1:
        raise ConfigError(f"--agents must be >= 1, got {agents}")
    overrides: dict[str, Any] = {"agents": agents}
    if steps is not None:
        overrides["steps"] = steps
    if seed is not None:
        overrides["seed"] = seed
    if guidance is not None:
        overrides["guidance.policy"] = guidance
    sweep = load_scenario(config, overrides)
    if sweep.axes:
        raise ConfigError(f"a swarm flies one scenario point, but the file sweeps {', '.join(sweep.axes)}; "
                          "give one value per key")
    return sweep.base, sweep.config_dict()


def write_json_atomic(path: Path, payload: dict) -> None:
    """Write JSON to a temporary file in the same folder, then ``os.replace`` it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(payload, f, indent=1)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def swarm(config: str, agents: int, *, steps: int | None = None, seed: int | None = None, run: int = 0,
          inject: str | None = None, kill: list[str] | None = None, json_out: Path | None = None,
          status: TextIO | None = None, guidance: str | None = None) -> dict:
    """Fly a live swarm (:func:`massol.live.swarm.run_swarm`) and write its JSON document."""
    if run < 0:
        raise ConfigError(f"--run must be >= 0, got {run}")
    sc, config_dict = live_scenario(config, agents, steps, seed, guidance)
    attacks = Attacks.parse(inject)
    kills = parse_kills(kill, sc.agents)
    result = run_swarm(sc, AgentCommand(str(resolve_config(config).resolve())), run=run, attacks=attacks,
                       kills=kills, status_stream=status)
    config_dict.update({"inject": {"forged": attacks.forged, "replay": attacks.replay, "garbage": attacks.garbage},
                        "kill": [f"{k + 1}@{f}" for k, f in sorted(kills.items())], "run": run})
    result["config"] = config_dict
    if json_out is not None:
        write_json_atomic(json_out, result)
    return result


def agent(config: str, agent_id: int, agents: int, emulator_port: int, radio_port: int, key_file: str, *,
          steps: int | None = None, seed: int | None = None, run: int = 0, idle_timeout: float = 30.0,
          guidance: str | None = None) -> int:
    """One live agent process (1-based ``agent_id``); returns the steps it flew."""
    if not idle_timeout > 0:
        raise ConfigError(f"--idle-timeout must be > 0 seconds, got {idle_timeout}")
    for name, port in (("--emulator", emulator_port), ("--radio", radio_port)):
        if not 1 <= port <= 65535:
            raise ConfigError(f"{name} must be a UDP port in 1..65535, got {port}")
    sc, _ = live_scenario(config, agents, steps, seed, guidance)
    if not 1 <= agent_id <= sc.agents:
        raise ConfigError(f"--id must lie in 1..{sc.agents}, got {agent_id}")
    key = read_key(key_file)
    return asyncio.run(run_agent(sc, agent_id - 1, key, emulator_port, radio_port, run=run, idle_timeout=idle_timeout))


__all__ = ["SwarmError", "agent", "live_scenario", "parse_kills", "swarm", "write_json_atomic"]
