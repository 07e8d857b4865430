"""The world and radio emulator of a live swarm: the truth, the clock and the air.

It holds the truth of one run (:class:`massol.sim.flight.Flight` with a
batch of one, the scenario's world model), so the agents fly exactly the
flight ``massol simulate`` flies for that run, and it runs the swarm in
lockstep (``docs/wire.md``):

1. STEP t to every live agent: its odometry report and its observation
   (standing in for its IMU and camera);
2. every broadcast of step t that reaches the radio socket goes through
   :class:`massol.live.radio.Radio` (loss from the flight's radio stream,
   range limit, delay, jitter, duplication, reordering, attacks) and each
   delivery carries the range the listener measures (the scenario's
   ranging noise, :meth:`Flight.ranges`);
3. ``window`` seconds after the last broadcast of the step (or the
   broadcast timeout), END t to every live agent;
4. every live agent's REPORT t (its belief) is scored against the truth
   with :class:`massol.sim.metrics.LocalizationMetrics`.

An agent that does not report within ``report_timeout`` seconds is counted
as lost (``alive`` false) from that step on.  Nothing here blocks forever.
"""

from __future__ import annotations

import asyncio
import struct
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np

from massol.agent.guidance import TIE_TOLERANCE, advancing_moves, choose_or_fall_back
from massol.core.filter import map_state
from massol.core.motion import MotionModel, sample_moves
from massol.live import wire
from massol.live.common import LOOPBACK, LiveWorld, get_within
from massol.live.radio import Attacks, Radio, RadioConfig
from massol.sim.flight import Flight
from massol.sim.localization import _one_agent
from massol.sim.metrics import LocalizationMetrics
from massol.sim.scenario import Scenario

RADIO_STREAM = 9  # spawn key (run, 0, 9): the radio's impairments and attacks (not the flight's loss draws)


class Commanded:
    """The truth's side of a guided swarm: each agent flies the move it commanded
    (``commands`` ``(K,)``, -1 for an agent that sent none: a dead one flies the
    random walk); where the truth forbids it, the fallback of
    :func:`massol.agent.guidance.choose_or_fall_back` (a uniform legal move,
    an advancing one when there is one, from the same uniform), exactly as
    the simulator's policies fall back."""

    name = "commanded"

    def __init__(self, model: MotionModel, agents: int):
        self.model = model
        self.commands = np.full(agents, -1, dtype=np.int64)

    def choose(self, legal, u, belief=None, *, depth=0, heard=None, step=0, seen=None):
        legal = np.asarray(legal, bool)
        cmd = self.commands  # (K,), broadcasting against the batch of one run (1, K)
        score = np.where(np.arange(self.model.n_moves) == np.maximum(cmd, 0)[:, None], 0.0, np.inf)
        moves = choose_or_fall_back(score, legal, u, TIE_TOLERANCE, advancing_moves(self.model))
        return np.where(cmd >= 0, moves, sample_moves(legal, u))


class _Queue(asyncio.DatagramProtocol):
    def __init__(self, queue: asyncio.Queue):
        self.queue = queue

    def datagram_received(self, data, addr):
        self.queue.put_nowait((data, addr))


@dataclass
class AgentLink:
    """What the emulator knows of agent ``index`` (0-based)."""

    index: int
    control: tuple | None = None
    radio: tuple | None = None
    alive: bool = True
    killed: bool = False
    lost: bool = False
    steps: int = 0
    rejected: dict = field(default_factory=dict)
    accepted: int = 0
    last_correct: bool | None = None


class Emulator:
    """The truth and the radio of one run (see the module docstring)."""

    def __init__(self, sc: Scenario, key: bytes, run: int = 0, attacks: Attacks | None = None,
                 broadcast_timeout: float = 5.0, report_timeout: float = 20.0):
        self.sc, self.key, self.run = sc, key, run
        model = MotionModel(sc.rows, sc.cols, sc.motion, sc.moves)
        # guided: every agent chooses its own move from its own belief (PLAN / COMMAND frames)
        self.guided = sc.guidance != "random"
        self.commanded = Commanded(model, sc.agents) if self.guided else None
        self.flight = Flight(sc, np.array([run]), guidance=self.commanded, block=1)
        self.world = LiveWorld.build(sc, run, self.flight.model)
        self.radio_config = RadioConfig.of(sc)
        self.attacks = attacks or Attacks()
        rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(int(run), 0, RADIO_STREAM)))
        self.radio = Radio(self.radio_config, self.attacks, rng)
        self.broadcast_timeout, self.report_timeout = broadcast_timeout, report_timeout
        K = sc.agents
        self.links = [AgentLink(k) for k in range(K)]
        H, W, D = self.world.model.shape
        self.metrics = [LocalizationMetrics(1, 1, sc.steps, H, W, D) for _ in range(K)]
        self.control_check = wire.Verifier(key, range(K), (wire.HELLO, wire.REPORT, wire.COMMAND))
        self.air_check = wire.Verifier(key, range(K), wire.BROADCAST_TYPES)
        self.packets = Counter()
        self.injected = Counter()
        self.delivery_kind: dict[int, str] = {}
        self.accepted_kinds = Counter()
        self.radio_rejected = Counter()
        self.message_bytes_max = 0
        self.seq = 0
        self.step = 0
        self._control_q: asyncio.Queue | None = None
        self._air_q: asyncio.Queue | None = None

    async def open(self) -> tuple[int, int]:
        """Bind the control and radio sockets on the loopback; returns their ports."""
        loop = asyncio.get_running_loop()
        self._control_q, self._air_q = asyncio.Queue(), asyncio.Queue()
        self.control, _ = await loop.create_datagram_endpoint(lambda: _Queue(self._control_q), local_addr=(LOOPBACK, 0))
        self.air, _ = await loop.create_datagram_endpoint(lambda: _Queue(self._air_q), local_addr=(LOOPBACK, 0))
        return self.control.get_extra_info("sockname")[1], self.air.get_extra_info("sockname")[1]

    def close(self) -> None:
        for transport in (getattr(self, "control", None), getattr(self, "air", None)):
            if transport is not None:
                transport.close()

    def _frame(self, kind: int, step: int, payload: bytes = b"") -> bytes:
        self.seq += 1
        return wire.encode_frame(self.key, kind, wire.EMULATOR_ID, self.seq, step, payload)

    def _control(self, validate=None, on_bad=None):
        """Next authentic control frame (or None at the deadline)."""
        async def get(deadline):
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                got = await get_within(self._control_q, left)
                if got is None:
                    return None
                data, addr = got
                try:
                    frame, value = self.control_check.check(data, validate)
                except wire.WireError as e:
                    self.packets["control_rejected_" + e.reason] += 1
                    continue
                return frame, value, addr
        return get

    async def hello(self, timeout: float, alive=None) -> None:
        """Wait until every agent said HELLO (``alive()`` false: a process died)."""
        deadline = time.monotonic() + timeout
        waiting = {link.index for link in self.links}

        def validate(frame):
            if frame.kind != wire.HELLO or len(frame.payload) != 2:
                raise wire.WireError("payload", "expected a HELLO with a radio port")
            return struct.unpack(">H", frame.payload)[0]

        get = self._control(validate)
        while waiting:
            if alive is not None:
                alive()
            got = await get(min(deadline, time.monotonic() + 0.5))
            if got is None:
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"agents {sorted(k + 1 for k in waiting)} did not start within {timeout:.0f} s")
                continue
            frame, port, addr = got
            link = self.links[frame.sender]
            link.control, link.radio = addr, (LOOPBACK, port)
            waiting.discard(frame.sender)

    def stop_all(self) -> None:
        """STOP to every live agent (the flight is over)."""
        for link in self.alive_links():
            self.control.sendto(self._frame(wire.STOP, self.step), link.control)

    def alive_links(self) -> list[AgentLink]:
        return [link for link in self.links if link.alive]

    def mark_dead(self, index: int, killed: bool) -> None:
        link = self.links[index]
        link.alive = False
        link.killed, link.lost = killed, not killed

    async def run_step(self, t: int) -> None:
        """One lockstep step of the swarm (see the module docstring)."""
        fl, world, sc = self.flight, self.world, self.sc
        self.step = t
        if self.guided:
            await self._commands(t)
        moves = fl.move(t)
        reported = fl.odometry(moves, t)
        depth, tr, tc, on_map, u = fl.seen(t)
        observation = world.runs.observe(tr, tc, on_map, fl.state.heading, u, depth)
        live = self.alive_links()
        for link in live:
            k = link.index
            odo = None if reported is None else int(reported[0, k])
            payload = wire.encode_step(odo, _one_agent(observation, k), world.sets, world.views)
            self.control.sendto(self._frame(wire.STEP, t, payload), link.control)
        ranges, truth = fl.ranges(t)[0], fl.true_ranges()[0]
        if self.radio_config.loss is None:
            hears = fl.received(t)[0]
        else:
            K = sc.agents
            hears = (fl.draws(t).loss[0] >= self.radio_config.loss) & fl.tx[t][None, :] & ~np.eye(K, dtype=bool)
        if self.radio_config.range_limit is not None:
            hears = hears & (truth <= self.radio_config.range_limit)
        await self._air(t, live, hears, ranges)
        await asyncio.sleep(self.radio_config.window)
        self.radio.end_step()
        for link in live:
            self.control.sendto(self._frame(wire.END, t), link.control)
        await self._reports(t, live)

    async def _commands(self, t: int) -> None:
        """PLAN t to every live agent (the step's tie-break uniform, the flight's own
        walk draw, which says nothing of the state), then its COMMAND t: the move it
        chose from its own belief.  An agent that does not answer within the report
        timeout is lost; it and every dead agent fly the random walk."""
        live = self.alive_links()
        u = self.flight.draws(t).walk[0]
        self.commanded.commands[:] = -1
        for link in live:
            self.control.sendto(self._frame(wire.PLAN, t, wire.encode_plan(u[link.index])), link.control)
        waiting = {link.index for link in live}
        n_moves = self.world.model.n_moves

        def validate(frame):
            if frame.kind != wire.COMMAND or frame.step != t:
                raise wire.WireError("stale", f"a {wire.TYPES[frame.kind]} frame of step {frame.step}")
            return wire.decode_command(frame.payload, n_moves)

        get = self._control(validate)
        deadline = time.monotonic() + self.report_timeout
        while waiting:
            got = await get(deadline)
            if got is None:
                for k in waiting:
                    self.mark_dead(k, killed=False)
                return
            frame, move, _ = got
            if frame.sender in waiting:
                waiting.discard(frame.sender)
                self.commanded.commands[frame.sender] = move

    async def _air(self, t: int, live: list[AgentLink], hears: np.ndarray, ranges: np.ndarray) -> None:
        """Take every broadcast of step ``t`` and schedule its deliveries."""
        loop = asyncio.get_running_loop()
        waiting = {link.index for link in live}
        alive_ids = np.array(sorted(waiting), dtype=np.int64)
        deadline = time.monotonic() + self.broadcast_timeout

        def validate(frame):
            if frame.step != t:
                raise wire.WireError("stale" if frame.step < t else "future", f"a broadcast of step {frame.step}")
            return None

        while waiting:
            left = deadline - time.monotonic()
            if left <= 0:
                self.packets["broadcasts_missing"] += len(waiting)
                return
            got = await get_within(self._air_q, left)
            if got is None:
                continue
            data, _ = got
            try:
                frame, _ = self.air_check.check(data, validate)
            except wire.WireError as e:
                self.radio_rejected[e.reason] += 1
                continue
            h = frame.sender
            waiting.discard(h)
            self.packets["sent"] += 1
            self.message_bytes_max = max(self.message_bytes_max, len(data))
            listeners = alive_ids[alive_ids != h]
            heard = hears[listeners, h]
            self.packets["lost"] += int((~heard).sum())
            for d in self.radio.deliveries(bytes(data), heard, listeners):
                self.packets["delivered"] += 1
                if d.kind in ("forged", "replay", "garbage"):
                    self.injected[d.kind] += 1
                elif d.kind == "duplicate":
                    self.packets["duplicated"] += 1
                did = len(self.delivery_kind)
                self.delivery_kind[did] = d.kind
                datagram = wire.wrap(did, float(ranges[d.listener, h]), d.frame)
                address = self.links[d.listener].radio
                if d.delay <= 0:
                    self.air.sendto(datagram, address)
                else:
                    loop.call_later(d.delay, self._send_late, datagram, address)

    def _send_late(self, datagram: bytes, address) -> None:
        if not self.air.is_closing():
            self.air.sendto(datagram, address)

    async def _reports(self, t: int, live: list[AgentLink]) -> None:
        waiting = {link.index for link in live}
        states = int(np.prod(self.world.model.shape))
        deadline = time.monotonic() + self.report_timeout

        def validate(frame):
            if frame.kind != wire.REPORT or frame.step != t:
                raise wire.WireError("stale", f"a {wire.TYPES[frame.kind]} frame of step {frame.step}")
            return wire.decode_report(frame.payload, states)

        get = self._control(validate)
        s = self.flight.state
        while waiting:
            got = await get(deadline)
            if got is None:
                for k in waiting:  # silent agents are lost: the swarm goes on without them
                    self.mark_dead(k, killed=False)
                return
            frame, (ids, rejected, belief), _ = got
            k = frame.sender
            if k not in waiting:
                continue
            waiting.discard(k)
            link = self.links[k]
            link.steps, link.rejected = t + 1, rejected
            link.accepted += len(ids)
            for did in ids:
                self.accepted_kinds[self.delivery_kind.get(did, "unknown")] += 1
            b = belief.reshape((1, 1) + self.world.model.shape)
            self.metrics[k].add(t, b, s.row[:, k:k + 1], s.col[:, k:k + 1], s.heading[:, k:k + 1],
                                self.flight.draws(t).tie[:, k:k + 1])
            est = int(map_state(b[0, 0]))
            D, W = self.world.model.headings, self.sc.cols
            tile, head = divmod(est, D)
            link.last_correct = (divmod(tile, W) == (int(s.row[0, k]), int(s.col[0, k]))) and head == int(s.heading[0, k])

    def agent_results(self) -> list[dict]:
        """One row per agent: id (1-based), alive, steps, the localization metrics and its packet counts."""
        rows = []
        for link, metrics in zip(self.links, self.metrics):
            row = {"id": link.index + 1, "alive": link.alive, "killed": link.killed, "lost": link.lost,
                   "steps": link.steps}
            if link.steps > 0:
                for name, value in metrics.per_agent(steps=link.steps).items():
                    v = float(value[0, 0])
                    row[name] = v if np.isfinite(v) else None
            row["accepted"] = link.accepted
            row["rejected"] = {r: int(n) for r, n in link.rejected.items() if n}
            rows.append(row)
        return rows

    def packet_summary(self) -> dict:
        rejected = defaultdict(int)
        for link in self.links:
            for reason, n in link.rejected.items():
                rejected[reason] += int(n)
        return {
            "sent": self.packets["sent"],
            "delivered": self.packets["delivered"],
            "lost": self.packets["lost"],
            "duplicated": self.packets["duplicated"],
            "injected": {name: self.injected[name] for name in ("forged", "replay", "garbage")},
            "accepted": sum(link.accepted for link in self.links),
            "rejected": {r: rejected[r] for r in wire.REASONS if rejected[r]},
            "rejected_total": int(sum(rejected.values())),
            "accepted_forged": self.accepted_kinds["forged"],
            "accepted_replayed": self.accepted_kinds["replay"],
            "accepted_duplicated": self.accepted_kinds["duplicate"],
            "accepted_garbage": self.accepted_kinds["garbage"],
            "broadcasts_missing": self.packets["broadcasts_missing"],
            "radio_rejected": dict(self.radio_rejected),
        }
