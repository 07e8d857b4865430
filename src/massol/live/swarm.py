"""A live swarm: the emulator in this process, one ``massol agent`` process per agent, on the loopback.

:func:`run_swarm` writes a fresh random key file (mode 0600, in a private
temporary folder) that every agent reads, starts the K agent processes
(``sys.executable -m massol agent ...``, with this process's environment),
waits for their HELLO, flies the steps in lockstep, sends SIGKILL to the
agents named in ``kills`` at their step, shows a status line per agent, and
always stops every process it started (STOP, then SIGKILL after a grace
period) whether the flight ends, fails or is interrupted.
"""

from __future__ import annotations

import asyncio
import os
import secrets
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from massol.errors import MassolError
from massol.live import wire
from massol.live.emulator import Emulator
from massol.live.radio import Attacks
from massol.sim.scenario import Scenario

STOP_GRACE_S = 3.0


class SwarmError(MassolError):
    """A swarm that could not start or fly."""


@dataclass(frozen=True)
class AgentCommand:
    """How to start agent processes: the scenario file they read (with the swarm's steps, seed, run and guidance)."""

    config: str

    def argv(self, agent_id: int, agents: int, sc: Scenario, run: int, control: int, radio: int, key: Path) -> list[str]:
        return [sys.executable, "-m", "massol", "agent", "--config", self.config, "--id", str(agent_id + 1),
                "--agents", str(agents), "--steps", str(sc.steps), "--seed", str(sc.seed), "--run", str(run),
                "--guidance", sc.guidance, "--emulator", str(control), "--radio", str(radio), "--key", str(key)]


class Status:
    """A status line per agent on ``stream`` (redrawn in place on a terminal, every tenth of the flight otherwise)."""

    def __init__(self, stream: TextIO | None, steps: int):
        self.stream, self.steps = stream, steps
        self.tty = bool(stream is not None and stream.isatty())
        self.drawn = 0
        self.last = 0.0

    def show(self, em: Emulator, t: int, final: bool = False) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        if self.tty:
            if not final and now - self.last < 0.1:
                return
        elif not final and (t + 1) % max(1, self.steps // 10):
            return
        self.last = now
        lines = []
        for link in em.links:
            state = "alive" if link.alive else ("killed" if link.killed else "lost")
            ok = {None: "-", True: "correct", False: "wrong"}[link.last_correct if link.alive else None]
            lines.append(f"agent {link.index + 1}: {state:6s} step {link.steps:4d}/{self.steps}  MAP {ok:7s}  "
                         f"accepted {link.accepted:5d}  rejected {sum(link.rejected.values()):5d}")
        if self.tty and self.drawn:
            self.stream.write(f"\x1b[{self.drawn}F")
        self.stream.write("".join(line + ("\x1b[K\n" if self.tty else "\n") for line in lines))
        self.stream.flush()
        self.drawn = len(lines)


def _start_agents(command: AgentCommand, sc: Scenario, run: int, ports, key: Path, logs: Path):
    procs = []
    for k in range(sc.agents):
        log = open(logs / f"agent{k + 1}.log", "wb")
        try:
            procs.append(subprocess.Popen(command.argv(k, sc.agents, sc, run, ports[0], ports[1], key),
                                          stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                          env=dict(os.environ), start_new_session=True))
        finally:
            log.close()
    return procs


def _stop(procs, grace: float) -> None:
    """SIGKILL what is still running after ``grace`` seconds; reap everything."""
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover - a process SIGKILL cannot stop
            pass


def _tail(path: Path, lines: int = 3) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return " | ".join(text[-lines:])


async def _fly(em: Emulator, command: AgentCommand, kills: dict[int, int], status: Status, key: Path, logs: Path,
               start_timeout: float, procs: list) -> None:
    sc = em.sc
    ports = await em.open()
    procs.extend(_start_agents(command, sc, em.run, ports, key, logs))

    def check_started():
        for k, p in enumerate(procs):
            if p.poll() is not None:
                raise SwarmError(f"agent {k + 1} exited with code {p.returncode} before it started: "
                                 f"{_tail(logs / f'agent{k + 1}.log')}")

    await em.hello(start_timeout, check_started)
    for t in range(sc.steps):
        for k, step in kills.items():
            if step == t and em.links[k].alive:
                procs[k].kill()  # SIGKILL
                em.mark_dead(k, killed=True)
        for k, p in enumerate(procs):
            if em.links[k].alive and p.poll() is not None:
                em.mark_dead(k, killed=False)
        if not em.alive_links():
            break
        await em.run_step(t)
        status.show(em, t)
    em.stop_all()
    status.show(em, sc.steps - 1, final=True)


def run_swarm(sc: Scenario, command: AgentCommand, *, run: int = 0, attacks: Attacks | None = None,
              kills: dict[int, float] | None = None, status_stream: TextIO | None = None,
              start_timeout: float = 120.0, report_timeout: float = 20.0) -> dict:
    """Fly one run of ``sc`` with ``sc.agents`` live agent processes.

    ``kills``: agent index (0-based) -> fraction of the flight in [0, 1] at
    which it gets SIGKILL (before step ``round(fraction * steps)``).
    Returns the JSON document of ``massol swarm`` (without ``config``).
    """
    kills = kills or {}
    for k, f in kills.items():
        if not 0 <= k < sc.agents:
            raise SwarmError(f"--kill names agent {k + 1}, the swarm has agents 1..{sc.agents}")
        if not 0 <= f <= 1:
            raise SwarmError(f"--kill fraction must lie in [0, 1], got {f}")
    kill_steps = {k: int(round(f * sc.steps)) for k, f in kills.items()}
    started = time.perf_counter()
    procs: list = []
    with tempfile.TemporaryDirectory(prefix="massol-swarm-") as tmp:
        folder = Path(tmp)
        key_file = folder / "key"
        fd = os.open(key_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(secrets.token_bytes(32))
        em = Emulator(sc, wire.read_key(key_file), run=run, attacks=attacks, report_timeout=report_timeout)
        status = Status(status_stream, sc.steps)

        async def main():
            try:
                await _fly(em, command, kill_steps, status, key_file, folder, start_timeout, procs)
            finally:
                em.close()

        finished = False
        try:
            asyncio.run(main())
            finished = True
        except TimeoutError as e:
            raise SwarmError(f"{e}; agent logs: " + "; ".join(
                f"agent {k + 1}: {_tail(folder / f'agent{k + 1}.log')}" for k in range(len(procs)))) from None
        finally:
            _stop(procs, STOP_GRACE_S if finished else 0.0)  # interrupted or failed: SIGKILL at once
        lost = [link.index for link in em.links if link.lost]
        notes = {k + 1: _tail(folder / f"agent{k + 1}.log") for k in lost}
    agents = em.agent_results()
    for row in agents:
        if row["id"] in notes and notes[row["id"]]:
            row["log"] = notes[row["id"]]
    survivors = [row for row in agents if row["alive"] and row["steps"] == sc.steps]
    return {
        "agents": agents,
        "packets": em.packet_summary(),
        "message_bytes_max": em.message_bytes_max,
        "survivors": _mean_rows(survivors),
        "run": run,
        "elapsed_s": time.perf_counter() - started,
    }


def _mean_rows(rows: list[dict]) -> dict:
    """Mean of every metric over the surviving agents."""
    out = {"count": len(rows)}
    for name in ("fraction_correct", "fraction_correct_tile", "distance_error", "heading_error",
                 "steps_to_first_match", "entropy_remaining", "map_confidence"):
        values = [r[name] for r in rows if r.get(name) is not None]
        out[name] = sum(values) / len(values) if values else None
    return out
