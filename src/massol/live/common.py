"""What the agents and the emulator of a live swarm build alike from one scenario.

Every process of a swarm reads the same scenario file and builds the same
map, motion model, sensor and message kind, so a listener can rebuild a
broadcaster's raw-measurement distribution from the observation alone.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np

from massol.agent import steps
from massol.cooperation.messages import SetMessage
from massol.core.filter import uniform_belief
from massol.core.motion import MotionModel
from massol.live import wire
from massol.sim.flight import filter_ranging
from massol.sim.scenario import ConfigError, Scenario
from massol.sim.worlds import world_model

LOOPBACK = "127.0.0.1"


async def get_within(queue: asyncio.Queue, seconds: float):
    """The next item of ``queue``, or None when ``seconds`` pass first.

    Not ``asyncio.wait_for``: on Python 3.11 it can swallow a cancellation
    that arrives as the item does (CPython gh-86296), and a swallowed Ctrl-C
    left ``massol swarm`` flying on.
    """
    try:
        async with asyncio.timeout(max(0.0, seconds)):
            return await queue.get()
    except TimeoutError:
        return None


@dataclass
class LiveWorld:
    """One run's map as every process of the swarm sees it.

    ``runs``: the world model's batch of one run (truth side and model
    side); ``sets``: the number of sets (None in a semantic world);
    ``views``: rows of the view table (None in a set world).
    """

    sc: Scenario
    run: int
    model: MotionModel
    runs: object
    sensor: object
    broadcast: object
    sets: int | None
    views: int | None

    @classmethod
    def build(cls, sc: Scenario, run: int, model=None) -> "LiveWorld":
        if sc.task != "localization":
            raise ConfigError(f"live agents fly task = 'localization', not {sc.task!r}")
        if sc.misleading_agents:
            raise ConfigError("key 'truth.misleading_agents' is not flown live: a live agent broadcasts what it "
                              "sees (give 0 for massol swarm)")
        if sc.agents > wire.MAX_AGENTS:
            raise ConfigError(f"a swarm has at most {wire.MAX_AGENTS} agents (one byte of sender id), got {sc.agents}")
        model = model if model is not None else MotionModel(sc.rows, sc.cols, sc.motion, sc.moves)
        runs = world_model(sc).runs(np.array([run]))
        sensor, broadcast = runs.sensor(0), runs.broadcast(0)
        sets = getattr(runs, "sets", None)
        world = getattr(runs, "world", None)
        views = None if world is None else int(world.views)
        states = sc.rows * sc.cols * model.headings
        if 8 * states + 64 > wire.MAX_DATAGRAM:
            raise ConfigError(f"a live agent reports its belief of {states} states in one datagram: at most "
                              f"{(wire.MAX_DATAGRAM - 64) // 8} states (this map has {states})")
        return cls(sc, run, model, runs, sensor, broadcast, sets, views)

    @property
    def ranging(self):
        return filter_ranging(self.sc)

    def broadcast_payload(self, agent, observation, counts=None) -> tuple[int, bytes]:
        """(frame type, payload) of an agent's message: the observation itself
        for raw messages (section 5.7), with ``counts`` (how often the agent
        had seen each image before: the repeats rule weighs them), or the
        quantized set probabilities (eq. 3.12)."""
        if self.broadcast.name == "raw":
            return wire.RAW, wire.encode_observation(observation, self.sets, self.views, counts)
        return wire.SETS, wire.encode_set_probs(agent.message().set_probs)

    def read_broadcast(self, frame: wire.Frame):
        """The :class:`Message` a listener reads from a broadcast frame; raises
        :class:`wire.WireError` ("payload") when it does not fit this map."""
        if self.broadcast.name == "raw":
            if frame.kind != wire.RAW:
                raise wire.WireError("payload", "a set message in a raw-message swarm")
            observation, counts = wire.decode_observation(frame.payload, self.sets, self.views, with_counts=True)
            if counts is not None:  # weigh repeated images as the broadcaster did (sensing.repeats)
                seen_before = np.zeros(self.views, dtype=np.int64)
                seen_before[observation.view[observation.seen]] = counts[observation.seen]
                observation, _ = steps.discount_repeats(observation, seen_before, self.sc.repeats)
            # The broadcaster's likelihood, rebuilt with this listener's own sensor (it does not
            # depend on the belief the update is applied to).
            likelihood = steps.sense(uniform_belief(self.model.shape), self.sensor, observation).likelihood
            return self.broadcast.build(None, likelihood)
        if frame.kind != wire.SETS:
            raise wire.WireError("payload", "a raw message in a set-message swarm")
        return SetMessage(wire.decode_set_probs(frame.payload, self.sets))

