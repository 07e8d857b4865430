"""One live agent: a process running :class:`massol.Agent` over UDP on the loopback (``massol agent``).

The agent binds two sockets on 127.0.0.1 with free ports: *control* (its
camera and IMU: STEP, END and STOP frames from the emulator) and *radio*
(other agents' broadcasts, as the emulated radio delivers them with the
range it measured).  Per step (see ``docs/wire.md``):

1. STEP t: predict with the odometry, update on the observation, broadcast
   the message of step t (the observation itself, or the set probabilities);
2. radio frames are checked (:class:`massol.live.wire.Verifier`) as they
   arrive and the accepted ones of steps t and t + 1 are buffered;
3. END t: the step's accepted messages, sorted by sender, are fused in one
   update (eq. 3.14) and the agent reports its belief; whatever of step t
   comes later is dropped as stale.

In a guided swarm (``[guidance] policy`` other than ``random``) each step starts with
PLAN t: the agent chooses its next move from its own belief, map, motion model and
the messages it fused at step t - 1 (:mod:`massol.agent.guidance`, the policy
``massol simulate`` flies) and answers COMMAND t; the emulator flies that move at
the truth (or the geofence's fallback where the truth forbids it).

The agent never waits for a peer: only the emulator's clock (END) moves it
on.  It exits on STOP, when the emulator is silent for ``idle_timeout``
seconds, or when its parent process is gone.
"""

from __future__ import annotations

import asyncio
import os
import socket
import struct
from collections import defaultdict

import numpy as np

from massol.agent.agent import Agent
from massol.agent.guidance import Heard
from massol.errors import MassolError
from massol.live import wire
from massol.live.common import LOOPBACK, LiveWorld, get_within
from massol.sensors import adjacent
from massol.sim.flight import scenario_guidance
from massol.sim.scenario import Scenario


class _Inbox(asyncio.DatagramProtocol):
    """Puts every datagram into a queue (the control socket)."""

    def __init__(self, queue: asyncio.Queue):
        self.queue = queue

    def datagram_received(self, data, addr):
        self.queue.put_nowait(data)


MAX_DRAIN = 10000  # datagrams read from the radio socket in one go


def _drain(sock: socket.socket, live: "LiveAgent") -> None:
    """Read every datagram waiting on the radio socket (asyncio's transports read one per loop
    turn, which would let END overtake deliveries already waiting)."""
    for _ in range(MAX_DRAIN):
        try:
            data = sock.recv(wire.MAX_DATAGRAM + 64)
        except (BlockingIOError, InterruptedError):
            return
        live.on_radio(data)


class LiveAgent:
    """The state of one live agent (``agent_id`` 0-based) between datagrams."""

    def __init__(self, sc: Scenario, agent_id: int, key: bytes, run: int = 0):
        if not 0 <= agent_id < sc.agents:
            raise MassolError(f"agent id {agent_id + 1} outside 1..{sc.agents}")
        self.sc, self.id, self.key = sc, agent_id, key
        self.world = LiveWorld.build(sc, run)
        self.agent = Agent(self.world.model, self.world.sensor, self.world.broadcast, self.world.ranging,
                           odometry_accuracy=sc.odometry_accuracy, odometry_model=sc.odometry_model,
                           trust=sc.trust, trust_forgetting=sc.trust_forgetting, repeats=sc.repeats,
                           on_conflict=sc.on_conflict)
        peers = [k for k in range(sc.agents) if k != agent_id]
        self.radio_check = wire.Verifier(key, peers, wire.BROADCAST_TYPES)
        self.control_check = wire.Verifier(key, [wire.EMULATOR_ID], (wire.STEP, wire.END, wire.STOP, wire.PLAN))
        # guidance: the scenario's policy, built as the simulator builds it (same sensor, same channel)
        self.guidance = None if sc.guidance == "random" else scenario_guidance(sc, self.world.model,
                                                                              self.world.runs.sensor())
        self.schedule = adjacent.depth_schedule(sc.steps, sc.adjacent_depth, sc.adjacent_schedule)
        self.heard: Heard | None = None  # tile distributions of the messages fused at the previous step
        self.site = np.full((1, 1), -1)  # the landing guidance's committed site
        self.last_seen: np.ndarray | None = None  # (1, 1, J) slots of the last observation that gave a reading
        self.rejected: dict[str, int] = defaultdict(int)
        self.floor = 0  # the lowest step whose messages are still wanted
        self.buffer: dict[int, list] = defaultdict(list)
        self.seq = 0

    # --- radio ---
    def _validate(self, frame: wire.Frame):
        if frame.step < self.floor:
            raise wire.WireError("stale", f"a message of step {frame.step} after step {self.floor - 1} closed")
        if frame.step > self.floor + 1:
            raise wire.WireError("future", f"a message of step {frame.step} while step {self.floor} is open")
        return self.world.read_broadcast(frame)

    def on_radio(self, data: bytes) -> None:
        """One radio delivery: accepted into the buffer or counted as rejected (never raises)."""
        try:
            delivery, distance, frame_bytes = wire.unwrap(data)
            frame, message = self.radio_check.check(frame_bytes, self._validate)
        except wire.WireError as e:
            self.rejected[e.reason] += 1
            return
        except (ValueError, struct.error):  # a payload the map cannot explain
            self.rejected["payload"] += 1
            return
        self.buffer[frame.step].append((frame.sender, delivery, message, distance))

    # --- control ---
    def step(self, t: int, payload: bytes) -> bytes:
        """STEP t: predict, observe; returns the broadcast frame of step t."""
        odometry, observation = wire.decode_step(payload, self.world.sets, self.world.views, self.world.model.n_moves)
        self.floor = max(self.floor, t)
        self.agent.predict(odometry)
        counts = None
        seen_before = getattr(self.agent, "_view_counts", None)  # the repeats rule's image counts
        if seen_before is not None and hasattr(observation, "view"):
            counts = seen_before[observation.view]
        self.agent.observe(observation)
        # which slots gave a reading: what the guidance plans with at the next step, as Flight.last_seen
        on_map = observation.seen if hasattr(observation, "seen") else np.asarray(observation.labels) >= 0
        self.last_seen = np.asarray(on_map, dtype=bool).reshape(1, 1, -1)
        kind, body = self.world.broadcast_payload(self.agent, observation, counts)
        self.seq += 1
        return wire.encode_frame(self.key, kind, self.id, self.seq, t, body)

    def plan(self, t: int, payload: bytes) -> bytes:
        """PLAN t: the move of step t from this agent's belief (before the step's
        prediction) and the messages it fused at step t - 1, as ``massol simulate``'s
        policy chooses it (ties broken by the plan's uniform); returns the COMMAND frame."""
        if self.guidance is None:
            raise wire.WireError("type", "a plan in a swarm that flies the random walk")
        u = np.full((1, 1), wire.decode_plan(payload))
        belief = self.agent.belief[None, None]  # (R = 1, K = 1, H, W, D)
        anything = np.ones((1, 1, self.world.model.n_moves), bool)  # the truth's geofence is the emulator's
        depth = int(self.schedule[min(t, len(self.schedule) - 1)])
        if hasattr(self.guidance, "choose_committed"):
            move, self.site = self.guidance.choose_committed(anything, u, belief, depth=depth, heard=self.heard,
                                                             step=t, committed=self.site, seen=self.last_seen)
        else:
            move = self.guidance.choose(anything, u, belief, depth=depth, heard=self.heard, step=t,
                                        seen=self.last_seen)
        self.seq += 1
        return wire.encode_frame(self.key, wire.COMMAND, self.id, self.seq, t, wire.encode_command(int(move[0, 0])))

    def end(self, t: int) -> bytes:
        """END t: fuse step t's messages (by sender) and return the REPORT frame."""
        messages = sorted(self.buffer.pop(t, []), key=lambda m: (m[0], m[1]))
        for old in [s for s in self.buffer if s < t]:
            self.rejected["stale"] += len(self.buffer.pop(old))
        heard = {}
        for sender, _, message, distance in messages:
            self.agent.receive(message, distance, sender=sender)
            heard.setdefault(sender, message)
        self.agent.fuse()
        if self.guidance is not None:  # what the cooperative policy reads at the next plan
            q = [self.agent.broadcast.tile_distribution(m) for _, m in sorted(heard.items())]
            self.heard = Heard(np.stack(q)[None], np.ones((1, 1, len(q)), bool)) if q else None
        self.floor = t + 1
        self.seq += 1
        payload = wire.encode_report([m[1] for m in messages], self.rejected, self.agent.position_belief.reshape(-1))
        return wire.encode_frame(self.key, wire.REPORT, self.id, self.seq, t, payload)


async def run_agent(sc: Scenario, agent_id: int, key: bytes, emulator_port: int, radio_port: int, run: int = 0,
                    idle_timeout: float = 30.0) -> int:
    """Fly one agent until STOP; returns the number of steps completed."""
    live = LiveAgent(sc, agent_id, key, run)
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue = asyncio.Queue()
    control, _ = await loop.create_datagram_endpoint(lambda: _Inbox(queue), local_addr=(LOOPBACK, 0))
    radio = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    radio.bind((LOOPBACK, 0))
    radio.setblocking(False)
    loop.add_reader(radio.fileno(), _drain, radio, live)
    emulator, air = (LOOPBACK, emulator_port), (LOOPBACK, radio_port)
    parent = os.getppid()
    done = 0
    try:
        live.seq += 1
        my_radio = radio.getsockname()[1]
        control.sendto(wire.encode_frame(key, wire.HELLO, agent_id, live.seq, 0, struct.pack(">H", my_radio)), emulator)
        idle = 0.0
        while True:
            data = await get_within(queue, 1.0)
            if data is None:
                idle += 1.0
                if os.getppid() != parent:
                    raise MassolError("the swarm that started this agent is gone") from None
                if idle >= idle_timeout:
                    raise MassolError(f"the emulator sent nothing for {idle_timeout:.0f} s") from None
                continue
            idle = 0.0
            try:
                frame, _ = live.control_check.check(data)
            except wire.WireError as e:
                live.rejected[e.reason] += 1
                continue
            if frame.kind == wire.STOP:
                return done
            if frame.kind == wire.PLAN:
                try:
                    control.sendto(live.plan(frame.step, frame.payload), emulator)
                except wire.WireError as e:
                    live.rejected[e.reason] += 1
            elif frame.kind == wire.STEP:
                radio.sendto(live.step(frame.step, frame.payload), air)
            elif frame.kind == wire.END:
                _drain(radio, live)  # every delivery sent before END is in the socket by now (loopback)
                control.sendto(live.end(frame.step), emulator)
                done = frame.step + 1
    finally:
        loop.remove_reader(radio.fileno())
        control.close()
        radio.close()
