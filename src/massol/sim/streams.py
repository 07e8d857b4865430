"""Random streams keyed on run and agent, drawn a block of steps at a time.

Every random number of a run comes from a generator of its own:
``SeedSequence(seed, spawn_key=(run, 0))`` draws the run's world, and each
agent has two streams, ``spawn_key=(run, 1 + agent, 1)`` for its flight and
``(run, 1 + agent, 2)`` for its radio:

* the **flight** stream gives the start state (3 draws), then per step a
  fixed layout, whatever the number of agents: ``walk`` (1), ``odometry``
  (2), ``tie`` (1: breaks MAP ties when scoring), ``sensing`` (2 per tile
  the agent could see);
* the **radio** stream gives per step, one each per possible broadcaster,
  ``ranging``, ``loss``, ``outlier`` (is the range garbage) and
  ``outlier_value`` (the garbage range).

Each purpose is a named slice of a step's draws (:class:`StepDraws`), so
adding agents never changes an agent's walk, odometry or sensing noise
(common random numbers make comparisons between agent counts sharper).  A
stream is drawn in blocks of steps as the flight goes, so memory does not
grow with the flight's length, and a generator's draws do not depend on how
they are split into blocks: agent ``k`` of run ``r`` sees the same numbers
whatever the batch size, the number of workers, the block size or ``p``.
All draws are uniforms on [0, 1); a model that needs other noise transforms
them (the Gaussian ranging model by the normal quantile).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from massol.sim import _kernels

STREAMS = {"flight": 1, "radio": 2}
START_DRAWS = 3
DEFAULT_BLOCK = 16  # steps per draw: a small buffer, reused (fresh pages are dear on some VMs)


def world_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of run ``run``'s world."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run), 0)))


def agent_rng(seed: int, run: int, agent: int, stream: str) -> np.random.Generator:
    """The generator of one agent's ``stream`` (``"flight"`` or ``"radio"``)."""
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; known: {tuple(STREAMS)}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run), 1 + int(agent), STREAMS[stream])))


class BlockStream:
    """Per-step uniforms ``(R, K, width)`` of one stream for a batch of runs and agents.

    ``head`` draws per generator are taken first (:attr:`head`, ``(R, K,
    head)``); after them, one block of ``block`` steps at a time for all
    generators together.  Steps must be read in order (:meth:`at` with t = 0, 1, 2, ...).

    The generators are the ones :func:`agent_rng` makes, bit for bit, kept as
    an ``(R * K, 4)`` array of PCG64 states and advanced by compiled code
    (:mod:`massol.sim._kernels`), not as ``R x K`` generator objects.
    """

    def __init__(self, seed: int, run_ids: np.ndarray, agents: int, stream: str, width: int, head: int = 0,
                 block: int = DEFAULT_BLOCK, read: np.ndarray | None = None):
        if block < 1:
            raise ValueError(f"block must be >= 1 step, got {block}")
        if stream not in STREAMS:
            raise ValueError(f"unknown stream {stream!r}; known: {tuple(STREAMS)}")
        run_ids = np.asarray(run_ids, dtype=np.int64).reshape(-1)
        if agents < 0 or (run_ids.size and (run_ids.min() < 0 or run_ids.max() >= 2**32 or agents >= 2**32 - 1)):
            raise ValueError(f"run ids and agents must lie in 0 .. 2**32 - 2, got runs {run_ids.min()}..{run_ids.max()}, "
                             f"{agents} agents")
        self._shape = (len(run_ids), int(agents))
        keys = np.empty(self._shape + (3,), dtype=np.uint64)  # spawn_key (run, 1 + agent, stream)
        keys[..., 0] = run_ids[:, None]
        keys[..., 1] = 1 + np.arange(agents)
        keys[..., 2] = STREAMS[stream]
        self._states = np.empty((len(run_ids) * int(agents), 4), dtype=np.uint64)
        _kernels.seed_states(_seed_words(seed), keys.reshape(-1, 3), self._states)
        self._width = int(width)
        self._segments = None if read is None else _segments(np.asarray(read, dtype=bool), self._width)
        self.head = self._draw((head,)) if head else None
        self._block = int(block)
        self._start = 0
        self._values: np.ndarray | None = None

    def _draw(self, shape: tuple[int, ...], out: np.ndarray | None = None) -> np.ndarray:
        """The next ``shape`` uniforms of every generator, ``(R, K) + shape``
        (written into ``out``, an earlier result of the same shape, when given)."""
        flat = np.empty((len(self._states), int(np.prod(shape)))) if out is None else out.reshape(len(self._states), -1)
        if self._segments is None or len(shape) == 1:  # the head is read whole
            _kernels.draw_uniforms(self._states, flat)
        else:
            _kernels.draw_uniforms_skipping(self._states, flat, *self._segments)
        return flat.reshape(self._shape + shape)

    def at(self, t: int) -> np.ndarray:
        """The draws of step ``t``, ``(R, K, width)`` (a copy: the caller may keep it)."""
        if self._values is None:
            if t != 0:
                raise ValueError(f"streams are read step by step from step 0, not {t}")
            self._values = self._draw((self._block, self._width))
        elif t >= self._start + self._block:
            if t != self._start + self._block:
                raise ValueError(f"streams are read step by step: step {t} after block {self._start}")
            self._start += self._block
            # the block's buffer is refilled in place; :meth:`at` hands out copies
            self._values = self._draw((self._block, self._width), self._values)
        elif t < self._start:
            raise ValueError(f"streams are read step by step: step {t} was already passed")
        return self._values[:, :, t - self._start].copy()  # the buffer is refilled by the next block


_PCG_MULT = (0x2360ED051FC65DA4 << 64) | 0x4385DF649FCCF645
_MASK_128 = (1 << 128) - 1


def _segments(read: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (take, skip, jump) segments of :func:`massol.sim._kernels.draw_uniforms_skipping`
    for a step of ``width`` draws of which only those with ``read`` ``(width,)`` True are read:
    runs of read draws, each followed by the run of unread ones it jumps over."""
    if read.shape != (width,):
        raise ValueError(f"read must be a ({width},) mask, got shape {read.shape}")
    take, skip = [], []
    j = 0
    while j < width:
        t0 = j
        while j < width and read[j]:
            j += 1
        s0 = j
        while j < width and not read[j]:
            j += 1
        take.append(s0 - t0)
        skip.append(j - s0)
    jump = np.zeros((len(skip), 4), dtype=np.uint64)
    for k, n in enumerate(skip):
        a, c = 1, 0  # n LCG steps: x -> MULT**n x + (1 + MULT + ... + MULT**(n-1)) inc
        for _ in range(n):
            a, c = (a * _PCG_MULT) & _MASK_128, (c * _PCG_MULT + 1) & _MASK_128
        jump[k] = (a >> 64, a & 0xFFFFFFFFFFFFFFFF, c >> 64, c & 0xFFFFFFFFFFFFFFFF)
    return np.array(take, dtype=np.int64), np.array(skip, dtype=np.int64), jump


def _seed_words(seed: int) -> np.ndarray:
    """The 32-bit words of a non-negative seed, least significant first, as
    ``SeedSequence`` reads an integer entropy (``[0]`` for 0)."""
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")
    words = []
    while True:
        words.append(seed & 0xFFFFFFFF)
        seed >>= 32
        if not seed:
            return np.array(words, dtype=np.uint64)


class StepDraws(NamedTuple):
    """One step's uniforms by purpose: ``walk`` and ``tie`` ``(R, K)``,
    ``odometry`` ``(R, K, 2)``, ``sensing`` ``(R, K, n_seen, 2)``; ``ranging``,
    ``loss``, ``outlier``, ``outlier_value`` ``(R, K, K)`` (listener, broadcaster)."""

    walk: np.ndarray
    odometry: np.ndarray
    tie: np.ndarray
    sensing: np.ndarray
    ranging: np.ndarray
    loss: np.ndarray
    outlier: np.ndarray
    outlier_value: np.ndarray


class StreamReads(NamedTuple):
    """Which of a step's draws a flight reads: ``odometry`` (bool), the sensing draws of the
    first ``tiles_seen`` tiles, ``outliers`` (bool: the radio's outlier and outlier-value
    draws).  The unread ones come back as NaN."""

    odometry: bool
    tiles_seen: int
    outliers: bool


class AgentStreams:
    """The flight and radio streams of a batch of runs x agents (see the module docstring)."""

    def __init__(self, seed: int, run_ids: np.ndarray, agents: int, n_seen: int, block: int = DEFAULT_BLOCK,
                 read: "StreamReads | None" = None):
        self._n_seen = n_seen
        self._agents = agents
        flight_read = radio_read = None
        if read is not None:  # draws nobody reads are jumped over, not computed (the others stay the same)
            flight_read = np.ones(4 + 2 * n_seen, dtype=bool)
            flight_read[1:3] = read.odometry
            flight_read[4 + 2 * min(read.tiles_seen, n_seen):] = False
            radio_read = np.ones(4 * agents, dtype=bool)
            radio_read[2 * agents:] = read.outliers
        self._flight = BlockStream(seed, run_ids, agents, "flight", 4 + 2 * n_seen, head=START_DRAWS, block=block,
                                   read=flight_read)
        self._radio = BlockStream(seed, run_ids, agents, "radio", 4 * agents, block=block, read=radio_read)
        self.start = self._flight.head  # (R, K, 3): row, column, heading

    def at(self, t: int) -> StepDraws:
        """Step ``t``'s draws (steps read in order)."""
        f = self._flight.at(t)
        r = self._radio.at(t)
        K = self._agents
        return StepDraws(walk=f[..., 0], odometry=f[..., 1:3], tie=f[..., 3],
                         sensing=f[..., 4:].reshape(f.shape[:2] + (self._n_seen, 2)),
                         ranging=r[..., :K], loss=r[..., K:2 * K], outlier=r[..., 2 * K:3 * K],
                         outlier_value=r[..., 3 * K:])
